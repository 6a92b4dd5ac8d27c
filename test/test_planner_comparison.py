"""Checks of the planners' side-by-side comparison, its rate-limit sweep and its plot."""

from subdive_ros.core.min_time import plan_min_time, time_optimal_bound
from subdive_ros.core.search import ManeuverRequest, search_exponential
from subdive_ros.studies.planner_comparison import (compare_planners, plot_u_profiles,
                                                    rate_limit_sweep)

PAPER_100_M_S = 580.0
"""The paper's surfacing time from 100 m [s] (its section 5)."""


def test_each_row_holds_the_planners_own_times_from_rest():
    request = ManeuverRequest(100.0)
    row, = compare_planners(depths=(100,))
    assert row['depth_m'] == 100.0
    assert row['exponential_s'] == search_exponential(request).t_f_s
    assert row['min_time_s'] == plan_min_time(request).duration_s
    assert row['bound_s'] == time_optimal_bound(request).total_time_s
    assert row['exponential_ratio'] == row['exponential_s'] / row['bound_s']
    assert row['min_time_ratio'] == row['min_time_s'] / row['bound_s']


def test_comparison_sweep_and_plot(tmp_path):
    rows = compare_planners(depths=(100, 200))
    paper_row, deeper = rows
    assert paper_row['paper_s'] == PAPER_100_M_S and deeper['paper_s'] is None
    # The search beats the paper's time; min-time comes within 2 % of the bound.
    assert paper_row['bound_s'] < paper_row['min_time_s'] < paper_row['exponential_s'] < (
        PAPER_100_M_S)
    assert paper_row['min_time_ratio'] <= 1.02 < paper_row['exponential_ratio']
    assert deeper['exponential_s'] > paper_row['exponential_s']
    sweep = rate_limit_sweep(100.0, (2.5e-6, 1e-5, 5e-5))
    gaps = [entry['gap_s'] for entry in sweep]
    assert gaps[0] > gaps[1] > gaps[2] > 0.0
    path = plot_u_profiles(100.0, tmp_path / 'u.png')
    assert path.stat().st_size > 10000
