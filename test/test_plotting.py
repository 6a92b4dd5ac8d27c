"""The figures are written as non-empty PNG files."""

import pytest

from subdive_ros.core.search import ManeuverRequest, search_exponential
from subdive_ros.studies.linear_baseline import default_omega_per_s, LinearBaseline
from subdive_ros.studies.monte_carlo import run_monte_carlo
from subdive_ros.studies.plotting import plot_maneuver, plot_monte_carlo
from subdive_ros.studies.simulation import simulate_feedforward, simulate_linear_baseline

PNG_SIGNATURE = b'\x89PNG'


def _is_png(path):
    data = path.read_bytes()
    return len(data) > 10000 and data.startswith(PNG_SIGNATURE)


def test_plot_maneuver_with_baseline(tmp_path):
    profile = search_exponential(ManeuverRequest(100.0)).profile
    result = simulate_feedforward(profile, control_period_s=1.0, label='exponential')
    baseline = simulate_linear_baseline(LinearBaseline(default_omega_per_s()),
                                        duration_s=2000.0, output_period_s=5.0)
    path = plot_maneuver(result, tmp_path / 'fig4.png', 'Fig. 4', comparison=baseline)
    assert _is_png(path)
    assert _is_png(plot_maneuver(baseline, tmp_path / 'baseline.png', 'baseline only'))


def test_plot_monte_carlo(tmp_path):
    result = run_monte_carlo(n_runs=4, seed=1, control_period_s=1.0, keep_histories=True)
    assert _is_png(plot_monte_carlo(result, tmp_path / 'fig6.png'))
    with pytest.raises(ValueError, match='histories'):
        plot_monte_carlo(run_monte_carlo(n_runs=1, control_period_s=1.0), tmp_path / 'x.png')
