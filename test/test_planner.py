"""Method choice and fallback: fitted where the laws apply, search elsewhere, and why."""

import pytest
from subdive_ros.exponential_profile import ExponentialProfile
from subdive_ros.fitted_laws import load_laws
from subdive_ros.model import DepthModel
from subdive_ros.plan import held_command, Plan, plan_from_fields
from subdive_ros.planner import plan_maneuver
from subdive_ros.search import ManeuverRequest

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
