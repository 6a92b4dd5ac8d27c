"""The array engines (batch, compiled) against the per-run reference: the same runs, 1e-9."""

from dataclasses import replace
import subprocess
import sys

import numpy as np
import pytest

from subdive_ros.control.state_estimator import FilterNoise
from subdive_ros.core.model import DepthModel
from subdive_ros.studies.batch_engine import batch_transitions
from subdive_ros.studies.campaign import merge_chunks, run_robustness, simulate_chunk
from subdive_ros.studies.monte_carlo import run_monte_carlo
from subdive_ros.studies.robustness import Dispersions, RobustnessConfig

SHALLOW = RobustnessConfig(n_runs=3, seed=5, batch_size=3,
                           dispersions=Dispersions(depth_range_m=(100.0, 140.0)))
FIELDS = ('final_errors', 'final_depths_m', 'min_depths_m', 'max_abs_u', 'saturated_share',
          'durations_s')


def assert_same_outcomes(batch, loop):
    np.testing.assert_array_equal(batch.start_states, loop.start_states)
    for mode in ('open_loop', 'closed_loop'):
        for name in FIELDS:
            np.testing.assert_allclose(getattr(getattr(batch, mode), name),
                                       getattr(getattr(loop, mode), name), rtol=1e-9,
                                       atol=1e-9, err_msg=f'{mode} {name}')


@pytest.fixture(scope='module')
def loop_result():
    return run_robustness(replace(SHALLOW, engine='loop'))


@pytest.mark.parametrize('engine', ['batch', 'compiled'])
def test_array_engines_fly_what_the_per_run_reference_flies(loop_result, engine):
    flown = run_robustness(replace(SHALLOW, engine=engine))
    assert_same_outcomes(flown, loop_result)
    assert flown.reflown_runs == 0
    assert np.all(loop_result.closed_loop.surfaced)
    assert np.all(loop_result.closed_loop.max_abs_u <= DepthModel().u_max)


@pytest.mark.parametrize('engine', ['batch', 'compiled'])
def test_a_run_whose_filter_refuses_a_reading_is_flown_again_by_the_reference(engine):
    tight = replace(SHALLOW, n_runs=2, filter_noise=FilterNoise(gate_sigmas=3.0),
                    engine=engine)
    flown = run_robustness(tight)
    assert flown.reflown_runs > 0
    assert_same_outcomes(flown, run_robustness(replace(tight, engine='loop')))


def summary_numbers(summary):
    """Return every number of a ``robustness_to_dict`` summary but its wall time, in order."""
    if isinstance(summary, dict):
        return [v for k, s in sorted(summary.items()) if k != 'wall_time_s'
                for v in summary_numbers(s)]
    return [float(summary)] if isinstance(summary, (int, float)) else []


def test_compiled_engine_gives_the_first_500_runs_of_the_default_campaign():
    """
    Run by run as the numpy batch engine, and so its statistics, to 1e-9; as the reference.

    The reference costs seconds a run: it flies four of the 500, the first and the last
    among them (the batch engine matches it on every run, the test above).
    """
    config = RobustnessConfig(n_runs=500)
    compiled = run_robustness(config)
    batch = run_robustness(replace(config, engine='batch'))
    assert_same_outcomes(compiled, batch)
    np.testing.assert_allclose(summary_numbers(compiled.to_dict()),
                               summary_numbers(batch.to_dict()), rtol=1e-9, atol=1e-9)
    for run in (0, 166, 333, 499):
        loop = merge_chunks(replace(config, n_runs=1), [
            simulate_chunk(replace(config, engine='loop'), run, 1)], 0.0)
        for mode in ('open_loop', 'closed_loop'):
            for name in FIELDS:
                np.testing.assert_allclose(getattr(getattr(compiled, mode), name)[..., run],
                                           getattr(getattr(loop, mode), name)[..., 0],
                                           rtol=1e-9, atol=1e-9, err_msg=f'run {run} {mode}')


def test_closed_form_zoh_is_the_matrix_exponential():
    damping = np.array([0.0, 0.004, 0.005, 0.006, 0.05])
    phi, gamma = batch_transitions(damping, 0.1)
    for i, a in enumerate(damping):
        exact = DepthModel(a).zoh_matrices(0.1)
        np.testing.assert_allclose(phi[:, :, i], exact[:, :3], rtol=1e-14, atol=1e-300)
        np.testing.assert_allclose(gamma[:, i], exact[:, 3], rtol=1e-14)


def test_table_1_batch_engine_gives_the_per_run_numbers():
    loop = run_monte_carlo(25, seed=3, engine='loop')
    batch = run_monte_carlo(25, seed=3, engine='batch')
    np.testing.assert_allclose(batch.final_errors, loop.final_errors, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(batch.durations_s, loop.durations_s, rtol=1e-9)
    np.testing.assert_allclose(batch.surfacing_times_s, loop.surfacing_times_s, rtol=1e-9)
    np.testing.assert_allclose(batch.max_abs_u, loop.max_abs_u, rtol=1e-9)
    with pytest.raises(ValueError):
        run_monte_carlo(2, engine='batch', method='search')


def test_without_numba_the_compiled_engine_warns_and_flies_the_batch_engine():
    script = ('import sys; sys.modules["numba"] = None\n'
              'from subdive_ros.studies.campaign import simulate_chunk\n'
              'from subdive_ros.studies.robustness import Dispersions, RobustnessConfig\n'
              'config = RobustnessConfig(n_runs=2, seed=5, dispersions=Dispersions('
              'depth_range_m=(100.0, 140.0)))\n'
              'print(repr(float(simulate_chunk(config, 0, 2).modes[1].final_states[0, 1])))\n')
    done = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert 'WARN: numba does not import' in done.stderr
    assert 'flies with the numpy batch engine instead' in done.stderr
    batch = simulate_chunk(replace(SHALLOW, n_runs=2, engine='batch'), 0, 2)
    assert float(done.stdout) == batch.modes[1].final_states[0, 1]
