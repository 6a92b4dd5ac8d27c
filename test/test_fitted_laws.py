"""Fitted power laws: close to the search, never over the limit, stored in config/."""

import numpy as np
import pytest
from subdive_ros.core.fitted_laws import (default_laws_path, fit_laws, FittedLaws, load_laws,
                                          plan_with_laws, PowerLaw, save_laws)
from subdive_ros.core.model import DepthModel
from subdive_ros.core.search import ManeuverRequest, search_exponential


@pytest.fixture(scope='module')
def laws():
    return load_laws()


def test_power_law_fit_recovers_an_exact_law():
    depths = np.array([100.0, 300.0, 1000.0])
    law = PowerLaw.fit(depths, 3.0 * depths ** 0.4)
    assert law.coefficient == pytest.approx(3.0, rel=1e-12)
    assert law.exponent == pytest.approx(0.4, rel=1e-12)


def test_shipped_laws_are_the_fit_of_the_search(laws):
    """config/fitted_laws.yaml is what `subdive fit --write` produces (regenerate if not)."""
    fitted = fit_laws().laws
    assert laws.fit_depths_m == tuple(float(h) for h in range(100, 1001, 100))
    for law, refit in ((laws.t_f, fitted.t_f), (laws.k, fitted.k)):
        assert law.coefficient == pytest.approx(refit.coefficient, rel=1e-6)
        assert law.exponent == pytest.approx(refit.exponent, rel=1e-6)


@pytest.mark.parametrize('depth_m', np.linspace(100.0, 1000.0, 19))
def test_laws_plan_within_one_percent_of_the_search_and_never_over_u_max(laws, depth_m):
    request = ManeuverRequest(float(depth_m))
    profile = plan_with_laws(request, laws)
    assert profile.max_abs_u <= DepthModel().u_max
    assert profile.min_depth_m >= -1e-9
    assert profile.t_f_s == pytest.approx(search_exponential(request).t_f_s, rel=0.01)


def test_a_law_that_is_too_short_is_lengthened_until_admissible(laws):
    hurried = FittedLaws(PowerLaw(laws.t_f.coefficient * 0.9, laws.t_f.exponent), laws.k,
                         laws.fit_depths_m, laws.model)
    request = ManeuverRequest(400.0)
    naive_t_f = float(hurried.t_f(400.0))
    naive = request.profile(naive_t_f, float(hurried.k(400.0)))
    assert naive.max_abs_u > DepthModel().u_max
    profile = plan_with_laws(request, hurried)
    assert profile.max_abs_u <= DepthModel().u_max
    assert profile.t_f_s > naive_t_f


def test_laws_round_trip_through_yaml(tmp_path, laws):
    path = tmp_path / 'laws.yaml'
    save_laws(laws, path)
    assert load_laws(path) == laws
    assert default_laws_path().name == 'fitted_laws.yaml'


@pytest.mark.parametrize('broken', ['t_f: 3\n', 'nothing: here\n',
                                    't_f: {coefficient: .nan, exponent: 1}\n'
                                    'k: {coefficient: 1, exponent: 1}\nfit_depths_m: [1]\n'
                                    'model: {damping_per_s: 0.005, u_max: 2.5e-5}\n'])
def test_malformed_laws_files_are_refused(tmp_path, broken):
    path = tmp_path / 'bad.yaml'
    path.write_text(broken)
    with pytest.raises(ValueError):
        load_laws(path)
