"""The linear state-feedback baseline: pole placement, peak command, saturation, timing."""

import numpy as np
import pytest

from subdive_ros.core.model import DepthModel
from subdive_ros.studies.linear_baseline import (analytic_reach_time_s, default_omega_per_s,
                                                 LinearBaseline, reach_time_from_depth_s,
                                                 triple_pole_gains, unsaturated_peak,
                                                 unsaturated_u)
from subdive_ros.studies.simulation import simulate_linear_baseline

MODEL = DepthModel()
OMEGA = default_omega_per_s(MODEL, 100.0)


def test_gains_place_a_triple_pole():
    baseline = LinearBaseline(OMEGA, MODEL)
    closed_loop = baseline.closed_loop_matrix
    np.testing.assert_allclose(np.poly(closed_loop), [1.0, 3 * OMEGA, 3 * OMEGA ** 2, OMEGA ** 3],
                               rtol=1e-12)
    np.testing.assert_allclose(np.linalg.eigvals(closed_loop).real, -OMEGA, rtol=1e-4)
    assert np.max(np.abs(np.linalg.eigvals(closed_loop).imag)) < 1e-4 * OMEGA
    np.testing.assert_allclose(triple_pole_gains(0.01, 0.005), [1e-6, 3e-4, 0.025])


def test_default_omega_peaks_exactly_at_u_max_at_the_start():
    time_s, peak = unsaturated_peak(MODEL, OMEGA, 100.0)
    assert time_s == 0.0
    assert peak == pytest.approx(MODEL.u_max, rel=1e-12)
    times = np.linspace(0.0, 5000.0, 50001)
    u = unsaturated_u(MODEL, OMEGA, 100.0, times)
    first_sign_change = np.flatnonzero(np.diff(np.sign(u)))[0]
    assert np.all(np.diff(np.abs(u[:first_sign_change + 1])) < 0.0)
    assert np.max(np.abs(u[first_sign_change + 1:])) < 0.2 * MODEL.u_max


def test_closed_form_command_matches_the_feedback():
    result = simulate_linear_baseline(LinearBaseline(OMEGA, MODEL, saturate=False),
                                      duration_s=2000.0)
    np.testing.assert_allclose(result.u, unsaturated_u(MODEL, OMEGA, 100.0, result.times_s),
                               rtol=0.0, atol=1e-12)


def test_critically_damped_baseline_never_broaches():
    result = simulate_linear_baseline(LinearBaseline(OMEGA, MODEL), duration_s=3000.0)
    assert np.min(result.states[0]) > -1e-9
    assert result.max_abs_u <= MODEL.u_max * (1.0 + 1e-12)


def test_reach_time_matches_the_closed_form():
    baseline = LinearBaseline(OMEGA, MODEL, saturate=False)
    expected = analytic_reach_time_s(OMEGA, 100.0, 0.1)
    assert reach_time_from_depth_s(baseline) == pytest.approx(expected, abs=0.05)
    assert 1700.0 < expected < 1850.0


def test_saturation_limits_every_sample_and_fast_unsaturated_exceeds():
    fast = 2.0 * OMEGA
    saturated = simulate_linear_baseline(LinearBaseline(fast, MODEL), duration_s=2000.0,
                                         control_period_s=1.0)
    unsaturated = simulate_linear_baseline(LinearBaseline(fast, MODEL, saturate=False),
                                           duration_s=2000.0, control_period_s=1.0)
    assert np.all(np.abs(saturated.u) <= MODEL.u_max)
    assert np.any(np.abs(saturated.u) == MODEL.u_max)
    assert unsaturated.max_abs_u == pytest.approx(8.0 * MODEL.u_max, rel=1e-9)
    assert np.isfinite(saturated.surfacing_time_s)
    assert saturated.surfacing_time_s > unsaturated.surfacing_time_s


def test_command_is_vectorized_and_targets_a_depth():
    baseline = LinearBaseline(OMEGA, MODEL, saturate=False)
    states = np.array([[30.0, 20.0], [0.0, 0.1], [0.0, 0.0]])
    u = baseline.command(states, target_depth_m=20.0)
    assert u.shape == (2,)
    assert u[0] == pytest.approx(-OMEGA ** 3 * 10.0)
    assert baseline.command(states[:, 0], 20.0) == pytest.approx(u[0])


def test_bad_pole_is_refused():
    with pytest.raises(ValueError, match='omega'):
        LinearBaseline(-1.0)
