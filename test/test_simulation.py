"""Offline simulation: continuous, sampled (mean and naive hold), vectorized ZOH."""

import numpy as np
import pytest

from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import held_command
from subdive_ros.core.search import ManeuverRequest, search_exponential
from subdive_ros.studies.simulation import (reach_time_s, sampled_feedforward,
                                            simulate_feedforward, zoh_response)


@pytest.fixture(scope='module')
def profile():
    return search_exponential(ManeuverRequest(100.0)).profile


def test_continuous_input_surfaces_within_a_micrometre(profile):
    result = simulate_feedforward(profile)
    assert abs(result.final_error[0]) < 1e-6
    assert abs(result.final_error[1]) < 1e-8
    np.testing.assert_allclose(result.states, result.reference_states, atol=1e-6)
    assert result.max_abs_u <= profile.model.u_max
    assert result.times_s[-1] == pytest.approx(profile.duration_s)


def test_mean_hold_at_10_hz_surfaces_within_a_millimetre(profile):
    result = simulate_feedforward(profile, control_period_s=0.1)
    assert abs(result.final_error[0]) < 1e-3
    assert np.max(np.abs(result.states[0] - result.reference_states[0])) < 1e-3
    assert result.max_abs_u <= profile.model.u_max
    assert result.u.shape == result.times_s.shape
    assert result.states.shape == (3, result.times_s.size)


def test_naive_sample_hold_ends_clearly_off(profile):
    naive = simulate_feedforward(profile, control_period_s=0.1, hold='sample')
    mean = simulate_feedforward(profile, control_period_s=0.1)
    assert abs(naive.final_error[0]) > 0.05
    assert abs(naive.final_error[0]) > 1000.0 * abs(mean.final_error[0])


def test_vectorized_commands_equal_held_command(profile):
    times, reference, u = sampled_feedforward(profile, 0.5)
    expected = [held_command(profile, t, 0.5) for t in times[:-1]]
    np.testing.assert_allclose(u, expected, rtol=0.0, atol=1e-18)
    np.testing.assert_allclose(reference, profile.states(times))
    assert times[-1] >= profile.duration_s


def test_vectorized_zoh_equals_stepping():
    model = DepthModel()
    rng = np.random.default_rng(3)
    u = rng.uniform(-model.u_max, model.u_max, 300)
    start = np.array([50.0, -0.02, 1e-4])
    state, stepped = start, [start]
    for command in u:
        state = model.step_held(state, command, 0.7)
        stepped.append(state)
    np.testing.assert_allclose(zoh_response(model, 0.7, start, u), np.array(stepped).T,
                               rtol=1e-12, atol=1e-12)


def test_zoh_matches_integration_of_a_held_input():
    model = DepthModel()
    period = 2.0
    u = np.array([2e-5, -1e-5, 2.5e-5, 0.0, -2.5e-5])
    start = np.array([10.0, 0.01, -2e-4])
    times = period * np.arange(u.size + 1)
    integrated = [start]
    for k, command in enumerate(u):  # one integration per period: the input jumps
        segment = model.integrate(lambda t, c=command: c, integrated[-1], times[k:k + 2])
        integrated.append(segment[:, -1])
    np.testing.assert_allclose(zoh_response(model, period, start, u), np.array(integrated).T,
                               rtol=1e-9, atol=1e-11)


def test_other_plant_model_is_honoured(profile):
    mismatched = DepthModel(damping_per_s=0.006)
    result = simulate_feedforward(profile, mismatched, control_period_s=0.1)
    assert abs(result.final_error[0]) > 1e-2


def test_reach_time_interpolates_and_reports_never():
    times = np.array([0.0, 1.0, 2.0, 3.0])
    assert reach_time_s(times, [1.0, 0.3, 0.05, 0.0]) == pytest.approx(1.0 + 0.2 / 0.25)
    assert reach_time_s(times, [1.0, 0.05, 0.2, 0.0]) == pytest.approx(2.0 + 0.1 / 0.2)
    assert np.isnan(reach_time_s(times, [1.0, 0.5, 0.3, 0.2]))
    assert reach_time_s(times, [0.0, 0.0, 0.0, 0.0]) == 0.0


def test_decimated_keeps_the_end(profile):
    result = simulate_feedforward(profile, control_period_s=0.1).decimated(10)
    assert result.times_s[-1] >= profile.duration_s
    assert np.all(np.diff(result.times_s) <= 1.0 + 1e-9)
    assert result.reference_states.shape == result.states.shape


def test_bad_hold_and_period_are_refused(profile):
    with pytest.raises(ValueError, match='hold'):
        simulate_feedforward(profile, control_period_s=0.1, hold='first')
    with pytest.raises(ValueError, match='period'):
        simulate_feedforward(profile, control_period_s=0.0)
