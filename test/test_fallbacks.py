"""
Every fallback brings the vehicle to rest: faults injected by an outsider, over DDS.

Plant, controller and planner run as separate processes with default parameters; the
test's probe (its own rclpy client) injects one fault mid-maneuver -- a node killed, the
controller deactivated, ``u_max`` lowered to a tenth, a second ``/clock`` -- and judges
from the plant's true states where the vehicle ends: at rest (|v| < 1e-4 m/s) within
the time the README states (1.01 x the bang-bang bound to rest from the state where the
failsafe takes over + 1 s), never above the surface, every command within ``u_max``.
The link cut is in ``test_several_hosts`` (network namespaces).
"""

import re

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from mission_helpers import Pipeline, WAIT_S
import numpy as np
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from subdive_ros.control.plan_schedule import stop_within
from subdive_ros.core.model import DEFAULT_U_MAX, DepthModel
from subdive_ros.core.plan import plan_from_fields
from subdive_ros.core.search import ManeuverRequest
from subdive_ros.core.stops import stop_bound
from subdive_ros.nodes import interfaces as ifc

pytestmark = pytest.mark.ros
DEPTH_M = 30.0
INTO_S = 100.0
"""Simulated seconds into the maneuver at which the fault is injected (rising fast)."""
TIMEOUT_S = 1.0
"""The plant's default ``command_timeout_s``."""
REST_MPS = 1e-4


def pipeline(tmp_path, name, real_time_factor=20.0):
    """Return the ``Pipeline`` of a test: default parameters, the plant at rest at 30 m."""
    return Pipeline(tmp_path, name, {'plant': {'real_time_factor': real_time_factor,
                                               'initial_depth_m': DEPTH_M}})


def true_states(run, after_ns=0):
    """Return the plant's true states after ``after_ns``: stamps [ns], ``(n, 3)``, efforts."""
    with run.probe.condition:
        stamps = np.array([stamp for stamp, _ in run.probe.true_states if stamp >= after_ns])
        states = np.array([x for stamp, x in run.probe.true_states if stamp >= after_ns])
        efforts = np.array([e for _, stamp, e, _ in run.probe.states if stamp >= after_ns])
    return stamps, states, efforts


def rest_deadline_ns(run, after):
    """
    Return when the README says the vehicle is at rest: from the failsafe's take-over.

    That is the plant's first ``stopping`` report after the probe's mark ``after``; it
    comes ``command_timeout_s`` after the last command, however long the controller took
    to stop commanding (a second ``/clock`` is seen within a second of wall time).
    """
    engaged_ns = run.probe.status('plant', lambda v: v.get('failsafe') == 'stopping',
                                  after)[1]
    stamps, states, _ = true_states(run, engaged_ns)
    depth, velocity, acceleration = states[0]
    bound = stop_bound(ManeuverRequest(depth, depth, velocity, acceleration))
    return engaged_ns + round((1.01 * bound.total_time_s + 1.0) * 1e9)


def assert_brought_to_rest(run, after, u_max=DEFAULT_U_MAX):
    """Wait for the README's time to rest; assert rest, depth and limit (``rest_deadline_ns``)."""
    deadline_ns = rest_deadline_ns(run, after)
    run.wait_sim('the time to rest', deadline_ns + 5_000_000_000, 3 * WAIT_S)
    stamps, states, efforts = true_states(run)
    assert np.min(states[:, 0]) >= 0.0, 'the vehicle rose above the surface'
    assert np.max(np.abs(efforts)) <= u_max, 'a command beyond u_max was applied'
    late = stamps >= deadline_ns
    assert late.sum() > 10 and np.max(np.abs(states[late, 1])) < REST_MPS, \
        f'still moving at {np.max(np.abs(states[late, 1])):.3g} m/s'
    return states[late][-1]


def start_maneuver(run):
    """Fly ``DEPTH_M`` to the surface; return the plan and the fault time (``INTO_S`` in)."""
    run.wait_ready()
    fields, start_ns = run.fly(DEPTH_M)
    fault_ns = start_ns + round(INTO_S * 1e9)
    run.wait_sim('the maneuver under way', fault_ns, 3 * WAIT_S)
    return fields, start_ns


def failsafe_report(run, phase, after=0):
    """Wait for the plant's report of failsafe ``phase``; return its values."""
    run.wait(f'the plant failsafe {phase}', lambda: run.probe.status(
        'plant', lambda v: v.get('failsafe') == phase, after) is not None, 3 * WAIT_S)
    return run.probe.status('plant', lambda v: v.get('failsafe') == phase, after)[5]


def test_controller_killed_the_plant_failsafe_stops_and_holds(tmp_path):
    with pipeline(tmp_path, 'fallback_controller_kill') as run:
        start_maneuver(run)
        mark = run.probe.mark()
        run.kill('controller')
        stopping = failsafe_report(run, 'stopping', mark)
        assert 'stopping within u_max' in stopping['command']
        end = assert_brought_to_rest(run, mark)
        holding = run.probe.last_values('plant')
        assert holding['failsafe'] == 'holding'
        assert float(holding['failsafe_hold_depth_m']) == pytest.approx(end[0], abs=1e-3)
        assert 0.0 < end[0] < DEPTH_M


def test_controller_deactivated_hands_over_and_the_vehicle_stops(tmp_path):
    with pipeline(tmp_path, 'fallback_deactivate') as run:
        start_maneuver(run)
        mark = run.probe.mark()
        request = ChangeState.Request(transition=Transition(
            id=Transition.TRANSITION_DEACTIVATE))
        assert run.call(ChangeState, '/controller/change_state', request).success
        run.wait('the controller reporting the handover', lambda: run.probe.status(
            'controller', lambda v: v.get('fallback', '').startswith('vehicle failsafe'),
            mark) is not None)
        failsafe_report(run, 'stopping', mark)
        assert_brought_to_rest(run, mark)
        assert run.probe.last_values('plant')['failsafe'] == 'holding'


def test_planner_killed_the_plan_in_force_ends_at_rest_on_the_surface(tmp_path):
    with pipeline(tmp_path, 'fallback_planner_kill') as run:
        fields, start_ns = start_maneuver(run)
        run.kill('planner')
        end_ns = start_ns + round(fields['t_f'] * 1e9)
        run.wait_sim('the end of the plan', end_ns + 5_000_000_000, 3 * WAIT_S)
        stamps, states, efforts = true_states(run)
        assert np.min(states[:, 0]) >= -1e-9 and np.max(np.abs(efforts)) <= DEFAULT_U_MAX
        after = stamps >= end_ns
        assert np.max(np.abs(states[after, 1])) < REST_MPS
        assert abs(states[-1, 0]) < 1e-3
        assert run.probe.last_values('plant')['failsafe'] == 'off'


def test_a_second_clock_hands_over_and_the_vehicle_stops(tmp_path):
    with pipeline(tmp_path, 'fallback_second_clock') as run:
        start_maneuver(run)
        mark = run.probe.mark()
        clock = run.probe.publisher(ClockMsg, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
        clock.publish(ClockMsg())
        run.wait('the controller distrusting its clock', lambda: run.probe.status(
            'controller', lambda v: 'clock is distrusted' in v.get('fallback', ''),
            mark) is not None)
        failsafe_report(run, 'stopping', mark)
        assert_brought_to_rest(run, mark)


def set_u_max(run, value):
    """Set the controller's ``u_max`` as ``ros2 param set`` would; return the result."""
    request = SetParameters.Request(
        parameters=[Parameter('u_max', value=value).to_parameter_msg()])
    return run.call(SetParameters, '/controller/set_parameters', request).results[0]


def test_u_max_lowered_to_a_tenth_while_rising_fast_is_refused(tmp_path):
    with pipeline(tmp_path, 'fallback_u_max_refused') as run:
        fields, start_ns = start_maneuver(run)
        result = set_u_max(run, DEFAULT_U_MAX / 10)
        assert not result.successful and 'stop within' in result.reason
        end_ns = start_ns + round(fields['t_f'] * 1e9)
        run.wait_sim('the end of the plan', end_ns + 5_000_000_000, 3 * WAIT_S)
        stamps, states, efforts = true_states(run)
        assert np.min(states[:, 0]) >= -1e-9 and np.max(np.abs(efforts)) <= DEFAULT_U_MAX
        assert np.max(np.abs(states[stamps >= end_ns, 1])) < REST_MPS
        assert abs(states[-1, 0]) < 1e-3


def calm_stretch_s(trajectory, u_limit, length_s=6.0):
    """Return the first time from which a stop within ``u_limit`` exists for ``length_s``."""
    for t_s in np.arange(0.0, trajectory.duration_s - length_s, 0.5):
        try:
            for since_s in np.arange(t_s, t_s + length_s, 0.1):
                stop_within(trajectory, since_s, u_limit)
        except ValueError:
            continue
        return t_s
    raise AssertionError('the plan has no stretch where a stop within the limit exists')


def test_u_max_lowered_to_a_tenth_late_is_taken_through_a_stop_within_it(tmp_path):
    """
    Lowered where a stop within a tenth exists, the limit is taken through that stop.

    The plant runs unpaced, but at the real-time factor 5 for the 100 s before the change:
    a set request takes a fraction of a second of wall time to land, and the stretch where
    a stop within the tenth exists lasts seconds.
    """
    with pipeline(tmp_path, 'fallback_u_max_stop', 0.0) as run:
        run.wait_ready()
        fields, start_ns = run.fly(DEPTH_M)
        trajectory = plan_from_fields(fields, DepthModel()).trajectory
        limit = DEFAULT_U_MAX / 10
        set_at_ns = start_ns + round(calm_stretch_s(trajectory, limit) * 1e9)
        run.wait_sim('100 s before the calm stretch', set_at_ns - 100_000_000_000)
        run.set_parameter('plant', 'real_time_factor', 5.0)
        run.wait_sim('the calm stretch', set_at_ns)
        assert run.probe.sim_now_ns() < set_at_ns + 2_000_000_000, 'the stretch was missed'
        mark = run.probe.mark()
        result = set_u_max(run, limit)
        assert result.successful, result.reason
        run.wait('the stop within the new limit', lambda: run.probe.status(
            'controller', lambda v: 'stopping within it' in v.get('last_event', ''),
            mark) is not None)
        event = run.probe.status('controller', lambda v: 'stopping within it' in v.get(
            'last_event', ''), mark)[5]['last_event']
        numbers = re.search(r'from t=([0-9.]+) s, at rest in ([0-9.]+) s', event)
        stop_start_ns = round(float(numbers[1]) * 1e9)
        rest_ns = stop_start_ns + round(float(numbers[2]) * 1e9) + 1_000_000_000
        run.wait('the switch to the stop', lambda: run.probe.status(
            'controller', lambda v: 'switched to the pending plan' in v.get('last_event', ''),
            mark) is not None)
        run.set_parameter('plant', 'real_time_factor', 0.0)
        run.wait_sim('the end of the stop', rest_ns + 5_000_000_000, 3 * WAIT_S)
        stamps, states, efforts = true_states(run)
        assert run.probe.last_values('plant')['failsafe'] == 'off'
        assert np.min(states[:, 0]) >= 0.0
        assert np.max(np.abs(efforts[stamps > stop_start_ns])) <= limit
        assert np.max(np.abs(efforts)) <= DEFAULT_U_MAX
        assert np.max(np.abs(states[stamps >= rest_ns, 1])) < REST_MPS
