"""The feedback mode: gain, stability under a mismatch, disturbance rejection, hard limit."""

from dataclasses import replace

import numpy as np
import pytest

from subdive_ros.control.state_estimator import steady_state_gain
from subdive_ros.control.tracking_controller import (closed_loop_matrix, DEFAULT_MARGIN,
                                                     feedback_law,
                                                     gain_schedule, GainSchedule, lqr_gain,
                                                     planning_limit, SOFT_START_S,
                                                     TrackingController)
from subdive_ros.core.disturbances import WaterConditions, WaterPlant
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import held_command
from subdive_ros.core.search import ManeuverRequest, search_exponential

MODEL = DepthModel()
PERIOD_S = 0.1
DISTURBANCE = 0.1 * MODEL.u_max


@pytest.fixture(scope='module')
def profile():
    limit = planning_limit(MODEL, DEFAULT_MARGIN)
    return search_exponential(ManeuverRequest(100.0, 0.06, u_limit=limit,
                                              depth_floor_m=0.06)).profile


def fly(controller, plant, duration_s, reading=None):
    """Fly ``controller`` on ``plant``; return the true states (3, n) and commands (n,)."""
    states, commands = [], []
    for k in range(int(round(duration_s / PERIOD_S))):
        depth = plant.measure_depth_m() if reading is None else reading(k, plant)
        u = controller.command(k * PERIOD_S, depth)
        commands.append(u)
        states.append(plant.step(u))
    return np.array(states).T, np.array(commands)


@pytest.mark.parametrize('stage, slowest', [('soft', 2.5), ('full', 3.5)])
def test_lqr_poles_are_several_times_faster_than_a(stage, slowest):
    gain = getattr(gain_schedule(MODEL, PERIOD_S), stage)
    transition = MODEL.zoh_matrices(PERIOD_S)
    poles = np.linalg.eigvals(transition[:, :3] - np.outer(transition[:, 3], gain))
    rates = -np.log(np.abs(poles)) / PERIOD_S
    assert np.all(rates > slowest * MODEL.damping_per_s) and np.all(rates < 0.1)


@pytest.mark.parametrize('stage', ['soft', 'full'])
@pytest.mark.parametrize('factor', [0.8, 1.0, 1.2])
def test_the_loop_with_the_filter_is_stable_for_a_20_percent_error_in_a(factor, stage):
    plant = replace(MODEL, damping_per_s=factor * MODEL.damping_per_s)
    matrix = closed_loop_matrix(MODEL, plant, getattr(gain_schedule(MODEL, PERIOD_S), stage),
                                steady_state_gain(MODEL, PERIOD_S), PERIOD_S)
    assert np.max(np.abs(np.linalg.eigvals(matrix))) < 0.9995


def test_the_soft_start_blends_into_the_full_gain_without_a_step():
    schedule = gain_schedule(MODEL, PERIOD_S)
    np.testing.assert_array_equal(schedule.full, lqr_gain(MODEL, PERIOD_S))
    assert np.all(schedule.soft < 0.7 * schedule.full)
    ages = np.arange(0.0, 500.0, PERIOD_S)
    gains = np.array([schedule.gain(age) for age in ages])
    assert np.all(gains[ages <= SOFT_START_S[0]] == schedule.soft)
    assert np.all(gains[ages >= SOFT_START_S[1]] == schedule.full)
    steps = np.max(np.abs(np.diff(gains, axis=0)), axis=0)
    span_ticks = (SOFT_START_S[1] - SOFT_START_S[0]) / PERIOD_S
    np.testing.assert_allclose(steps, (schedule.full - schedule.soft) / span_ticks, rtol=1e-6)
    with pytest.raises(ValueError):
        GainSchedule(schedule.soft, schedule.full, 400.0, 200.0)
    with pytest.raises(ValueError):
        GainSchedule([np.nan, 0.0, 0.0], schedule.full)


def test_the_controller_takes_the_gain_of_its_filters_age(profile):
    schedule = GainSchedule([1e-5, 1e-3, 1e-2], [2e-5, 2e-3, 2e-2], 1.0, 2.0)
    scheduled = TrackingController(profile, PERIOD_S, schedule)
    soft = TrackingController(profile, PERIOD_S, schedule.soft)
    readings = profile.states(0.0)[0] + np.random.default_rng(3).normal(0.0, 0.05, 31)
    for k in range(31):
        time_s = 10.0 + k * PERIOD_S
        u = scheduled.command(time_s, readings[k])
        if k <= 10:
            assert u == soft.command(time_s, readings[k])
    last = scheduled.last
    assert u == feedback_law(last.u_ff, profile.states(13.0), last.estimate[:3],
                             last.estimate[3], schedule.full, MODEL.u_max) != 0.0


def test_margin_is_left_to_the_feedback(profile):
    assert planning_limit(MODEL, 0.3) == pytest.approx(0.7 * MODEL.u_max)
    assert profile.max_abs_u <= (1.0 - DEFAULT_MARGIN) * MODEL.u_max
    with pytest.raises(ValueError):
        planning_limit(MODEL, 1.0)


def test_feedback_holds_the_track_where_open_loop_drifts(profile):
    water = WaterConditions(gauge_noise_std_m=0.05, constant_disturbance_mps3=DISTURBANCE,
                            plant_damping_per_s=1.2 * MODEL.damping_per_s)
    duration = profile.duration_s + 120.0
    start = profile.states(0.0)
    closed, u_closed = fly(TrackingController(profile, PERIOD_S),
                           WaterPlant(water, MODEL, PERIOD_S, start, rng=4), duration)
    opened, _ = fly(TrackingController.feedforward(profile, PERIOD_S),
                    WaterPlant(water, MODEL, PERIOD_S, start, rng=4), duration)
    times = PERIOD_S * np.arange(1, closed.shape[1] + 1)
    tracking = np.abs(closed[0] - profile.states(times)[0])
    assert abs(opened[0, -1] - 0.06) > 20.0
    assert np.max(tracking[times > 300.0]) < 0.05
    assert abs(closed[0, -1] - 0.06) < 0.04 and np.min(closed[0]) > 0.0
    assert np.max(np.abs(u_closed)) <= MODEL.u_max
    assert np.mean(np.abs(u_closed) >= MODEL.u_max) < 0.01


def test_command_never_exceeds_u_max_with_hostile_readings(profile):
    rng = np.random.default_rng(8)
    hostile = (np.nan, np.inf, -np.inf, 1e12, -1e12)

    def reading(k, plant):
        if k % 7 == 3:
            return hostile[k % len(hostile)]
        return plant.state[0] + rng.normal(0.0, 50.0)

    plant = WaterPlant(WaterConditions(), MODEL, PERIOD_S, profile.states(0.0))
    controller = TrackingController(profile, PERIOD_S)
    _, commands = fly(controller, plant, 300.0, reading)
    assert np.all(np.isfinite(commands)) and np.max(np.abs(commands)) <= MODEL.u_max


def test_a_stopped_depth_stream_predicts_and_reports_staleness(profile):
    controller = TrackingController(profile, PERIOD_S)
    controller.command(0.0, profile.states(0.0)[0])
    for k in range(1, 51):
        u = controller.command(k * PERIOD_S, None)
        assert abs(u) <= MODEL.u_max
    assert not controller.last.accepted
    assert controller.last.staleness_s == pytest.approx(5.0)
    assert controller.estimator.steps_since_reading == 50
    controller.command(5.1, float(profile.states(5.1)[0]))
    assert controller.last.accepted and controller.last.staleness_s == 0.0
    with pytest.raises(ValueError):
        controller.command(5.1, 100.0)


def test_feedforward_mode_is_the_held_mean_and_ignores_readings(profile):
    controller = TrackingController.feedforward(profile, PERIOD_S)
    for k, reading in enumerate((1e9, np.nan, 3.0)):
        assert controller.command(k * PERIOD_S, reading) == held_command(profile, k * PERIOD_S,
                                                                         PERIOD_S)
    assert controller.estimator is None and controller.last.estimate is None


def test_feedback_law_clips_last_and_never_passes_nan():
    gain = lqr_gain(MODEL, PERIOD_S)
    u = feedback_law(np.array([2e-5, np.nan, 0.0]), np.zeros((3, 3)),
                     np.array([[-1e3, 0.0, np.nan], [0.0] * 3, [0.0] * 3]),
                     np.array([0.0, 0.0, 0.0]), gain, MODEL.u_max)
    np.testing.assert_array_equal(u, [MODEL.u_max, 0.0, 0.0])


def test_switching_trajectory_keeps_the_estimate(profile):
    controller = TrackingController(profile, PERIOD_S)
    controller.command(0.0, 100.0)
    estimate = controller.estimator.estimate
    second = search_exponential(ManeuverRequest(100.0, 50.0)).profile
    controller.switch_trajectory(second, 0.1)
    u = controller.command(0.1, 100.0)
    assert controller.last.u_ff == held_command(second, 0.0, PERIOD_S) and abs(u) <= MODEL.u_max
    assert controller.estimator.estimate[0] == pytest.approx(estimate[0], abs=0.01)
