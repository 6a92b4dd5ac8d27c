"""Method choice and fallback: fitted where the laws apply, search elsewhere, and why."""

from hypothesis import example, given, settings, strategies as st
from numpy.testing import assert_allclose
import pytest
from subdive_ros.core.exponential_profile import ExponentialProfile
from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import held_command, Plan, plan_from_fields
from subdive_ros.core.planner import plan_maneuver, plan_to_rest, plan_to_surface, replan
from subdive_ros.core.search import ManeuverRequest, NoAdmissibleProfile

LAWS = load_laws()
MODEL = DepthModel()


def test_fitted_laws_are_used_inside_their_range():
    plan = plan_maneuver(ManeuverRequest(250.0), 'fitted', LAWS)
    assert plan.method == 'fitted'
    assert plan.trajectory.max_abs_u <= MODEL.u_max


@pytest.mark.parametrize('request_, reason', [
    (ManeuverRequest(50.0), 'outside the fitted range'),
    (ManeuverRequest(2000.0), 'outside the fitted range'),
    (ManeuverRequest(300.0, start_velocity_mps=0.1), 'not at rest'),
    (ManeuverRequest(300.0, target_depth_m=50.0), 'not the surface'),
])
def test_search_is_the_fallback_and_the_note_says_why(request_, reason):
    plan = plan_maneuver(request_, 'fitted', LAWS)
    assert plan.method == 'search'
    assert reason in plan.note
    assert plan.trajectory.max_abs_u <= MODEL.u_max


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match='unknown method'):
        plan_maneuver(ManeuverRequest(100.0), 'guess', LAWS)


def test_plan_fields_round_trip_and_limits_are_checked():
    plan = plan_maneuver(ManeuverRequest(100.0), 'search', LAWS)
    fields = plan.to_fields()
    again = plan_from_fields(fields, MODEL)
    assert isinstance(again, Plan) and again.method == 'search'
    assert again.trajectory.t_f_s == plan.trajectory.t_f_s
    shorter = ExponentialProfile(fields['t_f'] * 0.9, fields['k'] / 0.9, 100.0)
    too_fast = {**fields, **shorter.to_fields()}  # same shape, 10 % faster: over u_max
    with pytest.raises(ValueError, match='beyond its limit'):
        plan_from_fields(too_fast, MODEL)
    for broken in ({**fields, 'format_version': 2.0}, {**fields, 'family': 9.0},
                   {**fields, 'method': 7.0}, {**fields, 'u_limit': 1.0},
                   {**fields, 't_f': float('nan')}):
        with pytest.raises(ValueError):
            plan_from_fields(broken, MODEL)


def test_held_command_is_the_period_mean_and_within_the_limit():
    trajectory = plan_maneuver(ManeuverRequest(100.0), 'search', LAWS).trajectory
    for t0 in (0.0, 123.4, trajectory.t_f_s - 0.1):
        held = held_command(trajectory, t0, 0.1)
        assert abs(held) <= MODEL.u_max
        assert held == pytest.approx(float(trajectory.u(t0 + 0.05)), rel=1e-3, abs=1e-12)


ACTIVE = plan_maneuver(ManeuverRequest(300.0), 'search', LAWS).trajectory


@settings(max_examples=25, deadline=None)
@given(fraction=st.floats(0.0, 0.98), target=st.floats(0.0, 800.0))
def test_a_replan_in_flight_keeps_the_command_continuous(fraction, target):
    switch_requested = fraction * ACTIVE.t_f_s
    # From anywhere along this plan some switch within the replan's delays has a plan (the
    # command continuous or, failing that, stepped): a refusal fails the test.
    result = replan(ACTIVE, switch_requested, target)
    new = result.plan.trajectory
    assert switch_requested <= result.switch_after_start_s <= switch_requested + 120.0
    if 'continuous' in result.plan.note:
        assert result.command_jump < 1e-12
        assert float(new.u(0.0)) == pytest.approx(
            float(ACTIVE.u(result.switch_after_start_s)), abs=1e-15)
    assert new.max_abs_u <= MODEL.u_max
    assert new.min_depth_m >= -1e-9
    assert_allclose(new.states(new.duration_s), [target, 0.0, 0.0], atol=1e-8)
    # atol: round-off at the 300 m scale of the plan (seen: 9.5e-12 m near its end)
    assert_allclose(new.states(0.0), ACTIVE.states(result.switch_after_start_s), rtol=1e-9,
                    atol=1e-10)


def test_a_replan_without_a_continuous_switch_steps_within_the_limit():
    hard = 0.375 * ACTIVE.t_f_s  # from here no 8-term plan to 150 m exists
    result = replan(ACTIVE, hard, 150.0, max_delay_s=0.0)
    assert 'steps' in result.plan.note
    assert 0.0 < result.command_jump <= 2 * MODEL.u_max
    assert result.plan.trajectory.max_abs_u <= MODEL.u_max
    assert result.switch_after_start_s == hard


def test_a_replan_with_no_admissible_maneuver_says_so():
    with pytest.raises(NoAdmissibleProfile, match='plan in force continues'):
        replan(ACTIVE, 0.4 * ACTIVE.t_f_s, 150.0, max_delay_s=0.0)


def test_a_replan_after_the_maneuver_starts_from_rest_at_its_target():
    result = replan(ACTIVE, ACTIVE.t_f_s + 30.0, 200.0)
    assert_allclose(result.plan.trajectory.states(0.0), [0.0, 0.0, 0.0], atol=1e-9)
    assert 'ended' in result.plan.note


MIN_TIME_ACTIVE = plan_maneuver(ManeuverRequest(300.0), 'min-time').trajectory


@settings(max_examples=25, deadline=None)
@given(fraction=st.floats(0.0, 0.98), target=st.floats(0.0, 800.0),
       exponential=st.booleans())
@example(fraction=0.978515625, target=0.0, exponential=True)  # a few cm deep, rising
def test_a_min_time_replan_is_continuous_at_once_and_ends_at_rest(fraction, target,
                                                                  exponential):
    active = ACTIVE if exponential else MIN_TIME_ACTIVE
    switch_requested = fraction * active.duration_s
    result = replan(active, switch_requested, target, method='min-time')  # never refused
    new = result.plan.trajectory
    assert result.plan.method == 'min-time' and new.family == 'min-time'
    if 'no continuous replan' in result.plan.note:
        # Just below the surface and rising the three-pulse family can miss every
        # continuous stop: the documented fallback steps the command, within the limit.
        assert 0.0 < result.command_jump and abs(float(new.u(0.0))) <= MODEL.u_max
    elif result.switch_after_start_s == switch_requested:
        assert result.command_jump == 0.0
        assert float(new.u(0.0)) == float(active.u(switch_requested))
    assert new.max_abs_u <= MODEL.u_max and new.min_depth_m >= -1e-9  # round-off
    assert_allclose(new.states(new.duration_s), [target, 0.0, 0.0], atol=1e-8)
    assert_allclose(new.states(0.0), active.states(result.switch_after_start_s), rtol=1e-9,
                    atol=1e-10)


def test_where_the_8_term_family_has_no_continuous_replan_min_time_has_one():
    hard = 0.375 * ACTIVE.t_f_s
    result = replan(ACTIVE, hard, 150.0, max_delay_s=0.0, method='min-time')
    assert result.command_jump == 0.0 and result.switch_after_start_s == hard
    assert 'continuous' in result.plan.note


@pytest.mark.parametrize('method', ['search', 'min-time'])
def test_hold_and_surface_plans_start_from_the_reference_with_the_command_in_force(method):
    active = MIN_TIME_ACTIVE if method == 'min-time' else ACTIVE
    since = 0.2 * active.duration_s  # still speeding up (later, the plan is the fastest stop)
    hold = plan_to_rest(active, since)
    surface = plan_to_surface(active, since)
    for result in (hold, surface):
        new = result.plan.trajectory
        assert result.plan.method == 'min-time' and result.command_jump < 1e-15
        assert_allclose(new.states(0.0), active.states(result.switch_after_start_s),
                        rtol=1e-9, atol=1e-10)
        assert_allclose(new.states(new.duration_s)[1:], [0.0, 0.0], atol=1e-8)
        assert new.max_abs_u <= MODEL.u_max
    assert surface.plan.trajectory.target_depth_m == 0.0
    stop = hold.plan.trajectory.target_depth_m
    assert 0.0 < stop < float(active.states(since)[0])  # rising: it stops shallower
    if method == 'min-time':
        assert hold.switch_after_start_s == since
        for offset in (-1.0, 1.0):
            nearby = replan(active, since, stop + offset, method='min-time')
            assert nearby.plan.trajectory.duration_s > hold.plan.trajectory.duration_s
