"""
Nodes on several hosts: network namespaces of the test's own, SUBNET discovery over UDPv4.

The vehicle host runs the plant and the controller, the topside host the planner, the
recorder and the test's probe (``netns_helpers``). The link is cut mid-maneuver: the
vehicle flies its plan on (its controller is on board), the recorder reports the silent
streams on ``/diagnostics``; when the link is back the streams resume, the recorder says
where the gap is, and its report is in the bag. A Fast DDS discovery server on a third
host, with no multicast route anywhere, carries the same vehicle over two hosts (the
recorder a super client: a plain client learns only the endpoints it matches, and the
recorder must see every publisher to subscribe). With the controller topside instead,
a cut link leaves the plant's failsafe to stop the vehicle. Skipped, with the reason,
only where network namespaces cannot be made.
"""

import os
import subprocess

from mission_helpers import domain_id_for
from netns_helpers import (discovery_server_command, HOST_ENVIRONMENT, Hosts,
                           netns_unavailable, ProbeProcess)
import pytest
from subdive_ros.mission import (dds_environment, read_bag, start_node, stop_node,
                                 write_params_file)

pytestmark = pytest.mark.ros
WHY_NOT = netns_unavailable()
STEP_NS = 100_000_000
WAIT_S = 120.0
VEHICLE_TOPSIDE = {'plant': 'vehicle', 'controller': 'vehicle', 'planner': 'topside',
                   'recorder': 'topside'}


def wait_recorder_drained(probe):
    """Wait until two recorder reports in a row, after now, show the same counts."""
    def counts(line):
        return {key: value for key, value in line['values'].items()
                if key.startswith('/') and key != '/diagnostics'}
    report = probe.status('/recorder', 'ready')
    previous = probe.wait('a recorder report', report, WAIT_S, after=len(probe.lines))
    for _ in range(100):
        line = probe.wait('a recorder report', report, WAIT_S, after=probe.next_index)
        if counts(line) == counts(previous):
            return
        previous = line
    pytest.fail('the recorder never settled')


def start_and_wait_ready(hosts, placement, params, domain_id, environment, log_dir,
                         node_environment=None):
    """Start the probe and the four nodes on their hosts; return them once all are ready."""
    probe = ProbeProcess(hosts, placement['recorder'], domain_id, environment)
    processes = {}
    try:
        for name in ('recorder', 'planner', 'controller', 'plant'):
            processes[name] = start_node(name, params, domain_id, log_dir,
                                         environment=dict(environment, **(
                                             node_environment or {}).get(name, {})),
                                         command_prefix=hosts.on(placement[name]))
        probe.wait('the plant in lockstep', probe.status('/plant', 'lockstep', 'on'), WAIT_S)
        probe.wait('the planner on the clock', probe.status('/planner', 'clock', 'running'),
                   WAIT_S)
        probe.wait('the recorder ready', probe.status('/recorder', 'ready', 'true'), WAIT_S)
    except BaseException:
        for process in processes.values():
            stop_node(process)
        probe.stop()
        raise
    return probe, processes


def fly_over_hosts(tmp_path, hosts, domain_id, environment, placement, cut_link=None,
                   node_environment=None):
    """
    Fly 100 m with the nodes on the hosts ``placement`` gives; return the bag and plan.

    ``cut_link``: the host whose link goes down 150 s into the maneuver until the
    recorder has reported the silence (and comes back up then). ``node_environment``:
    ``{node: {variable: value}}`` on top of ``environment``.
    """
    params = write_params_file(tmp_path / 'params.yaml', {
        'plant': {'real_time_factor': 40.0, 'initial_depth_m': 100.0},
        'recorder': {'bag_path': str(tmp_path / 'bag'), 'status_period_s': 0.2,
                     'gap_timeout_s': 1.0}})
    probe, processes = start_and_wait_ready(hosts, placement, params, domain_id, environment,
                                            tmp_path, node_environment)
    try:
        probe.send('100.0')
        plan = probe.wait('the plan', lambda line: line['kind'] == 'plan', WAIT_S)
        start_s = plan['start_ns'] * 1e-9
        end_s = start_s + plan['duration_s']
        if cut_link is not None:
            probe.wait('150 s into the maneuver', lambda line: probe.status(
                '/plant', 'sim_time_s')(line) and float(line['values']['sim_time_s'])
                > start_s + 150.0, WAIT_S)
            hosts.link(cut_link, up=False)
            silent = probe.wait('the recorder reporting the silence', lambda line: probe.status(
                '/recorder', 'silent_topics')(line) and '/state' in line['values'][
                'silent_topics'], WAIT_S)
            assert silent['level'] == 1  # WARN
            hosts.link(cut_link, up=True)
            probe.wait('the gap closed', lambda line: probe.status('/recorder', 'gaps')(line)
                       and '/state' in line['values']['gaps'], WAIT_S)
        probe.wait('the end of the maneuver, seen topside', lambda line: probe.status(
            '/plant', 'sim_time_s')(line) and float(line['values']['sim_time_s'])
            > end_s + 1.0, WAIT_S * 2)
        for name in ('plant', 'controller', 'planner'):
            stop_node(processes.pop(name))
        wait_recorder_drained(probe)
        stop_node(processes.pop('recorder'))
    finally:
        for process in processes.values():
            stop_node(process)
        probe.stop()
    return read_bag(tmp_path / 'bag', decode=('/state', '/diagnostics')), start_s, end_s


def check_surfaced_with_every_tick(bag, start_s, end_s, until_s):
    """Assert the vehicle surfaced within 1 mm and the bag has every tick until ``until_s``."""
    stamps, depths = [], []
    for _, _, msg in bag['/state']:
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        depths.append(msg.points[0].positions[0])
    assert abs(depths[-1]) < 1e-3, 'the vehicle did not fly its plan to the surface'
    assert stamps[-1] * 1e-9 > end_s
    ticks = [s for s in stamps if start_s * 1e9 <= s <= until_s * 1e9]
    assert len(ticks) > 1000
    assert {b - a for a, b in zip(ticks, ticks[1:])} == {STEP_NS}  # every tick, in order
    return stamps


@pytest.mark.skipif(bool(WHY_NOT), reason=f'network namespaces unavailable: {WHY_NOT}')
def test_a_cut_link_leaves_the_vehicle_flying_and_the_bag_says_where_the_gap_was(tmp_path):
    environment = dict(dds_environment(), **HOST_ENVIRONMENT)
    with Hosts(('vehicle', 'topside'), 'h') as hosts:
        bag, start_s, end_s = fly_over_hosts(
            tmp_path, hosts, domain_id_for('test_several_hosts'), environment, VEHICLE_TOPSIDE,
            cut_link='vehicle')
    stamps = check_surfaced_with_every_tick(bag, start_s, end_s, start_s + 150.0)
    assert min(b - a for a, b in zip(stamps, stamps[1:])) > 0
    reports = [kv.value for _, _, msg in bag['/diagnostics'] for status in msg.status
               if status.name == 'recorder' for kv in status.values
               if kv.key == 'gaps' and '/state' in kv.value]
    assert reports, 'the bag does not say where the gap was'


CONTROLLER_TOPSIDE = {'plant': 'vehicle', 'recorder': 'vehicle',
                      'controller': 'topside', 'planner': 'topside'}
"""A vehicle whose commands come over the link: the plant (its autopilot) on board."""


@pytest.mark.skipif(bool(WHY_NOT), reason=f'network namespaces unavailable: {WHY_NOT}')
def test_a_cut_link_to_the_controller_ends_at_rest_by_the_plants_failsafe(tmp_path):
    """
    The controller topside loses the vehicle for good 100 s into the maneuver.

    The plant's failsafe stops the vehicle within its ``u_max`` and holds it; the bag
    recorded on board shows it at rest, never above the surface, every command within
    ``u_max``.
    """
    environment = dict(dds_environment(), **HOST_ENVIRONMENT)
    params = write_params_file(tmp_path / 'params.yaml', {
        'plant': {'real_time_factor': 40.0, 'initial_depth_m': 30.0},
        'recorder': {'bag_path': str(tmp_path / 'bag'), 'status_period_s': 0.2}})
    domain_id = domain_id_for('test_several_hosts_failsafe')
    with Hosts(('vehicle', 'topside'), 'f') as hosts:
        probe, processes = start_and_wait_ready(hosts, CONTROLLER_TOPSIDE, params, domain_id,
                                                environment, tmp_path)
        try:
            probe.send('30.0')
            plan = probe.wait('the plan', lambda line: line['kind'] == 'plan', WAIT_S)
            start_s = plan['start_ns'] * 1e-9
            probe.wait('100 s into the maneuver', lambda line: probe.status(
                '/plant', 'sim_time_s')(line) and float(line['values']['sim_time_s'])
                > start_s + 100.0, WAIT_S)
            hosts.link('topside', up=False)
            holding = probe.wait('the failsafe holding', probe.status(
                '/plant', 'failsafe', 'holding'), WAIT_S * 2)
            held_s = float(holding['values']['sim_time_s'])
            probe.wait('20 s of the hold', lambda line: probe.status('/plant', 'sim_time_s')(
                line) and float(line['values']['sim_time_s']) > held_s + 20.0, WAIT_S)
            stop_node(processes.pop('plant'))
            wait_recorder_drained(probe)
            stop_node(processes.pop('recorder'))
        finally:
            for process in processes.values():
                stop_node(process)
            probe.stop()
    bag = read_bag(tmp_path / 'bag', decode=('/state',))
    stamps = [msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 for *_, msg in bag['/state']]
    points = [msg.points[0] for *_, msg in bag['/state']]
    assert min(point.positions[0] for point in points) >= 0.0
    assert max(abs(point.effort[0]) for point in points) <= 2.5e-5
    at_rest = [point.velocities[0] for stamp, point in zip(stamps, points) if stamp > held_s]
    assert len(at_rest) > 100 and max(abs(v) for v in at_rest) < 1e-4
    assert 0.0 < points[-1].positions[0] < 30.0


@pytest.mark.skipif(bool(WHY_NOT), reason=f'network namespaces unavailable: {WHY_NOT}')
def test_a_discovery_server_on_a_third_host_without_multicast(tmp_path):
    with Hosts(('server', 'vehicle', 'topside'), 'd', multicast=False) as hosts:
        command, server_environment = discovery_server_command(hosts, 'server')
        environment = dict(dds_environment(), **HOST_ENVIRONMENT,
                           ROS_DISCOVERY_SERVER=f'{hosts.address["server"]}:11811')
        server = subprocess.Popen(command, env=dict(os.environ, **server_environment),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        try:
            bag, start_s, end_s = fly_over_hosts(
                tmp_path, hosts, domain_id_for('test_discovery_server'), environment,
                VEHICLE_TOPSIDE, node_environment={'recorder': {'ROS_SUPER_CLIENT': 'TRUE'}})
        finally:
            stop_node(server)
    check_surfaced_with_every_tick(bag, start_s, end_s, end_s)
