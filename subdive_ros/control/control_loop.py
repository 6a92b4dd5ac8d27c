"""
The controller's per-tick logic, free of rclpy: plans in force and pending, feedback, watchdog.

Times are integer nanoseconds of the node's clock (simulated time with ``use_sim_time``);
commands m/s^3, depths m (positive down). Each tick takes the plan in force
(``plan_schedule``: a tick whose period contains a switch holds the exact mean of the
spliced ``u_ref``, so a continuous replan gives no step in the command) and commands
either the feedforward (the paper's mode: ``clip(u_ff)``, ``u_ff`` the exact mean of
``u_ref`` over the coming period, ``plan.held_command``) or the ``tracking_controller``
law on a ``DepthKalmanFilter`` driven by the depth readings and the commands applied.
``halt`` drops the plans when the clock cannot be trusted (``clock_watch``): the node then
commands nothing and the vehicle's failsafe takes over, until ``resume``. The last step
of every tick clips to ``+-u_max`` and replaces anything not finite by 0, so the command
is always finite and within the limit.
"""

from dataclasses import dataclass

import numpy as np

from .plan_schedule import PlanSchedule
from .state_estimator import DepthKalmanFilter, FilterNoise
from .tracking_controller import feedback_law, gain_schedule, lqr_gain
from ..core.plan import held_command

MODES = ('feedforward', 'feedback')
MIN_DEPTH_M = -100.0
"""Shallowest depth reading accepted [m] (above the surface: a gauge error, not a state)."""
MAX_DEPTH_M = 11000.0
"""Deepest depth reading accepted [m] (the deepest ocean)."""
MAX_PREDICT_PERIODS = 100
"""A gap between ticks longer than this many periods restarts the filter (clock jump)."""
TIMING_TOLERATED_ERRORS = (1e-3, 1e-4, 1e-5)
"""Bryson weights of the late-tick correction (``_realize``): depth [m], velocity [m/s],
acceleration [m/s^2] deviations of the commands' realization, which has no noise."""


@dataclass(frozen=True)
class TickResult:
    """
    What one tick did.

    ``u`` the command to hold [m/s^3]; ``u_ff`` its feedforward part; ``phase`` one of
    'idle' (no plan), 'pending', 'active', 'done' for the plan in force, 'halted' (the
    clock is distrusted: no plan, nothing to command); ``since_start_s``
    and ``reference`` ``(3,)`` the time into and the reference state of the plan in force
    (``None`` without a plan); ``feedback`` whether the feedback law made ``u``;
    ``events`` ``(level, text)`` pairs to log and report, level 'info', 'warn' or 'error'.
    """

    u: float
    u_ff: float
    phase: str
    since_start_s: float
    reference: np.ndarray
    feedback: bool
    events: tuple


class ControlLoop(PlanSchedule):
    """
    The controller of one vehicle: call ``tick(now_ns)`` once per period.

    The filter starts at the reference state when the first plan starts (after a restart,
    at the reference state of the plan in force then) and runs at every tick; between
    maneuvers the feedback holds the last target at rest. A plan that uses more than 95 %
    of ``u_max`` is flown with a warning: it leaves the feedback no room.

    Depth watchdog: a reading not finite or outside ``[MIN_DEPTH_M, MAX_DEPTH_M]`` is
    refused and counted. A reading is the depth at the next tick; on the lockstep's clock a
    tick whose reading has not come yet waits for it (``awaits_reading``), so every tick
    corrects with its own reading (``predicted_ticks`` stays 0). The first reading is
    reported at once: a client waits for it before a maneuver, since the depth
    subscription matches on its own and a filter that ran without it flies differently.
    The age is judged on the node's clock at every tick (``depth_timeout_s``) and on the
    steady clock by ``watch_wall`` (``depth_timeout_wall_s``): simulated time stops with
    the plant that drives it, so without the wall rule a dead plant would leave the stream
    fresh forever. While stale, the filter predicts only and the command falls back to the
    clipped feedforward. The watchdog runs from the first tick in feedback mode, from the
    first reading in feedforward mode (where depth is only reported).
    """

    def __init__(self, model, period_ns, mode='feedforward', depth_timeout_s=1.0,
                 filter_noise=FilterNoise(), depth_timeout_wall_s=2.0,
                 correct_late_ticks=False, reading_period_ns=0):
        if mode not in MODES:
            raise ValueError(f'mode must be one of {", ".join(MODES)}, got {mode!r}')
        if not (isinstance(period_ns, int) and period_ns > 0):
            raise ValueError(f'period must be a whole number of ns > 0, got {period_ns!r}')
        if not (isinstance(reading_period_ns, int) and reading_period_ns >= 0):
            raise ValueError('the reading period must be a whole number of ns >= 0, got '
                             f'{reading_period_ns!r}')
        self.reading_period_ns = reading_period_ns
        """The sensor's period on the lockstep's clock [ns] (``awaits_reading``; 0: none)."""
        self.model = model
        self.u_max = model.u_max
        self.period_ns = period_ns
        self.period_s = period_ns * 1e-9
        self.mode = mode
        self.depth_timeout_s = check_depth_timeout(depth_timeout_s)
        self.depth_timeout_wall_s = check_depth_timeout(depth_timeout_wall_s,
                                                        'depth_timeout_wall_s')
        self._noise = filter_noise
        self._gains = gain_schedule(model, self.period_s) if mode == 'feedback' else None
        self._timing_gain = (lqr_gain(model, self.period_s, TIMING_TOLERATED_ERRORS)
                             if correct_late_ticks and mode == 'feedforward' else None)
        self._transition = model.zoh_matrices(self.period_s)
        self._deviation = np.zeros(3)
        """What the commands issued, as held, put the model off the plan's own sampled
        realization ``(3,)`` [m, m/s, m/s^2] (feedforward mode; ``_realize``)."""
        self._flown = None  # (plan in force, pending plan) of the last tick
        self.active = None
        self.pending = None
        self._filter = None
        self._filter_start_ns = None  # the filter's age sets the gain (the soft start)
        self._reading = None
        self._last_depth_ns = None
        self._watch_from_ns = None
        self._last_depth_wall_s = None
        self._watch_from_wall_s = None
        self._sim_stale = self._wall_stale = False
        self._heard = False  # whether a reading has come (its first is an event)
        self._reading_overdue = False  # a due reading did not come: ticks wait no more
        self._reading_sent_ns = None  # when the newest reading was sent [ns, system clock]
        self._answered_ns = None  # when the last command went out [ns, system clock]
        self._last_tick_ns = None
        self._last_u = 0.0
        self._previous_u = 0.0  # the command held until the last one was issued
        self._issued_ns = None  # when the last one was issued (``issued``), if told
        self.depth_stale = False
        self.depth_age_s = None
        self.depth_wall_age_s = None
        self.refused_readings = 0
        self.gated_readings = 0
        self.predicted_ticks = 0
        """Ticks of a running filter with no reading since the last tick: it only predicted."""
        self.overdue_readings = 0
        """Ticks that waited for their reading (``awaits_reading``) in vain."""
        self.switches = 0
        self.late_plans = 0
        self.dropped_plans = 0
        self.halted = None
        """Why the clock is distrusted (``halt``): no plan flown, 0 commanded; ``None``: ok."""
        self.last = None
        self._limit_plan_cache = None  # (limit, next tick, plans) -> stop (``limit_plan``)

    @property
    def feedback(self):
        """Return whether this loop adds feedback to the feedforward."""
        return self.mode == 'feedback'

    def on_depth(self, depth_m, now_ns, wall_s=None, stamp_ns=None, noise_std_m=None,
                 sent_ns=None):
        """
        Take a gauge reading received at ``now_ns``; return why it is refused, or ``None``.

        ``wall_s``: the steady clock [s] at receipt, for ``watch_wall`` (``None``: not
        judged on the wall clock). ``stamp_ns``: the time the sensor took it (a stamped
        message, ``depth_sources``), from which its age is judged (``None``: ``now_ns``);
        ``noise_std_m``: the sensor's own noise [m] for the filter (``None``: the filter's).
        ``sent_ns``: when it was sent [ns, the system clock: the DDS source timestamp], for
        ``awaits_reading`` (``None``: unknown, no tick waits for the next one).
        """
        self._reading_sent_ns = sent_ns
        if not (isinstance(depth_m, float) and np.isfinite(depth_m)
                and MIN_DEPTH_M <= depth_m <= MAX_DEPTH_M):
            self.refused_readings += 1
            return (f'depth reading {depth_m!r} refused: not a finite depth in '
                    f'[{MIN_DEPTH_M:g}, {MAX_DEPTH_M:g}] m')
        self._reading, self._reading_overdue = (depth_m, noise_std_m), False
        self._last_depth_ns = now_ns if stamp_ns is None else stamp_ns
        if wall_s is not None:
            self._last_depth_wall_s, self.depth_wall_age_s = wall_s, 0.0
            self._wall_stale = False  # reported as back by the next judgement
        return None

    def awaits_reading(self, now_ns):
        """
        Tell whether the feedback tick at ``now_ns`` must wait for its depth reading.

        In lockstep the plant publishes the reading of ``t_k`` and then ``/clock = t_k``,
        but on two topics: nothing in DDS orders their delivery, and a tick run before
        its reading came would predict only and take the reading a tick late, and every
        reading after it (a test's plant that sends the clock first showed it). A
        reading that came since the last tick does not tell which tick it is of: the
        late one of ``t_k-1`` and the early one of ``t_k`` both come between the two
        ticks. The lockstep's own order does: the plant sends the reading of ``t_k``
        only after the command of ``t_k-1`` has reached it. So the reading of this tick
        has come if the newest reading was sent (its DDS source timestamp) after the last
        command went out (``issued``), both on the system clock of this host. A tick at
        a multiple of ``reading_period_ns`` (the sensor's period on the same clock as the
        ticks) without it waits: the node runs it when a reading comes, or after a
        bounded wait with ``reading_overdue``. Only once a reading has come, and not again
        after an overdue one until a reading comes: a stream that stopped costs one wait,
        not one a tick.
        """
        return (self.reading_period_ns > 0 and self.feedback and self.active is not None
                and self.halted is None and self._last_depth_ns is not None
                and not self._reading_overdue and self._answered_ns is not None
                and self._reading_sent_ns is not None
                and self._reading_sent_ns <= self._answered_ns
                and now_ns % self.reading_period_ns == 0)

    def reading_overdue(self, now_ns, waited_s):
        """Give up waiting for the reading of ``now_ns``; return the event that says so."""
        self._reading_overdue = True
        self.overdue_readings += 1
        return [('warn', f'no depth reading for the tick at t={now_ns * 1e-9:.3f} s after '
                         f'{waited_s:g} s of wall time: flown without it (is depth_period_s '
                         "the sensor's period?)")]

    def tick(self, now_ns, wall_s=None):
        """
        Return the ``TickResult`` of the tick at ``now_ns`` (the command is always safe).

        ``wall_s``: the steady clock [s] now; the first one starts the wall-clock
        watchdog in feedback mode (``None``: not judged on the wall clock).
        """
        events = []
        if wall_s is not None and self._watch_from_wall_s is None:
            self._watch_from_wall_s = wall_s
        if self._last_tick_ns is not None and now_ns <= self._last_tick_ns:
            if self.halted is None:  # a halt has reported the clock already
                events.append(('warn', f'clock went back to t={now_ns * 1e-9:.3f} s: '
                                       'estimator restarted'))
            self._filter, self._last_depth_ns, self._watch_from_ns = None, None, None
        if self.pending is not None and self.pending.start_ns <= now_ns:
            self.active, self.pending = self.pending, None
            self.switches += 1
            events.append(('info', f'switched to the pending plan at t={now_ns * 1e-9:.3f} s'))
        phase, since_s, reference, u_ff = 'idle', None, None, 0.0
        if self.halted is not None:
            phase = 'halted'
        elif self.active is not None:
            trajectory = self.active.trajectory
            since_s = (now_ns - self.active.start_ns) * 1e-9
            phase = ('pending' if since_s + self.period_s <= 0.0 else
                     'done' if since_s >= trajectory.duration_s else 'active')
            reference = np.asarray(trajectory.states(since_s), dtype=float)
            u_ff = self._feedforward(self.active, self.pending, now_ns, since_s,
                                     phase == 'active', self.period_ns)
        events.extend(self._watch(now_ns))
        u, used_feedback = u_ff, False
        if self._timing_gain is not None:
            u = u_ff - self._realize(now_ns)
            self._flown = (None if self.active is None or self.halted is not None
                           else (self.active, self.pending))
        if self.feedback and reference is not None and (phase != 'pending'
                                                        or self._filter is not None):
            estimate = self._estimate(now_ns, reference, events)
            if not self.depth_stale and np.all(np.isfinite(estimate)):
                gain = self._gains.gain((now_ns - self._filter_start_ns) * 1e-9)
                u = float(feedback_law(u_ff, reference, estimate[:3], estimate[3], gain,
                                       self.u_max))
                used_feedback = True
        u = clamp(u, self.u_max)
        self._last_tick_ns, self._previous_u, self._last_u = now_ns, self._last_u, u
        self._issued_ns = None
        self.last = TickResult(u, clamp(u_ff, self.u_max), phase, since_s, reference,
                               used_feedback, tuple(events))
        return self.last

    def issued(self, at_ns, sent_ns=None):
        """
        Record when the command of the last tick went out [ns, the loop's clock].

        ``sent_ns``: the same moment on the system clock [ns], for ``awaits_reading``.

        The node reads its clock just before it publishes the command, after the tick's
        work (a plan's first evaluation, a log line) has taken milliseconds, and more on a
        loaded machine: until then the vehicle still held the previous command. The
        late-tick correction (``_realize``) accounts for that hold; untold, the command is
        taken as issued at its tick.
        """
        self._issued_ns = at_ns
        self._answered_ns = sent_ns

    def _realize(self, now_ns):
        """
        Return the correction for the ticks that came late (``correct_late_ticks``) [m/s^3].

        Each tick's command is the plan's mean over one period, for the vehicle to hold
        until the next. In lockstep on simulated time the next tick is exactly one period
        later, and the correction would be exactly 0 (the node leaves it off there: the
        paper's open loop, the plan's commands bit for bit, also when a free-running plant
        makes a tick skip). On the wall clock a timer tick comes milliseconds late, now and
        then a hundred or more, and the command is held that much longer, and the errors
        add up along the maneuver. The controller knows what it commanded and for how long,
        so it tracks the deviation this puts the model in, with no sensor: each interval,
        the exact ZOH of (command issued - the plan's mean over that interval), and returns
        ``K_t . deviation`` to subtract, ``K_t`` an LQR gain on that noise-free error
        (``TIMING_TOLERATED_ERRORS``). The wall-clock run then follows the simulated-time
        one. After the plan's end the correction, if any, brings the deviation to 0;
        without a plan, or after a gap of more than ``MAX_PREDICT_PERIODS``, it is reset. A
        command issued after its tick (``issued``) leaves the previous one held until then,
        which the deviation includes too.
        """
        flown, last_ns = self._flown, self._last_tick_ns
        interval_ns = None if last_ns is None else now_ns - last_ns
        if (flown is None or self.active is None or interval_ns is None
                or not 0 < interval_ns <= MAX_PREDICT_PERIODS * self.period_ns):
            self._deviation = np.zeros(3)
            return 0.0
        active, pending = flown
        since_s = (last_ns - active.start_ns) * 1e-9
        flying = since_s + interval_ns * 1e-9 > 0.0 and since_s < active.trajectory.duration_s
        planned = self._feedforward(active, pending, last_ns, since_s, flying, interval_ns)
        transition = (self._transition if interval_ns == self.period_ns
                      else self.model.zoh_matrices(interval_ns * 1e-9))
        self._deviation = (transition[:, :3] @ self._deviation
                           + transition[:, 3] * (self._last_u - planned))
        issue_delay_ns = 0 if self._issued_ns is None else self._issued_ns - last_ns
        if 0 < issue_delay_ns < interval_ns:
            held = self.model.zoh_matrices(issue_delay_ns * 1e-9)[:, 3]
            after = self.model.zoh_matrices((now_ns - self._issued_ns) * 1e-9)[:, :3]
            self._deviation += after @ held * (self._previous_u - self._last_u)
        return float(self._timing_gain @ self._deviation)

    def _feedforward(self, active, pending, now_ns, since_s, flying, duration_ns):
        """
        Return the mean ``u_ref`` over ``duration_ns`` from ``now_ns``, spliced at a switch.

        ``active``, ``pending``: the plan in force and the pending one (or ``None``);
        ``since_s``: ``now_ns`` in the plan in force's time; ``flying``: whether that plan
        commands anything in the period (exactly 0 before its start and after its end, not
        a round-off of its integral). The tick's command is the mean over one period.
        """
        duration_s = duration_ns * 1e-9
        switch_ns = None if pending is None else pending.start_ns - now_ns
        if switch_ns is None or not 0 < switch_ns < duration_ns:
            return held_command(active.trajectory, since_s, duration_s) if flying else 0.0
        before_s, after_s = switch_ns * 1e-9, (duration_ns - switch_ns) * 1e-9
        old = held_command(active.trajectory, since_s, before_s) * before_s if flying else 0.0
        new = held_command(pending.trajectory, 0.0, after_s) * after_s
        return (old + new) / duration_s

    def _watch(self, now_ns):
        """Update the depth watchdog; return its events (stale, back)."""
        if self._watch_from_ns is None:
            self._watch_from_ns = now_ns
        if self._last_depth_ns is None and not self.feedback:
            self.depth_age_s = None
            return []
        events = []
        if self._last_depth_ns is not None and not self._heard:
            self._heard = True
            events.append(('info', 'depth stream fresh: first reading'))
        since_ns = self._watch_from_ns if self._last_depth_ns is None else self._last_depth_ns
        self.depth_age_s = max(0, now_ns - since_ns) * 1e-9
        self._sim_stale = self.depth_age_s > self.depth_timeout_s
        return events + self._judge()

    def watch_wall(self, wall_s):
        """
        Judge the age of the last reading on the steady clock ``wall_s`` [s]; return events.

        Call it from a wall-clock timer: it makes the stream stale when simulated time has
        stopped (no tick comes) but readings have not come for ``depth_timeout_wall_s``.
        """
        since_s = self._last_depth_wall_s
        if since_s is None and self.feedback:
            since_s = self._watch_from_wall_s
        if since_s is None:
            return []
        self.depth_wall_age_s = max(0.0, wall_s - since_s)
        self._wall_stale = self.depth_wall_age_s > self.depth_timeout_wall_s
        return self._judge()

    def _judge(self):
        """Make the stream stale if either age rule says so; return the change's events."""
        stale = self._sim_stale or self._wall_stale
        if stale == self.depth_stale:
            return []
        self.depth_stale = stale
        if stale:
            level = 'error' if self.feedback else 'warn'
            consequence = (': feedback off, flying the feedforward' if self.feedback else '')
            return [(level, f'depth stream stale: no reading for {self.depth_ages()} '
                            f'(timeouts {self.depth_timeout_s:g} s simulated, '
                            f'{self.depth_timeout_wall_s:g} s wall){consequence}')]
        return [('info', 'depth stream back' + (': feedback on' if self.feedback else ''))]

    def depth_ages(self):
        """Return the ages of the last reading as text, simulated and wall."""
        sim, wall = ('?' if age is None else f'{age:.3f}'
                     for age in (self.depth_age_s, self.depth_wall_age_s))
        return f'{sim} s simulated, {wall} s wall'

    def _estimate(self, now_ns, reference, events):
        """Advance the filter to ``now_ns`` with the last command and any new reading."""
        reading, self._reading = self._reading, None
        gap_ns = None if self._last_tick_ns is None else now_ns - self._last_tick_ns
        if (self._filter is None or gap_ns is None
                or not 0 < gap_ns <= MAX_PREDICT_PERIODS * self.period_ns):
            if self._filter is not None:
                events.append(('warn', f'{gap_ns * 1e-9:g} s between ticks: estimator '
                                       'restarted at the reference'))
            self._filter = self._new_filter(reference, now_ns)
            return self._filter.estimate
        self._filter.predict(self._last_u, gap_ns * 1e-9)
        if reading is None:
            self.predicted_ticks += 1
        elif not self._filter.update(*reading):
            self.gated_readings += 1
        estimate = self._filter.estimate
        if not np.all(np.isfinite(estimate)):
            events.append(('error', 'estimate not finite: estimator restarted at the reference'))
            self._filter = self._new_filter(reference, now_ns)
            estimate = self._filter.estimate
        return estimate

    def _new_filter(self, reference, now_ns):
        """Return a filter started at ``reference`` (the finite reference state) now."""
        start = np.where(np.isfinite(reference), reference, 0.0)
        self._filter_start_ns = now_ns
        return DepthKalmanFilter(self.model, self.period_s, start, self._noise)

    def status(self):
        """Return the loop's figures for ``/diagnostics`` (plans, depth, estimate)."""
        watched = self.depth_age_s is not None or self.depth_wall_age_s is not None
        values = {'mode': self.mode, 'depth_timeout_s': self.depth_timeout_s,
                  'depth_timeout_wall_s': self.depth_timeout_wall_s,
                  'depth_status': ('not watched' if not watched else
                                   'stale' if self.depth_stale else 'fresh'),
                  'depth_age_s': self.depth_age_s if self.depth_age_s is not None else '',
                  'depth_wall_age_s': ('' if self.depth_wall_age_s is None
                                       else self.depth_wall_age_s),
                  'refused_readings': self.refused_readings,
                  'gated_readings': self.gated_readings,
                  'predicted_ticks': self.predicted_ticks,
                  'overdue_readings': self.overdue_readings, 'plan_switches': self.switches,
                  'late_plans': self.late_plans, 'dropped_plans': self.dropped_plans}
        for prefix, scheduled in (('plan', self.active), ('pending', self.pending)):
            if scheduled is not None:
                values[f'{prefix}_start_s'] = scheduled.start_ns * 1e-9
                values[f'{prefix}_t_f_s'] = scheduled.trajectory.duration_s
                values[f'{prefix}_method'] = scheduled.plan.method
        if self._filter is not None:
            estimate = self._filter.estimate
            values.update({'estimate_depth_m': float(estimate[0]),
                           'estimate_velocity_mps': float(estimate[1]),
                           'estimate_bias_mps3': float(estimate[3])})
        if self.last is not None:
            values.update({'last_u_ff': self.last.u_ff, 'feedback_on': self.last.feedback})
        return values


def check_depth_timeout(value, name='depth_timeout_s'):
    """Return ``value`` [s] if it is a usable depth timeout; raise ``ValueError`` otherwise."""
    if not (isinstance(value, float) and np.isfinite(value) and value > 0.0):
        raise ValueError(f'{name} must be a finite number of seconds > 0, got {value!r}')
    return value


def clamp(u, u_max):
    """Return ``u`` within ``+-u_max``; 0 if it is not a finite number."""
    try:
        u = float(u)
    except (TypeError, ValueError):
        return 0.0
    if not np.isfinite(u):
        return 0.0
    return min(max(u, -u_max), u_max)
