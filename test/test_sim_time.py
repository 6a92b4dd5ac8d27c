"""
Simulated time that is right for every node, over DDS with the nodes as processes.

- A ``target_depth`` during a maneuver, at real-time factors 0, 20 and 200: planning
  takes wall time while simulated time runs on; the replan is flown from its switch
  (never from its middle), ends at rest on the new depth within 1 mm, and the command has
  no step above the plans' own tick-to-tick change. The same on the wall clock.
- The closed loop (feedback mode, noisy gauge, a disturbance) flown twice from the same
  reset and plan, at two real-time factors: the same true states to the bit, and the
  same as an offline closed-loop simulation of the same sampled controller with the same
  noise draws.
- Two vehicles namespaced ``/sub1`` and ``/sub2`` in one domain, each plant driving
  ``/clock``: the clock is reported ambiguous (ERROR on ``/diagnostics``), requests are
  refused, and neither vehicle moves.
"""

import threading

from mission_helpers import domain_id_for, Pipeline, WAIT_S
import numpy as np
import pytest
from rclpy.qos import QoSProfile
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros.control.control_loop import ControlLoop
from subdive_ros.control.state_estimator import FilterNoise
from subdive_ros.control.tracking_controller import planning_limit
from subdive_ros.core.disturbances import WaterConditions, WaterPlant
from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import held_command, plan_from_fields
from subdive_ros.core.planner import plan_maneuver
from subdive_ros.core.search import ManeuverRequest
from subdive_ros.mission import SpunNode
from subdive_ros.nodes import interfaces as ifc

pytestmark = pytest.mark.ros
STEP_NS = 100_000_000
STEP_S = 0.1
U_MAX = DepthModel().u_max


def _flown(fields):
    return plan_from_fields(fields, DepthModel()).trajectory


def _held(trajectory, since_s):
    if since_s + STEP_S <= 0.0 or since_s >= trajectory.duration_s:
        return 0.0
    return held_command(trajectory, since_s, STEP_S)


def _fly_a_replan(run, start_m, replan_after_s, target_m, settle_s, timeout=WAIT_S):
    """
    Fly from ``start_m``, send ``target_depth`` ``target_m`` ``replan_after_s`` into it.

    Asserts what holds at any speed and on any clock: the replan is flown from its switch,
    no plan came late or was refused, and the vehicle is at rest on ``target_m`` within
    1 mm from the replan's end to ``settle_s`` past it. Returns ``(natural, stamps,
    efforts, switch_tick_ns, exact)`` of the ``reference`` messages within 3 s of the
    switch: the spliced plans' own commands, the stamps and commands flown, the tick at
    which the plans splice, and the plans' exact commands at the other ticks.
    """
    probe = run.probe
    target = probe.publisher(Float64, ifc.TARGET_DEPTH_TOPIC, ifc.COMMAND_QOS)
    run.wait_ready()
    run.wait('target_depth subscriber', lambda: probe.matched(ifc.TARGET_DEPTH_TOPIC) >= 1)
    fields, start_ns = run.fly(start_m)
    run.wait_sim('into the maneuver', start_ns + round(replan_after_s * 1e9))
    count = len(probe.plans)
    target.publish(Float64(data=target_m))
    run.wait('the replan', lambda: len(probe.plans) > count)
    _, new_fields, switch_ns = probe.plans[-1]
    end_ns = switch_ns + round(new_fields['t_f'] * 1e9)
    run.wait_sim('past the end of the replan', end_ns + round(settle_s * 1e9), timeout=timeout)
    with probe.condition:
        states = [(stamp, depth) for _, stamp, _, depth in probe.states]
        references = [(stamp, effort) for _, stamp, effort, _ in probe.references]
        last = probe.last_values('controller')
    assert last['plan_start_s'] == repr(switch_ns * 1e-9), 'the replan was not flown'
    assert last['late_plans'] == '0' and last['refused_plans'] == '0'
    after = np.array([depth for stamp, depth in states if stamp >= end_ns])
    assert after.size >= 5 * settle_s and np.max(np.abs(after - target_m)) < 1e-3, \
        f'not at rest on {target_m} m'
    old, new = _flown(fields), _flown(new_fields)
    stamps = np.array([stamp for stamp, _ in references])
    efforts = np.array([effort for _, effort in references])
    assert np.max(np.abs(efforts)) <= U_MAX
    near = (stamps >= switch_ns - 3 * 10**9) & (stamps <= switch_ns + 3 * 10**9)
    natural = [_held(old, (t - start_ns) * 1e-9) if t < switch_ns else
               _held(new, (t - switch_ns) * 1e-9) for t in stamps[near]]
    switch_tick = (switch_ns - start_ns) // STEP_NS * STEP_NS + start_ns
    exact = [held_command(new, (t - switch_ns) * 1e-9, STEP_S) if t >= switch_ns else
             _held(old, (t - start_ns) * 1e-9) for t in stamps[near] if t != switch_tick]
    return np.array(natural), stamps[near], efforts[near], switch_tick, exact


@pytest.mark.parametrize('real_time_factor', [0.0, 20.0, 200.0])
def test_a_replan_during_a_maneuver_is_flown_from_its_switch_at_any_speed(
        tmp_path, real_time_factor):
    overrides = {'plant': {'real_time_factor': real_time_factor, 'initial_depth_m': 100.0}}
    with Pipeline(tmp_path, f'replan_rtf_{real_time_factor:g}', overrides) as run:
        natural, stamps, efforts, switch_tick, exact = _fly_a_replan(
            run, 100.0, 100.0, 50.0, 10.0, timeout=120.0)
    assert stamps.size >= 59 and np.all(np.diff(stamps) == STEP_NS)
    steps, natural_steps = np.abs(np.diff(efforts)), np.abs(np.diff(natural))
    assert np.max(steps) <= 1.5 * np.max(natural_steps), 'the command steps at the switch'
    # The commands are the spliced plan's, tick for tick (exact mean over each period).
    np.testing.assert_allclose(efforts[stamps != switch_tick], exact, rtol=1e-9, atol=1e-15)


@pytest.mark.wall_clock
def test_a_replan_during_a_maneuver_on_the_wall_clock_ends_at_rest_on_the_new_depth(tmp_path):
    # As on a vehicle: use_sim_time false everywhere, the plant on its own timer. The
    # ticks come when the machine lets them; the late-tick correction keeps the commands
    # off the plan's by what the timing needs, so the steps are judged with that margin.
    overrides = {'plant': {'drive_clock': False, 'initial_depth_m': 0.2}}
    with Pipeline(tmp_path, 'replan_wall_clock', overrides, use_sim_time=False) as run:
        natural, _, efforts, _, _ = _fly_a_replan(run, 0.2, 15.0, 0.1, 5.0, timeout=120.0)
    steps, natural_steps = np.abs(np.diff(efforts)), np.abs(np.diff(natural))
    assert np.max(steps) <= 1.5 * np.max(natural_steps) + 0.01 * U_MAX, 'a step at the switch'


WATER = {'gauge_noise_std_m': 0.02, 'constant_disturbance_mps3': 2.5e-6, 'seed': 3}
"""The issue's water: 2 cm of gauge noise, a tenth of u_max of constant disturbance."""
RESET_DEPTH_M = 10.0
LEAD_NS = 5 * 10**9
FLOWN_NS = 375 * 10**9
"""Past the plan's t_f (341 s for 10 m with the feedback's default margin) and 30 s of
holding at the surface (from 30 m, 490 s: the same loop, 30 % more ticks to fly twice)."""


def _closed_loop_over_dds(tmp_path, name, real_time_factor, plan):
    """
    Reset the plant to ``RESET_DEPTH_M``, fly ``plan`` in feedback mode, return the run.

    The test is the planner (the controller's ``trusted_planner``, the probe
    ``fault_probe``): it publishes ``initial_depth`` (the plant holds its clock
    before tick ``t_k`` and says so), then the plan stamped ``t_k + LEAD_NS``. Returns
    ``(t_k, stamps - t_k, depths, applied commands)`` of the true states from ``t_k``.
    """
    overrides = {'plant': dict(WATER, real_time_factor=real_time_factor, plan_wait_s=60.0,
                               initial_depth_m=30.0, command_wait_s=10.0),
                 'controller': {'mode': 'feedback', 'trusted_planner': 'fault_probe'}}
    with Pipeline(tmp_path / name, name, overrides, nodes=('plant', 'controller'),
                  topics=('state', '/diagnostics')) as run:
        probe = run.probe
        plans = run.plan_publisher()
        run.wait('the controller hearing the depth', lambda: probe.status(
            'controller', lambda v: v['depth_status'] == 'fresh') is not None)
        mark = probe.mark()
        run.initial_depth.publish(Float64(data=RESET_DEPTH_M))
        run.wait('the clock held for a plan', lambda: probe.status(
            'plant', lambda v: v['clock_held_for_plan'] == 'true', mark) is not None)
        reset_ns = probe.status('plant', lambda v: v['clock_held_for_plan'] == 'true', mark)[1]
        start_ns = reset_ns + LEAD_NS
        plans.publish(ifc.plan_to_msg(plan.to_fields(), Time(nanoseconds=start_ns)))
        run.wait_sim('the end of the flight', start_ns + FLOWN_NS, timeout=180.0)
        run.wait('a report of the controller after the flight', lambda: any(
            item[2] == 'controller' and item[1] >= start_ns + FLOWN_NS
            for item in probe.statuses))
        with probe.condition:
            states = [(stamp, effort, depth) for _, stamp, effort, depth in probe.states
                      if reset_ns <= stamp <= start_ns + FLOWN_NS]
            plant, controller = probe.last_values('plant'), probe.last_values('controller')
    assert plant['missed_answers'] == '0', 'the lockstep gave up on the controller'
    assert controller['predicted_ticks'] == '0', 'a tick came before its depth reading'
    stamps = np.array([stamp for stamp, _, _ in states]) - reset_ns
    assert np.array_equal(stamps, np.arange(len(states)) * STEP_NS), 'a state was lost'
    return (reset_ns, stamps, np.array([depth for _, _, depth in states]),
            np.array([effort for _, effort, _ in states]))


def _closed_loop_offline(plan, ticks):
    """Return depths and applied commands of the same sampled loop simulated offline."""
    water = WaterPlant(WaterConditions(**{k: v for k, v in WATER.items() if k != 'seed'}),
                       DepthModel(), STEP_S, (RESET_DEPTH_M, 0.0, 0.0), WATER['seed'])
    loop = ControlLoop(DepthModel(), STEP_NS, 'feedback', 1.0, FilterNoise(0.05), 2.0)
    assert loop.offer_plan(plan.to_fields(), LEAD_NS) == 'in force'
    depths, applied, held = [], [], 0.0
    for k in range(ticks):
        depths.append(float(water.state[0]))
        applied.append(held)
        loop.on_depth(water.measure_depth_m(), k * STEP_NS)
        held = loop.tick(k * STEP_NS).u
        water.step(held)
    return np.array(depths), np.array(applied)


def test_the_closed_loop_over_dds_is_deterministic_and_matches_the_offline_loop(tmp_path):
    plan = plan_maneuver(ManeuverRequest(RESET_DEPTH_M, u_limit=planning_limit(DepthModel())),
                         'fitted', load_laws())
    first = _closed_loop_over_dds(tmp_path, 'closed_loop_unpaced', 0.0, plan)
    second = _closed_loop_over_dds(tmp_path, 'closed_loop_paced', 20.0, plan)
    for a, b in zip(first[1:], second[1:]):
        assert np.array_equal(a, b), 'two flights of the same closed loop differ'
    depths, applied = _closed_loop_offline(plan, len(first[1]))
    np.testing.assert_allclose(first[2], depths, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(first[3], applied, rtol=0.0, atol=1e-9)
    assert np.max(np.abs(first[3])) > 0.4 * U_MAX and abs(first[2][-1]) < 0.1
    assert np.mean(np.abs(first[3]) >= U_MAX) <= 0.01  # issue 11: the soft start's share


LATE_BY_S = 0.05
"""How late the test's plant sends each depth reading after its clock [wall s]."""


def test_a_depth_reading_that_comes_after_its_clock_is_waited_for(tmp_path):
    """
    The test is the plant, and each reading of ``t_k`` comes 50 ms after ``/clock = t_k``.

    DDS does not order two topics, so the controller must not count on the plant's order
    (the reading, then the clock). To the controller a reading sent 50 ms after its clock
    is one sent before it and delivered 50 ms late: either is sent after the command of
    ``t_k-1`` and before that of ``t_k`` (the first one before its clock, as the plant
    does). Each feedback tick waits for its reading, and the commands are those of the
    offline loop that has every reading in time, to the bit. Unfixed, every tick ran
    before its reading, a tick late from then on.
    """
    from rosgraph_msgs.msg import Clock
    plan = plan_maneuver(ManeuverRequest(RESET_DEPTH_M, u_limit=planning_limit(DepthModel())),
                         'fitted', load_laws())
    start_ns, ticks = 2 * 10**9, 60
    overrides = {'controller': {'mode': 'feedback', 'trusted_planner': 'fault_probe'}}
    with Pipeline(tmp_path, 'late_readings', overrides, nodes=('controller',),
                  topics=('reference', '/diagnostics')) as run:
        probe = run.probe
        clock = probe.publisher(Clock, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
        depth = probe.publisher(Float64, ifc.DEPTH_TOPIC, ifc.STREAM_QOS)
        plans = probe.publisher(JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        run.wait('the controller on clock, depth and plan', lambda: all(
            probe.matched(topic) >= 1
            for topic in (ifc.CLOCK_TOPIC, ifc.DEPTH_TOPIC, ifc.PLAN_TOPIC)))
        plans.publish(ifc.plan_to_msg(plan.to_fields(), Time(nanoseconds=start_ns)))
        run.wait('the plan in force', lambda: probe.status(
            'controller', lambda v: 'plan_start_s' in v) is not None)
        water = WaterPlant(WaterConditions(**{k: v for k, v in WATER.items() if k != 'seed'}),
                           DepthModel(), STEP_S, (RESET_DEPTH_M, 0.0, 0.0), WATER['seed'])
        readings, commands = [], []
        for k in range(1, ticks + 1):
            readings.append(water.measure_depth_m())
            if k == 1:  # the lockstep's order: the reading of t_k, then the clock
                depth.publish(Float64(data=readings[-1]))
            clock.publish(Clock(clock=Time(nanoseconds=k * STEP_NS).to_msg()))
            if k > 1:  # then as if DDS delivered each reading 50 ms after its clock
                threading.Event().wait(LATE_BY_S)
                depth.publish(Float64(data=readings[-1]))
            run.wait(f'the answer to tick {k}', lambda k=k: any(
                stamp == k * STEP_NS for _, stamp, _, _ in probe.references))
            commands.append(next(effort for _, stamp, effort, _ in probe.references
                                 if stamp == k * STEP_NS))
            water.step(commands[-1])
        mark = probe.mark()
        run.wait('a report after the last tick', lambda: probe.status(
            'controller', after=mark) is not None)
        controller = probe.status('controller', after=mark)[5]
    loop = ControlLoop(DepthModel(), STEP_NS, 'feedback', 1.0, FilterNoise(0.05), 2.0)
    assert loop.offer_plan(plan.to_fields(), start_ns) == 'in force'
    offline = []
    for k, reading in enumerate(readings, start=1):
        loop.on_depth(reading, k * STEP_NS)
        offline.append(loop.tick(k * STEP_NS).u)
    assert commands == offline, 'a tick ran before its reading'
    assert controller['ticks_waited_for_reading'] == str(ticks - 1)  # all but the first
    assert controller['overdue_readings'] == '0' and controller['predicted_ticks'] == '0'
    assert loop.predicted_ticks == 0 and sum(u != 0.0 for u in commands) > ticks // 2


class _Fleet(SpunNode):
    """The test's node: the two vehicles' requests out, their states and the reports in."""

    def __init__(self, domain_id, namespaces):
        super().__init__('fleet_probe', domain_id)
        self.namespaces = namespaces
        self.condition = threading.Condition()
        self.depths = {ns: [] for ns in namespaces}
        self.statuses = []
        self.requests = {}

    def _create_endpoints(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from trajectory_msgs.msg import JointTrajectory
        for ns in self.namespaces:
            self.node.create_subscription(
                JointTrajectory, f'/{ns}/{ifc.STATE_TOPIC}',
                lambda msg, ns=ns: self._keep(self.depths[ns], (
                    ifc.stamp_to_ns(msg.header.stamp), msg.points[0].positions[0])),
                ifc.STREAM_QOS)
            self.requests[ns] = self.node.create_publisher(
                Float64, f'/{ns}/{ifc.INITIAL_DEPTH_TOPIC}', ifc.COMMAND_QOS)
        self.node.create_subscription(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC, lambda msg: [
            self._keep(self.statuses, (status.name, _level(status.level), status.message,
                                       ifc.diagnostic_values(status)))
            for status in msg.status], QoSProfile(depth=10000))

    def _keep(self, store, item):
        with self.condition:
            store.append(item)
            self.condition.notify_all()

    def wait(self, predicate, what, timeout=WAIT_S):
        with self.condition:
            assert self.condition.wait_for(predicate, timeout), f'timed out waiting for {what}'


def _level(level):
    """Return a diagnostic level as an int (rclpy gives a byte)."""
    return int.from_bytes(level, 'little') if isinstance(level, bytes) else int(level)


def _namespaced_params(path, ns, depth_m):
    """Write the package's parameters for the nodes of vehicle ``/ns``."""
    import yaml
    from subdive_ros.mission import config_file
    params = yaml.safe_load(config_file().read_text(encoding='utf-8'))
    out = {'/**': params.pop('/**')}
    params['plant']['ros__parameters'].update(initial_depth_m=depth_m, real_time_factor=20.0)
    for node, values in params.items():
        out[f'/{ns}/{node}'] = values
    path.write_text(yaml.safe_dump(out, sort_keys=False), encoding='utf-8')
    return path


def test_two_plants_driving_one_clock_are_reported_and_no_vehicle_moves(tmp_path):
    from subdive_ros.mission import start_node, stop_node
    vehicles = {'sub1': 100.0, 'sub2': 200.0}
    domain_id = domain_id_for('two_clocks')
    processes = []
    with _Fleet(domain_id, tuple(vehicles)) as fleet:
        try:
            for ns, depth_m in vehicles.items():
                params = _namespaced_params(tmp_path / f'{ns}.yaml', ns, depth_m)
                for name in ('plant', 'controller', 'planner'):
                    processes.append(start_node(name, params, domain_id, tmp_path,
                                                log_name=f'{ns}_{name}.log',
                                                ros_args=('-r', f'__ns:=/{ns}')))
            fleet.wait(lambda: all(fleet.node.count_subscribers(f'/{ns}/initial_depth') >= 2
                                   for ns in vehicles), 'the vehicles', WAIT_S)
            for ns, depth_m in vehicles.items():
                fleet.requests[ns].publish(Float64(data=depth_m))

            def reported(name):
                return any(status[0] == name and status[1] == _level(ifc.LEVEL_ERROR)
                           and status[3].get('clock_status', '').startswith('distrusted: ')
                           and ('jumped back' in status[3]['clock_status']
                                or '/sub1/plant, /sub2/plant' in status[3]['clock_status'])
                           for status in fleet.statuses)
            # Six processes starting at once on a loaded 2-core machine: minutes, not seconds.
            fleet.wait(lambda: reported('controller') and reported('planner'),
                       'the two clocks reported by controller and planner', 4 * WAIT_S)
            fleet.wait(lambda: any(status[0] == 'planner' and 'requests refused' in status[2]
                                   for status in fleet.statuses), 'a request refused')
            # A plant holds its clock (plan_wait_s) after initial_depth: no state may be in yet.
            fleet.wait(lambda: all(fleet.depths[ns] for ns in vehicles), 'a state of each')
            start = {ns: fleet.depths[ns][-1][0] for ns in vehicles}
            fleet.wait(lambda: all(fleet.depths[ns][-1][0] >= start[ns] + 60 * 10**9
                                   for ns in vehicles), '60 s of each plant', 120.0)
            with fleet.condition:
                for ns, depth_m in vehicles.items():
                    depths = np.array([depth for _, depth in fleet.depths[ns]])
                    assert np.all(np.abs(depths - depth_m) < 1.0) or depths[-1] <= 0.0, ns
        finally:
            for process in processes:
                stop_node(process)
