"""Tests of the run-time rule for safety limits: tighten, never loosen, never strand."""

import math

import numpy as np
import pytest
from subdive_ros.control.control_loop import ControlLoop
from subdive_ros.control.limits import HIGHER, loosening, LOWER
from subdive_ros.control.plan_schedule import remaining_peak, stop_within
from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DEFAULT_U_MAX, DepthModel
from subdive_ros.core.plan import held_command
from subdive_ros.core.planner import plan_maneuver
from subdive_ros.core.search import ManeuverRequest


@pytest.mark.parametrize('safer, current, proposed', [
    (LOWER, 2.5e-5, 1e-5), (LOWER, 1500.0, 900.0), (LOWER, 1.0, 1.0),
    (HIGHER, 0.0, 0.3), (HIGHER, 0.2, 0.2), (LOWER, 5, 3)])
def test_a_tightening_or_no_change_is_accepted(safer, current, proposed):
    assert loosening('limit', current, proposed, safer) is None


@pytest.mark.parametrize('safer, current, proposed', [
    (LOWER, 2.5e-5, 5e-5), (LOWER, 1500.0, 11000.0), (HIGHER, 0.3, 0.0),
    (LOWER, 1.0, 1.0 + 1e-12)])
def test_a_loosening_is_refused_with_the_direction_and_the_values(safer, current, proposed):
    reason = loosening('limit', current, proposed, safer)
    verb = 'lowered' if safer == LOWER else 'raised'
    assert reason is not None and f'may only be {verb}' in reason
    assert repr(proposed) in reason and repr(current) in reason


@pytest.mark.parametrize('proposed', [math.nan, math.inf, -math.inf, 'low', None, True])
def test_a_value_that_is_not_a_finite_number_is_refused(proposed):
    assert 'not a finite number' in loosening('limit', 1.0, proposed, LOWER)


def test_an_unknown_direction_is_a_programming_error():
    with pytest.raises(ValueError, match='safer'):
        loosening('limit', 1.0, 0.5, 'smaller')


PLAN = plan_maneuver(ManeuverRequest(30.0), 'fitted', load_laws())
PERIOD_NS = 100_000_000


def test_remaining_peak_is_the_largest_held_command_from_then_on():
    trajectory = PLAN.trajectory
    since_s = 0.6 * trajectory.duration_s
    brute = max(abs(held_command(trajectory, since_s + k * 0.1, 0.1))
                for k in range(int((trajectory.duration_s - since_s) / 0.1) + 1))
    assert remaining_peak(trajectory, since_s, 0.1) == pytest.approx(brute, rel=1e-9)
    assert remaining_peak(trajectory, trajectory.duration_s + 1.0, 0.1) == 0.0


def test_a_stop_within_a_lower_limit_starts_on_the_reference_with_its_command():
    trajectory = PLAN.trajectory
    since_s = 292.5
    stop = stop_within(trajectory, since_s, 0.1 * DEFAULT_U_MAX)
    assert stop.max_abs_u <= 0.1 * DEFAULT_U_MAX and stop.min_depth_m >= 0.0
    assert np.allclose(stop.states(0.0), trajectory.states(since_s), atol=1e-9)
    assert float(stop.u(0.0)) == pytest.approx(float(trajectory.u(since_s)), abs=1e-12)


@pytest.mark.parametrize('since_s, reason', [(20.0, 'beyond'), (107.5, 'rising too fast')])
def test_no_stop_within_a_lower_limit_says_why(since_s, reason):
    with pytest.raises(ValueError, match=reason):
        stop_within(PLAN.trajectory, since_s, 0.1 * DEFAULT_U_MAX)


def loop_at(since_s):
    """Return a feedforward loop flying ``PLAN`` that has ticked up to ``since_s``."""
    loop = ControlLoop(DepthModel(), PERIOD_NS)
    loop.offer_plan(PLAN.to_fields(), 0)
    loop.tick(round(since_s * 1e9))
    return loop


def test_a_lower_limit_the_rest_of_the_plan_keeps_is_taken_as_it_is():
    loop = loop_at(PLAN.trajectory.duration_s - 0.5)
    active = loop.active
    assert loop.lower_u_max(0.5 * DEFAULT_U_MAX) == []
    assert loop.u_max == 0.5 * DEFAULT_U_MAX and loop.active is active


def test_a_lower_limit_the_plan_exceeds_is_taken_through_a_stop_from_the_next_tick():
    loop = loop_at(292.5)
    events = loop.lower_u_max(0.1 * DEFAULT_U_MAX)
    assert events and 'stopping within it' in events[0][1]
    assert loop.u_max == 0.1 * DEFAULT_U_MAX
    assert loop.pending.start_ns == round(292.5 * 1e9) + PERIOD_NS
    commands = [loop.tick(round(292.5 * 1e9) + k * PERIOD_NS).u for k in range(1, 200)]
    assert loop.active is not None and loop.active.plan.method == 'min-time'
    assert max(abs(u) for u in commands) <= 0.1 * DEFAULT_U_MAX
    assert abs(commands[0] - held_command(PLAN.trajectory, 292.6, 0.1)) < 1e-2 * DEFAULT_U_MAX


def test_a_lower_limit_with_no_stop_within_it_is_refused_and_changes_nothing():
    loop = loop_at(107.5)
    active = loop.active
    with pytest.raises(ValueError, match='rising too fast'):
        loop.lower_u_max(0.1 * DEFAULT_U_MAX)
    assert loop.u_max == DEFAULT_U_MAX and loop.active is active and loop.pending is None
