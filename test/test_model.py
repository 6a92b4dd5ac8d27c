"""The depth model: exact zero-order-hold and ramp transitions against integration."""

import numpy as np
from numpy.testing import assert_allclose
import pytest
from subdive_ros.core.model import DepthModel, ramp_transition


@pytest.mark.parametrize('damping', [0.0, 0.005, 0.05])
def test_held_step_matches_integration(damping):
    model = DepthModel(damping_per_s=damping)
    start, u, period = np.array([100.0, -0.1, 2e-4]), -2e-5, 7.5
    exact = model.step_held(start, u, period)
    integrated = model.integrate(lambda t: u, start, [0.0, period])[:, -1]
    assert_allclose(exact, integrated, rtol=1e-10, atol=1e-12)


def test_zero_damping_held_step_is_the_triple_integrator():
    model = DepthModel(damping_per_s=0.0)
    t, u = 3.0, 1e-3
    expected = [u * t ** 3 / 6, u * t ** 2 / 2, u * t]
    assert_allclose(model.step_held([0.0, 0.0, 0.0], u, t), expected, rtol=1e-12)


def test_ramp_transition_matches_integration():
    model = DepthModel()
    start, u0, rate, duration = np.array([10.0, 0.2, -1e-3]), 1e-5, -2e-6, 12.0
    exact = ramp_transition(model, duration) @ np.concatenate((start, [u0, rate]))
    integrated = model.integrate(lambda t: u0 + rate * t, start, [0.0, duration])[:, -1]
    assert_allclose(exact, integrated, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize('damping, u_max', [(-0.1, 1e-5), (np.nan, 1e-5), (0.005, 0.0),
                                            (0.005, np.inf)])
def test_bad_parameters_are_refused(damping, u_max):
    with pytest.raises(ValueError):
        DepthModel(damping_per_s=damping, u_max=u_max)
