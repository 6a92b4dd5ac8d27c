"""Plain tests of ``control.failsafe`` (no rclpy): a stop to rest from anywhere, then a hold."""

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from subdive_ros.control.failsafe import Failsafe, HOLDING, STOPPING
from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.planner import plan_maneuver
from subdive_ros.core.search import ManeuverRequest
from subdive_ros.core.stops import stop_bound

MODEL = DepthModel()
U_MAX = MODEL.u_max
STEP_S = 0.1
PLAN = plan_maneuver(ManeuverRequest(100.0), 'fitted', load_laws()).trajectory


def fly(failsafe, state, u_held, seconds):
    """Engage ``failsafe`` at ``state`` and fly it for ``seconds``: times, states, commands."""
    failsafe.engage(0.0, state, u_held)
    times, states, commands = [0.0], [np.asarray(state, float)], []
    x = np.asarray(state, float)
    for k in range(round(seconds / STEP_S)):
        u = failsafe.command(k * STEP_S, x, STEP_S)
        x = MODEL.step_held(x, u, STEP_S)
        times.append((k + 1) * STEP_S)
        states.append(x)
        commands.append(u)
    return np.array(times), np.array(states), np.array(commands)


@pytest.mark.parametrize('share', [0.05, 0.25, 0.5, 0.75, 0.95])
def test_from_a_point_of_the_plan_it_stops_within_the_bound_and_holds(share):
    since_s = share * PLAN.duration_s
    state = PLAN.states(since_s)
    bound = stop_bound(ManeuverRequest(*state[:1], state[0], state[1], state[2]))
    failsafe = Failsafe(MODEL, U_MAX, STEP_S)
    times, states, commands = fly(failsafe, state, float(PLAN.u(since_s)),
                                  1.01 * bound.total_time_s + 60.0)
    assert failsafe.phase == HOLDING
    assert failsafe.stop_duration_s <= 1.01 * bound.total_time_s
    assert np.max(np.abs(commands)) <= U_MAX and np.min(states[:, 0]) >= 0.0
    rest = times >= failsafe.stop_duration_s + STEP_S
    assert np.max(np.abs(states[rest, 1])) < 1e-6
    assert np.ptp(states[rest, 0]) < 1e-5
    assert states[-1, 0] == pytest.approx(failsafe.hold_depth_m, abs=1e-5)


def test_the_first_command_continues_the_command_held():
    since_s = 0.3 * PLAN.duration_s
    u_held = float(PLAN.u(since_s))
    failsafe = Failsafe(MODEL, U_MAX, STEP_S)
    failsafe.engage(0.0, PLAN.states(since_s), u_held)
    assert failsafe.phase == STOPPING
    assert abs(failsafe.command(0.0, PLAN.states(since_s), 1e-4) - u_held) < 1e-3 * U_MAX


def test_at_rest_it_holds_where_it_is_with_no_command():
    failsafe = Failsafe(MODEL, U_MAX, STEP_S)
    assert failsafe.engage(0.0, (42.0, 0.0, 0.0), 0.0).startswith('at rest')
    assert failsafe.phase == HOLDING and failsafe.hold_depth_m == 42.0
    assert failsafe.command(0.0, (42.0, 0.0, 0.0), STEP_S) == 0.0
    assert failsafe.command(1.0, (42.1, 0.0, 0.0), STEP_S) < 0.0  # pushed down: it rises back


def test_rising_too_fast_to_stop_below_the_surface_it_flies_the_fastest_stop_and_says_so():
    failsafe = Failsafe(MODEL, U_MAX, STEP_S)
    note = failsafe.engage(0.0, (0.5, -0.3, 0.0), 0.0)
    assert 'rising too fast' in note and 'fastest stop' in note
    times, states, commands = fly(failsafe, (0.5, -0.3, 0.0), 0.0, 400.0)
    assert np.max(np.abs(commands)) <= U_MAX
    assert np.max(np.abs(states[-10:, 1])) < 1e-6


def test_a_command_held_beyond_its_own_limit_starts_the_stop_at_its_limit():
    failsafe = Failsafe(MODEL, 0.5 * U_MAX, STEP_S)
    state = PLAN.states(0.2 * PLAN.duration_s)
    _, _, commands = fly(failsafe, state, U_MAX, 600.0)
    assert np.max(np.abs(commands)) <= 0.5 * U_MAX


def test_release_disengages():
    failsafe = Failsafe(MODEL, U_MAX, STEP_S)
    failsafe.engage(0.0, PLAN.states(100.0), 0.0)
    failsafe.release()
    assert not failsafe.engaged and failsafe.phase is None


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 1000.0), st.floats(-0.5, 0.5), st.floats(-0.005, 0.005),
       st.floats(-1.0, 1.0))
def test_property_every_command_is_within_u_max(depth, velocity, acceleration, share):
    failsafe = Failsafe(MODEL, U_MAX, STEP_S)
    failsafe.engage(0.0, (depth, velocity, acceleration), share * U_MAX)
    x = np.array([depth, velocity, acceleration])
    for k in range(50):
        u = failsafe.command(k * STEP_S, x, STEP_S)
        assert np.isfinite(u) and abs(u) <= U_MAX
        x = MODEL.step_held(x, u, STEP_S)
