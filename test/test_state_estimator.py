"""The depth-only Kalman filter: convergence to state and bias, refusals, lockstep, steps."""

import numpy as np
import pytest

from subdive_ros.control.state_estimator import DepthKalmanFilter, FilterNoise, steady_state_gain
from subdive_ros.core.disturbances import WaterConditions, WaterPlant
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import held_command
from subdive_ros.core.search import ManeuverRequest, search_exponential

MODEL = DepthModel()
PERIOD_S = 0.1
BIAS = 2.5e-6


@pytest.fixture(scope='module')
def profile():
    return search_exponential(ManeuverRequest(100.0, 0.0, u_limit=0.7 * MODEL.u_max)).profile


def fly(profile, filt, plant, n_steps):
    """Fly the held feedforward; return the filter errors (n_steps, 4) vs the truth."""
    errors = []
    for k in range(n_steps):
        filt.update(plant.measure_depth_m())
        errors.append(filt.estimate - np.append(plant.state, BIAS))
        u = held_command(profile, k * PERIOD_S, PERIOD_S)
        plant.step(u)
        filt.predict(u)
    return np.array(errors)


def test_filter_converges_to_the_true_state_and_bias(profile):
    water = WaterConditions(gauge_noise_std_m=0.05, constant_disturbance_mps3=BIAS)
    plant = WaterPlant(water, MODEL, PERIOD_S, profile.states(0.0), rng=11)
    filt = DepthKalmanFilter(MODEL, PERIOD_S, profile.states(0.0))
    errors = fly(profile, filt, plant, 6000)
    settled = errors[3000:]
    assert np.max(np.abs(settled[:, 0])) < 0.03
    assert np.max(np.abs(settled[:, 1])) < 2e-3
    assert np.max(np.abs(settled[:, 3])) < 0.6 * BIAS
    assert abs(np.mean(settled[:, 3])) < 0.1 * BIAS
    std = np.sqrt(np.diag(filt.covariance))
    assert np.std(settled[:, 0]) < 2.0 * std[0]


def test_a_missing_or_hostile_reading_is_refused_and_only_predicted():
    filt = DepthKalmanFilter(MODEL, PERIOD_S, (100.0, 0.0, 0.0))
    for _ in range(100):
        filt.predict(0.0)
        assert filt.update(100.0)
    before = filt.covariance[0, 0]
    for reading in (np.nan, np.inf, -np.inf, 1e9, -1e9):
        filt.predict(0.0)
        assert not filt.update(reading)
    assert filt.steps_since_reading == 5
    assert filt.covariance[0, 0] > before
    assert filt.estimate[0] == pytest.approx(100.0, abs=1e-6)
    assert filt.update(100.0) and filt.steps_since_reading == 0


def test_lockstep_runs_equal_single_filters():
    starts = np.array([[100.0, 0.01, 0.0], [500.0, -0.02, 1e-4]]).T
    batch = DepthKalmanFilter(MODEL, PERIOD_S, starts)
    singles = [DepthKalmanFilter(MODEL, PERIOD_S, starts[:, i]) for i in range(2)]
    rng = np.random.default_rng(2)
    for _ in range(50):
        readings, u = starts[0] + rng.normal(0, 0.05, 2), rng.normal(0, 1e-5, 2)
        batch.update(readings)
        batch.predict(u)
        for i, single in enumerate(singles):
            single.update(readings[i])
            single.predict(u[i])
    # The batch multiplies (4, 4) by (4, n) where a single filter multiplies by (4,): the
    # sums run in another order (another SIMD kernel on another CPU), and the bias, a
    # difference of larger terms, differed by 6e-12 relative on one machine. A filter
    # that mixed up its runs would be off by orders of magnitude more.
    for i, single in enumerate(singles):
        np.testing.assert_allclose(batch.estimate[:, i], single.estimate, rtol=1e-9)
    np.testing.assert_allclose(batch.covariance, singles[0].covariance, rtol=1e-9)


def test_irregular_steps_are_exact_for_the_mean():
    whole = DepthKalmanFilter(MODEL, PERIOD_S, (100.0, 0.1, 1e-4))
    halves = DepthKalmanFilter(MODEL, PERIOD_S, (100.0, 0.1, 1e-4))
    whole.predict(1e-5)
    halves.predict(1e-5, 0.05)
    halves.predict(1e-5, 0.05)
    np.testing.assert_allclose(halves.estimate, whole.estimate, rtol=1e-12)
    with pytest.raises(ValueError):
        whole.predict(1e-5, -0.1)
    with pytest.raises(ValueError):
        whole.predict(np.nan)


def test_steady_state_gain_is_the_limit_of_the_recursion():
    filt = DepthKalmanFilter(MODEL, PERIOD_S, (0.0, 0.0, 0.0))
    for _ in range(30000):
        filt.predict(0.0)
        filt.update(0.0)
    filt.predict(0.0)
    predicted = filt.covariance
    gain = predicted[:, 0] / (predicted[0, 0] + FilterNoise().gauge_noise_std_m ** 2)
    np.testing.assert_allclose(gain, steady_state_gain(MODEL, PERIOD_S), rtol=1e-3)
