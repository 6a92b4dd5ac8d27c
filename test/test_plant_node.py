"""
In-process tests of the plant node, and of the three nodes flying a mission on its clock.

A test "controller" answers each ``/clock`` tick with a ``u_ref`` of its choice; the
plant's published states are then checked against ``DepthModel.step_held``.
"""

from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.time import Time
import ros_helpers as rh
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64
from subdive_ros.control.lockstep import Lockstep
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import plan_from_fields
from subdive_ros.nodes import interfaces as ifc
from subdive_ros.nodes.controller_node import ControllerNode
from subdive_ros.nodes.planner_node import PlannerNode
from subdive_ros.nodes.plant_node import PlantNode
from subdive_ros.studies.simulation import simulate_feedforward
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros
STEP_S = 0.1
U = rh.PLANT_RIG_U


def test_plant_integrates_the_held_command_exactly():
    with rh.ros_session() as session:
        _, _, _, states, _ = rh.plant_rig(session, initial_depth_m=50.0)
        # 41 states with the command: 40 steps under it, even if no state came before
        assert states.wait_for(lambda m: sum(ifc.msg_to_state(x)[1] == U for x in m) >= 41)
        stamps, x, u = rh.unpack_states(states.snapshot())
        model = DepthModel()
        consecutive = np.flatnonzero(np.diff(stamps) == round(STEP_S * 1e9))
        assert len(consecutive) >= 40 and np.sum(u[consecutive + 1] == U) >= 30
        for k in consecutive:
            np.testing.assert_allclose(x[k + 1], model.step_held(x[k], u[k + 1], STEP_S),
                                       rtol=1e-13, atol=1e-15)
        assert np.all(stamps % round(STEP_S * 1e9) == 0)  # whole steps in integer ns


def _plant_with_requests(session):
    """Return a plant rig's states and diagnostics, and matched initial_depth/plan publishers."""
    _, probe, _, states, diagnostics = rh.plant_rig(session)
    depth = rh.MatchedPublisher(probe, Float64, ifc.INITIAL_DEPTH_TOPIC, ifc.COMMAND_QOS)
    plans = rh.MatchedPublisher(probe, JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
    assert depth.wait_matched() and plans.wait_matched()
    return states, diagnostics, depth, plans


def test_plant_moves_to_rest_on_initial_depth_unless_a_plan_is_in_force():
    with rh.ros_session() as session:
        states, diagnostics, depth, plans = _plant_with_requests(session)
        assert states.wait_for(lambda m: any(ifc.msg_to_state(x)[0][1] > 0.0 for x in m))
        depth.publish(Float64(data=250.0))
        assert states.wait_for(lambda m: any(ifc.msg_to_state(x)[0] == (250.0, 0.0, 0.0)
                                             for x in m))
        depth.publish(Float64(data=float('nan')))
        assert rh.wait_status(diagnostics, 'plant', lambda v: 'finite' in v['last_rejection'])
        plans.publish(ifc.plan_to_msg({'t_f': 1e5}, Time(nanoseconds=0)))
        assert rh.wait_status(diagnostics, 'plant',
                              lambda v: float(v['plan_in_force_until_s']) == 1e5)
        depth.publish(Float64(data=300.0))
        assert rh.wait_status(diagnostics, 'plant',
                              lambda v: 'plan is in force' in v['last_rejection'])
        seen = len(states.snapshot())
        assert states.wait_for(lambda m: len(m) > seen + 5)
        assert not any(ifc.msg_to_state(x)[0][0] == 300.0 for x in states.snapshot())


def test_a_plan_delivered_before_its_initial_depth_still_resets_the_plant():
    """Nothing orders the planner's answer after the ``initial_depth`` it answers."""
    with rh.ros_session() as session:
        states, diagnostics, depth, plans = _plant_with_requests(session)
        assert states.wait_for(lambda m: len(m) > 0)
        now_ns = rh.unpack_states(states.snapshot())[0][-1]
        fields = {'t_f': 100.0, 'start_depth': 120.0, 'start_velocity': 0.0,
                  'start_acceleration': 0.0}
        plans.publish(ifc.plan_to_msg(fields, Time(nanoseconds=int(now_ns) + 10**12)))
        assert rh.wait_status(diagnostics, 'plant',
                              lambda v: float(v['plan_in_force_until_s']) > 1000.0)
        depth.publish(Float64(data=120.0))
        assert states.wait_for(lambda m: any(ifc.msg_to_state(x)[0] == (120.0, 0.0, 0.0)
                                             for x in m))
        depth.publish(Float64(data=130.0))  # not where that plan starts: refused
        assert rh.wait_status(diagnostics, 'plant', lambda v: 'plan is in force' in v[
            'last_rejection'] and v['rejected_inputs'] == '1')


def test_a_plan_from_rest_sent_during_a_maneuver_lets_no_reset_through():
    """A stranger's plan, from rest and stamped ahead, answers no ``initial_depth``."""
    with rh.ros_session() as session:
        states, diagnostics, depth, plans = _plant_with_requests(session)
        assert states.wait_for(lambda m: len(m) > 0)
        now_ns = int(rh.unpack_states(states.snapshot())[0][-1])
        plans.publish(ifc.plan_to_msg({'t_f': 1e5}, Time(nanoseconds=now_ns)))
        assert rh.wait_status(diagnostics, 'plant',
                              lambda v: float(v['plan_in_force_until_s']) > 1e4)
        fields = {'t_f': 100.0, 'start_depth': 120.0, 'start_velocity': 0.0,
                  'start_acceleration': 0.0, 'target_depth': 0.0}
        plans.publish(ifc.plan_to_msg(fields, Time(nanoseconds=now_ns + 10**12)))
        assert rh.wait_status(diagnostics, 'plant',
                              lambda v: float(v['plan_in_force_until_s']) > 1e5)
        depth.publish(Float64(data=120.0))
        assert rh.wait_status(diagnostics, 'plant', lambda v: 'plan is in force' in v[
            'last_rejection'] and v['rejected_inputs'] == '1' and v[
                'clock_held_for_reset'] == 'false')
        seen = len(states.snapshot())
        assert states.wait_for(lambda m: len(m) > seen + 5)
        assert not any(ifc.msg_to_state(x)[0][0] == 120.0 for x in states.snapshot())


def _timed_out_plant(session):
    """Fly a plant on ``U``, stop the commands, wait for its failsafe report; return the rig."""
    _, _, responder, states, diagnostics = rh.plant_rig(
        session, command_timeout_s=0.5, command_wait_s=0.05)
    assert states.wait_for(lambda m: any(ifc.msg_to_state(x)[1] == U for x in m))
    responder.command = None
    assert rh.wait_status(diagnostics, 'plant', lambda v: v['failsafe'] == 'stopping')
    return responder, states, diagnostics


def test_command_timeout_engages_the_failsafe_which_stops_holds_and_stays_engaged():
    with rh.ros_session() as session:
        responder, states, diagnostics = _timed_out_plant(session)
        assert rh.wait_status(diagnostics, 'plant', lambda v: v['failsafe'] == 'holding',
                              timeout=120.0)
        stamps, x, efforts = rh.unpack_states(states.snapshot())
        assert np.max(np.abs(efforts)) <= 2.5e-5 and np.any(efforts < 0.0)  # it brakes
        assert abs(x[-1, 1]) < 1e-4
        responder.command = U
        assert rh.wait_status(diagnostics, 'plant', lambda v: v['failsafe'] == 'holding'
                              and int(v['commands_ignored_by_failsafe']) > 5)
        seen = len(states.snapshot())
        assert states.wait_for(lambda m: len(m) > seen + 5)
        assert all(ifc.msg_to_state(m)[1] != U for m in states.snapshot()[seen:])


def test_a_command_beyond_the_plants_u_max_is_clamped_and_reported():
    with rh.ros_session() as session:
        _, _, responder, states, diagnostics = rh.plant_rig(session, u_max=2e-5)
        responder.command = 1.0
        assert rh.wait_status(diagnostics, 'plant', lambda v: int(v['commands_clamped']) > 3)
        efforts = rh.unpack_states(states.snapshot())[2]
        assert np.max(efforts) == 2e-5


def test_plant_refuses_bad_parameter_changes():
    with rh.ros_session() as session:
        plant, *_ = rh.plant_rig(session)
        for parameter in [Parameter('real_time_factor', value=-1.0),
                          Parameter('publish_period_s', value=0.0),
                          Parameter('command_timeout_s', value='long'),
                          Parameter('step_s', value=0.2),
                          Parameter('initial_depth_m', value=10.0)]:
            result = plant.set_parameters([parameter])[0]
            assert not result.successful and result.reason, parameter.name
        assert plant.get_parameter('real_time_factor').value == 50.0
        assert plant.set_parameters([Parameter('real_time_factor', value=200.0)])[0].successful


def test_three_node_mission_on_the_plant_clock_surfaces_within_a_millimetre():
    with rh.ros_session() as session:
        sim_time = rh.overrides(use_sim_time=True)
        probe = session.probe()
        states = rh.subscribe(probe, JointTrajectory, ifc.STATE_TOPIC, ifc.STREAM_QOS)
        commands = rh.subscribe(probe, Float64, ifc.U_REF_TOPIC, ifc.COMMAND_QOS)
        plans = rh.subscribe(probe, JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        session.add(ControllerNode, parameter_overrides=sim_time)
        session.add(PlannerNode, parameter_overrides=sim_time)
        session.add(PlantNode, parameter_overrides=rh.overrides(real_time_factor=1000.0))
        request = rh.MatchedPublisher(probe, Float64, ifc.INITIAL_DEPTH_TOPIC, ifc.COMMAND_QOS)
        assert request.wait_matched(2) and states.wait_for(lambda m: len(m) > 2)
        request.publish(Float64(data=100.0))
        assert plans.wait_for(lambda m: len(m) == 1)
        fields, start_ns = ifc.msg_to_plan_fields(plans.snapshot()[0])
        end_ns = start_ns + round(fields['t_f'] * 1e9)
        assert states.wait_for(lambda m: ifc.stamp_to_ns(m[-1].header.stamp) > end_ns,
                               timeout=90.0), 'the mission did not end in 90 s'
        stamps, x, _ = rh.unpack_states(states.snapshot())
        final = x[np.flatnonzero(stamps >= end_ns)[0]]
        assert abs(final[0]) < 1e-3 and abs(final[1]) < 1e-5
        assert max(abs(m.data) for m in commands.snapshot()) <= 2.5e-5
        # The same as the offline simulation of the same sampled controller.
        offline = simulate_feedforward(plan_from_fields(fields, DepthModel()).trajectory,
                                       control_period_s=STEP_S)
        index = {stamp: k for k, stamp in enumerate(stamps)}
        flown = [index.get(start_ns + round(t_s * 1e9)) for t_s in offline.times_s]
        assert sum(k is None for k in flown) < 10  # a few may drop from a queue, not more
        kept = [j for j, k in enumerate(flown) if k is not None]
        np.testing.assert_allclose(x[[flown[j] for j in kept]], offline.states.T[kept],
                                   rtol=0.0, atol=1e-6)


def test_lockstep_never_takes_a_late_command_for_the_current_tick():
    sync = Lockstep()
    sync.begin_tick(100)
    assert sync.await_answer(1.0) == 0.0 and not sync.answering  # free-run before commands
    sync.on_command(1.0)
    sync.on_reference(100, 1.0)
    assert sync.await_answer(1.0) == 1.0 and sync.missed == 0
    sync.begin_tick(200)
    sync.on_command(2.0)  # an answer to tick 100 that arrives late, with its reference
    sync.on_reference(100, 2.0)
    sync.on_command(3.0)  # the answer to tick 200
    sync.on_reference(200, 3.0)
    assert sync.await_answer(1.0) == 3.0 and sync.missed == 0
    sync.begin_tick(300)
    sync.on_command(4.0)  # late again, and nothing for tick 300: held, counted, free-run
    sync.on_reference(200, 4.0)
    assert sync.await_answer(0.05) == 4.0 and sync.missed == 1 and not sync.answering


def test_lockstep_takes_answers_from_the_thread_that_receives_them():
    sync = Lockstep()
    inbox, calls = [], []

    def receive(timeout_s):  # what an Inbox does: deliver what has come, in this thread
        calls.append(timeout_s)
        while inbox:
            inbox.pop(0)()
        return True

    sync.begin_tick(100)
    inbox += [lambda: sync.on_command(1.0)]  # came while free-running: heard at once
    assert sync.await_answer(1.0, receive) == 1.0 and sync.answering and calls == [0.0]
    sync.begin_tick(200)
    inbox += [lambda: sync.on_command(2.0), lambda: sync.on_reference(200, 2.0)]
    assert sync.await_answer(1.0, receive) == 2.0 and sync.missed == 0
    sync.begin_tick(300)
    calls.clear()
    inbox += [lambda: sync.on_command(3.0)]  # a command without its reference: waited for
    assert sync.await_answer(0.05, receive) == 3.0 and sync.missed == 1
    assert not sync.answering and calls[0] == 0.0 and len(calls) >= 2
    assert all(0.0 < t <= 0.05 for t in calls[1:])  # each wait bounded by the time left


def test_a_hold_is_reported_only_by_the_tick_that_holds():
    """
    ``clock_held_for_*`` is stamped with the held tick: only the waiting tick says so.

    A plan that came first sets its expectation from the executor thread, at any point
    of a tick that has passed its hold; reported from there, the hold was stamped a tick
    early (seen: the reset one tick after the reported hold).
    """
    sync = Lockstep()
    sync.expect('reset', rh.WAIT_S)
    assert sync.expected('reset') and not sync.holding('reset')
    seen = []

    def announce():
        seen.append(sync.holding('reset'))
        sync.arrived('reset')

    sync.await_arrival('reset', announce)
    assert seen == [True]
    assert not sync.holding('reset') and not sync.expected('reset')


def test_a_second_commander_on_u_ref_is_reported_as_an_error():
    with rh.ros_session() as session:
        _, _, _, _, diagnostics = rh.plant_rig(session)
        assert rh.wait_status(diagnostics, 'plant', lambda v: v['command'] == 'following u_ref'
                              and v['second_commanders'] == '')
        rh.Responder(session.probe('intruder'), command=-U)
        assert rh.wait_status(diagnostics, 'plant', lambda v: v['second_commanders']
                              == '/u_ref: /intruder, /probe')
        error = [s for s in rh.statuses(diagnostics, 'plant')
                 if ifc.diagnostic_values(s)['second_commanders']][-1]
        assert error.level == ifc.LEVEL_ERROR and '/intruder, /probe' in error.message


def test_plant_publishes_pressure_and_odometry_of_its_gauge_stamped_at_the_tick():
    with rh.ros_session() as session:
        _, probe, _, states, _ = rh.plant_rig(session, gauge_noise_std_m=0.02,
                                              initial_depth_m=50.0)
        pressures = rh.subscribe(probe, FluidPressure, ifc.PRESSURE_TOPIC, ifc.SENSOR_QOS)
        odometries = rh.subscribe(probe, Odometry, ifc.ODOMETRY_TOPIC, ifc.SENSOR_QOS)
        assert pressures.wait_for(lambda m: len(m) >= 30)
        assert odometries.wait_for(lambda m: len(m) >= 30)
        assert states.wait_for(lambda m: len(m) >= 30)
        true = {ifc.stamp_to_ns(m.header.stamp): ifc.msg_to_state(m)[0]
                for m in states.snapshot()}
        gauge = {ifc.stamp_to_ns(m.header.stamp): m for m in odometries.snapshot()}
        matched = 0
        for msg in pressures.snapshot():
            stamp_ns = ifc.stamp_to_ns(msg.header.stamp)
            assert stamp_ns % round(STEP_S * 1e9) == 0
            # 0.02 m of gauge noise is (0.02 m x 1025 kg/m^3 x 9.80665 m/s^2)^2 Pa^2
            assert msg.variance == pytest.approx(201.036325 ** 2, rel=1e-12)
            if stamp_ns not in gauge or stamp_ns not in true:
                continue
            matched += 1
            odometry = gauge[stamp_ns]
            depth_m = -odometry.pose.pose.position.z
            assert msg.fluid_pressure == pytest.approx(101325.0 + 10051.81625 * depth_m,
                                                       abs=1e-6)
            assert abs(depth_m - true[stamp_ns][0]) < 0.2  # 10 sigma of the gauge
            assert odometry.twist.twist.linear.z == -true[stamp_ns][1]
            assert odometry.pose.covariance[14] == pytest.approx(0.0004, rel=1e-12)
            assert (odometry.header.frame_id, odometry.child_frame_id) == ('odom', 'base_link')
        assert matched >= 20
        noisy = [-m.pose.pose.position.z - true[ifc.stamp_to_ns(m.header.stamp)][0]
                 for m in odometries.snapshot() if ifc.stamp_to_ns(m.header.stamp) in true]
        assert np.std(noisy) > 0.005
