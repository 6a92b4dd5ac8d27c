"""Depth from pressure and odometry: hand-computed conversions, stamp rules, hostile values."""

import math

import numpy as np
import pytest
from subdive_ros.control.control_loop import ControlLoop
from subdive_ros.control.depth_sources import DepthSource, PressureGauge, ReadingRefused, SOURCES
from subdive_ros.control.state_estimator import DepthKalmanFilter, FilterNoise
from subdive_ros.core.model import DepthModel

RHO_G = 1025.0 * 9.80665
"""10051.81625 Pa per metre of sea water, by hand."""
S = 1_000_000_000
"""One second [ns]."""
STEP = 100_000_000


@pytest.mark.parametrize(('pressure_pa', 'depth_m'), [
    (101325.0, 0.0), (111376.81625, 1.0), (151584.08125, 5.0), (1106506.625, 100.0),
    (96299.091875, -0.5)])
def test_pressure_to_depth_matches_hand_computed_values(pressure_pa, depth_m):
    gauge = PressureGauge()
    assert RHO_G == pytest.approx(10051.81625, abs=1e-9)
    assert gauge.depth_m(pressure_pa) == pytest.approx(depth_m, abs=1e-9)
    assert gauge.pressure_pa(depth_m) == pytest.approx(pressure_pa, abs=1e-6)


def test_fresh_water_and_another_surface_convert_by_their_own_rho_g():
    gauge = PressureGauge(100000.0, 1000.0, 9.81)  # 9810 Pa per metre
    assert gauge.depth_m(149050.0) == pytest.approx(5.0, abs=1e-12)
    assert gauge.variance_pa2(0.1) == pytest.approx(981.0 ** 2)


@pytest.mark.parametrize('bad', [(math.nan, 1025.0, 9.8), (101325.0, 0.0, 9.8),
                                 (101325.0, 1025.0, -1.0), (-1.0, 1025.0, 9.8)])
def test_a_gauge_that_cannot_convert_is_refused(bad):
    with pytest.raises(ValueError):
        PressureGauge(*bad)


def test_a_pressure_reading_gives_depth_and_its_variance_the_noise():
    source = DepthSource('pressure')
    reading = source.pressure(151584.08125, 40000.0, 2 * S, 2 * S)
    assert reading.depth_m == pytest.approx(5.0, abs=1e-9)
    assert reading.noise_std_m == pytest.approx(200.0 / 10051.81625, rel=1e-12)
    assert reading.stamp_ns == 2 * S
    assert source.pressure(151584.08125, 0.0, 3 * S, 3 * S).noise_std_m is None


@pytest.mark.parametrize('pressure_pa', [math.nan, math.inf, -math.inf, -5.0,
                                         101325.0 + RHO_G * 11001.0, 101325.0 - RHO_G * 101.0])
def test_hostile_pressures_are_refused_with_the_reason_and_change_nothing(pressure_pa):
    source = DepthSource('pressure')
    first = source.pressure(111376.81625, 0.0, S, S)
    with pytest.raises(ReadingRefused, match='pressure'):
        source.pressure(pressure_pa, 0.0, 2 * S, 2 * S)
    assert source.last is first and source.last_pressure_pa == 111376.81625
    assert source.refused == {'value': 1, 'older': 0, 'future': 0}


@pytest.mark.parametrize(('convention', 'z_m', 'vz_mps', 'depth_m', 'velocity_mps'), [
    ('enu', -42.5, -0.25, 42.5, 0.25), ('ned', 42.5, 0.25, 42.5, 0.25),
    ('enu', 1.0, 0.5, -1.0, -0.5)])
def test_odometry_in_enu_and_ned(convention, z_m, vz_mps, depth_m, velocity_mps):
    source = DepthSource('odometry', convention=convention)
    reading = source.odometry(z_m, 0.0009, vz_mps, S, S)
    assert (reading.depth_m, reading.velocity_mps) == (depth_m, velocity_mps)
    assert reading.noise_std_m == pytest.approx(0.03, rel=1e-12)
    assert source.odometry(z_m - 1.0, -1.0, vz_mps, 2 * S, 2 * S).noise_std_m is None


@pytest.mark.parametrize('z_m', [math.nan, math.inf, 20000.0, 200.0])
def test_hostile_odometry_is_refused(z_m):
    source = DepthSource('odometry')
    with pytest.raises(ReadingRefused, match='odometry z'):
        source.odometry(z_m, 0.0, 0.0, S, S)
    assert source.last is None and source.refused['value'] == 1


def test_an_older_or_repeated_stamp_is_refused_and_counted():
    source = DepthSource('pressure')
    source.pressure(111376.81625, 0.0, 5 * S, 5 * S)
    for stamp in (4 * S, 5 * S):
        with pytest.raises(ReadingRefused, match='not newer than the last one'):
            source.pressure(121428.6325, 0.0, stamp, 5 * S)
    assert source.refused['older'] == 2 and source.last.stamp_ns == 5 * S


def test_a_stamp_more_than_the_tolerance_ahead_is_refused_one_step_ahead_is_not():
    source = DepthSource('pressure', future_tolerance_ns=STEP)
    assert source.pressure(111376.81625, 0.0, S + STEP, S).stamp_ns == S + STEP
    with pytest.raises(ReadingRefused, match='in the future'):
        source.pressure(111376.81625, 0.0, S + 3 * STEP, S + STEP // 2)
    assert source.refused['future'] == 1 and source.last.stamp_ns == S + STEP


def test_the_clock_going_back_forgets_the_last_stamp():
    source = DepthSource('pressure')
    source.pressure(111376.81625, 0.0, 100 * S, 100 * S)
    assert source.pressure(111376.81625, 0.0, S, S).stamp_ns == S


def test_zero_depth_takes_the_last_reading_as_the_surface():
    source = DepthSource('pressure')
    with pytest.raises(ReadingRefused, match='no pressure reading'):
        source.zero_depth()
    source.pressure(102000.0, 0.0, S, S)
    assert '102000 Pa' in source.zero_depth()
    assert source.pressure(102000.0 + RHO_G * 2.0, 0.0, 2 * S, 2 * S).depth_m == (
        pytest.approx(2.0, abs=1e-9))
    with pytest.raises(ReadingRefused, match='only a pressure source'):
        DepthSource('odometry').zero_depth()


@pytest.mark.parametrize(('kind', 'convention'), [('sonar', 'enu'), ('odometry', 'nwu')])
def test_unknown_sources_and_conventions_are_refused(kind, convention):
    with pytest.raises(ValueError, match='must be one of'):
        DepthSource(kind, convention=convention)


def test_the_loop_judges_a_stamped_reading_by_its_stamp():
    loop = ControlLoop(DepthModel(), STEP, 'feedforward', depth_timeout_s=1.0)
    assert loop.on_depth(5.0, 10 * S, stamp_ns=8 * S) is None
    loop.tick(10 * S)
    assert loop.depth_age_s == pytest.approx(2.0) and loop.depth_stale


def test_a_stated_noise_weighs_the_reading_in_the_filter():
    def corrected(noise_std_m):
        filt = DepthKalmanFilter(DepthModel(), 0.1, (10.0, 0.0, 0.0), FilterNoise(0.05))
        filt.predict(0.0)
        assert filt.update(10.1, noise_std_m)
        return filt.estimate[0]
    assert corrected(0.05) == corrected(None)
    assert 10.0 < corrected(1.0) < corrected(None) < corrected(0.001) < 10.1
    assert np.isfinite(corrected(1e-6))


def test_the_mission_runner_offers_the_sources_the_nodes_read():
    from subdive_ros.mission.runner import DEPTH_SOURCES
    assert DEPTH_SOURCES == SOURCES
