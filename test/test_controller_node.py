"""
In-process tests of the controller node on a clock the test drives by hand.

The test publishes ``/clock`` ticks itself and waits for the answer to each one, so the
time of every command is known exactly.
"""

import math

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.time import Time
import ros_helpers as rh
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import held_command, plan_from_fields
from subdive_ros.core.planner import plan_maneuver, replan
from subdive_ros.core.search import ManeuverRequest
from subdive_ros.nodes import interfaces as ifc
from subdive_ros.nodes.controller_node import ControllerNode
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros
START_S = 1.0
PERIOD_S = 0.1
U_MAX = 2.5e-5
PROBE = 'test_planner'
"""The test's node, which publishes the plans: the controller's ``trusted_planner``."""


def _since_start_s(t_s):
    """Return the time into the plan of clock ``t_s``, in the controller's arithmetic."""
    return (round(t_s * 1e9) - round(START_S * 1e9)) * 1e-9


class Rig:
    """A controller on simulated time, and the test's clock, plan and listeners."""

    def __init__(self, session, **params):
        self.session = session
        self.controller = session.add(ControllerNode, parameter_overrides=rh.overrides(
            use_sim_time=True, trusted_planner=PROBE, **params))
        self.probe = probe = session.probe(PROBE)
        self.depth = rh.MatchedPublisher(probe, Float64, ifc.DEPTH_TOPIC, ifc.STREAM_QOS)
        self.commands = rh.subscribe(probe, Float64, ifc.U_REF_TOPIC, ifc.COMMAND_QOS)
        self.references = rh.subscribe(probe, JointTrajectory, ifc.REFERENCE_TOPIC,
                                       ifc.STREAM_QOS)
        self.diagnostics = rh.subscribe(probe, DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                        ifc.DIAGNOSTICS_QOS)
        self.clock = rh.MatchedPublisher(probe, Clock, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
        self.plans = rh.MatchedPublisher(probe, JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        assert (self.clock.wait_matched() and self.plans.wait_matched()
                and self.depth.wait_matched())
        self.plan = plan_maneuver(ManeuverRequest(100.0), 'fitted', load_laws())
        self.flown = plan_from_fields(self.plan.to_fields(), DepthModel()).trajectory
        """What the controller flies: the plan rebuilt from its message fields."""

    def tick(self, t_s):
        """Publish the clock at ``t_s`` and return the command the controller answers."""
        count = len(self.commands.snapshot())
        self.clock.publish(Clock(clock=Time(nanoseconds=round(t_s * 1e9)).to_msg()))
        assert self.commands.wait_for(lambda messages: len(messages) > count)
        return self.commands.snapshot()[-1].data

    def send_plan(self, fields, refused_before=0):
        """Publish a plan starting at ``START_S``; wait until it is taken or refused."""
        self.plans.publish(ifc.plan_to_msg(fields, Time(nanoseconds=round(START_S * 1e9))))
        assert rh.wait_status(self.diagnostics, 'controller',
                              lambda v: 't_f_s' in v or int(v['refused_plans']) > refused_before)

    def expected(self, t_s):
        """Return the mean-hold command of the test plan at clock ``t_s``."""
        return held_command(self.flown, _since_start_s(t_s), PERIOD_S)


def test_zero_before_a_plan_mean_hold_during_zero_after_and_the_reference():
    with rh.ros_session() as session:
        rig = Rig(session)
        assert rig.tick(0.1) == 0.0
        assert rig.references.snapshot() == []  # no plan: no reference
        rig.send_plan(rig.plan.to_fields())
        t_f = rig.plan.trajectory.t_f_s
        before, after = [0.2, 0.9], [START_S + t_f + 0.001, START_S + t_f + 0.3, 700.0]
        during = [1.0, 1.1, 1.2, 60.0, 250.0, 400.0, 575.0, START_S + t_f - 0.05]
        for t_s in before + during + after:
            expected = rig.expected(t_s) if t_s in during else 0.0
            assert rig.tick(t_s) == pytest.approx(expected, rel=1e-12, abs=0.0)
        times = before + during + after
        assert rig.references.wait_for(lambda messages: len(messages) == len(times))
        for msg, t_s in zip(rig.references.snapshot(), times):
            state, effort = ifc.msg_to_state(msg)
            np.testing.assert_allclose(state, rig.flown.states(_since_start_s(t_s)),
                                       rtol=1e-12, atol=1e-15)
            assert effort == (rig.expected(t_s) if t_s in during else 0.0)
            since = msg.points[0].time_from_start
            assert since.sec + since.nanosec * 1e-9 == pytest.approx(_since_start_s(t_s), abs=1e-9)
        assert max(abs(m.data) for m in rig.commands.snapshot()) <= U_MAX
        assert rh.wait_status(rig.diagnostics, 'controller', lambda v: v['state'] == 'done')


def _shorten_without_coefficients(fields, factor):
    """Shorten ``t_f`` and drop the ``C_m`` (so only the exact limit check can tell)."""
    for m in range(1, 8):
        fields.pop(f'C{m}')
    fields['t_f'] *= factor


@pytest.mark.parametrize('tamper, reason', [
    (lambda f: f.update(C3=f['C3'] * 1.01), 'coefficients'),
    (lambda f: _shorten_without_coefficients(f, 0.9), 'beyond its limit'),
    (lambda f: f.update(u_limit=1e-4), 'not within'),
    (lambda f: f.update(format_version=2.0), 'format'),
    (lambda f: f.update(k=float('nan')), 'non-finite'),
])
def test_tampered_plan_is_refused_and_the_plan_in_force_kept(tamper, reason):
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.send_plan(rig.plan.to_fields())
        assert rig.tick(100.0) == pytest.approx(rig.expected(100.0), rel=1e-12)
        fields = rig.plan.to_fields()
        tamper(fields)
        rig.send_plan(fields)
        assert rh.wait_status(rig.diagnostics, 'controller',
                              lambda v: v['refused_plans'] == '1' and reason in v['last_refusal'])
        assert rig.tick(200.0) == pytest.approx(rig.expected(200.0), rel=1e-12)


def test_a_plan_from_another_node_is_refused_reported_and_the_plan_in_force_kept():
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.send_plan(rig.plan.to_fields())
        assert rig.tick(100.0) == pytest.approx(rig.expected(100.0), rel=1e-12)
        stranger = rh.MatchedPublisher(session.probe('stranger'), JointState, ifc.PLAN_TOPIC,
                                       ifc.LATCHED_QOS)
        assert stranger.wait_matched()
        other = plan_maneuver(ManeuverRequest(50.0), 'fitted', load_laws())  # valid, shorter
        stranger.publish(ifc.plan_to_msg(other.to_fields(), Time(nanoseconds=round(
            START_S * 1e9))))
        assert rh.wait_status(rig.diagnostics, 'controller', lambda v: (
            v['untrusted_plans'] == '1' and v['refused_plans'] == '1'
            and v['last_refusal'].startswith('plan from /stranger refused')))
        error = [s for s in rh.statuses(rig.diagnostics, 'controller')
                 if ifc.diagnostic_values(s)['untrusted_plans'] == '1'][0]
        assert error.level == ifc.LEVEL_ERROR and '/stranger' in error.message
        assert rig.tick(200.0) == pytest.approx(rig.expected(200.0), rel=1e-12)
        assert rh.wait_status(rig.diagnostics, 'controller', lambda v: (
            v['second_commanders'] == '/plan: /stranger'
            and float(v['t_f_s']) == rig.plan.trajectory.duration_s))


def test_malformed_plan_message_is_refused():
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.plans.publish(JointState(name=['t_f', 'k'], position=[1.0]))
        assert rh.wait_status(rig.diagnostics, 'controller',
                              lambda v: 'names for' in v['last_refusal'])
        assert rig.tick(0.1) == 0.0


def test_u_max_limits_every_command_and_bad_changes_are_refused():
    with rh.ros_session() as session:
        rig = Rig(session)
        controller = rig.controller
        for parameter in [Parameter('u_max', value=1.0), Parameter('u_max', value=-1e-5),
                          Parameter('u_max', value='x'), Parameter('rate_hz', value=20.0),
                          Parameter('damping_per_s', value=0.01)]:
            result = controller.set_parameters([parameter])[0]
            assert not result.successful and result.reason
        assert controller.get_parameter('u_max').value == U_MAX
        assert controller.get_parameter('rate_hz').value == 10.0
        result = controller.set_parameters([Parameter('use_sim_time', value=False)])[0]
        assert not result.successful and 'fixed at start' in result.reason
        assert controller.get_parameter('use_sim_time').value is True
        rig.send_plan(rig.plan.to_fields())
        times = START_S + np.linspace(0.0, rig.plan.trajectory.t_f_s, 2001)
        peak_s = float(times[np.argmax(np.abs(rig.plan.trajectory.u(times - START_S)))])
        assert abs(rig.tick(peak_s)) > 2e-5
        result = controller.set_parameters([Parameter('u_max', value=1e-5)])[0]
        assert not result.successful and 'stop within' in result.reason  # never a clamp
        assert controller.get_parameter('u_max').value == U_MAX
        assert abs(rig.tick(peak_s + 0.1)) > 2e-5  # the plan in force goes on
        rig.tick(START_S + rig.plan.trajectory.t_f_s + 1.0)
        assert controller.set_parameters([Parameter('u_max', value=1e-5)])[0].successful


def _restart_controller(rig, **params):
    """Destroy the rig's controller and start a new one; return once it has the plan."""
    session, seen = rig.session, len(rig.diagnostics.snapshot())
    session.destroy(rig.controller)
    rig.controller = session.add(ControllerNode, parameter_overrides=rh.overrides(
        use_sim_time=True, trusted_planner=PROBE, **params))
    rig.clock = rh.MatchedPublisher(rig.probe, Clock, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
    assert rig.clock.wait_matched()
    assert rig.diagnostics.wait_for(lambda messages: any(
        status.name == 'controller' and 't_f_s' in ifc.diagnostic_values(status)
        for array in messages[seen:] for status in array.status))


@pytest.mark.parametrize('mode', ['feedforward', 'feedback'])
def test_a_restarted_controller_picks_up_the_latched_plan_at_the_right_time(mode):
    with rh.ros_session() as session:
        rig = Rig(session, mode=mode)
        rig.send_plan(rig.plan.to_fields())
        for t_s in (100.0, 100.1, 100.2):
            assert rig.tick(t_s) == pytest.approx(rig.expected(t_s), rel=1e-12)
        _restart_controller(rig, mode=mode)
        # the first command of the new controller, 50 s later into the same plan
        assert rig.tick(150.0) == pytest.approx(rig.expected(150.0), rel=1e-9)
        assert rig.tick(150.1) == pytest.approx(rig.expected(150.1), rel=1e-9)


def test_replan_takes_over_at_its_start_without_a_step_in_u_ref():
    with rh.ros_session() as session:
        rig = Rig(session)
        first = plan_maneuver(ManeuverRequest(300.0, u_limit=0.8 * U_MAX), 'search')
        switched = replan(first.trajectory, 0.4 * first.trajectory.duration_s + 0.0123, 150.0)
        rig.send_plan(first.to_fields())
        switch_s = START_S + switched.switch_after_start_s
        seen = len(rig.diagnostics.snapshot())
        rig.plans.publish(ifc.plan_to_msg(switched.plan.to_fields(),
                                          Time(nanoseconds=round(switch_s * 1e9))))
        assert rig.diagnostics.wait_for(lambda messages: any(
            'pending_start_s' in ifc.diagnostic_values(status)
            for array in messages[seen:] for status in array.status))
        ticks = np.round(np.arange(math.floor(switch_s) - 3.0, math.floor(switch_s) + 3.0,
                                   PERIOD_S), 1)
        commands = np.array([rig.tick(float(t_s)) for t_s in ticks])
        old = plan_from_fields(first.to_fields(), DepthModel()).trajectory
        new = plan_from_fields(switched.plan.to_fields(), DepthModel()).trajectory
        fine = np.arange(ticks[0], ticks[-1] + PERIOD_S, 1e-3)
        u_ref = np.where(fine < switch_s, old.u(fine - START_S), new.u(fine - switch_s))
        slope_step = np.max(np.abs(np.diff(u_ref))) * (PERIOD_S / 1e-3)
        assert np.max(np.abs(np.diff(commands))) <= 1.01 * slope_step
        after = ticks[-1]
        assert commands[-1] == pytest.approx(
            held_command(new, _since_start_s(after) - switched.switch_after_start_s, PERIOD_S),
            rel=1e-9)
        assert rh.wait_status(rig.diagnostics, 'controller',
                              lambda v: v['plan_switches'] == '1' and 'pending_start_s' not in v)


def test_depth_watchdog_reports_the_stale_stream_and_its_recovery():
    with rh.ros_session() as session:
        rig = Rig(session, mode='feedback', depth_timeout_s=0.5)
        rig.send_plan(rig.plan.to_fields())
        t_s = 10.0
        for _ in range(5):
            rig.depth.publish(Float64(data=100.0))
            rig.tick(t_s)
            t_s += PERIOD_S
        for _ in range(8):  # no depth for 0.8 s of simulated time
            rig.tick(t_s)
            t_s += PERIOD_S
        assert rh.wait_status(rig.diagnostics, 'controller',
                              lambda v: v['depth_status'] == 'stale'
                              and 0.5 < float(v['depth_age_s']) <= 0.5 + 2 * PERIOD_S)
        stale = [s for s in rh.statuses(rig.diagnostics, 'controller')
                 if ifc.diagnostic_values(s)['depth_status'] == 'stale']
        assert stale[0].level == ifc.LEVEL_ERROR and 'depth stale' in stale[0].message
        assert rig.tick(t_s) == pytest.approx(rig.expected(t_s), rel=1e-12)  # feedforward
        rig.depth.publish(Float64(data=100.0))
        assert rig.depth.wait_matched()
        for _ in range(3):
            t_s += PERIOD_S
            rig.depth.publish(Float64(data=100.0))
            rig.tick(t_s)
        assert rh.wait_status(rig.diagnostics, 'controller',
                              lambda v: v['depth_status'] == 'fresh'
                              and 'back' in v['last_event'])


def test_hostile_depth_readings_never_make_a_bad_command():
    with rh.ros_session() as session:
        rig = Rig(session, mode='feedback')
        rig.send_plan(rig.plan.to_fields())
        t_s = 50.0
        for reading in [float('nan'), float('inf'), -float('inf'), 1e12, -1e12, 1e308] * 3:
            rig.depth.publish(Float64(data=reading))
            u = rig.tick(t_s)
            assert math.isfinite(u) and abs(u) <= U_MAX
            t_s += PERIOD_S
        assert rh.wait_status(rig.diagnostics, 'controller',
                              lambda v: int(v['refused_readings']) >= 15)
        assert all(math.isfinite(m.data) and abs(m.data) <= U_MAX
                   for m in rig.commands.snapshot())


def test_mode_and_depth_timeout_are_checked():
    with rh.ros_session() as session:
        rig = Rig(session)
        for parameter in [Parameter('mode', value='feedback'),
                          Parameter('depth_timeout_s', value=0.0),
                          Parameter('depth_timeout_s', value='soon')]:
            result = rig.controller.set_parameters([parameter])[0]
            assert not result.successful and result.reason
        assert rig.controller.set_parameters([Parameter('depth_timeout_s',
                                                        value=0.5)])[0].successful
    with pytest.raises(ValueError, match='mode'):
        with rh.ros_session() as session:
            session.add(ControllerNode, parameter_overrides=rh.overrides(mode='closed'))


def test_a_starting_controller_commands_0_until_the_latched_plan_then_flies_it():
    with rh.ros_session() as session:
        rig = Rig(session)
        in_force = rh.subscribe(rig.probe, JointState, ifc.PLAN_IN_FORCE_TOPIC, ifc.LATCHED_QOS)
        assert rig.tick(100.0) == 0.0  # no plan yet: the idle command (the plant's safe one)
        rig.send_plan(rig.plan.to_fields())
        assert rig.tick(100.1) == pytest.approx(rig.expected(100.1), rel=1e-12)
        assert in_force.wait_for(lambda messages: len(messages) == 1)
        fields, start_ns = ifc.msg_to_plan_fields(in_force.snapshot()[0])
        sent = rig.plan.to_fields()
        assert list(fields) == list(sent) and start_ns == round(START_S * 1e9)
        np.testing.assert_array_equal(list(fields.values()), [float(v) for v in sent.values()])


def test_the_plan_in_force_is_re_latched_at_a_switch():
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.send_plan(rig.plan.to_fields())
        seen = len(rig.diagnostics.snapshot())
        later = replan(rig.flown, 200.0 - START_S, 50.0, max_delay_s=0.0).plan
        rig.plans.publish(ifc.plan_to_msg(later.to_fields(), Time(nanoseconds=200 * 10**9)))
        assert rig.diagnostics.wait_for(lambda messages: any(
            'pending_start_s' in ifc.diagnostic_values(status)
            for array in messages[seen:] for status in array.status))
        in_force = rh.subscribe(rig.probe, JointState, ifc.PLAN_IN_FORCE_TOPIC, ifc.LATCHED_QOS)
        assert in_force.wait_for(lambda messages: len(messages) == 1)  # latched: the first
        assert ifc.msg_to_plan_fields(in_force.snapshot()[0])[1] == round(START_S * 1e9)
        rig.tick(199.9)
        rig.tick(200.0)  # the switch
        assert in_force.wait_for(lambda messages: len(messages) == 2)
        fields, start_ns = ifc.msg_to_plan_fields(in_force.snapshot()[1])
        assert start_ns == 200 * 10**9
        assert fields['target_depth'] == 50.0 and fields['start_depth'] == pytest.approx(
            float(rig.flown.states(200.0 - START_S)[0]), abs=1e-9)


def test_a_plan_that_would_make_the_reference_jump_is_refused():
    with rh.ros_session() as session:
        rig = Rig(session)
        rig.send_plan(rig.plan.to_fields())
        jump = plan_maneuver(ManeuverRequest(50.0), 'fitted', load_laws())  # at rest at 50 m
        rig.plans.publish(ifc.plan_to_msg(jump.to_fields(), Time(nanoseconds=200 * 10**9)))
        assert rh.wait_status(rig.diagnostics, 'controller',
                              lambda v: 'jump' in v.get('last_refusal', ''))
        assert rig.tick(200.1) == pytest.approx(rig.expected(200.1), rel=1e-12)


@pytest.mark.parametrize('mode', ['feedforward', 'feedback'])
def test_depth_watchdog_judges_the_age_on_the_wall_clock_when_the_clock_stops(mode):
    with rh.ros_session() as session:
        rig = Rig(session, mode=mode, depth_timeout_wall_s=0.5)
        rig.send_plan(rig.plan.to_fields())
        rig.depth.publish(Float64(data=100.0))
        rig.tick(10.0)
        # No clock and no depth any more: only the wall clock can tell.
        assert rh.wait_status(rig.diagnostics, 'controller',
                              lambda v: v['depth_status'] == 'stale'
                              and float(v['depth_wall_age_s']) > 0.5)
        stale = next(s for s in rh.statuses(rig.diagnostics, 'controller')
                     if ifc.diagnostic_values(s)['depth_status'] == 'stale')
        assert stale.level == (ifc.LEVEL_ERROR if mode == 'feedback' else ifc.LEVEL_WARN)
        assert 'depth stale' in stale.message and 's wall' in stale.message
        assert 'stale' in ifc.diagnostic_values(stale)['last_event']
        rig.depth.publish(Float64(data=100.0))
        rig.tick(10.1)
        assert rh.wait_status(rig.diagnostics, 'controller',
                              lambda v: v['depth_status'] == 'fresh'
                              and 'back' in v['last_event'])


def test_depth_timeout_wall_s_is_checked():
    with rh.ros_session() as session:
        rig = Rig(session)
        for value in (0.0, 'soon'):
            result = rig.controller.set_parameters([Parameter('depth_timeout_wall_s',
                                                              value=value)])[0]
            assert not result.successful and result.reason
        assert rig.controller.set_parameters([Parameter('depth_timeout_wall_s',
                                                        value=1.0)])[0].successful


def test_setpoints_are_the_reference_in_enu_at_every_tick_of_a_plan():
    with rh.ros_session() as session:
        rig = Rig(session, setpoint_frame='odom')
        listeners = [rh.subscribe(rig.probe, msg_type, topic, ifc.STREAM_QOS)
                     for msg_type, topic in ((PoseStamped, ifc.SETPOINT_POSE_TOPIC),
                                             (TwistStamped, ifc.SETPOINT_TWIST_TOPIC),
                                             (AccelStamped, ifc.SETPOINT_ACCEL_TOPIC))]
        assert rig.tick(0.1) == 0.0
        rig.send_plan(rig.plan.to_fields())
        times = [0.5, 1.0, 60.0, 250.0, 400.0]
        for t_s in times:
            rig.tick(t_s)
        assert rig.references.wait_for(lambda messages: len(messages) == len(times))
        for listener in listeners:
            assert listener.wait_for(lambda messages: len(messages) == len(times))
        poses, twists, accels = (listener.snapshot() for listener in listeners)
        for t_s, pose, twist, accel in zip(times, poses, twists, accels):
            depth, velocity, acceleration = rig.flown.states(_since_start_s(t_s))
            for msg in (pose, twist, accel):
                assert ifc.stamp_to_ns(msg.header.stamp) == round(t_s * 1e9)
                assert msg.header.frame_id == 'odom'
            assert pose.pose.position.z == -depth and pose.pose.orientation.w == 1.0
            assert twist.twist.linear.z == -velocity and accel.accel.linear.z == -acceleration
        assert poses[-1].pose.position.z < 0.0 < twists[-1].twist.linear.z  # below, rising
        assert (pose.pose.position.x, twist.twist.linear.x, accel.accel.linear.y) == (0, 0, 0)
