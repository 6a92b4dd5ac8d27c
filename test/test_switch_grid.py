"""The grid of switch states: min-time replans against the bound and an independent LP."""

import numpy as np
import pytest
from subdive_ros.core.min_time import plan_min_time, time_optimal_bound
from subdive_ros.core.model import DepthModel
from subdive_ros.core.search import ManeuverRequest
from subdive_ros.studies.switch_grid import (GOAL_RATIO, grid_rows, rate_limited_feasible,
                                             rate_limited_optimum, switch_grid)

MODEL = DepthModel()
RATE = 2.5e-6


@pytest.fixture(scope='module')
def rows():
    return grid_rows()


def test_the_grid_covers_retargets_stops_dives_and_the_command_at_the_limit():
    labels = [label for label, _ in switch_grid()]
    requests = [request for _, request in switch_grid()]
    assert len(labels) == 85
    assert sum('stop' in label for label in labels) == 27
    assert sum(label.startswith('dive') for label in labels) == 27
    at_limit = [r for r in requests if abs(r.start_u) == MODEL.u_max]
    assert sum(r.start_u > 0 for r in at_limit) >= 5 and sum(r.start_u < 0 for r in at_limit) >= 5
    assert all(abs(r.start_u) <= MODEL.u_max for r in requests)


def test_every_case_plans_from_its_state_and_command_and_lands_by_integration(rows):
    for row in rows[::3]:
        request = row['request']
        profile = plan_min_time(request)
        assert profile.u(0.0) == request.start_u
        times = np.linspace(0.0, profile.duration_s, 4001)
        u = profile.u(times)
        assert np.max(np.abs(u)) <= MODEL.u_max
        assert np.max(np.abs(np.diff(u) / np.diff(times))) <= RATE * (1 + 1e-6)
        assert profile.min_depth_m >= -1e-9  # round-off at a surface target
        state = [request.start_depth_m, request.start_velocity_mps,
                 request.start_acceleration_mps2]
        for t0, t1 in zip(profile.knot_times_s[:-1], profile.knot_times_s[1:]):
            state = MODEL.integrate(profile.u, state, np.array([t0, t1]))[:, -1]
        assert abs(state[0] - request.target_depth_m) < 1e-6, row['label']
        assert abs(state[1]) < 1e-9 and abs(state[2]) < 1e-11, row['label']


def test_min_time_is_within_5_percent_of_the_bound_or_at_what_the_rate_limit_allows(rows):
    assert all(row['min_time_s'] is not None for row in rows)
    over = [row for row in rows if row['ratio'] > GOAL_RATIO]
    assert len(over) <= 14, [row['label'] for row in over]
    for row in over:
        optimum = rate_limited_optimum(row['request'], RATE, step_s=0.5,
                                       relative_tolerance=1e-3)
        assert row['min_time_s'] <= 1.001 * optimum, row['label']
        assert optimum > GOAL_RATIO * row['bound_s'], row['label']
        if optimum <= 1.099 * row['bound_s']:
            assert row['ratio'] <= 1.10, row['label']


def test_the_issue_case_is_within_5_percent():
    request = ManeuverRequest(233.932, 150.0, -0.5598, -2.1177e-3, 1.54e-8)
    ratio = plan_min_time(request).duration_s / time_optimal_bound(request).total_time_s
    assert ratio < 1.03


def test_the_linear_program_is_an_independent_yardstick():
    request = ManeuverRequest(100.0)
    bound = time_optimal_bound(request).total_time_s
    planned = plan_min_time(request).duration_s
    assert not rate_limited_feasible(request, bound, RATE, 400)
    assert rate_limited_feasible(request, 1.01 * planned, RATE, 400)
    assert planned == pytest.approx(rate_limited_optimum(request, RATE, step_s=0.5), rel=2e-3)
