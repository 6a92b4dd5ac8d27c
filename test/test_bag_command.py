"""``subdive bag reindex|info|plot`` as a user runs them: the console script on real bags."""

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

from bag_helpers import bag_values, FLOAT64, float64_cdr, TYPESTORE
import numpy as np
import pytest
from subdive_ros.bag import BagWriter, read_bag

SUBDIVE = Path(sys.executable).with_name('subdive')
STATE = 'trajectory_msgs/msg/JointTrajectory'
PLAN = 'sensor_msgs/msg/JointState'


def run(*arguments):
    """Run the installed console script; return the completed process."""
    environment = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    return subprocess.run([str(SUBDIVE), 'bag', *arguments], capture_output=True, text=True,
                          timeout=300, env=environment, check=False)


def cut_off(tmp_path, count=25, flushed=20):
    """Return a bag of ``/x`` as a SIGKILL after ``flushed`` of ``count`` messages leaves it."""
    bag = tmp_path / 'bag'
    writer = BagWriter(bag)
    writer.add_connection('/x', FLOAT64)
    for i in range(count):
        writer.write('/x', i * 1_000_000, float64_cdr(i))
        if i == flushed - 1:
            writer.flush()
    shutil.copytree(bag, tmp_path / 'crashed')
    writer.close()
    return tmp_path / 'crashed'


def test_reindex_then_info(tmp_path):
    bag = cut_off(tmp_path)
    assert run('info', str(bag)).returncode == 2  # no metadata.yaml yet: says to reindex
    done = run('reindex', str(bag))
    assert done.returncode == 0, done.stderr
    assert 'bag_0.mcap: rewritten, 20 messages' in done.stdout
    assert bag_values(read_bag(bag)) == [float(i) for i in range(20)]
    info = run('info', str(bag), '--json')
    assert info.returncode == 0, info.stderr
    report = json.loads(info.stdout)
    assert report['message_count'] == 20
    assert report['topics'] == [{'topic': '/x', 'type': FLOAT64, 'count': 20,
                                 'serialization_format': 'cdr', 'offered_qos_profiles': []}]
    assert abs(report['duration_s'] - 0.019) < 1e-6
    lines = run('info', str(bag)).stdout
    assert 'Topic: /x | Type: std_msgs/msg/Float64 | Count: 20' in lines


@pytest.mark.parametrize('content', [None, b'garbage'])
def test_reindex_refuses_what_is_not_a_bag_in_one_line(tmp_path, content):
    target = tmp_path / 'dir'
    target.mkdir()
    if content is not None:
        (target / 'x.mcap').write_bytes(content)
    before = sorted(os.listdir(target))
    done = run('reindex', str(target))
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and 'Traceback' not in done.stderr
    assert sorted(os.listdir(target)) == before


def state_cdr(t_s, depth_m):
    """Return a ``state`` message (``interfaces.state_to_msg``'s layout) as CDR bytes."""
    types = TYPESTORE.types
    stamp_ns = round(t_s * 1e9)
    point = types['trajectory_msgs/msg/JointTrajectoryPoint'](
        positions=np.array([depth_m]), velocities=np.array([-0.1]),
        accelerations=np.array([0.0]), effort=np.array([0.0]),
        time_from_start=types['builtin_interfaces/msg/Duration'](sec=0, nanosec=0))
    header = types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000), frame_id='')
    msg = types[STATE](header=header, joint_names=['depth'], points=[point])
    return bytes(TYPESTORE.serialize_cdr(msg, STATE))


def test_plot_draws_every_vehicle_of_a_fleet_bag(tmp_path):
    bag = tmp_path / 'fleet'
    writer = BagWriter(bag)
    for vehicle in ('/sub1', '/sub2'):
        writer.add_connection(f'{vehicle}/state', STATE)
    for i in range(50):
        for k, vehicle in enumerate(('/sub1', '/sub2')):
            writer.write(f'{vehicle}/state', i * 100_000_000, state_cdr(0.1 * i, 50.0 * (k + 1)))
    writer.close()
    out = tmp_path / 'fleet.png'
    done = run('plot', str(bag), '--out', str(out))
    assert done.returncode == 0, done.stderr
    assert 'plot of /sub1, /sub2' in done.stdout
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    crashed = cut_off(tmp_path)
    refused = run('plot', str(crashed))
    assert refused.returncode == 2 and f'run: subdive bag reindex {crashed}' in refused.stderr
    assert run('reindex', str(crashed)).returncode == 0
    nothing = run('plot', str(crashed))
    assert nothing.returncode == 2 and 'no .../state topic' in nothing.stderr
