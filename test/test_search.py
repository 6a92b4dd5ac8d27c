"""The direct search: the true optimum of the family, exactly admissible, from any start."""

from hypothesis import example, given, settings, strategies as st
import numpy as np
from numpy.testing import assert_allclose
import pytest
from subdive_ros.core.exponential_profile import ExponentialProfile
from subdive_ros.core.model import DepthModel
from subdive_ros.core.search import (ManeuverRequest, NoAdmissibleProfile, paper_grid_search,
                                     search_exponential)

MODEL = DepthModel()


def brute_force_t_f(depth_m, lambdas):
    """Return the smallest exactly admissible t_f over a grid of shapes (bisection each)."""
    best = np.inf
    for lam in lambdas:
        lo, hi = 100.0, 5000.0
        for _ in range(32):  # 4900 s / 2^32: about 1e-6 s, far inside the tolerances
            mid = 0.5 * (lo + hi)
            if ExponentialProfile(mid, lam / mid, depth_m).max_abs_u <= MODEL.u_max:
                hi = mid
            else:
                lo = mid
        best = min(best, hi)
    return best


@pytest.mark.parametrize('depth_m', [100.0, 700.0])
def test_search_finds_the_true_optimum_of_the_family(depth_m):
    result = search_exponential(ManeuverRequest(depth_m))
    reference = brute_force_t_f(depth_m, np.linspace(0.2, 0.7, 251))
    assert result.t_f_s <= reference * (1 + 1e-6)
    assert result.t_f_s >= reference * (1 - 1e-3)


def test_search_beats_the_paper_at_100_m_and_is_exactly_admissible():
    result = search_exponential(ManeuverRequest(100.0))
    assert result.t_f_s < 580.0
    assert result.profile.max_abs_u <= MODEL.u_max
    assert result.profile.max_abs_u >= MODEL.u_max * (1 - 1e-6)  # the limit is used fully
    times = np.linspace(0.0, result.t_f_s, 100001)
    assert np.max(np.abs(result.profile.u(times))) <= MODEL.u_max


def test_search_is_at_least_as_good_as_the_papers_two_loop_grid():
    search = search_exponential(ManeuverRequest(100.0))
    t_f, k = paper_grid_search(100.0, t_f_step_s=5.0, k_step_per_s=5e-5, t_f_start_s=540.0,
                               k_range_per_s=(5e-4, 1.2e-3))
    assert search.t_f_s <= t_f
    assert t_f < search.t_f_s * 1.03
    assert ExponentialProfile(t_f, k, 100.0).max_abs_u <= MODEL.u_max * 1.01


def clearance_m(velocity_mps):
    """
    Return a start depth [m] from which the search must find a plan, moving at ``velocity``.

    A stop from ``v`` with ``|u| <= u_max`` travels about ``|v|^1.5 / sqrt(u_max)`` (the jerk
    ramps the acceleration up and down again): 33 m from 0.3 m/s. Twice that, plus a
    metre, leaves the family room to stop and come back; closer to the surface a start
    may have no plan at all (rising fast, the vehicle must broach).
    """
    return 2.0 * abs(velocity_mps) ** 1.5 / MODEL.u_max ** 0.5 + 1.0


@settings(max_examples=25, deadline=None)
@given(start=st.floats(5.0, 1500.0), target=st.floats(0.0, 1500.0),
       velocity=st.floats(-0.3, 0.3), acceleration=st.floats(-2e-4, 2e-4))
@example(start=100.0, target=0.0, velocity=0.0, acceleration=0.0)
@example(start=clearance_m(-0.3), target=0.0, velocity=-0.3, acceleration=-2e-4)
def test_any_start_and_target_is_admissible_and_never_broaches(start, target, velocity,
                                                               acceleration):
    request = ManeuverRequest(start, target, velocity, acceleration)
    if start >= clearance_m(velocity):
        profile = search_exponential(request).profile  # a refusal here fails the test
    else:
        try:
            profile = search_exponential(request).profile
        except NoAdmissibleProfile:
            return  # near the surface and moving fast: there may be no plan, said so
    assert profile.max_abs_u <= MODEL.u_max
    assert profile.min_depth_m >= -1e-9
    start_state, end_state = profile.states([0.0, profile.t_f_s]).T
    assert_allclose(start_state, [start, velocity, acceleration], rtol=1e-9, atol=1e-12)
    assert_allclose(end_state, [target, 0.0, 0.0], atol=1e-8)


def test_prescribed_start_command_is_kept():
    request = ManeuverRequest(300.0, 100.0, -0.05, 1e-4, start_u=-1e-5)
    profile = search_exponential(request).profile
    assert profile.n_terms == 8
    assert_allclose(profile.u(0.0), -1e-5, rtol=1e-9)
    assert profile.max_abs_u <= MODEL.u_max


def test_margin_for_feedback_is_respected():
    request = ManeuverRequest(100.0, u_limit=0.8 * MODEL.u_max)
    result = search_exponential(request)
    assert result.profile.max_abs_u <= 0.8 * MODEL.u_max
    assert result.t_f_s > search_exponential(ManeuverRequest(100.0)).t_f_s


def test_a_start_that_must_broach_is_refused():
    with pytest.raises(NoAdmissibleProfile):
        search_exponential(ManeuverRequest(2.0, start_velocity_mps=-1.0))


@pytest.mark.parametrize('bad', [{'start_depth_m': np.nan}, {'target_depth_m': np.inf},
                                 {'start_velocity_mps': np.nan},
                                 {'u_limit': 2 * MODEL.u_max}, {'start_u': 1.0}])
def test_bad_requests_are_refused(bad):
    with pytest.raises(ValueError):
        ManeuverRequest(**{'start_depth_m': 100.0, **bad})
