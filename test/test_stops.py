"""The fastest stop: from every point of every plan, admissible, continuous, near the bound."""

from hypothesis import assume, given, settings, strategies
import numpy as np
import pytest
from subdive_ros.core.min_time import plan_min_time
from subdive_ros.core.model import DepthModel
from subdive_ros.core.planner import plan_maneuver, replan
from subdive_ros.core.search import ManeuverRequest, NoAdmissibleProfile
from subdive_ros.core.stops import (at_rest, MIN_STOP_SCALE_S, plan_stop, stop_bound,
                                    STOP_RAMP_SHARE, stop_rate_per_s)

MODEL = DepthModel()
BOUND_RATIO = 1.05
"""A stop takes at most this many times the bound to rest from its state."""
SURFACE_TOLERANCE_M = 1e-6
"""How far above the surface (the floor) a stop's reference may come: round-off of a stop
that ends on the surface [m]."""
PLANS = {(depth, method): plan_maneuver(ManeuverRequest(depth), method).trajectory
         for depth in (10.0, 30.0, 100.0, 1000.0) for method in ('fitted', 'min-time')}
"""Plans from rest to the surface, by start depth [m] and method."""


def integrate(profile, state):
    """Fly ``profile``'s command from ``state`` with the adaptive integrator; return the end."""
    knots = profile.knot_times_s
    for t0, t1 in zip(knots[:-1], knots[1:]):
        state = MODEL.integrate(profile.u, state, np.array([t0, t1]))[:, -1]
    return state


def request_at(trajectory, since_s, u_limit=None):
    """Return the request of a stop from ``trajectory``'s reference at ``since_s``."""
    depth, velocity, acceleration = trajectory.states(since_s)
    return ManeuverRequest(float(depth), 0.0, float(velocity), float(acceleration),
                           float(trajectory.u(since_s)), MODEL, u_limit)


def assert_a_good_stop(request, stop, check_by_integration=False, shortest_s=0.0):
    """
    Assert a stop is admissible, continuous, ends at rest, and is near its bound.

    The bound is measured against ``shortest_s`` at least: a stop from near rest with a
    command in force must first ramp that command away, which a bang-bang need not.
    """
    start = np.array([request.start_depth_m, request.start_velocity_mps,
                      request.start_acceleration_mps2])
    np.testing.assert_allclose(stop.states(0.0), start, rtol=0.0, atol=1e-12)
    assert stop.u(0.0) == request.start_u, 'the command is not continuous'
    assert stop.max_abs_u <= request.limit
    assert stop.min_depth_m >= -SURFACE_TOLERANCE_M, 'the stop rises above the surface'
    end = stop.states(stop.duration_s)
    assert abs(end[1]) < 1e-9 and abs(end[2]) < 1e-11
    bound_s = 0.0 if at_rest(request) else (
        stop_bound(request).total_time_s)
    assert stop.duration_s <= BOUND_RATIO * max(bound_s, shortest_s)
    if check_by_integration:
        flown = integrate(stop, start)
        assert abs(flown[0] - stop.target_depth_m) < 1e-6
        assert abs(flown[1]) < 1e-9 and abs(flown[2]) < 1e-10


@pytest.mark.parametrize('key', sorted(PLANS), ids=lambda key: f'{key[0]:g}m-{key[1]}')
def test_a_stop_from_every_point_of_a_plan(key):
    trajectory = PLANS[key]
    points = np.linspace(0.0, trajectory.duration_s, 62)[1:-1]
    for index, since_s in enumerate(points):
        request = request_at(trajectory, since_s)
        assert_a_good_stop(request, plan_stop(request), check_by_integration=index % 6 == 0)


@pytest.mark.parametrize('method', ['search', 'min-time'])
def test_a_stop_from_every_point_of_a_replan(method):
    active = PLANS[(100.0, 'fitted')]
    switched = replan(active, 150.0, 20.0, method=method).plan.trajectory
    for since_s in np.linspace(0.0, switched.duration_s, 52)[1:-1]:
        request = request_at(switched, since_s)
        assert_a_good_stop(request, plan_stop(request))


def test_a_stop_within_a_margin_keeps_it():
    trajectory = plan_maneuver(ManeuverRequest(100.0, u_limit=0.45 * MODEL.u_max)).trajectory
    request = request_at(trajectory, 100.0, 0.45 * MODEL.u_max)
    assert_a_good_stop(request, plan_stop(request), check_by_integration=True)


def test_the_bound_stops_the_vehicle_when_flown_by_an_independent_integrator():
    request = ManeuverRequest(200.0, 0.0, -0.3, 1e-3)
    bound = stop_bound(request)
    edges = (0.0,) + bound.switch_times_s
    state = np.array([200.0, -0.3, 1e-3])
    for level, t0, t1 in zip(bound.u_levels, edges[:-1], edges[1:]):
        state = MODEL.integrate(lambda t, u=level: u, state, np.array([t0, t1]))[:, -1]
    assert abs(state[1]) < 1e-9 and abs(state[2]) < 1e-11


def test_rising_too_fast_to_stop_below_the_surface_is_refused_and_flown_without_a_floor():
    request = ManeuverRequest(3.0, 0.0, -0.2, 0.0, 0.0)
    with pytest.raises(NoAdmissibleProfile, match='rising too fast to stop below'):
        plan_stop(request)
    stop = plan_stop(ManeuverRequest(3.0, 0.0, -0.2, 0.0, 0.0, depth_floor_m=None))
    assert stop.min_depth_m < 0.0 and stop.max_abs_u <= MODEL.u_max
    assert stop.duration_s <= BOUND_RATIO * stop_bound(request).total_time_s
    flown = integrate(stop, np.array([3.0, -0.2, 0.0]))
    assert abs(flown[1]) < 1e-9 and abs(flown[2]) < 1e-10


@pytest.mark.parametrize('start_u', [2e-5, -MODEL.u_max, 1e-300])
def test_at_rest_with_a_command_in_force_it_ramps_the_command_down(start_u):
    request = ManeuverRequest(50.0, 0.0, 0.0, 0.0, start_u)
    stop = plan_stop(request)
    assert_a_good_stop(request, stop, check_by_integration=True, shortest_s=MIN_STOP_SCALE_S)
    assert abs(stop.target_depth_m - 50.0) < 1e-6


def test_at_rest_with_no_command_there_is_nothing_to_stop():
    with pytest.raises(NoAdmissibleProfile, match='already at rest'):
        plan_stop(ManeuverRequest(50.0, 0.0, 0.0, 0.0, 0.0))


def test_the_ramps_are_short_beside_the_stop():
    request = ManeuverRequest(100.0, 0.0, 0.2, 0.0, 0.0)
    bound = stop_bound(request)
    ramp_s = MODEL.u_max / stop_rate_per_s(request, bound)
    assert ramp_s == pytest.approx(STOP_RAMP_SHARE * bound.total_time_s)


@settings(max_examples=60, deadline=None)
@given(depth=strategies.floats(300.0, 3000.0), velocity=strategies.floats(-0.3, 0.3),
       acceleration=strategies.floats(-2e-3, 2e-3), u=strategies.floats(-1.0, 1.0))
def test_a_stop_from_random_states_within_the_limits(depth, velocity, acceleration, u):
    request = ManeuverRequest(depth, 0.0, velocity, acceleration, u * MODEL.u_max)
    assume(not at_rest(request) or u != 0.0)
    assert_a_good_stop(request, plan_stop(request), shortest_s=MIN_STOP_SCALE_S)


@pytest.mark.parametrize('start', [(233.9, -0.5598, -2.1e-3, 0.0), (100.0, 0.3, 0.0, 2.5e-5),
                                   (300.0, 0.01, -7.45e-4, 0.0)])
def test_the_fastest_stop_beats_smooth_plans_to_nearby_depths(start):
    request = ManeuverRequest(start[0], 0.0, start[1], start[2], start[3])
    stop = plan_stop(request)
    rate = stop.rate_limit_per_s
    assert rate == stop_rate_per_s(request, stop_bound(request))
    times = np.linspace(0.0, stop.duration_s, 20001)
    u = stop.u(times)
    assert np.max(np.abs(np.diff(u) / np.diff(times))) <= rate * (1 + 1e-6)
    assert_a_good_stop(request, stop, check_by_integration=True)
    for offset in (-0.5, 0.5):
        nearby = plan_min_time(ManeuverRequest(start[0], stop.target_depth_m + offset, start[1],
                                               start[2], start[3]), rate)
        assert nearby.duration_s > stop.duration_s
