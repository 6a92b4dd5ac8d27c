"""
Plain tests of ``control_loop`` (no rclpy): switching, restart, feedback, watchdog, invariant.

The property test drives the loop with random and hostile plans, clock times, depth
readings and limits, and checks the one thing that must always hold: the command is
finite and within ``+-u_max``.
"""

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
from subdive_ros.control.control_loop import clamp, ControlLoop
from subdive_ros.control.tracking_controller import feedback_law, gain_schedule
from subdive_ros.core.disturbances import WaterConditions, WaterPlant
from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import held_command, plan_from_fields
from subdive_ros.core.planner import plan_maneuver, replan
from subdive_ros.core.search import ManeuverRequest

MODEL = DepthModel()
U_MAX = MODEL.u_max
PERIOD_NS = 100_000_000
PERIOD_S = 0.1
START_NS = 1_000_000_000
FIRST = plan_maneuver(ManeuverRequest(300.0, u_limit=0.8 * U_MAX), 'search')
SWITCH = replan(FIRST.trajectory, 0.4 * FIRST.trajectory.duration_s + 0.0123, 150.0)
"""A continuous replan whose switch falls inside a control period."""
MARGIN_PLAN = plan_maneuver(ManeuverRequest(10.0, 0.06, u_limit=0.7 * U_MAX), 'search')
FITTED = plan_maneuver(ManeuverRequest(100.0), 'fitted', load_laws())
MIN_TIME = plan_maneuver(ManeuverRequest(40.0), 'min-time')
FIRST_READING = ('info', 'depth stream fresh: first reading')
ROUGH_WATER = WaterConditions(gauge_noise_std_m=0.05, constant_disturbance_mps3=0.1 * U_MAX,
                              plant_damping_per_s=1.2 * MODEL.damping_per_s)


def _flown(plan):
    """Return the trajectory a controller flies: the plan rebuilt from its fields."""
    return plan_from_fields(plan.to_fields(), MODEL).trajectory


def _switch_ns():
    """Return the replan's start time [ns] on the loop's clock."""
    return START_NS + round(SWITCH.switch_after_start_s * 1e9)


def test_replan_is_pending_until_its_start_then_flown_without_a_step():
    loop = ControlLoop(MODEL, PERIOD_NS)
    assert loop.offer_plan(FIRST.to_fields(), START_NS) == 'in force'
    assert loop.offer_plan(SWITCH.plan.to_fields(), _switch_ns()) == 'pending'
    old, new = _flown(FIRST), _flown(SWITCH.plan)
    switch_ns = _switch_ns()
    ticks = np.arange(switch_ns // PERIOD_NS - 50, switch_ns // PERIOD_NS + 50) * PERIOD_NS
    commands = [loop.tick(int(t)).u for t in ticks]
    inside = int(np.flatnonzero(ticks < switch_ns)[-1])
    before_s, after_s = (switch_ns - ticks[inside]) * 1e-9, (ticks[inside + 1] - switch_ns) * 1e-9
    spliced = (held_command(old, (ticks[inside] - START_NS) * 1e-9, before_s) * before_s
               + held_command(new, 0.0, after_s) * after_s) / PERIOD_S
    assert 0.0 < before_s < PERIOD_S
    assert commands[inside] == pytest.approx(spliced, rel=1e-12)
    assert commands[inside - 1] == pytest.approx(
        held_command(old, (ticks[inside - 1] - START_NS) * 1e-9, PERIOD_S), rel=1e-12)
    assert commands[inside + 1] == pytest.approx(
        held_command(new, (ticks[inside + 1] - switch_ns) * 1e-9, PERIOD_S), rel=1e-12)
    fine = np.arange(ticks[0], ticks[-1], 1_000_000)
    u_ref = np.where(fine < switch_ns, old.u((fine - START_NS) * 1e-9),
                     new.u((fine - switch_ns) * 1e-9))
    slope_step = np.max(np.abs(np.diff(u_ref))) * (PERIOD_NS / 1_000_000)
    assert np.max(np.abs(np.diff(commands))) <= 1.01 * slope_step
    assert loop.active.fields == SWITCH.plan.to_fields() and loop.pending is None
    assert loop.switches == 1


def test_newer_plan_replaces_a_pending_one_and_an_earlier_stamp_takes_force():
    loop = ControlLoop(MODEL, PERIOD_NS)
    loop.offer_plan(FIRST.to_fields(), START_NS)
    assert loop.offer_plan(FITTED.to_fields(), START_NS + 10**12) == 'pending'
    assert loop.offer_plan(SWITCH.plan.to_fields(), _switch_ns()) == 'pending'
    assert loop.pending.start_ns == _switch_ns()
    assert loop.offer_plan(SWITCH.plan.to_fields(), _switch_ns()) == 'unchanged'
    same_start = plan_maneuver(ManeuverRequest(300.0), 'search')  # from FIRST's start state
    assert loop.offer_plan(same_start.to_fields(), START_NS) == 'in force'
    assert loop.pending is None and loop.active.plan.u_limit == U_MAX


def test_a_plan_that_would_make_the_reference_jump_is_refused_until_the_end():
    loop = ControlLoop(MODEL, PERIOD_NS)
    loop.offer_plan(FIRST.to_fields(), START_NS)
    for start_ns in (START_NS, START_NS + 100 * 10**9):
        with pytest.raises(ValueError, match='jump'):
            loop.offer_plan(FITTED.to_fields(), start_ns)  # at rest at 100 m: not the reference
    assert loop.active.plan.u_limit == 0.8 * U_MAX and loop.pending is None
    after_the_end = START_NS + round(FIRST.trajectory.duration_s * 1e9) + PERIOD_NS
    assert loop.offer_plan(FITTED.to_fields(), after_the_end) == 'pending'


def test_a_restarted_loop_resumes_at_the_plan_time():
    t_ns = START_NS + 123_400_000_000
    for mode in ('feedforward', 'feedback'):
        loop = ControlLoop(MODEL, PERIOD_NS, mode)
        loop.offer_plan(FITTED.to_fields(), START_NS)
        loop.on_depth(float(FITTED.trajectory.states(123.4)[0]), t_ns)
        assert loop.tick(t_ns).u == pytest.approx(
            held_command(_flown(FITTED), 123.4, PERIOD_S), rel=1e-9)


def _fly(mode, water, hold_s, readings_until_s=np.inf, start_ns=START_NS):
    """Fly ``MARGIN_PLAN`` on a ``WaterPlant``; return the loop, final depth, commands, events."""
    loop = ControlLoop(MODEL, PERIOD_NS, mode, depth_timeout_s=1.0)
    loop.offer_plan(MARGIN_PLAN.to_fields(), start_ns)
    plant = WaterPlant(water, MODEL, PERIOD_S, (10.0, 0.0, 0.0), 1)
    end_s = start_ns * 1e-9 + MARGIN_PLAN.trajectory.duration_s + hold_s
    results = []
    for k in range(round(end_s / PERIOD_S) + 1):
        if k * PERIOD_S < readings_until_s:
            loop.on_depth(plant.measure_depth_m(), k * PERIOD_NS)
        results.append(loop.tick(k * PERIOD_NS))
        plant.step(results[-1].u)
    return loop, plant.state[0], results


def test_feedback_surfaces_in_rough_water_and_feedforward_drifts():
    _, closed, closed_ticks = _fly('feedback', ROUGH_WATER, 60.0)
    _, opened, open_ticks = _fly('feedforward', ROUGH_WATER, 60.0)
    assert abs(closed) < 0.1 and abs(opened) > 1.0
    assert max(abs(r.u) for r in closed_ticks + open_ticks) <= U_MAX


def test_the_feedback_gain_starts_soft_and_is_timed_from_the_filters_start():
    loop = ControlLoop(MODEL, PERIOD_NS, 'feedback', depth_timeout_s=1.0)
    loop.offer_plan(MARGIN_PLAN.to_fields(), START_NS)
    plant = WaterPlant(ROUGH_WATER, MODEL, PERIOD_S, (10.0, 0.0, 0.0), 1)
    schedule, used = gain_schedule(MODEL, PERIOD_S), set()
    for k in range(round(500.0 / PERIOD_S)):
        loop.on_depth(plant.measure_depth_m(), k * PERIOD_NS)
        result = loop.tick(k * PERIOD_NS)
        plant.step(result.u)
        if result.feedback:
            gain = schedule.gain((k * PERIOD_NS - START_NS) * 1e-9)
            estimate = loop._filter.estimate
            expected = feedback_law(result.u_ff, result.reference, estimate[:3], estimate[3],
                                    gain, U_MAX)
            assert result.u == expected
            used.add(tuple(gain))
    assert {tuple(schedule.soft), tuple(schedule.full)} <= used and len(used) > 1000


def test_depth_watchdog_falls_back_to_the_feedforward_and_recovers():
    loop, _, results = _fly('feedback', ROUGH_WATER, -100.0, readings_until_s=100.0)
    events = [(k, level, text) for k, r in enumerate(results) for level, text in r.events]
    stale = [(k, text) for k, level, text in events if level == 'error' and 'stale' in text]
    assert len(stale) == 1 and 100.0 < stale[0][0] * PERIOD_S <= 101.0 + 1e-9
    assert all(r.u == r.u_ff and not r.feedback for r in results[stale[0][0]:])
    assert loop.status()['depth_status'] == 'stale'
    loop.on_depth(5.0, len(results) * PERIOD_NS)
    back = loop.tick(len(results) * PERIOD_NS)
    assert back.feedback and any('back' in text for _, text in back.events)


@pytest.mark.parametrize('reading', [float('nan'), float('inf'), -float('inf'), 1e12, -1e12])
def test_hostile_depth_readings_are_refused(reading):
    loop = ControlLoop(MODEL, PERIOD_NS, 'feedback')
    loop.offer_plan(MARGIN_PLAN.to_fields(), START_NS)
    for k in range(10, 40):
        assert loop.on_depth(reading, k * PERIOD_NS) is not None
        result = loop.tick(k * PERIOD_NS)
        assert np.isfinite(result.u) and abs(result.u) <= U_MAX
    assert loop.refused_readings == 30 and loop.depth_stale


def test_clamp_is_the_last_defence():
    assert clamp(float('nan'), U_MAX) == 0.0 and clamp(None, U_MAX) == 0.0
    assert clamp(1.0, U_MAX) == U_MAX and clamp(-1.0, U_MAX) == -U_MAX


_PLANS = [plan.to_fields() for plan in (FIRST, SWITCH.plan, MARGIN_PLAN, FITTED, MIN_TIME)]
_HOSTILE = st.sampled_from([float('nan'), float('inf'), -float('inf'), 1e12, -1e12, 0.0,
                            -0.0, 1e-300, 5e-324, 1e308])
_NUMBER = st.one_of(st.floats(allow_nan=True, allow_infinity=True), _HOSTILE,
                    st.floats(-200.0, 11000.0))


@st.composite
def _plan_fields(draw):
    """Draw a real plan's fields, possibly tampered with."""
    fields = dict(draw(st.sampled_from(_PLANS)))
    for _ in range(draw(st.integers(0, 2))):
        key = draw(st.sampled_from(sorted(fields) + ['junk']))
        change = draw(st.sampled_from(['scale', 'set', 'drop']))
        if change == 'drop':
            fields.pop(key, None)
        elif change == 'set':
            fields[key] = draw(_NUMBER)
        elif key in fields:
            fields[key] *= draw(st.floats(0.5, 1.5))
    return fields


_EVENT = st.one_of(
    st.tuples(st.just('plan'), _plan_fields(),
              st.integers(-10**9, 2 * 10**12) | st.sampled_from([0, 2**63])),
    st.tuples(st.just('depth'), _NUMBER),
    st.tuples(st.just('u_max'), st.floats(1e-9, 1e-3)),
    st.tuples(st.just('tick'), st.sampled_from([PERIOD_NS] * 8 + [0, -PERIOD_NS, 37, 10**12])),
    st.tuples(st.just('ticks'), st.integers(1, 400)))


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mode=st.sampled_from(['feedforward', 'feedback']),
       period_ns=st.sampled_from([PERIOD_NS, 10_000_000, 1_000_000_000]),
       depth_timeout_s=st.floats(1e-3, 100.0),
       start_s=st.floats(0.0, 500.0),
       events=st.lists(_EVENT, max_size=30))
def test_property_the_command_is_always_finite_and_within_u_max(mode, period_ns,
                                                                depth_timeout_s, start_s,
                                                                events):
    loop = ControlLoop(MODEL, period_ns, mode, depth_timeout_s)
    now_ns, true_depth = round(start_s * 1e9), 100.0
    for event in events:
        if event[0] == 'plan':
            try:
                loop.offer_plan(event[1], event[2])
            except ValueError:
                pass
        elif event[0] == 'depth':
            loop.on_depth(event[1], now_ns)
        elif event[0] == 'u_max':
            loop.u_max = event[1]
        else:
            steps = [event[1]] if event[0] == 'tick' else [period_ns] * event[1]
            for step in steps:
                now_ns = max(0, now_ns + step)
                loop.on_depth(true_depth, now_ns)
                u = loop.tick(now_ns).u
                assert isinstance(u, float) and np.isfinite(u) and abs(u) <= loop.u_max


@pytest.mark.parametrize('mode', ['feedforward', 'feedback'])
def test_the_wall_clock_watchdog_sees_a_stopped_clock_and_the_readings_return(mode):
    loop = ControlLoop(MODEL, PERIOD_NS, mode, depth_timeout_s=1.0, depth_timeout_wall_s=2.0)
    loop.offer_plan(FITTED.to_fields(), START_NS)
    loop.on_depth(100.0, 10 * PERIOD_NS, wall_s=50.0)
    assert loop.tick(10 * PERIOD_NS, wall_s=50.0).events == (FIRST_READING,)
    assert loop.watch_wall(51.9) == [] and not loop.depth_stale  # the clock stopped here
    [(level, text)] = loop.watch_wall(52.5)
    assert level == ('error' if mode == 'feedback' else 'warn') and 'stale' in text
    assert '2.500 s wall' in text and loop.depth_stale
    assert loop.status()['depth_status'] == 'stale'
    assert loop.status()['depth_wall_age_s'] == pytest.approx(2.5)
    assert loop.watch_wall(60.0) == []  # reported once
    loop.on_depth(100.0, 11 * PERIOD_NS, wall_s=60.5)
    back = loop.tick(11 * PERIOD_NS, wall_s=60.5)
    assert [level for level, _ in back.events] == ['info'] and not loop.depth_stale


def test_the_simulated_age_alone_still_makes_the_stream_stale():
    loop = ControlLoop(MODEL, PERIOD_NS, 'feedback', depth_timeout_s=1.0)
    loop.on_depth(100.0, 0, wall_s=0.0)
    events = [e for k in range(1, 13) for e in loop.tick(k * PERIOD_NS, wall_s=k * 1e-3).events]
    assert events[0] == FIRST_READING
    assert [level for level, _ in events[1:]] == ['error'] and loop.depth_stale


@pytest.mark.parametrize('mode', ['feedforward', 'feedback'])
def test_the_first_reading_is_an_event_and_a_filter_tick_without_a_reading_is_counted(mode):
    loop = ControlLoop(MODEL, PERIOD_NS, mode)
    loop.offer_plan(FITTED.to_fields(), START_NS)
    assert loop.tick(0).events == ()
    events, depth_m = [], FITTED.trajectory.states(0.0)[0]
    for k in range(1, 40):
        if k != 25:  # one tick of the flight without its reading
            loop.on_depth(depth_m, k * PERIOD_NS)
        events.extend(loop.tick(k * PERIOD_NS).events)
    assert events == [FIRST_READING]
    assert loop.predicted_ticks == (1 if mode == 'feedback' else 0)
    assert loop.status()['predicted_ticks'] == loop.predicted_ticks


def test_a_switch_whose_start_has_passed_is_refused_and_the_plan_in_force_goes_on():
    loop = ControlLoop(MODEL, PERIOD_NS)
    loop.offer_plan(FIRST.to_fields(), START_NS)
    switch_ns = _switch_ns()
    tick_ns = (switch_ns // PERIOD_NS) * PERIOD_NS  # the tick whose period holds the switch
    before = loop.tick(tick_ns).u
    with pytest.raises(ValueError, match='late plan'):
        loop.offer_plan(SWITCH.plan.to_fields(), switch_ns)
    assert loop.late_plans == 1 and loop.pending is None and loop.active.start_ns == START_NS
    assert loop.tick(tick_ns + PERIOD_NS).u == pytest.approx(
        held_command(_flown(FIRST), (tick_ns + PERIOD_NS - START_NS) * 1e-9, PERIOD_S),
        rel=1e-12)
    assert before != 0.0


def test_a_halt_drops_the_plans_commands_0_and_refuses_plans_until_resumed():
    loop = ControlLoop(MODEL, PERIOD_NS, 'feedback')
    loop.offer_plan(FITTED.to_fields(), START_NS)
    assert loop.tick(START_NS + 50 * PERIOD_NS).u != 0.0
    events = loop.halt('clock jumped back 5.000 s to t=0.100 s')
    assert events and events[0][0] == 'error' and 'plan dropped' in events[0][1]
    assert loop.active is None and loop.dropped_plans == 1
    result = loop.tick(PERIOD_NS)
    assert (result.u, result.phase, result.events) == (0.0, 'halted', ())
    with pytest.raises(ValueError, match='clock is not trusted'):
        loop.offer_plan(FITTED.to_fields(), 10 * START_NS)
    assert loop.halt('again') == []  # nothing left to drop: nothing reported again
    loop.resume()
    assert loop.offer_plan(FITTED.to_fields(), 10 * START_NS) == 'in force'


def _fly_on_a_late_clock(plan, late_ns, correct=True, issue_delay_ns=None, told=True):
    """
    Fly ``plan`` (feedforward) on ticks late by ``late_ns[k]``; return the final true state.

    The plant is exact and holds each command from its issue to the next one's, as a
    vehicle does on the wall clock; a tick that comes more than a period late skips the
    periods it missed, as rcl's timers do. ``issue_delay_ns[k]``: how long after its tick
    the command goes out (the tick's work), ``told`` to the loop (``issued``) or not.
    ``correct=False`` flies the plain feedforward (the correction off, as on simulated
    time) to show what the correction is for.
    """
    loop = ControlLoop(MODEL, PERIOD_NS, correct_late_ticks=correct)
    loop.offer_plan(plan.to_fields(), START_NS)
    transitions = {}
    state, t_ns, u, k = np.array([plan.to_fields()['start_depth'], 0.0, 0.0]), 0, 0.0, 0
    end_ns = START_NS + round((plan.trajectory.duration_s + 30.0) * 1e9)
    while t_ns < end_ns:
        k += 1
        fire_ns = max(k * PERIOD_NS + int(late_ns[k]), t_ns + 1)
        k = max(k, fire_ns // PERIOD_NS)
        issue_ns = fire_ns + (0 if issue_delay_ns is None else int(issue_delay_ns[k]))
        interval_ns = issue_ns - t_ns
        if interval_ns not in transitions:
            transitions[interval_ns] = MODEL.zoh_matrices(interval_ns * 1e-9)
        state = transitions[interval_ns][:, :3] @ state + transitions[interval_ns][:, 3] * u
        t_ns, u = issue_ns, loop.tick(fire_ns).u
        if told:
            loop.issued(issue_ns)
        assert abs(u) <= U_MAX
    return state


def test_late_ticks_are_corrected_and_on_time_ones_give_the_plan_command_bit_for_bit():
    plan = plan_maneuver(ManeuverRequest(0.5))
    ticks = round(plan.trajectory.duration_s / PERIOD_S) + 400
    rng = np.random.default_rng(7)
    late_ns = np.where(rng.random(ticks) < 0.1, np.round(np.abs(rng.normal(0.0, 2.0, ticks)))
                       * 1e6, 0.0)  # 10 % of the ticks late by milliseconds ...
    late_ns += np.where(rng.random(ticks) < 0.01, rng.integers(1, 50, ticks) * 1e7, 0.0)
    on_time = _fly_on_a_late_clock(plan, np.zeros(ticks))  # ... and 1 % by up to 0.5 s
    corrected = _fly_on_a_late_clock(plan, late_ns)
    plain = _fly_on_a_late_clock(plan, late_ns, correct=False)
    assert abs(corrected[0] - on_time[0]) < 1e-5
    assert abs(plain[0] - on_time[0]) > 1e-4  # what the correction removes
    work_ns = np.round(np.abs(rng.normal(0.0, 3.0, ticks)) * 1e6)  # commands out ms late
    told = _fly_on_a_late_clock(plan, late_ns, issue_delay_ns=work_ns)
    untold = _fly_on_a_late_clock(plan, late_ns, issue_delay_ns=work_ns, told=False)
    assert abs(told[0] - on_time[0]) < 1e-5
    assert abs(untold[0] - on_time[0]) > 1e-4  # what telling the loop removes
    loop = ControlLoop(MODEL, PERIOD_NS, correct_late_ticks=True)
    loop.offer_plan(plan.to_fields(), START_NS)
    for k in range(1, ticks):
        result = loop.tick(k * PERIOD_NS)
        assert result.u == result.u_ff  # on time: no correction, not even a round-off


def test_a_feedback_tick_on_the_lockstep_clock_awaits_its_reading():
    """A reading sent after the last command (system clock) is this tick's; else wait."""
    loop = ControlLoop(MODEL, PERIOD_NS, 'feedback', reading_period_ns=2 * PERIOD_NS)
    loop.offer_plan(FITTED.to_fields(), START_NS)
    loop.tick(0)
    loop.issued(0, sent_ns=1000)
    assert not loop.awaits_reading(2 * PERIOD_NS)  # no reading has come: nothing to wait for
    loop.on_depth(100.0, 0, sent_ns=900)  # the reading of t=0, late: sent before the command
    assert loop.awaits_reading(2 * PERIOD_NS)
    assert not loop.awaits_reading(3 * PERIOD_NS)  # no reading is due at an odd tick
    loop.on_depth(float('nan'), 0, sent_ns=1100)  # this tick's, refused: it came all the same
    assert not loop.awaits_reading(2 * PERIOD_NS)
    loop.tick(2 * PERIOD_NS)
    loop.issued(2 * PERIOD_NS, sent_ns=2000)
    loop.on_depth(100.0, 2 * PERIOD_NS, sent_ns=2100)  # the next tick's, early
    assert not loop.awaits_reading(4 * PERIOD_NS)
    loop.tick(4 * PERIOD_NS)
    loop.issued(4 * PERIOD_NS, sent_ns=3000)
    assert loop.awaits_reading(6 * PERIOD_NS)
    [(level, text)] = loop.reading_overdue(6 * PERIOD_NS, 0.25)
    assert level == 'warn' and 't=0.600 s' in text and loop.status()['overdue_readings'] == 1
    loop.tick(6 * PERIOD_NS)
    loop.issued(6 * PERIOD_NS, sent_ns=4000)
    assert not loop.awaits_reading(8 * PERIOD_NS)  # a stream that stopped costs one wait
    loop.on_depth(100.0, 6 * PERIOD_NS, sent_ns=4100)
    loop.tick(8 * PERIOD_NS)
    loop.issued(8 * PERIOD_NS, sent_ns=5000)
    assert loop.awaits_reading(10 * PERIOD_NS)
    loop.halt('clock jumped back')
    assert not loop.awaits_reading(10 * PERIOD_NS)


@pytest.mark.parametrize('mode, reading_period_ns', [('feedforward', PERIOD_NS),
                                                     ('feedback', 0)])
def test_no_tick_awaits_a_reading_in_feedforward_or_without_a_sensor_period(
        mode, reading_period_ns):
    loop = ControlLoop(MODEL, PERIOD_NS, mode, reading_period_ns=reading_period_ns)
    loop.offer_plan(FITTED.to_fields(), START_NS)
    loop.tick(0)
    loop.issued(0, sent_ns=1000)
    loop.on_depth(100.0, 0, sent_ns=900)
    assert not loop.awaits_reading(PERIOD_NS)


def test_a_reading_period_that_is_not_whole_nanoseconds_is_refused():
    with pytest.raises(ValueError, match='reading period'):
        ControlLoop(MODEL, PERIOD_NS, 'feedback', reading_period_ns=0.1)
