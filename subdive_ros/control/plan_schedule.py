"""
The plans a controller flies: the plan in force, a pending replan, and what may replace them.

``offer_plan`` rebuilds and checks a plan (``plan.plan_from_fields``; a bad one raises
``ValueError`` and changes nothing). With no plan in force, or one stamped no later than
the plan in force, it takes force at once; otherwise it is pending until its own start
(the switch). A switch whose start has passed when it arrives is refused: a late plan is
never flown from its middle. A plan that would make the reference jump is refused.
``halt`` drops the plans while the clock is distrusted: the controller then commands
nothing and the vehicle's failsafe stops it. ``lower_u_max`` takes a tighter command bound
by the rule of ``limits``: never by clamping the plan in force.
"""

from dataclasses import dataclass
import math

import numpy as np

from ..core.model import DepthModel
from ..core.plan import Plan, plan_from_fields
from ..core.search import ManeuverRequest, NoAdmissibleProfile
from ..core.stops import plan_stop

NO_MARGIN_SHARE = 0.95
"""A plan above this share of ``u_max`` leaves the feedback no margin (warned)."""


def held_commands(trajectory, since_s, period_s, until_s=None):
    """
    Return the commands held over each period of ``trajectory`` from ``since_s`` [m/s^3].

    Each is the exact mean of ``u_ref`` over ``[since_s + k period_s, + period_s]``, up to
    ``until_s`` (default: the trajectory's end), from the model's ``u = x3' + a x3``.
    """
    end_s = trajectory.duration_s if until_s is None else min(until_s, trajectory.duration_s)
    count = max(0, math.ceil((end_s - since_s) / period_s))
    times = since_s + period_s * np.arange(count + 1)
    states = trajectory.states(times)
    damping = trajectory.model.damping_per_s
    return (np.diff(states[2]) + damping * np.diff(states[1])) / period_s


def remaining_peak(trajectory, since_s, period_s, until_s=None):
    """Return the largest ``|command|`` the trajectory holds from ``since_s`` on [m/s^3]."""
    commands = held_commands(trajectory, max(since_s, 0.0), period_s, until_s)
    return float(np.max(np.abs(commands))) if commands.size else 0.0


def stop_within(trajectory, since_s, u_limit):
    """
    Return a stop within ``u_limit`` [m/s^3] from ``trajectory``'s reference at ``since_s``.

    The stop starts from the reference state and command there, so the command stays
    continuous, and never rises above the surface. Raises ``ValueError`` with the
    reason when no such stop exists (the command there is already beyond the limit, or
    the vehicle rises too fast to stop below the surface within it).
    """
    start_u = float(trajectory.u(since_s))
    if abs(start_u) > u_limit:
        raise ValueError(f'the plan in force commands {start_u:.6g} m/s^3 at the next tick, '
                         f'beyond {u_limit:g}: no continuous stop within it')
    depth, velocity, acceleration = (float(v) for v in trajectory.states(since_s))
    model = DepthModel(trajectory.model.damping_per_s, u_limit)
    try:
        return plan_stop(ManeuverRequest(depth, depth, velocity, acceleration, start_u, model))
    except NoAdmissibleProfile as refusal:
        raise ValueError(f'no stop within {u_limit:g} m/s^3 from the plan in force: '
                         f'{refusal}') from refusal


@dataclass(frozen=True)
class ScheduledPlan:
    """A checked plan (``plan.Plan``), its message fields and start time [ns]."""

    plan: object
    fields: dict
    start_ns: int

    @property
    def trajectory(self):
        """Return the plan's trajectory."""
        return self.plan.trajectory


class PlanSchedule:
    """
    The plan in force and the pending one of a ``ControlLoop`` (a mixin of it).

    Uses the loop's ``model``, ``u_max``, ``period_ns``/``period_s``, ``halted``,
    ``feedback``, ``late_plans``, ``dropped_plans``, ``_last_tick_ns`` and
    ``_limit_plan_cache``.
    """

    def offer_plan(self, fields, start_ns):
        """
        Check a plan and schedule it; return 'in force', 'pending' or 'unchanged'.

        Raises ``ValueError`` (the plan in force and any pending one kept) when the plan is
        malformed, exceeds the limits or its start is not a time.
        """
        if not (isinstance(start_ns, int) and start_ns >= 0):
            raise ValueError(f'plan start {start_ns!r} is not a time')
        try:
            with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
                plan = plan_from_fields(fields, DepthModel(self.model.damping_per_s,
                                                           self.u_max))
        except (KeyError, TypeError, ArithmeticError) as error:
            raise ValueError(f'plan is malformed ({type(error).__name__}: {error})') from error
        scheduled = ScheduledPlan(plan, dict(fields), start_ns)
        for known in (self.active, self.pending):
            if known is not None and known.start_ns == start_ns and known.fields == fields:
                return 'unchanged'
        self._check_in_time(start_ns)
        if self.active is not None:
            _check_continuity(self.active, scheduled)
        if self.active is None or start_ns <= self.active.start_ns:
            self.active, self.pending = scheduled, None
            return 'in force'
        self.pending = scheduled
        return 'pending'

    def _check_in_time(self, start_ns):
        """
        Refuse a plan on a distrusted clock, or a switch whose start has already passed.

        A switch (a plan stamped later than the plan in force) is spliced into the tick
        whose period contains its start; once that tick's command is out, the switch
        point is behind the vehicle, and flying the plan from its middle would throw the
        reference (and the command) off the plan in force. The planner stamps replans far
        enough ahead; one that arrives too late anyway is refused here, and the plan in
        force goes on. A plan with no plan in force (a restarted controller) is flown
        from ``t - start``: nothing was flown before it.
        """
        if self.halted is not None:
            raise ValueError(f'the clock is not trusted ({self.halted}): no plan is taken')
        commanded_ns = (None if self._last_tick_ns is None
                        else self._last_tick_ns + self.period_ns)
        if (self.active is not None and start_ns > self.active.start_ns
                and commanded_ns is not None and start_ns < commanded_ns):
            self.late_plans += 1
            raise ValueError(f'late plan: it starts at t={start_ns * 1e-9:.3f} s, but the '
                             f'commands up to t={commanded_ns * 1e-9:.3f} s are out (a late '
                             'switch is never flown from its middle)')

    def halt(self, reason):
        """
        Drop the plans and command nothing until ``resume``: their clock is distrusted.

        Returns the events (an ERROR naming ``reason`` when a plan was dropped).
        """
        self.halted = reason
        if not self.drop_plans():
            return []
        return [('error', f"{reason}: plan dropped, nothing commanded (the vehicle's "
                          'failsafe stops it)')]

    def drop_plans(self):
        """Drop the plans in force and pending (and the filter); return how many were dropped."""
        dropped = sum(scheduled is not None for scheduled in (self.active, self.pending))
        self.active = self.pending = self._filter = self._flown = None
        self.dropped_plans += dropped
        return dropped

    def resume(self):
        """Trust the clock again: plans are taken again (none is in force after a halt)."""
        self.halted = None

    def plan_warning(self, scheduled):
        """Return a warning about a plan for this mode, or ``None``."""
        if self.feedback and scheduled.plan.u_limit > NO_MARGIN_SHARE * self.u_max:
            return (f'plan uses {scheduled.plan.u_limit / self.u_max:.0%} of u_max: no margin '
                    'left for the feedback (plan with the planner margin, e.g. 0.55)')
        return None

    def next_tick_ns(self):
        """Return the first tick whose command is not out yet [ns] (``None`` before any)."""
        return None if self._last_tick_ns is None else self._last_tick_ns + self.period_ns

    def limit_plan(self, u_max):
        """
        Return how a lower ``u_max`` [m/s^3] takes effect: ``None`` (as it is) or a stop.

        ``None`` when the rest of the plans holds no command beyond it; otherwise the stop
        within it from the reference at the next tick (``limits.stop_within``). Raises
        ``ValueError`` with the reason when neither exists. The answer is kept for the
        same limit, tick and plans: the check of a parameter change and its application
        plan once.
        """
        next_ns = self.next_tick_ns()
        key = (u_max, next_ns, self.active, self.pending)
        cached = self._limit_plan_cache
        if cached is not None and cached[0][:2] == key[:2] and all(
                old is new for old, new in zip(cached[0][2:], key[2:])):
            return cached[1]
        stop = self._limit_plan(u_max, next_ns)
        self._limit_plan_cache = (key, stop)
        return stop

    def _limit_plan(self, u_max, next_ns):
        """Return ``limit_plan``'s answer from the next tick ``next_ns``, uncached."""
        peak = 0.0
        for scheduled, until_ns in ((self.active, None if self.pending is None
                                     else self.pending.start_ns), (self.pending, None)):
            if scheduled is None or next_ns is None:
                continue
            until_s = None if until_ns is None else (until_ns - scheduled.start_ns) * 1e-9
            peak = max(peak, remaining_peak(scheduled.trajectory,
                                            (next_ns - scheduled.start_ns) * 1e-9,
                                            self.period_s, until_s))
        if self.active is None or peak <= u_max:
            return None
        if self.pending is not None and self.pending.start_ns <= next_ns:
            raise ValueError('a replan switches in at the next tick: lower u_max after it')
        return stop_within(self.active.trajectory, (next_ns - self.active.start_ns) * 1e-9,
                           u_max)

    def lower_u_max(self, u_max):
        """
        Take a lower ``u_max`` [m/s^3] without clamping the plan in force; return the events.

        When the rest of the plans needs more than ``u_max``, the stop within it
        (``limit_plan``) becomes the pending plan, switched to at the next tick: the
        command stays continuous. Raises ``ValueError`` (nothing changed) otherwise.
        """
        stop = self.limit_plan(u_max)
        if stop is None:
            self.u_max = u_max
            return []
        previous, self.u_max = self.u_max, u_max
        next_ns = self.next_tick_ns()
        try:
            self.offer_plan(Plan(stop, 'min-time', u_max).to_fields(), next_ns)
        except ValueError:
            self.u_max = previous
            raise
        return [('warn', f'u_max lowered to {u_max:g} m/s^3 mid-maneuver: stopping within it '
                         f'from t={next_ns * 1e-9:.3f} s, at rest in {stop.duration_s:.3f} s '
                         f'at {stop.target_depth_m:.3f} m')]


CONTINUITY_TOLERANCE = np.array([1e-6, 1e-8, 1e-10])
"""How far a new plan's start may be from the reference it takes over: m, m/s, m/s^2."""


def _check_continuity(active, scheduled):
    """
    Refuse a plan that would make the reference jump while the plan in force runs.

    A replan starts from the reference state of the plan in force at its start time; a plan
    that does not (a planner that lost track of the maneuver, a hand-typed message) would
    throw the vehicle onto another trajectory. Once the plan in force has ended, any start
    is a new maneuver.
    """
    since_start_s = (scheduled.start_ns - active.start_ns) * 1e-9
    if since_start_s >= active.trajectory.duration_s:
        return
    expected = active.trajectory.states(since_start_s)
    start = scheduled.trajectory.states(0.0)
    if np.any(np.abs(start - expected) > CONTINUITY_TOLERANCE):
        raise ValueError(f'plan starts at depth {start[0]:.6g} m, velocity {start[1]:.3g} m/s, '
                         f'but the plan in force is at {expected[0]:.6g} m, '
                         f'{expected[1]:.3g} m/s then: it would make the reference jump')
