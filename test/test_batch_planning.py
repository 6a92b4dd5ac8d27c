"""Profiles, exact checks and planners vectorized across runs against their per-run originals."""

import numpy as np
import pytest

from subdive_ros.core.exponential_profile import ExponentialProfile
from subdive_ros.core.fitted_laws import load_laws, plan_with_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.search import ManeuverRequest, search_exponential
from subdive_ros.studies.batch_planning import (plan_with_laws_batch, ProfileBatch,
                                                search_batch)

MODEL = DepthModel()


def test_a_batch_of_profiles_is_each_run_s_exponential_profile():
    rng = np.random.default_rng(4)
    runs = 12
    t_f = rng.uniform(300.0, 1500.0, runs)
    k = rng.uniform(-1.0, 2.0, runs) / t_f
    k[0] = 0.0
    starts = np.array([rng.uniform(50.0, 900.0, runs), rng.uniform(-0.05, 0.05, runs),
                       rng.uniform(-1e-4, 1e-4, runs)])
    batch = ProfileBatch(t_f, k, starts, 3.0, MODEL)
    times = np.linspace(0.0, 1600.0, 41)
    states = batch.states(times)
    peaks, floors = batch.max_abs_u(), batch.min_depth_m()
    for i in range(runs):
        profile = ExponentialProfile(t_f[i], k[i], *starts[:, i], 3.0, model=MODEL)
        np.testing.assert_allclose(states[:, :, i], profile.states(times), rtol=1e-12,
                                   atol=1e-12)
        assert peaks[i] == pytest.approx(profile.max_abs_u, rel=1e-12)
        assert floors[i] == pytest.approx(profile.min_depth_m, rel=1e-12, abs=1e-9)


@pytest.mark.parametrize('target, limit_share, floor', [(0.0, 1.0, 0.0), (0.06, 0.7, 0.06)])
def test_batch_search_is_admissible_and_as_fast_as_the_reference(target, limit_share, floor):
    rng = np.random.default_rng(7)
    runs = 8
    starts = np.array([rng.uniform(100.0, 1000.0, runs), rng.uniform(-0.05, 0.05, runs),
                       np.zeros(runs)])
    limit = limit_share * MODEL.u_max
    batch, searched = search_batch(starts, target, MODEL, limit, floor)
    assert not np.any(searched)
    assert np.all(batch.max_abs_u() <= limit)
    assert np.all(batch.min_depth_m() >= floor - 1e-9)
    for i in range(runs):
        reference = search_exponential(ManeuverRequest(
            starts[0, i], target, starts[1, i], model=MODEL, u_limit=limit,
            depth_floor_m=floor)).profile
        assert batch.t_f_s[i] == pytest.approx(reference.t_f_s, rel=1e-5)
    single, _ = search_batch(starts[:, 3:4], target, MODEL, limit, floor)
    assert single.t_f_s[0] == pytest.approx(batch.t_f_s[3], rel=1e-12)


def test_batch_laws_are_the_per_run_laws_with_the_same_stretch():
    laws = load_laws()
    depths = np.random.default_rng(2).uniform(100.0, 1000.0, 30)
    batch = plan_with_laws_batch(depths, laws, MODEL)
    for i, depth in enumerate(depths):
        profile = plan_with_laws(ManeuverRequest(float(depth), model=MODEL), laws)
        assert batch.t_f_s[i] == pytest.approx(profile.t_f_s, rel=1e-9)
        assert batch.k_per_s[i] == pytest.approx(profile.k_per_s, rel=1e-9)
    assert np.all(batch.max_abs_u() <= MODEL.u_max)
