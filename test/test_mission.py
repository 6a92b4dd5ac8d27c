"""
The launch-free multi-node test: four node processes, one mission, checked over DDS.

``run_mission`` starts plant, controller, planner and recorder as separate processes;
its own node is the test-side subscriber: everything asserted on ``received`` came over
DDS. DDS stays on loopback, in a domain of this test's own.
"""

import json
import math
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

from mission_helpers import domain_id_for
import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64
from subdive_ros.core.model import DEFAULT_U_MAX
from subdive_ros.mission import MissionError, NODES, read_bag, run_mission, state_series
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros
STEP_S = 0.1


def assert_gone(pids):
    """Assert that none of ``pids`` is a live process."""
    for name, pid in pids.items():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
            pytest.fail(f'{name} (pid {pid}) is still running')


@pytest.fixture(scope='module')
def mission_tempdir(tmp_path_factory):
    """Yield the system temp dir the module's missions see: a directory of the test's own."""
    root = tmp_path_factory.mktemp('tempdir')
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(tempfile, 'tempdir', str(root))
        yield root


@pytest.fixture(scope='module')
def mission(tmp_path_factory, mission_tempdir):
    """Fly the 100 m mission once for the whole module; keep its bag."""
    bag = tmp_path_factory.mktemp('mission') / 'bag'
    summary = run_mission(100.0, bag_dir=bag, real_time_factor=0.0,
                          domain_id=domain_id_for('test_mission'), timeout_s=600.0)
    return summary, read_bag(bag)


def test_reaches_the_surface_within_a_millimetre(mission):
    summary, _ = mission
    assert abs(summary.final_depth_m) < 1e-3
    assert abs(summary.final_velocity_mps) < 1e-5
    assert summary.method == 'fitted'
    assert 0.0 < summary.surfacing_time_s <= summary.t_f_s


def test_received_states_reach_the_surface(mission):
    summary, _ = mission
    states = [deserialize_message(raw, JointTrajectory) for raw in summary.received['state']]
    end_s = summary.plan_start_s + summary.t_f_s
    last = [s for s in states if s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 >= end_s]
    assert last, 'no state received after the maneuver'
    assert abs(last[-1].points[0].positions[0]) < 1e-3


def test_u_ref_never_exceeds_u_max_in_any_received_sample(mission):
    summary, _ = mission
    u = np.array([deserialize_message(raw, Float64).data for raw in summary.received['u_ref']])
    assert u.size > summary.t_f_s / STEP_S
    assert np.all(np.abs(u) <= summary.u_max)
    assert np.max(np.abs(u)) > 0.99 * summary.u_max  # the maneuver does use the limit


def test_bag_holds_every_message_received_after_the_recorder_was_ready(mission):
    summary, bag = mission
    assert set(bag) == {'/depth', '/state', '/u_ref', '/reference', '/plan', '/plan_in_force',
                        '/diagnostics'}
    assert summary.lost_messages == {'/depth': 0, '/state': 0, '/u_ref': 0, '/reference': 0,
                                     '/plan': 0}
    assert summary.bag_counts['/plan'] == 1
    assert summary.bag_counts['/reference'] == summary.received_counts['/reference']


def test_bag_states_cover_every_tick_of_the_maneuver(mission):
    summary, bag = mission
    times, _ = state_series(bag)
    ticks = np.round(times / STEP_S).astype(int)
    start = math.ceil(summary.plan_start_s / STEP_S - 1e-6)
    end = math.floor((summary.plan_start_s + summary.t_f_s) / STEP_S)
    assert ticks[0] <= start and ticks[-1] >= end
    window = ticks[(ticks >= start) & (ticks <= end)]
    assert np.all(np.diff(window) == 1), 'a state tick is missing or repeated in the bag'
    assert window.size == end - start + 1


def test_every_node_process_is_stopped(mission):
    summary, _ = mission
    assert set(summary.node_pids) == {'plant', 'controller', 'planner', 'recorder'}
    assert_gone(summary.node_pids)


def test_the_scratch_directory_is_removed_after_a_mission(mission, mission_tempdir):
    assert not list(mission_tempdir.iterdir())


def test_every_node_process_is_stopped_when_the_mission_fails(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))
    with pytest.raises(MissionError) as failure:
        run_mission(100.0, bag_dir=tmp_path / 'bag', real_time_factor=0.0,
                    domain_id=domain_id_for('test_mission_fails'), timeout_s=2.0)
    started = set(failure.value.node_pids)  # the plant starts last: maybe not within 2 s
    assert {'controller', 'planner', 'recorder'} <= started <= set(NODES)
    assert_gone(failure.value.node_pids)
    assert not list(tmp_path.glob('subdive_mission_*'))


def test_a_bag_directory_that_exists_is_refused_and_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))
    (tmp_path / 'bag').mkdir()
    with pytest.raises(ValueError, match='exists already'):
        run_mission(100.0, bag_dir=tmp_path / 'bag')
    assert not list(tmp_path.glob('subdive_mission_*'))


def test_a_depth_the_planner_refuses_fails_at_once_with_its_reason():
    with pytest.raises(MissionError, match='planner refused the initial depth: .*1500') as failure:
        run_mission(5000.0, real_time_factor=0.0, domain_id=domain_id_for('test_mission_refused'),
                    timeout_s=600.0)
    assert_gone(failure.value.node_pids)


@pytest.mark.parametrize('depth', [0.0, -5.0, math.nan, math.inf, 11000.5])
def test_refuses_a_bad_depth_before_starting_anything(depth):
    with pytest.raises(ValueError, match='depth'):
        run_mission(depth)


def test_a_min_time_mission_surfaces_within_a_millimetre():
    summary = run_mission(10.0, real_time_factor=0.0, method='min-time',
                          domain_id=domain_id_for('test_mission_min_time'), timeout_s=600.0)
    assert summary.method == 'min-time' and math.isnan(summary.k_per_s)
    assert abs(summary.final_depth_m) < 1e-3
    assert summary.max_abs_u <= summary.u_max
    assert 'k =' not in summary.report()
    assert_gone(summary.node_pids)


@pytest.mark.parametrize(('source', 'noise_m'), [('pressure', 0.02), ('odometry', 0.0)])
def test_a_feedback_mission_through_a_sensor_source_surfaces(source, noise_m):
    # A disturbance of a tenth of u_max: flown open loop (no reading used) it ends metres off
    # the surface even from 10 m (t_f 293 s); only a feedback that reads the sensor brings
    # the vehicle up.
    water = {'gauge_noise_std_m': noise_m, 'constant_disturbance_mps3': 0.1 * DEFAULT_U_MAX}
    summary = run_mission(10.0, real_time_factor=0.0, depth_source=source,
                          domain_id=domain_id_for(f'test_mission_{source}'), timeout_s=600.0,
                          plant_parameters=water, parameters={
                              'controller': {'mode': 'feedback'}, 'planner': {'margin': 0.3}})
    assert abs(summary.final_depth_m) < 0.1  # the rough-water tolerance (test_plant_water)
    assert summary.max_abs_u <= DEFAULT_U_MAX  # the plan's limit (u_max) plus the feedback
    assert 0.0 < summary.surfacing_time_s <= summary.t_f_s
    assert_gone(summary.node_pids)


@pytest.mark.wall_clock
def test_a_wall_clock_mission_flies_in_real_time_and_surfaces():
    # As a user runs it on a vehicle's clock: use_sim_time false everywhere, the plant on
    # its own timer. 1 cm here: this machine is loaded by the other tests (the 1 mm of
    # issue 13 is bench/bench_wall_clock.py's, on a quiet machine).
    command = [str(Path(sys.executable).with_name('subdive')), 'mission', '--depth', '0.2',
               '--wall-clock', '--json', '--domain-id', str(domain_id_for('test_wall_clock'))]
    started = time.monotonic()
    done = subprocess.run(command, capture_output=True, text=True, timeout=400)
    wall_s = time.monotonic() - started
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)
    assert summary['clock'] == 'wall' and summary['plan_start_s'] > 1e9  # the epoch, not 0
    assert wall_s > summary['t_f_s']  # in real time: the maneuver takes its t_f of wall time
    assert abs(summary['final_depth_m']) < 1e-2, summary
    assert summary['max_abs_u'] <= summary['u_max']
    assert sum(summary['lost_messages'].values()) == 0


def test_an_unknown_depth_source_is_refused_before_starting_anything():
    with pytest.raises(ValueError, match='depth source must be one of depth, pressure'):
        run_mission(30.0, depth_source='sonar')
