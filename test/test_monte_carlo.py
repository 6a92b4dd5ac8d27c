"""Monte Carlo over the start depth: Table 1 targets on a small sample, reproducibility."""

import json

import numpy as np
import pytest

from subdive_ros.studies.monte_carlo import run_monte_carlo


@pytest.fixture(scope='module')
def result():
    return run_monte_carlo(n_runs=20, seed=7)


def test_targets_hold_in_every_run(result):
    assert result.n_runs == 20
    assert np.all(np.abs(result.final_errors[0]) < 7e-4)
    assert np.all(np.abs(result.final_errors[1]) < 1e-6)
    assert np.all(result.max_abs_u <= result.u_max)
    assert np.all((result.start_depths_m >= 100.0) & (result.start_depths_m <= 1000.0))
    assert np.all(result.surfacing_times_s <= result.durations_s + 0.1)


def test_summary_is_json_ready_and_consistent(result):
    summary = json.loads(json.dumps(result.to_dict()))
    assert summary['runs'] == 20
    depth = summary['depth_error_m']
    assert depth['min'] <= depth['mean'] <= depth['max']
    assert summary['max_abs_depth_error_m'] < 7e-4
    assert summary['runs_over_u_max'] == 0
    assert summary['max_abs_u_mps3'] <= summary['u_max_mps3']
    assert set(summary) >= {'velocity_error_mps', 'acceleration_error_mps2', 'surfacing_time_s'}
    assert 500.0 < summary['surfacing_time_s']['min'] < summary['surfacing_time_s']['max'] < 1400.0


def test_same_seed_same_runs(result):
    again = run_monte_carlo(n_runs=20, seed=7)
    np.testing.assert_array_equal(again.start_depths_m, result.start_depths_m)
    np.testing.assert_array_equal(again.final_errors, result.final_errors)
    other = run_monte_carlo(n_runs=3, seed=8, method='search', keep_histories=True)
    assert not np.any(np.isin(other.start_depths_m, result.start_depths_m))
    assert len(other.histories) == 3
    assert set(other.methods) == {'search'}
