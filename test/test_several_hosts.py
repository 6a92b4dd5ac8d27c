"""
Nodes on several hosts: network namespaces of the test's own, SUBNET discovery over UDPv4.

The vehicle host runs the plant and the controller, the topside host the planner, the
recorder and the test's probe (``netns_helpers``). The link is cut mid-maneuver: the
vehicle flies its plan on (its controller is on board), the recorder reports the silent
streams on ``/diagnostics``; when the link is back the streams resume, the recorder says
where the gap is, and its report is in the bag. Skipped, with the reason, only where
network namespaces cannot be made.
"""

from mission_helpers import domain_id_for
from netns_helpers import HOST_ENVIRONMENT, Hosts, netns_unavailable, ProbeProcess
import pytest
from subdive_ros.mission import (dds_environment, read_bag, start_node, stop_node,
                                 write_params_file)

pytestmark = pytest.mark.ros
WHY_NOT = netns_unavailable()
STEP_NS = 100_000_000
WAIT_S = 120.0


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


@pytest.mark.skipif(bool(WHY_NOT), reason=f'network namespaces unavailable: {WHY_NOT}')
def test_a_cut_link_leaves_the_vehicle_flying_and_the_bag_says_where_the_gap_was(tmp_path):
    domain_id = domain_id_for('test_several_hosts')
    environment = dict(dds_environment(), **HOST_ENVIRONMENT)
    params = write_params_file(tmp_path / 'params.yaml', {
        'plant': {'real_time_factor': 40.0, 'initial_depth_m': 100.0},
        'recorder': {'bag_path': str(tmp_path / 'bag'), 'status_period_s': 0.2,
                     'gap_timeout_s': 1.0}})
    processes = {}
    probe = None
    with Hosts(('vehicle', 'topside'), 'h') as hosts:
        try:
            probe = ProbeProcess(hosts, 'topside', domain_id, environment)
            for name, host in (('recorder', 'topside'), ('planner', 'topside'),
                               ('controller', 'vehicle'), ('plant', 'vehicle')):
                processes[name] = start_node(name, params, domain_id, tmp_path,
                                             environment=environment,
                                             command_prefix=hosts.on(host))
            probe.wait('the plant in lockstep, seen topside',
                       probe.status('/plant', 'lockstep', 'on'), WAIT_S)
            probe.wait('the planner on the clock', probe.status('/planner', 'clock', 'running'),
                       WAIT_S)
            probe.wait('the recorder ready', probe.status('/recorder', 'ready', 'true'), WAIT_S)
            probe.send('100.0')
            plan = probe.wait('the plan', lambda line: line['kind'] == 'plan', WAIT_S)
            start_s, end_s = plan['start_ns'] * 1e-9, plan['start_ns'] * 1e-9 + plan[
                'duration_s']
            probe.wait('150 s into the maneuver', lambda line: probe.status(
                '/plant', 'sim_time_s')(line) and float(line['values']['sim_time_s'])
                > start_s + 150.0, WAIT_S)
            hosts.link('vehicle', up=False)
            silent = probe.wait('the recorder reporting the silence', lambda line: probe.status(
                '/recorder', 'silent_topics')(line) and '/state' in line['values'][
                'silent_topics'], WAIT_S)
            assert silent['level'] == 1  # WARN
            hosts.link('vehicle', up=True)
            closed = probe.wait('the gap closed', lambda line: probe.status(
                '/recorder', 'gaps')(line) and '/state' in line['values']['gaps'], WAIT_S)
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
            if probe is not None:
                probe.stop()
    bag = read_bag(tmp_path / 'bag', decode=('/state', '/diagnostics'))
    stamps, depths = [], []
    for _, _, msg in bag['/state']:
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        depths.append(msg.points[0].positions[0])
    assert abs(depths[-1]) < 1e-3, 'the vehicle did not fly its plan to the surface'
    assert stamps[-1] * 1e-9 > end_s
    steps = {b - a for a, b in zip(stamps, stamps[1:])}
    before_cut = [s for s in stamps if start_s * 1e9 <= s <= (start_s + 150.0) * 1e9]
    assert {b - a for a, b in zip(before_cut, before_cut[1:])} == {STEP_NS}  # every tick
    assert min(steps) > 0
    reports = [status for _, _, msg in bag['/diagnostics'] for status in msg.status
               if status.name == 'recorder' and any(kv.key == 'gaps' and '/state' in kv.value
                                                    for kv in status.values)]
    assert reports, 'the bag does not say where the gap was'
    assert closed['values']['gaps'].startswith('/')
