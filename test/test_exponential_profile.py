"""The exponential profile: boundary conditions, the paper's closed forms, exact extremes."""

from hypothesis import given, settings, strategies as st
import numpy as np
from numpy.testing import assert_allclose
from paper_closed_forms import paper_coefficient
import pytest
from scipy.integrate import quad
from subdive_ros.core.exponential_profile import ExponentialProfile
from subdive_ros.core.model import DepthModel


@pytest.mark.parametrize('lam', [0.45, 1.0, -0.7, 2.5])
@pytest.mark.parametrize('m', [1, 4, 6])
def test_coefficients_match_the_paper_closed_forms(lam, m):
    """
    Eqs. (9), (12), (14) hold as printed.

    Below k t_f ~ 0.4 the closed forms themselves lose digits (Den is a sum of terms
    ~1e4 e^{16 k t_f} that cancel to e^{10 k t_f} (e^{k t_f} - 1)^12), so compare above.
    """
    profile = ExponentialProfile(575.0, lam / 575.0, 100.0)
    assert_allclose(profile.paper_coefficients()[m - 1], paper_coefficient(m, lam, 100.0),
                    rtol=1e-6)


@pytest.mark.parametrize('lam', [0.45, 1.0, -0.7])
def test_misprinted_closed_forms_differ_by_the_documented_factors(lam):
    """Eqs. (10), (11), (15) as printed are off by a factor 1/3, -3 and -1 (README)."""
    coefficients = ExponentialProfile(575.0, lam / 575.0, 100.0).paper_coefficients()
    assert_allclose(coefficients[1], 3.0 * paper_coefficient(2, lam, 100.0), rtol=1e-6)
    assert_allclose(coefficients[2], -paper_coefficient(3, lam, 100.0) / 3.0, rtol=1e-6)
    assert_allclose(coefficients[6], -paper_coefficient(7, lam, 100.0), rtol=1e-6)
    assert not np.isclose(coefficients[4], paper_coefficient(5, lam, 100.0), rtol=1e-3)


def test_coefficients_reproduce_the_profile_in_the_time_basis():
    profile = ExponentialProfile(600.0, 7e-4, 100.0)
    c, k = profile.paper_coefficients(), profile.k_per_s
    times = np.linspace(0.0, 600.0, 13)
    rates = k * np.arange(1, 8)
    depth = np.exp(np.outer(times, rates)) @ c
    u = np.exp(np.outer(times, rates)) @ (c * (rates ** 3 + 0.005 * rates ** 2))
    assert_allclose(profile.states(times)[0], depth, atol=1e-6)
    assert_allclose(profile.u(times), u, atol=1e-12)


@pytest.mark.parametrize('start_u', [None, 1.5e-5])
def test_boundary_conditions_hold(start_u):
    model = DepthModel()
    profile = ExponentialProfile(700.0, 5e-4, 300.0, 0.05, -2e-4, 40.0, start_u, model)
    start, end = profile.states([0.0, 700.0]).T
    assert_allclose(start, [300.0, 0.05, -2e-4], rtol=1e-9)
    assert_allclose(end, [40.0, 0.0, 0.0], atol=1e-9)
    assert abs(profile.jerk(700.0)) < 1e-15 and abs(profile.u(700.0)) < 1e-15
    if start_u is not None:
        assert profile.n_terms == 8
        assert_allclose(profile.u(0.0), start_u, rtol=1e-9)


def test_states_are_consistent_with_the_model_by_integration():
    """Feeding u_ref to an independent integrator reproduces the reference."""
    profile = ExponentialProfile(575.0, 7.5e-4, 100.0)
    times = np.linspace(0.0, 575.0, 50)
    simulated = DepthModel().integrate(lambda t: float(profile.u(t)), [100.0, 0.0, 0.0], times)
    assert_allclose(simulated, profile.states(times), atol=1e-7)


@pytest.mark.parametrize('lam', [1e-9, -1e-6, 1e-3])
def test_small_shapes_approach_the_polynomial_limit_smoothly(lam):
    """Near k t_f = 0 the basis in t collapses; this basis does not."""
    limit = ExponentialProfile(500.0, 0.0, 100.0)
    near = ExponentialProfile(500.0, lam / 500.0, 100.0)
    times = np.linspace(0.0, 500.0, 11)
    difference = np.max(np.abs(near.u(times) - limit.u(times)))
    assert difference <= 3e-4 * abs(lam)  # first order in lambda, no round-off blow-up


@settings(max_examples=40, deadline=None)
@given(t_f=st.floats(50.0, 3000.0), lam=st.floats(-5.0, 5.0),
       depth=st.floats(1.0, 2000.0), velocity=st.floats(-0.5, 0.5))
def test_exact_extremes_bound_a_fine_grid(t_f, lam, depth, velocity):
    profile = ExponentialProfile(t_f, lam / t_f, depth, velocity)
    times = np.linspace(0.0, t_f, 20001)
    sampled_u, sampled_depth = np.abs(profile.u(times)), profile.states(times)[0]
    assert sampled_u.max() <= profile.max_abs_u * (1 + 1e-9)
    assert sampled_u.max() >= profile.max_abs_u * (1 - 1e-4)
    assert sampled_depth.min() >= profile.min_depth_m - 1e-9 * depth


def test_u_integral_matches_quadrature():
    profile = ExponentialProfile(575.0, 7.5e-4, 100.0)
    for t0, t1 in [(0.0, 0.1), (100.0, 100.1), (570.0, 580.0), (-5.0, 3.0)]:
        quadrature, _ = quad(lambda t: float(profile.u(t)), t0, t1, points=[0.0, 575.0],
                             epsabs=1e-16, epsrel=1e-12)
        assert_allclose(profile.u_integral(t0, t1), quadrature, rtol=1e-9, atol=1e-16)


def test_round_trip_through_fields_and_tamper_detection():
    model = DepthModel()
    profile = ExponentialProfile(575.0, 7.5e-4, 100.0)
    fields = profile.to_fields()
    again = ExponentialProfile.from_fields(fields, model)
    assert_allclose(again.u(np.linspace(0, 575, 7)), profile.u(np.linspace(0, 575, 7)))
    with pytest.raises(ValueError, match='disagree'):
        ExponentialProfile.from_fields({**fields, 'C3': fields['C3'] * 1.01}, model)
    with pytest.raises(ValueError, match='lacks'):
        ExponentialProfile.from_fields({k: v for k, v in fields.items() if k != 'k'}, model)
    with pytest.raises(ValueError, match='damping'):
        ExponentialProfile.from_fields(fields, DepthModel(damping_per_s=0.006))


@pytest.mark.parametrize('bad', [{'t_f_s': 0.0}, {'t_f_s': -1.0}, {'k_per_s': np.nan},
                                 {'start_depth_m': np.inf}, {'start_u': np.nan}])
def test_undefined_profiles_are_refused(bad):
    arguments = {'t_f_s': 500.0, 'k_per_s': 1e-3, 'start_depth_m': 100.0, **bad}
    with pytest.raises(ValueError):
        ExponentialProfile(**arguments)
