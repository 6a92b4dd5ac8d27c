"""The replan sweep: each family's replan time over the bound along a 300 m -> 150 m retarget."""

import numpy as np
from subdive_ros.studies.replan_demo import plot_replan, replan_demo, replan_sweep


def test_min_time_replans_are_continuous_and_near_the_bound_where_exponential_ones_are_not(
        tmp_path):
    sweep = replan_sweep(fractions=(0.1, 0.5, 0.9))
    for row in sweep:
        assert row['min_time_jump'] == 0.0
        assert row['min_time_ratio'] <= 1.05
        assert row['search_ratio'] > 1.1 and row['search_jump'] < 1e-15
        assert row['min_time_s'] < row['search_s']
    demo = replan_demo(method='min-time')
    other = replan_demo(method='search')
    assert demo.second.family == 'min-time' and other.second.family == 'exponential'
    assert demo.command_jump_mps3 == 0.0
    np.testing.assert_allclose(demo.states[:, -1], [150.0, 0.0, 0.0], atol=1e-6)
    path = plot_replan(demo, tmp_path / 'replan.png', sweep=sweep, compare=other)
    assert path.stat().st_size > 20_000
