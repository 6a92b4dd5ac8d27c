"""
The world node over DDS: several vehicles on one clock, a dead controller, a second clock.

The world, the vehicles' planners and controllers run as processes (namespaced with
``-r __ns:=/subN``, as ``ros2 run`` users start them); the test's own node publishes the
initial depths and reads every node's ``/diagnostics`` (told apart by ``hardware_id``, the
node's full name). Bit-identity of a fleet's vehicle with the same vehicle alone is in
``test_fleet.py``.
"""

import threading

from diagnostic_msgs.msg import DiagnosticArray
from mission_helpers import domain_id_for, WAIT_S
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros.mission import SpunNode, start_node, stop_node, write_params_file
from subdive_ros.mission.fleet import fleet_params_file
from subdive_ros.nodes import interfaces as ifc
from subdive_ros.nodes.world_node import check_vehicles, MAX_VEHICLES

pytestmark = pytest.mark.ros
NAMESPACES = ('sub1', 'sub2')
DEPTH_M = 30.0
"""Each vehicle's start: a 378 s maneuver (100 m took 575 s of lockstep for the same proof)."""


class FleetProbe(SpunNode):
    """The test's node: initial depths out; every plan and ``/diagnostics`` status in."""

    def __init__(self, domain_id, namespaces=NAMESPACES):
        super().__init__('fleet_probe', domain_id)
        self.namespaces = namespaces
        self.condition = threading.Condition()
        self.statuses, self.plans, self.publishers = {}, {}, {}

    def _create_endpoints(self):
        self.node.create_subscription(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                      self._on_diagnostics, ifc.DIAGNOSTICS_QOS)
        for name in self.namespaces:
            self.publishers[name] = self.node.create_publisher(
                Float64, f'/{name}/{ifc.INITIAL_DEPTH_TOPIC}', ifc.COMMAND_QOS)
            self.node.create_subscription(JointState, f'/{name}/{ifc.PLAN_TOPIC}',
                                          self._on_plan(name), ifc.LATCHED_QOS)

    def _on_diagnostics(self, msg):
        with self.condition:
            for status in msg.status:
                self.statuses[status.hardware_id] = (status.level, ifc.diagnostic_values(status))
            self.condition.notify_all()

    def _on_plan(self, name):
        def on_plan(msg):
            with self.condition:
                self.plans[name] = ifc.msg_to_plan_fields(msg)
                self.condition.notify_all()
        return on_plan

    def wait(self, what, predicate, timeout_s=WAIT_S):
        """Wait (bounded) until ``predicate()`` holds under the lock."""
        with self.condition:
            assert self.condition.wait_for(predicate, timeout_s), f'timed out: {what}'

    def next_report(self, node):
        """Wait for the next status of ``node`` (a full name)."""
        with self.condition:
            self.statuses.pop(node, None)
        self.wait(f'a report of {node}', lambda: node in self.statuses)

    def value(self, node, key):
        """Return ``key`` of the last status of ``node`` (a full name), or ``None``."""
        return self.statuses.get(node, (None, {}))[1].get(key)


def start_fleet(tmp_path, domain_id, real_time_factor=0.0):
    """Start planner and controller of each vehicle, then the world; return the processes."""
    params = fleet_params_file(tmp_path / 'fleet.yaml', NAMESPACES, (DEPTH_M, DEPTH_M),
                               real_time_factor, 'fitted', tmp_path / 'bag')
    processes = {}
    for name in NAMESPACES:
        for node in ('planner', 'controller'):
            processes[f'/{name}/{node}'] = start_node(
                node, params, domain_id, tmp_path, log_name=f'{name}_{node}.log',
                ros_args=('-r', f'__ns:=/{name}'))
    processes['world'] = start_node('world', params, domain_id, tmp_path)
    return processes


def test_a_dead_controller_gets_the_failsafe_and_the_other_vehicle_flies_on(tmp_path):
    domain_id = domain_id_for('test_world_dead_controller')
    processes = {}
    try:
        with FleetProbe(domain_id) as probe:
            processes = start_fleet(tmp_path, domain_id)
            for name in NAMESPACES:
                probe.wait(f'{name} in lockstep and its planner on the clock', lambda n=name: (
                    probe.value(f'/{n}/plant', 'lockstep') == 'on'
                    and probe.value(f'/{n}/planner', 'clock') == 'running'
                    and probe.publishers[n].get_subscription_count() >= 2))
            for name in NAMESPACES:
                probe.publishers[name].publish(Float64(data=DEPTH_M))
            probe.wait('both plans', lambda: len(probe.plans) == 2)
            (fields, start_ns), _ = probe.plans['sub1'], probe.plans['sub2']
            probe.wait('100 s into the maneuver', lambda: float(
                probe.value('/sub1/plant', 'sim_time_s') or 0.0) > start_ns * 1e-9 + 100.0)
            processes.pop('/sub1/controller').kill()
            probe.wait('the failsafe on sub1', lambda: probe.value(
                '/sub1/plant', 'failsafe') in ('stopping', 'holding'))
            end_s = probe.plans['sub2'][1] * 1e-9 + fields['t_f'] + 1.0
            probe.wait('sub2 at the end of its maneuver', lambda: float(
                probe.value('/sub2/plant', 'sim_time_s')) > end_s, timeout_s=300.0)
            assert abs(float(probe.value('/sub2/plant', 'depth_m'))) < 1e-3
            assert probe.value('/sub2/plant', 'missed_answers') == '0'  # never stalled
            assert probe.value('/sub2/plant', 'lockstep') == 'on'
            assert probe.value('/sub1/plant', 'missed_answers') == '1'  # one wait, then free
    finally:
        for process in processes.values():
            stop_node(process)


def test_a_second_clock_is_refused_loudly_and_the_world_holds_its_clock(tmp_path):
    domain_id = domain_id_for('test_world_second_clock')
    params = fleet_params_file(tmp_path / 'fleet.yaml', NAMESPACES, (100.0, 100.0), 0.0,
                               'fitted', tmp_path / 'bag')
    plant_params = write_params_file(tmp_path / 'plant.yaml', {})
    world = plant = None
    try:
        with FleetProbe(domain_id) as probe:
            world = start_node('world', params, domain_id, tmp_path)
            probe.wait('the world ticking', lambda: probe.value('/world', 'sim_time_s')
                       is not None and float(probe.value('/world', 'sim_time_s')) > 0.0)
            plant = start_node('plant', plant_params, domain_id, tmp_path)
            probe.wait('the world refusing the second clock', lambda: probe.statuses.get(
                '/world', (0, {}))[0] == ifc.LEVEL_ERROR)
            assert probe.value('/world', 'other_clock_publishers') == '1'
            probe.next_report('/world')  # the tick under way when it was seen may end
            held = probe.value('/world', 'sim_time_s')
            probe.next_report('/world')
            assert probe.value('/world', 'sim_time_s') == held
            assert probe.statuses['/world'][0] == ifc.LEVEL_ERROR
            stop_node(plant)
            plant = None
            probe.wait('the world ticking again', lambda: probe.statuses.get(
                '/world', (0, {}))[0] == ifc.LEVEL_OK)
    finally:
        for process in (world, plant):
            if process is not None:
                stop_node(process)


@pytest.mark.parametrize('namespaces, depths, reason', [
    ([], [], 'at least one'), (['a', '/a'], [], 'repeated: /a'),
    (['a'] * (MAX_VEHICLES + 1), [], f'at most {MAX_VEHICLES}'), (['a', 'b'], [1.0], '1 initial'),
    (['/'], [], 'of its own'), (['9x'], [], 'starts with a number')])
def test_bad_vehicle_lists_are_refused_with_the_reason(namespaces, depths, reason):
    with pytest.raises(ValueError, match=reason):
        check_vehicles(namespaces, depths)
