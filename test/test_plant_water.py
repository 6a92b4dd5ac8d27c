"""
In-process tests of the plant in real water, and of faults flown with a real controller.

The plant's water (gauge noise, disturbances, mismatch in ``a``) against the exact model;
the controller destroyed mid-maneuver (the plant's safe command, then a new controller
resuming the latched plan); and a mission in rough water, feedback against feedforward.
"""

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.time import Time
import ros_helpers as rh
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.planner import plan_maneuver
from subdive_ros.core.search import ManeuverRequest
from subdive_ros.nodes import interfaces as ifc
from subdive_ros.nodes.controller_node import ControllerNode
from subdive_ros.nodes.plant_node import PlantNode
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros
U_MAX = DepthModel().u_max
STEP_NS = 100_000_000
ROUGH = {'gauge_noise_std_m': 0.05, 'constant_disturbance_mps3': 0.1 * U_MAX,
         'plant_damping_per_s': 1.2 * DepthModel().damping_per_s, 'seed': 7}
"""The issue's water: 5 cm gauge noise, 10 % of u_max of disturbance, a 20 % error in a."""


def test_plant_in_water_integrates_command_plus_disturbance_with_its_own_a():
    with rh.ros_session() as session:
        _, probe, _, states, _ = rh.plant_rig(session, initial_depth_m=50.0, **ROUGH)
        depths = rh.subscribe(probe, Float64, ifc.DEPTH_TOPIC, ifc.STREAM_QOS)
        assert states.wait_for(
            lambda m: sum(ifc.msg_to_state(x)[1] == rh.PLANT_RIG_U for x in m) >= 40)
        assert depths.wait_for(lambda m: len(m) >= 40)
        stamps, x, u = rh.unpack_states(states.snapshot())
        truth = DepthModel(damping_per_s=ROUGH['plant_damping_per_s'])
        consecutive = np.flatnonzero(np.diff(stamps) == STEP_NS)
        assert len(consecutive) >= 30
        for k in consecutive:
            np.testing.assert_allclose(
                x[k + 1], truth.step_held(x[k], u[k + 1] + ROUGH['constant_disturbance_mps3'],
                                          0.1), rtol=1e-12, atol=1e-15)
        gauge = np.array([m.data for m in depths.snapshot()])
        assert 0.02 < np.std(np.diff(gauge)) / np.sqrt(2.0) < 0.1  # noisy: ~0.05 m
        assert np.std(np.diff(x[:, 0])) < 1e-3  # the state is the truth, not the gauge


def _mission_rig(session, plant_params, controller_params):
    """Start a controller and a plant (unpaced); return the probe's collectors."""
    probe = session.probe()
    out = {'states': rh.subscribe(probe, JointTrajectory, ifc.STATE_TOPIC, ifc.STREAM_QOS),
           'commands': rh.subscribe(probe, Float64, ifc.U_REF_TOPIC, ifc.COMMAND_QOS),
           'diagnostics': rh.subscribe(probe, DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                       ifc.DIAGNOSTICS_QOS),
           'plans': rh.MatchedPublisher(probe, JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS),
           'initial_depth': rh.MatchedPublisher(probe, Float64, ifc.INITIAL_DEPTH_TOPIC,
                                                ifc.COMMAND_QOS)}
    out['controller'] = session.add(ControllerNode, parameter_overrides=rh.overrides(
        use_sim_time=True, trusted_planner='probe', **controller_params))
    plant_params.setdefault('real_time_factor', 0.0)
    plant_params.setdefault('plan_wait_s', 0.0)
    session.add(PlantNode, parameter_overrides=rh.overrides(**plant_params))
    assert out['plans'].wait_matched(2) and out['commands'].wait_for(lambda m: len(m) > 5)
    return out


def _publish_plan(rig, plan, lead_s=5.0):
    """Publish ``plan`` to start ``lead_s`` after the plant's latest state; return start [ns]."""
    now_ns = ifc.stamp_to_ns(rig['states'].snapshot()[-1].header.stamp)
    start_ns = now_ns + round(lead_s * 1e9)
    rig['plans'].publish(ifc.plan_to_msg(plan.to_fields(), Time(nanoseconds=start_ns)))
    return start_ns


def _publish_plan_after_a_hold(rig, plan, depth_m, lead_s=5.0):
    """
    Reset the plant to ``depth_m``, publish ``plan`` ``lead_s`` after the held tick.

    The plant holds its clock at the reset until the plan comes and reports the tick it
    holds: the plan's start is then ahead of the plant's clock for sure. The probe's
    latest state is not: an unpaced plant runs free until the controller answers, and the
    probe may still be taking that backlog (seen once: a plan stamped 5 s after the
    latest state arrived 68 s late and was flown from its middle).
    """
    assert rig['initial_depth'].wait_matched(1)
    seen = len(rig['diagnostics'].snapshot())
    rig['initial_depth'].publish(Float64(data=depth_m))

    def held(messages):
        return [array for array in messages[seen:] for status in array.status
                if status.name == 'plant'
                and ifc.diagnostic_values(status)['clock_held_for_plan'] == 'true']
    assert rig['diagnostics'].wait_for(lambda messages: bool(held(messages)))
    held_ns = ifc.stamp_to_ns(held(rig['diagnostics'].snapshot())[0].header.stamp)
    start_ns = held_ns + round(lead_s * 1e9)
    rig['plans'].publish(ifc.plan_to_msg(plan.to_fields(), Time(nanoseconds=start_ns)))
    return start_ns


def _state_after(rig, t_ns):
    """Wait for and return the first true state stamped at or after ``t_ns``."""
    assert rig['states'].wait_for(lambda m: ifc.stamp_to_ns(m[-1].header.stamp) >= t_ns,
                                  timeout=60.0), 'the mission did not get there in 60 s'
    stamps, x, _ = rh.unpack_states(rig['states'].snapshot())
    return x[np.flatnonzero(stamps >= t_ns)[0]]


def test_controller_killed_mid_maneuver_the_failsafe_stops_and_ignores_a_new_controller():
    plan = plan_maneuver(ManeuverRequest(100.0), 'fitted', load_laws())
    with rh.ros_session() as session:
        rig = _mission_rig(session, {'command_timeout_s': 1.0, 'command_wait_s': 0.3,
                                     'real_time_factor': 200.0}, {})
        start_ns = _publish_plan(rig, plan)
        _state_after(rig, start_ns + 20 * 10**9)
        session.destroy(rig['controller'])
        assert rh.wait_status(rig['diagnostics'], 'plant',
                              lambda v: v['failsafe'] == 'stopping')
        seen = len(rig['diagnostics'].snapshot())
        session.add(ControllerNode, parameter_overrides=rh.overrides(
            use_sim_time=True, trusted_planner='probe'))
        assert rig['diagnostics'].wait_for(lambda messages: any(
            status.name == 'plant' and ifc.diagnostic_values(status)['failsafe'] == 'holding'
            and int(ifc.diagnostic_values(status)['commands_ignored_by_failsafe']) > 0
            for array in messages[seen:] for status in array.status), timeout=120.0)
        stamps, x, efforts = rh.unpack_states(rig['states'].snapshot())
        assert np.max(np.abs(efforts)) <= U_MAX and np.min(x[:, 0]) > 0.0
        assert np.max(np.abs(x[-10:, 1])) < 1e-4


def _fly_rough(mode, plan, hold_s):
    """Fly ``plan`` in ``ROUGH`` water with the controller in ``mode``; return depth, max |u|."""
    with rh.ros_session() as session:
        # A generous wait per tick: on a loaded machine the lockstep must never give up on
        # the controller, or the closed loop would fly held commands.
        rig = _mission_rig(session, dict(ROUGH, initial_depth_m=10.0, command_wait_s=10.0,
                                         plan_wait_s=60.0), {'mode': mode})
        start_ns = _publish_plan_after_a_hold(rig, plan, 10.0)
        final = _state_after(rig, start_ns + round((plan.trajectory.duration_s + hold_s) * 1e9))
        commands = np.array([m.data for m in rig['commands'].snapshot()])
        assert np.all(np.isfinite(commands))
        return final[0], np.max(np.abs(commands))


def test_rough_water_mission_feedback_surfaces_and_feedforward_drifts():
    plan = plan_maneuver(ManeuverRequest(10.0, target_depth_m=0.06, u_limit=0.7 * U_MAX),
                         'search')
    closed_depth, closed_u = _fly_rough('feedback', plan, 40.0)
    open_depth, open_u = _fly_rough('feedforward', plan, 40.0)
    print(f'final depth, feedback {closed_depth:.4f} m, feedforward {open_depth:.4f} m')
    assert abs(closed_depth) < 0.1 and closed_u <= U_MAX and open_u <= U_MAX
    assert abs(open_depth) > 10 * abs(closed_depth) and abs(open_depth) > 1.0
