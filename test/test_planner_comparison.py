"""Checks of the planners' side-by-side comparison, its rate-limit sweep and its plot."""

from subdive_ros.studies.planner_comparison import (compare_planners, plot_u_profiles,
                                                    rate_limit_sweep)


def test_comparison_sweep_and_plot(tmp_path):
    rows = compare_planners(depths=(100,))
    row = rows[0]
    assert row['paper_s'] == 580.0
    assert row['bound_s'] < row['min_time_s'] < row['exponential_s']
    assert row['min_time_ratio'] <= 1.02 < row['exponential_ratio']
    sweep = rate_limit_sweep(100.0, (2.5e-6, 1e-5, 5e-5))
    gaps = [entry['gap_s'] for entry in sweep]
    assert gaps[0] > gaps[1] > gaps[2] > 0.0
    path = plot_u_profiles(100.0, tmp_path / 'u.png')
    assert path.stat().st_size > 10000
