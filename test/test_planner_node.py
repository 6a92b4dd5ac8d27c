"""In-process tests of the planner node: plans, replans, refused inputs, parameters."""

import math

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.time import Time
import ros_helpers as rh
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import plan_from_fields
from subdive_ros.core.planner import plan_maneuver
from subdive_ros.core.search import ManeuverRequest, NoAdmissibleProfile
from subdive_ros.nodes import interfaces as ifc
from subdive_ros.nodes import planner_node
from subdive_ros.nodes.planner_node import PlannerNode
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros
U_MAX = DepthModel().u_max


class Rig:
    """A planner, a probe with the request/state/clock publishers, plans and diagnostics."""

    def __init__(self, session, **params):
        self.planner = session.add(PlannerNode, parameter_overrides=rh.overrides(**params))
        self.probe = session.probe()
        self.diagnostics = rh.subscribe(self.probe, DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                        ifc.DIAGNOSTICS_QOS)
        # Every plan kept: a keep-last-1 reader drops the latched plan of another writer
        # when a replan lands before the executor has taken it.
        self.plans = rh.subscribe(self.probe, JointState, ifc.PLAN_TOPIC, QoSProfile(
            depth=10, reliability=ifc.LATCHED_QOS.reliability,
            durability=ifc.LATCHED_QOS.durability))
        self.pubs = {topic: rh.MatchedPublisher(self.probe, msg_type, topic, qos)
                     for topic, msg_type, qos in (
                         (ifc.INITIAL_DEPTH_TOPIC, Float64, ifc.COMMAND_QOS),
                         (ifc.TARGET_DEPTH_TOPIC, Float64, ifc.COMMAND_QOS),
                         (ifc.STATE_TOPIC, JointTrajectory, ifc.STREAM_QOS))}
        self.clock = self.probe.create_publisher(ClockMsg, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
        assert all(pub.wait_matched() for pub in self.pubs.values())

    def request(self, topic, depth):
        """Publish a depth request on ``topic``."""
        self.pubs[topic].publish(Float64(data=float(depth)))

    def state(self, depth, velocity=0.0, acceleration=0.0, stamp=None):
        """Publish a vehicle state and wait until the planner reports having it."""
        stamp = stamp or self.planner.get_clock().now()
        self.pubs[ifc.STATE_TOPIC].publish(ifc.state_to_msg(
            stamp, (depth, velocity, acceleration), 0.0))
        assert self.wait(lambda v: 'state_age_s' in v)

    def set_clock(self, t_s):
        """Publish simulated time ``t_s`` and wait until the planner reports it."""
        self.clock.publish(ClockMsg(clock=TimeMsg(sec=int(t_s), nanosec=0)))
        assert self.diagnostics.wait_for(lambda arrays: any(
            ifc.stamp_to_ns(a.header.stamp) >= t_s * 1e9 for a in arrays))

    def wait(self, predicate):
        """Wait for a planner status whose values meet ``predicate``."""
        return rh.wait_status(self.diagnostics, 'planner', predicate)

    def plan(self, count=1):
        """Wait for the ``count``-th plan; return its fields, start [ns] and rebuilt ``Plan``."""
        assert self.plans.wait_for(lambda messages: len(messages) >= count)
        fields, start_ns = ifc.msg_to_plan_fields(self.plans.snapshot()[count - 1])
        return fields, start_ns, plan_from_fields(fields, DepthModel())

    def refused(self, reason, count=1):
        """Wait until ``count`` requests were refused, the last one for ``reason``."""
        return self.wait(lambda v: v['requests_refused'] == str(count)
                         and reason in v['last_rejection'])


def test_latched_plan_reaches_a_late_subscriber_with_the_planned_t_f():
    with rh.ros_session() as session:
        rig = Rig(session)
        requested_ns = rig.planner.get_clock().now().nanoseconds
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 100.0)
        assert rig.wait(lambda v: 'plan_t_f_s' in v)
        late = rh.subscribe(session.probe('late'), JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        assert late.wait_for(lambda messages: len(messages) == 1)
        fields, start_ns = ifc.msg_to_plan_fields(late.snapshot()[0])
        expected = plan_maneuver(ManeuverRequest(100.0), 'fitted', load_laws())
        assert fields['t_f'] == pytest.approx(expected.trajectory.t_f_s, rel=1e-12)
        assert fields['k'] == pytest.approx(expected.trajectory.k_per_s, rel=1e-12)
        assert fields['method'] == 0.0 and fields['start_depth'] == 100.0
        # Stamped with its start: the request time (+ at most a request period) + 0.5 s.
        assert 0.5e9 <= start_ns - requested_ns < 0.5e9 + 5e9
        # An initial_depth while the plan is in force is refused: not at rest there.
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 200.0)
        assert rig.refused('in force')
        assert len(late.snapshot()) == 1


@pytest.mark.parametrize('topic, depth, reason', [
    (ifc.INITIAL_DEPTH_TOPIC, math.nan, 'not a finite number'),
    (ifc.INITIAL_DEPTH_TOPIC, math.inf, 'not a finite number'),
    (ifc.INITIAL_DEPTH_TOPIC, -5.0, 'must be > 0'), (ifc.INITIAL_DEPTH_TOPIC, 0.0, 'must be > 0'),
    (ifc.INITIAL_DEPTH_TOPIC, 1600.0, 'max_operating_depth_m'),
    (ifc.TARGET_DEPTH_TOPIC, math.nan, 'not a finite number'),
    (ifc.TARGET_DEPTH_TOPIC, -math.inf, 'not a finite number'),
    (ifc.TARGET_DEPTH_TOPIC, -1.0, 'must be >= 0'),
    (ifc.TARGET_DEPTH_TOPIC, 1600.0, 'max_operating_depth_m'),
])
def test_bad_depth_is_refused_and_nothing_is_published(topic, depth, reason):
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.request(topic, depth)
        assert rig.refused(reason)
        assert rig.wait(lambda v: v['requests_received'] == '1' and 'plan_t_f_s' not in v)
        # A valid request afterwards gives the first and only plan: none came before it.
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 300.0)
        assert rig.plan()[0]['start_depth'] == 300.0
        assert len(rig.plans.snapshot()) == 1


def test_target_depth_without_a_known_state_is_refused():
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.request(ifc.TARGET_DEPTH_TOPIC, 300.0)
        assert rig.refused('no vehicle state received yet')
        assert not rig.plans.snapshot()


def test_target_depth_while_idle_dives_from_the_published_state():
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.state(100.0, 0.02, -1e-4)
        rig.request(ifc.TARGET_DEPTH_TOPIC, 300.0)
        fields, _, plan = rig.plan()
        trajectory = plan.trajectory
        assert (fields['start_depth'], fields['start_velocity'],
                fields['start_acceleration']) == (100.0, 0.02, -1e-4)
        np.testing.assert_allclose(trajectory.states(0.0), [100.0, 0.02, -1e-4], rtol=1e-9)
        np.testing.assert_allclose(trajectory.states(trajectory.duration_s), [300.0, 0.0, 0.0],
                                   rtol=0.0, atol=1e-9)
        assert fields['target_depth'] == 300.0 and trajectory.max_abs_u <= U_MAX
        assert trajectory.min_depth_m >= 100.0 - 1e-9


@pytest.mark.parametrize('state, reason', [
    ((1.0, -2.0, 0.0), 'no profile of the exponential family'),  # shooting up to the surface
    ((100.0, 0.0, 0.0, 'stale'), 'old (max_state_age_s'),
])
def test_target_depth_is_refused_from_a_state_with_no_admissible_maneuver(state, reason):
    with rh.ros_session() as session:
        rig = Rig(session)
        stamp = Time(nanoseconds=rig.planner.get_clock().now().nanoseconds - 60 * 10**9) if len(
            state) == 4 else None
        rig.state(*state[:3], stamp=stamp)
        rig.request(ifc.TARGET_DEPTH_TOPIC, 50.0)
        assert rig.refused(reason)
        assert not rig.plans.snapshot()


@pytest.mark.parametrize('method', ['fitted', 'min-time'])
def test_target_depth_during_a_maneuver_replans_with_a_continuous_command(method):
    with rh.ros_session() as session:
        rig = Rig(session, use_sim_time=True, method=method)
        rig.set_clock(100.0)
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 100.0)
        old_fields, old_start_ns, old = rig.plan()
        assert old_start_ns == 100.5e9 and old.method == method
        rig.set_clock(200.0)  # 99.5 s into the maneuver
        rig.request(ifc.TARGET_DEPTH_TOPIC, 200.0)
        fields, start_ns, new = rig.plan(2)
        replan_method = 'min-time' if method == 'min-time' else 'search'  # fitted: search
        assert start_ns >= 200.5e9 and new.method == replan_method
        switch_s = (start_ns - old_start_ns) * 1e-9
        np.testing.assert_allclose(new.trajectory.states(0.0), old.trajectory.states(switch_s),
                                   rtol=1e-12, atol=1e-12)
        assert abs(float(new.trajectory.u(0.0)) - float(old.trajectory.u(switch_s))) <= 1e-12
        start_u = fields['knot_u_0' if method == 'min-time' else 'start_u']
        assert start_u == pytest.approx(float(old.trajectory.u(switch_s)), abs=1e-15)
        assert new.trajectory.max_abs_u <= U_MAX and new.trajectory.min_depth_m >= -1e-9
        np.testing.assert_allclose(new.trajectory.states(new.trajectory.duration_s),
                                   [200.0, 0.0, 0.0], atol=1e-9)
        assert rig.wait(lambda v: v.get('plan_start_s') == repr(start_ns * 1e-9)
                        and 'continuous replan' in v.get('plan_note', '')
                        and float(v['plan_command_jump']) < 1e-12)


def test_no_admissible_replan_keeps_the_plan_in_force(monkeypatch):
    def no_replan(*args, **kwargs):
        raise NoAdmissibleProfile('no admissible maneuver to 200 m (injected)')
    monkeypatch.setattr(planner_node, 'replan', no_replan)
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 100.0)
        _, start_ns, _ = rig.plan()
        rig.request(ifc.TARGET_DEPTH_TOPIC, 200.0)
        assert rig.refused('(injected)')
        assert rig.wait(lambda v: v.get('plan_start_s') == repr(start_ns * 1e-9)
                        and v['plan_target_depth_m'] == '0.0')
        assert len(rig.plans.snapshot()) == 1


def _latch_a_plan(session, publisher_name, topic):
    """Latch a 100 m plan on ``topic`` from a probe node; return the plan and its start."""
    probe = session.probe(publisher_name)
    latched = probe.create_publisher(JointState, topic, ifc.LATCHED_QOS)
    plan = plan_maneuver(ManeuverRequest(100.0), 'search')
    start = probe.get_clock().now()
    latched.publish(ifc.plan_to_msg(plan.to_fields(), start))
    return plan, start


def test_a_plan_learnt_from_the_topic_after_a_restart_is_in_force():
    with rh.ros_session() as session:
        old, old_start = _latch_a_plan(session, 'previous_planner', ifc.PLAN_TOPIC)
        rig = Rig(session)
        assert rig.wait(lambda v: v.get('plan_note') == 'learnt from the plan topic')
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 300.0)
        assert rig.refused('in force')
        rig.request(ifc.TARGET_DEPTH_TOPIC, 50.0)  # replanned from the learnt plan
        fields, start_ns, new = rig.plan(2)
        switch_s = (start_ns - old_start.nanoseconds) * 1e-9
        assert switch_s > 0.5 and fields['target_depth'] == 50.0
        assert abs(float(new.trajectory.u(0.0)) - float(old.trajectory.u(switch_s))) <= 1e-12


def test_deep_request_falls_back_to_the_search_and_says_so():
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 1400.0)
        assert rig.wait(lambda v: v.get('plan_method') == 'search'
                        and 'outside the fitted range' in v['plan_note'])


@pytest.mark.parametrize('method', ['fitted', 'search', 'min-time'])
def test_margin_is_left_unused_by_every_plan_and_replan(method):
    with rh.ros_session() as session:
        rig = Rig(session, method=method, margin=0.3)
        limit = 0.7 * U_MAX
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 250.0)
        fields, _, plan = rig.plan()
        assert plan.method == method and fields['u_limit'] == limit
        assert plan.trajectory.max_abs_u <= limit
        assert plan.trajectory.max_abs_u > 0.95 * limit  # the margin, not more, is left
        assert ifc.plan_duration_s(fields) == plan.trajectory.duration_s
        rig.request(ifc.TARGET_DEPTH_TOPIC, 600.0)
        fields, _, replanned = rig.plan(2)
        assert fields['u_limit'] == limit and replanned.trajectory.max_abs_u <= limit
        assert rig.wait(lambda v: v['margin'] == '0.3' and v['u_limit'] == repr(limit))


def test_parameter_changes_are_checked_and_bad_ones_refused():
    with rh.ros_session() as session:
        rig = Rig(session)
        planner = rig.planner
        refused = [Parameter('max_operating_depth_m', value=-1.0),
                   Parameter('max_operating_depth_m', value=math.nan),
                   Parameter('max_operating_depth_m', value='deep'),
                   Parameter('method', value='bogus'),
                   Parameter('laws_file', value='/nonexistent/laws.yaml'),
                   Parameter('u_max', value=1e-5), Parameter('start_delay_s', value=-0.1),
                   Parameter('margin', value=-0.1), Parameter('margin', value=0.95),
                   Parameter('margin', value='wide'), Parameter('request_period_s', value=0.0),
                   Parameter('max_state_age_s', value=-1.0)]
        for parameter in refused:
            result = planner.set_parameters([parameter])[0]
            assert not result.successful and result.reason, parameter.name
        assert planner.get_parameter('max_operating_depth_m').value == 1500.0
        assert planner.get_parameter('method').value == 'fitted'
        assert planner.get_parameter('u_max').value == 2.5e-5
        assert planner.get_parameter('margin').value == 0.0
        assert planner.get_parameter('request_period_s').value == 0.05
        accepted = planner.set_parameters([Parameter('method', value='search'),
                                           Parameter('max_operating_depth_m', value=900.0),
                                           Parameter('margin', value=0.2),
                                           Parameter('request_period_s', value=0.02)])
        assert all(result.successful for result in accepted)
        assert planner.get_parameter('method').value == 'search'
        # The new values are in use: the new depth bound, and the restarted request timer.
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 1000.0)
        assert rig.refused('max_operating_depth_m = 900')
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 800.0)
        fields, _, plan = rig.plan()
        assert plan.method == 'search' and fields['u_limit'] == pytest.approx(0.8 * U_MAX)


def test_a_restarted_planner_learns_the_plan_in_force_from_the_controller():
    with rh.ros_session() as session:
        _, old_start = _latch_a_plan(session, 'controller_stand_in', ifc.PLAN_IN_FORCE_TOPIC)
        rig = Rig(session, startup_grace_s=30.0)  # only the plan can end the grace in time
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 300.0)  # kept, planned after the grace: refused
        assert rig.refused('in force')
        first = rh.statuses(rig.diagnostics, 'planner')[0]
        assert ifc.diagnostic_values(first)['plan_start_s'] == repr(old_start.nanoseconds * 1e-9)
        assert ifc.diagnostic_values(first)['plan_note'] == 'learnt from the plan_in_force topic'
        assert rig.plans.snapshot() == []


def test_a_starting_planner_without_a_plan_in_force_plans_after_its_grace():
    with rh.ros_session() as session:
        rig = Rig(session, startup_grace_s=0.5)
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 100.0)
        assert rig.plan()[0]['start_depth'] == 100.0
        first = ifc.diagnostic_values(rh.statuses(rig.diagnostics, 'planner')[0])
        assert 'requests_received' in first


def test_with_a_trusted_operator_requests_from_anyone_else_are_refused_as_errors():
    with rh.ros_session() as session:
        rig = Rig(session, trusted_operator='probe')
        stranger = rh.MatchedPublisher(session.probe('stranger'), Float64,
                                       ifc.INITIAL_DEPTH_TOPIC, ifc.COMMAND_QOS)
        assert stranger.wait_matched()
        rig.set_clock(1.0)
        stranger.publish(Float64(data=300.0))
        assert rig.refused('from /stranger: not from /probe')
        error = [s for s in rh.statuses(rig.diagnostics, 'planner')
                 if ifc.diagnostic_values(s)['untrusted_inputs'] == '1'][-1]
        assert error.level == ifc.LEVEL_ERROR and 'initial_depth 300.0' in error.message
        assert rig.plans.snapshot() == []
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 100.0)
        fields, _, _ = rig.plan()
        assert fields['start_depth'] == 100.0
        assert rig.wait(lambda v: v['untrusted_inputs'] == '1' and v['requests_planned'] == '1')


def test_a_hold_or_surface_that_could_only_switch_after_the_end_is_refused_as_moot():
    from std_srvs.srv import Trigger
    with rh.ros_session() as session:
        rig = Rig(session, use_sim_time=True, start_delay_s=5.0)
        rig.set_clock(100.0)
        rig.request(ifc.INITIAL_DEPTH_TOPIC, 100.0)
        _, start_ns, plan = rig.plan()
        end_s = start_ns * 1e-9 + plan.trajectory.duration_s
        rig.set_clock(math.floor(end_s) - 2.0)  # the maneuver on, its end within 5 s
        for service in ('hold', 'surface'):
            client = rig.probe.create_client(Trigger, f'/planner/{service}')
            assert client.wait_for_service(timeout_sec=rh.WAIT_S)
            (answer,) = rh.answered([client.call_async(Trigger.Request())])
            assert answer.message == (
                f'{service} refused: the maneuver ends at t={end_s:.3f} s, before a switch '
                'can be planned ahead of the clock: the vehicle will be at rest at 0 m then')
            assert not answer.success
        assert len(rig.plans.snapshot()) == 1
