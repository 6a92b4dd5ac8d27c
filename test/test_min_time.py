"""Checks of the time-optimal bound and the min-time planner against independent integration."""

from hypothesis import assume, given, settings, strategies
import numpy as np
import pytest
from scipy.integrate import quad
from subdive_ros.core.min_time import (BangBangBound, FAMILY_CODE, plan_min_time,
                                       RateLimitedProfile, time_optimal_bound)
from subdive_ros.core.model import DepthModel, ramp_transition
from subdive_ros.core.plan import family_code, Plan, plan_from_fields
from subdive_ros.core.ramps import transitions
from subdive_ros.core.search import ManeuverRequest, NoAdmissibleProfile, search_exponential

MODEL = DepthModel()
RATE = 2.5e-6


def integrate_pieces(model, u_of_t, start_state, knots_s):
    """Integrate ``u_of_t`` knot to knot with ``model.integrate``; return the end state."""
    state = np.asarray(start_state, dtype=float)
    for t0, t1 in zip(knots_s[:-1], knots_s[1:]):
        if t1 > t0:
            state = model.integrate(u_of_t, state, np.array([t0, t1]))[:, -1]
    return state


def bound_end_state(request, bound):
    """Fly the bang-bang command of ``bound`` with the adaptive integrator."""
    edges = (0.0,) + bound.switch_times_s + (bound.total_time_s,)
    state = np.array([request.start_depth_m, request.start_velocity_mps,
                      request.start_acceleration_mps2])
    for level, t0, t1 in zip(bound.u_levels, edges[:-1], edges[1:]):
        if t1 > t0:
            state = request.model.integrate(lambda t, u=level: u, state,
                                            np.array([t0, t1]))[:, -1]
    return state


def assert_at_rest(state, target_m, depth_tol_m=1e-6):
    """Check a state is the target at rest."""
    assert abs(state[0] - target_m) < depth_tol_m
    assert abs(state[1]) < 1e-9
    assert abs(state[2]) < 1e-11


def request_at(depth_m, **kwargs):
    """Return a surfacing request from rest at ``depth_m`` (or as ``kwargs`` say)."""
    return ManeuverRequest(start_depth_m=depth_m, **kwargs)


MOVING_STARTS = [{'start_velocity_mps': 0.1, 'start_acceleration_mps2': 0.0},
                 {'start_velocity_mps': -0.1, 'start_acceleration_mps2': 0.0},
                 {'start_velocity_mps': 0.1, 'start_acceleration_mps2': -1e-3},
                 {'start_velocity_mps': -0.1, 'start_acceleration_mps2': 2e-3}]


@pytest.mark.parametrize('damping', [0.005, 1e-4, 0.0])
def test_closed_form_transitions_equal_the_matrix_exponential(damping):
    model = DepthModel(damping_per_s=damping)
    durations = np.array([0.0, 0.01, 0.7, 13.0, 300.0, 900.0])
    closed = transitions(damping, durations)
    for duration, matrix in zip(durations, closed):
        reference = ramp_transition(model, duration)
        assert np.allclose(matrix, reference, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('kwargs', [{'start_depth_m': 100.0},
                                    {'start_depth_m': 1000.0},
                                    {'start_depth_m': 50.0, 'target_depth_m': 300.0},
                                    {'start_depth_m': 200.0, 'target_depth_m': 20.0,
                                     'start_velocity_mps': -0.1,
                                     'start_acceleration_mps2': 1e-3}])
def test_bound_lands_on_target_when_flown_by_an_independent_integrator(kwargs):
    request = ManeuverRequest(**kwargs)
    bound = time_optimal_bound(request)
    assert isinstance(bound, BangBangBound)
    assert all(d >= 0.0 for d in bound.segment_durations_s)
    assert bound.u_levels[0] == -bound.u_levels[1] == bound.u_levels[2]
    assert abs(bound.u_levels[0]) == request.limit
    assert_at_rest(bound_end_state(request, bound), request.target_depth_m, 1e-6)


def test_bound_signs_follow_the_move():
    assert time_optimal_bound(request_at(100.0)).u_levels[0] < 0.0
    assert time_optimal_bound(request_at(100.0, target_depth_m=400.0)).u_levels[0] > 0.0


@pytest.mark.parametrize('depth_m', [100.0, 500.0])
def test_no_admissible_exponential_profile_beats_the_bound(depth_m):
    request = request_at(depth_m)
    bound = time_optimal_bound(request).total_time_s
    exponential = search_exponential(request).profile
    assert request.admissible(exponential)
    assert exponential.duration_s > bound
    if depth_m == 100.0:
        assert 580.0 > bound


def test_a_lower_limit_lengthens_the_bound():
    fast = time_optimal_bound(request_at(100.0))
    slow = time_optimal_bound(request_at(100.0, u_limit=1e-5))
    assert slow.u_levels[0] == -1e-5
    assert slow.total_time_s > fast.total_time_s * 1.3


def test_bound_refuses_a_null_move():
    with pytest.raises(NoAdmissibleProfile):
        time_optimal_bound(request_at(40.0, target_depth_m=40.0))


def check_command(profile, limit, rate):
    """Check the command's limits on a fine grid and at its ends."""
    times = np.linspace(0.0, profile.duration_s, 20001)
    u = profile.u(times)
    assert np.max(np.abs(u)) <= limit * (1 + 1e-12)
    assert profile.max_abs_u == pytest.approx(np.max(np.abs(u)), rel=1e-3)
    assert np.max(np.abs(np.diff(u) / np.diff(times))) <= rate * (1 + 1e-6)
    assert profile.u(0.0) == 0.0 and profile.u(profile.duration_s) == 0.0
    assert profile.u(-1.0) == 0.0 and profile.u(profile.duration_s + 1.0) == 0.0


@pytest.mark.parametrize('depth_m, ratio', [(100.0, 1.02), (1000.0, 1.01)])
def test_min_time_is_near_the_bound_and_lands_by_independent_integration(depth_m, ratio):
    request = request_at(depth_m)
    profile = plan_min_time(request)
    bound = time_optimal_bound(request).total_time_s
    assert bound < profile.duration_s <= ratio * bound
    check_command(profile, request.limit, RATE)
    end = integrate_pieces(MODEL, profile.u, [depth_m, 0.0, 0.0], profile.knot_times_s)
    assert_at_rest(end, 0.0, 1e-6)
    assert profile.min_depth_m >= -1e-9
    assert profile.family == 'min-time' and profile.model == MODEL


@pytest.mark.parametrize('start', MOVING_STARTS)
def test_moving_starts_end_at_rest_on_the_target(start):
    request = request_at(300.0, target_depth_m=100.0, **start)
    profile = plan_min_time(request)
    check_command(profile, request.limit, RATE)
    assert profile.duration_s >= time_optimal_bound(request).total_time_s
    first = profile.states(np.array([-5.0, 0.0]))
    expected = [300.0, start['start_velocity_mps'], start['start_acceleration_mps2']]
    assert np.allclose(first[:, 0], expected) and np.allclose(first[:, 1], expected)
    end = integrate_pieces(MODEL, profile.u, expected, profile.knot_times_s)
    assert_at_rest(end, 100.0, 1e-6)
    assert_at_rest(profile.states(profile.duration_s + 10.0), 100.0, 1e-12)


def test_states_agree_with_independent_integration_along_the_way():
    request = request_at(250.0, start_velocity_mps=0.1, start_acceleration_mps2=-1e-3)
    profile = plan_min_time(request)
    times = np.linspace(0.0, profile.duration_s, 7)
    flown = MODEL.integrate(profile.u, [250.0, 0.1, -1e-3], times)
    assert np.allclose(profile.states(times), flown, rtol=0.0,
                       atol=1e-6 * np.array([[1.0], [1e-2], [1e-4]]))


def test_a_dive_goes_down_and_stops():
    request = request_at(20.0, target_depth_m=600.0)
    profile = plan_min_time(request)
    assert profile.u(5.0) > 0.0
    assert profile.min_depth_m == pytest.approx(20.0, abs=1e-9)
    end = integrate_pieces(MODEL, profile.u, [20.0, 0.0, 0.0], profile.knot_times_s)
    assert_at_rest(end, 600.0, 1e-6)


def test_short_moves_peak_below_the_limit():
    profile = plan_min_time(request_at(0.005))
    assert 0.5 * MODEL.u_max < profile.max_abs_u < 0.7 * MODEL.u_max
    assert profile.knot_u.size == 5
    check_command(profile, MODEL.u_max, RATE)
    end = integrate_pieces(MODEL, profile.u, [0.005, 0.0, 0.0], profile.knot_times_s)
    assert_at_rest(end, 0.0, 1e-9)


def test_the_depth_floor_is_respected():
    rising = {'start_depth_m': 5.0, 'target_depth_m': 0.0, 'start_velocity_mps': -0.3}
    with pytest.raises(NoAdmissibleProfile, match='depth floor'):
        plan_min_time(ManeuverRequest(**rising))
    free = plan_min_time(ManeuverRequest(depth_floor_m=None, **rising))
    sampled = free.states(np.linspace(0.0, free.duration_s, 20001))[0]
    assert free.min_depth_m < -1.0
    assert free.min_depth_m <= np.min(sampled) + 1e-12
    assert free.min_depth_m == pytest.approx(np.min(sampled), abs=1e-4)
    deeper_floor = ManeuverRequest(start_depth_m=35.0, target_depth_m=30.0,
                                   start_velocity_mps=-0.1, depth_floor_m=29.0)
    with pytest.raises(NoAdmissibleProfile):
        plan_min_time(deeper_floor)


@pytest.mark.parametrize('start_u', [MODEL.u_max, -MODEL.u_max, 1.54e-8, -7e-6])
@pytest.mark.parametrize('target_m', [150.0, 400.0, 233.932])
def test_a_start_command_is_kept_and_the_plan_lands_by_independent_integration(
        start_u, target_m):
    start = [233.932, -0.5598, -2.1177e-3]
    request = ManeuverRequest(start[0], target_m, start[1], start[2], start_u)
    profile = plan_min_time(request)
    assert profile.u(0.0) == start_u and profile.knot_u[0] == start_u
    times = np.linspace(0.0, profile.duration_s, 20001)
    u = profile.u(times)
    assert np.max(np.abs(u)) <= MODEL.u_max
    assert np.max(np.abs(np.diff(u) / np.diff(times))) <= RATE * (1 + 1e-6)
    end = integrate_pieces(MODEL, profile.u, start, profile.knot_times_s)
    assert_at_rest(end, target_m, 1e-6)
    assert profile.min_depth_m >= 0.0
    rebuilt = plan_from_fields(Plan(profile, 'min-time', MODEL.u_max).to_fields(), MODEL)
    assert rebuilt.trajectory.u(0.0) == start_u


def test_a_start_command_beyond_the_limit_is_refused():
    with pytest.raises(ValueError, match='beyond the limit'):
        plan_min_time(request_at(100.0, start_u=1.01 * MODEL.u_max))
    with pytest.raises(ValueError, match='beyond the limit'):
        plan_min_time(request_at(100.0, start_u=0.9 * MODEL.u_max, u_limit=0.8 * MODEL.u_max))


def test_at_rest_on_the_target_with_a_command_in_force_it_still_plans_the_ramp_down():
    request = ManeuverRequest(150.0, 150.0, 0.0, 0.0, MODEL.u_max)
    profile = plan_min_time(request)
    end = integrate_pieces(MODEL, profile.u, [150.0, 0.0, 0.0], profile.knot_times_s)
    assert_at_rest(end, 150.0, 1e-6)
    with pytest.raises(NoAdmissibleProfile, match='already at rest'):
        plan_min_time(ManeuverRequest(150.0, 150.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize('kwargs', [{'start_depth_m': 100.0},
                                    {'start_depth_m': 5.0, 'start_velocity_mps': -0.05},
                                    {'start_depth_m': 40.0, 'target_depth_m': 2.0,
                                     'start_velocity_mps': -0.2, 'start_u': -MODEL.u_max}])
def test_the_floor_certificate_agrees_with_the_exact_minimum(kwargs):
    profile = plan_min_time(ManeuverRequest(depth_floor_m=None, **kwargs))
    lowest = profile.min_depth_m
    for floor in (lowest - 1.0, lowest - 1e-6, lowest + 1e-6, lowest + 1.0):
        assert profile.never_above(floor, 0.0) == (lowest >= floor)


def test_u_integral_matches_quadrature():
    profile = plan_min_time(request_at(150.0, start_velocity_mps=0.05))
    for t0, t1 in [(0.0, profile.duration_s), (3.0, 17.5), (-10.0, 40.0),
                   (100.0, profile.duration_s + 50.0), (60.0, 20.0)]:
        expected = quad(profile.u, t0, t1, points=profile.knot_times_s[
            (profile.knot_times_s > min(t0, t1)) & (profile.knot_times_s < max(t0, t1))],
            epsabs=1e-14, limit=200)[0]
        assert profile.u_integral(t0, t1) == pytest.approx(expected, rel=1e-9, abs=1e-15)


def test_fields_round_trip_directly_and_through_a_plan():
    profile = plan_min_time(request_at(400.0, target_depth_m=50.0, start_velocity_mps=0.1))
    fields = profile.to_fields()
    assert all(isinstance(k, str) and isinstance(v, float) for k, v in fields.items())
    rebuilt = RateLimitedProfile.from_fields(fields, MODEL)
    times = np.linspace(-10.0, profile.duration_s + 10.0, 301)
    assert np.array_equal(rebuilt.states(times), profile.states(times))
    assert rebuilt.duration_s == profile.duration_s
    assert family_code(profile) == FAMILY_CODE
    plan = plan_from_fields(Plan(profile, 'min-time', MODEL.u_max).to_fields(), MODEL)
    assert plan.method == 'min-time' and isinstance(plan.trajectory, RateLimitedProfile)
    assert np.array_equal(plan.trajectory.u(times), profile.u(times))


def tampered_fields(fields):
    """Yield ``(description, fields)`` pairs, each broken in one way."""
    missing = dict(fields)
    del missing['knot_u_3']
    yield 'missing knot', missing
    yield 'missing target', {k: v for k, v in fields.items() if k != 'target_depth'}
    yield 'non-monotone', dict(fields, knot_t_2=fields['knot_t_1'] - 1.0)
    yield 'too steep', dict(fields, knot_t_1=fields['knot_t_1'] * 0.5)
    yield 'rate above carried', dict(fields, rate_limit=fields['rate_limit'] * 0.5)
    yield 'damping', dict(fields, damping=0.006)
    yield 'not at rest', dict(fields, target_depth=fields['target_depth'] + 0.01)
    yield 'start moved', dict(fields, start_velocity=fields['start_velocity'] + 1e-4)
    yield 'fractional count', dict(fields, n_knots=fields['n_knots'] - 0.5)
    yield 'short count', dict(fields, n_knots=fields['n_knots'] - 1.0)
    yield 'start command', dict(fields, knot_u_0=1e-6)
    yield 'end command', dict(fields, **{f'knot_u_{int(fields["n_knots"]) - 1}': 1e-9})


def test_tampered_fields_are_refused():
    profile = plan_min_time(request_at(100.0))
    plan_fields = Plan(profile, 'min-time', MODEL.u_max).to_fields()
    for description, fields in tampered_fields(profile.to_fields()):
        with pytest.raises(ValueError):
            RateLimitedProfile.from_fields(fields, MODEL)
    for description, fields in tampered_fields(plan_fields):
        with pytest.raises(ValueError):
            plan_from_fields(fields, MODEL)
    with pytest.raises(ValueError, match='beyond its limit'):
        plan_from_fields(dict(plan_fields, u_limit=1e-5), MODEL)


@settings(max_examples=30, deadline=None)
@given(start_m=strategies.floats(0.0, 1000.0), target_m=strategies.floats(0.0, 1000.0),
       velocity=strategies.floats(-0.1, 0.1), acceleration=strategies.floats(-1e-3, 1e-3),
       rate=strategies.sampled_from([2.5e-6, 1e-5, 5e-5]),
       start_u=strategies.floats(-MODEL.u_max, MODEL.u_max))
def test_random_starts_and_targets(start_m, target_m, velocity, acceleration, rate, start_u):
    request = ManeuverRequest(start_depth_m=start_m, target_depth_m=target_m,
                              start_velocity_mps=velocity,
                              start_acceleration_mps2=acceleration, start_u=start_u,
                              depth_floor_m=None)
    assume(abs(start_m - target_m) > 1e-6 or abs(velocity) > 1e-9 or abs(acceleration) > 1e-11)
    bound = time_optimal_bound(request)
    profile = plan_min_time(request, rate)
    assert profile.u(0.0) == start_u
    assert profile.duration_s >= bound.total_time_s * (1 - 1e-9)
    assert_at_rest(profile.states(profile.duration_s), target_m, 1e-6)
    knots_u, knots_t = profile.knot_u, profile.knot_times_s
    assert np.max(np.abs(knots_u)) <= request.limit
    assert np.all(np.abs(np.diff(knots_u)) <= rate * np.diff(knots_t) * (1 + 1e-9) + 1e-18)
    edges = np.concatenate(((0.0,), bound.switch_times_s, (bound.total_time_s,)))
    fly = transitions(MODEL.damping_per_s, np.diff(edges))
    state = np.array([start_m, velocity, acceleration])
    for level, matrix in zip(bound.u_levels, fly):
        state = matrix @ np.concatenate((state, (level, 0.0)))
    assert_at_rest(state, target_m, 1e-6)
