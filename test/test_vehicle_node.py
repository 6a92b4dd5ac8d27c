"""
The ``vehicle`` executable: a vehicle's planner and controller in one process, as ROS runs it.

Started as a fleet starts it (``-r __ns:=/sub1``, a params file, ``-p`` overrides), its two
nodes take the params file's sections under their own full names (``/sub1/controller``,
``/**/planner``), and a ``-p`` reaches both (a node that does not declare the parameter
ignores it); SIGINT ends it cleanly.
"""

import signal

from mission_helpers import answer, domain_id_for, Probe, WAIT_S
import pytest
from rclpy.parameter_client import AsyncParameterClient
from subdive_ros.mission.processes import log_tail, start_node, stop_node, write_params_file

pytestmark = pytest.mark.ros
SECTIONS = {'/sub1/controller': {'mode': 'feedback'}, '/sub1/planner': {'margin': 0.3},
            '/**/planner': {'method': 'min-time'}}
"""Per node, as a fleet's file has them (config/subdive.yaml's ``planner:`` misses /sub1)."""


def _values(probe, node_name, names):
    """Return the values of ``names`` as node ``node_name`` reports them (its service)."""
    client = AsyncParameterClient(probe.node, node_name)
    assert client.wait_for_services(timeout_sec=WAIT_S), f'no parameter services of {node_name}'
    return list(answer(client.get_parameters(names),
                       f'{node_name} did not answer get_parameters').values)


def test_one_process_runs_both_nodes_with_their_own_parameters(tmp_path):
    params = write_params_file(tmp_path / 'vehicle.yaml', SECTIONS)
    domain_id = domain_id_for('test_vehicle_node')
    with Probe(domain_id, topics=()) as probe:
        process = start_node('vehicle', params, domain_id, tmp_path, ros_args=(
            '-r', '__ns:=/sub1', '-p', 'max_state_age_s:=7.0', '-p', 'u_max:=2e-05'))
        try:
            mode, u_max, sim_time = _values(probe, '/sub1/controller',
                                            ['mode', 'u_max', 'use_sim_time'])
            margin, method, age, planner_u_max, planner_sim_time = _values(
                probe, '/sub1/planner',
                ['margin', 'method', 'max_state_age_s', 'u_max', 'use_sim_time'])
            assert mode.string_value == 'feedback'  # /sub1/controller: its own section
            assert margin.double_value == 0.3  # /sub1/planner: its own section
            assert method.string_value == 'min-time'  # /**/planner
            assert age.double_value == 7.0  # -p: the planner's parameter
            assert u_max.double_value == planner_u_max.double_value == 2e-05  # -p: both
            assert sim_time.bool_value and planner_sim_time.bool_value
            # Node names reach the graph by their own discovery message, which may come
            # after the parameter services have answered: wait for it (rclpy's wait).
            for name in ('/sub1/planner', '/sub1/controller'):
                assert probe.node.wait_for_node(name, WAIT_S), f'{name} not in the graph'
            assert process.poll() is None, log_tail(process)
            process.send_signal(signal.SIGINT)
            assert process.wait(WAIT_S) == 0
        finally:
            stop_node(process)
    assert 'Traceback' not in log_tail(process, lines=200), log_tail(process)
