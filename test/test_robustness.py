"""Robustness Monte Carlo (targets on a small N, reproducibility) and continuous replanning."""

import json

import numpy as np
import pytest

from subdive_ros.core.model import DepthModel
from subdive_ros.studies.campaign import run_robustness
from subdive_ros.studies.replan_demo import plot_replan, replan_demo
from subdive_ros.studies.robustness import (format_robustness_table, plot_robustness,
                                            RobustnessConfig, targets_met)

MODEL = DepthModel()


@pytest.fixture(scope='module')
def result():
    return run_robustness(RobustnessConfig(n_runs=20, seed=1, batch_size=8))


def test_closed_loop_meets_the_targets_open_loop_does_not(result):
    assert all(targets_met(result).values())
    closed, opened = result.closed_loop, result.open_loop
    assert np.all(np.abs(closed.final_depths_m) <= 0.1) and np.min(closed.min_depths_m) > 0.0
    assert np.max(closed.max_abs_u) <= MODEL.u_max
    assert np.all(np.abs(closed.final_errors[0]) < 0.05)
    assert np.mean(opened.surfaced) < 0.2 and np.max(np.abs(opened.final_errors[0])) > 10.0
    assert np.max(closed.saturated_share) <= 0.01


def test_no_run_of_the_default_campaign_spends_over_1_percent_of_it_at_u_max():
    # Issue 11's target, on the README's campaign (200 runs, seed 0); the 20 000 runs of
    # bench/bench_campaign.py hold it too (docs/studies.md).
    closed = run_robustness(RobustnessConfig()).closed_loop
    assert np.max(closed.saturated_share) <= 0.01
    assert np.all(closed.surfaced) and not np.any(closed.broached)


def test_draws_are_seeded_and_independent_of_batching(result):
    again = run_robustness(RobustnessConfig(n_runs=20, seed=1, batch_size=20))
    np.testing.assert_array_equal(again.start_states, result.start_states)
    np.testing.assert_array_equal(again.closed_loop.final_errors,
                                  result.closed_loop.final_errors)
    np.testing.assert_array_equal(again.open_loop.final_depths_m, result.open_loop.final_depths_m)
    spread = result.plant_damping_per_s / MODEL.damping_per_s - 1.0
    assert np.max(np.abs(spread)) <= 0.2
    assert set(np.abs(result.constant_disturbance_mps3)) == {0.1 * MODEL.u_max}


def test_summary_is_json_and_the_table_has_both_modes(result):
    summary = json.loads(json.dumps(result.to_dict()))
    assert summary['closed_loop']['surfaced_share'] == 1.0
    assert summary['closed_loop']['broached_runs'] == 0
    table = format_robustness_table(result)
    assert 'open loop' in table and 'closed loop' in table and 'broached' in table


def test_overlaid_plot_is_written(tmp_path):
    small = run_robustness(RobustnessConfig(n_runs=3, keep_histories=True))
    assert small.closed_loop.histories['depth_m'].shape[0] == 3
    path = plot_robustness(small, tmp_path / 'robustness.png')
    assert path.stat().st_size > 10_000
    with pytest.raises(ValueError):
        plot_robustness(run_robustness(RobustnessConfig(n_runs=1)), tmp_path / 'x.png')


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_replan_keeps_u_continuous_holds_the_limit_and_reaches_the_target(seed, tmp_path):
    rng = np.random.default_rng(seed)
    target = float(rng.uniform(20.0, 250.0))
    demo = replan_demo(300.0, 0.0, target, switch_fraction=float(rng.uniform(0.2, 0.6)))
    fine = np.linspace(0.0, demo.times_s[-1], 200_001)
    spliced = np.where(fine < demo.switch_time_s, demo.first.u(fine),
                       demo.second.u(fine - demo.switch_time_s))
    max_slope = np.max(np.abs(np.diff(spliced) / np.diff(fine)))
    assert demo.command_jump_mps3 <= max_slope * 0.1
    switch = np.searchsorted(demo.times_s, demo.switch_time_s)
    assert abs(demo.u[switch] - demo.u[switch - 1]) <= max_slope * 0.1 * (1 + 1e-9)
    assert np.max(np.abs(demo.u)) <= demo.u_limit
    np.testing.assert_allclose(demo.states[:, -1], [target, 0.0, 0.0], atol=1e-6)
    assert plot_replan(demo, tmp_path / 'replan.png').stat().st_size > 10_000
