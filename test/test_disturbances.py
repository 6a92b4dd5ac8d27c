"""The water model: ideal by default, disturbances as documented, exact ZOH, seeded."""

import numpy as np
import pytest

from subdive_ros.core.disturbances import WaterConditions, WaterPlant
from subdive_ros.core.model import DepthModel

MODEL = DepthModel()
START = (100.0, -0.02, 1e-4)


def test_default_water_is_the_ideal_plant():
    plant = WaterPlant(WaterConditions(), MODEL, 0.1, START, rng=1)
    expected = np.array(START)
    for u in (1e-5, -2e-5, 0.0):
        expected = MODEL.step_held(expected, u, 0.1)
        np.testing.assert_array_equal(plant.step(u), expected)
    assert plant.measure_depth_m() == expected[0]
    assert plant.time_s == pytest.approx(0.3)


def test_constant_disturbance_adds_to_the_command():
    plant = WaterPlant(WaterConditions(constant_disturbance_mps3=2.5e-6), MODEL, 0.1, START)
    np.testing.assert_allclose(plant.step(1e-5), MODEL.step_held(START, 1.25e-5, 0.1),
                               rtol=1e-14)


def test_mismatch_uses_the_plants_own_damping():
    water = WaterConditions(plant_damping_per_s=0.006)
    assert water.plant_model(MODEL).damping_per_s == 0.006
    plant = WaterPlant(water, MODEL, 0.5, START)
    np.testing.assert_allclose(plant.step(1e-5),
                               DepthModel(0.006).step_held(START, 1e-5, 0.5), rtol=1e-14)


def test_gauss_markov_has_the_documented_std_and_correlation():
    water = WaterConditions(slow_disturbance_std_mps3=1e-6, slow_disturbance_time_constant_s=2.0)
    plant = WaterPlant(water, MODEL, 0.1, START, rng=3)
    d = np.empty(100_000)
    for k in range(d.size):
        d[k] = plant.disturbance_mps3
        plant.step(0.0)
    assert np.std(d) == pytest.approx(1e-6, rel=0.05)
    lag = np.corrcoef(d[:-1], d[1:])[0, 1]
    assert lag == pytest.approx(np.exp(-0.1 / 2.0), abs=0.005)


def test_gauge_noise_std_and_seeded_reproducibility():
    water = WaterConditions(gauge_noise_std_m=0.05)
    plant = WaterPlant(water, MODEL, 0.1, START, rng=5)
    noise = np.array([plant.measure_depth_m() - START[0] for _ in range(50_000)])
    assert np.std(noise) == pytest.approx(0.05, rel=0.02)
    assert WaterPlant(WaterConditions(), MODEL, 0.1, START).measure_depth_m() == START[0]
    first, second = (WaterPlant(WaterConditions(0.05, 1e-6, 1e-6), MODEL, 0.1, START, rng=9)
                     for _ in range(2))
    for _ in range(10):
        assert first.measure_depth_m() == second.measure_depth_m()
        np.testing.assert_array_equal(first.step(1e-6), second.step(1e-6))


@pytest.mark.parametrize('field, value', [('gauge_noise_std_m', -1.0),
                                          ('slow_disturbance_std_mps3', np.nan),
                                          ('constant_disturbance_mps3', np.inf),
                                          ('slow_disturbance_time_constant_s', 0.0)])
def test_bad_water_is_refused(field, value):
    with pytest.raises(ValueError):
        WaterConditions(**{field: value})


def test_holding_over_any_duration_is_exact_and_one_period_is_a_step():
    water = WaterConditions(constant_disturbance_mps3=1e-6)
    stepped = WaterPlant(water, DepthModel(), 0.1, (50.0, -0.2, 1e-4), rng=1)
    held = WaterPlant(water, DepthModel(), 0.1, (50.0, -0.2, 1e-4), rng=1)
    split = WaterPlant(water, DepthModel(), 0.1, (50.0, -0.2, 1e-4), rng=1)
    np.testing.assert_allclose(held.hold(2e-5, 0.1), stepped.step(2e-5), rtol=1e-13)
    split.hold(2e-5, 0.0374)
    np.testing.assert_allclose(split.hold(2e-5, 0.0626), stepped.state, rtol=1e-12)
    expected = DepthModel().step_held((50.0, -0.2, 1e-4), 2e-5 + 1e-6, 0.1)
    np.testing.assert_allclose(stepped.state, expected, rtol=1e-13)
    assert split.time_s == pytest.approx(0.1, abs=1e-15)


def test_a_command_changed_since_a_while_ago_is_exactly_as_if_switched_then():
    water = WaterConditions(constant_disturbance_mps3=1e-6)
    late = WaterPlant(water, DepthModel(), 0.1, (50.0, -0.2, 1e-4), rng=1)
    switched = WaterPlant(water, DepthModel(), 0.1, (50.0, -0.2, 1e-4), rng=1)
    late.hold(2e-5, 0.08)  # learnt of -1e-5 only now, sent 0.03 s ago
    after = late.change_command_since(-1e-5 - 2e-5, 0.03)
    switched.hold(2e-5, 0.05)
    np.testing.assert_allclose(after, switched.hold(-1e-5, 0.03), rtol=1e-12, atol=1e-18)
    assert abs(after[2] - DepthModel().step_held((50.0, -0.2, 1e-4), 2e-5 + 1e-6, 0.08)[2]
               ) > 1e-7  # the change counts
