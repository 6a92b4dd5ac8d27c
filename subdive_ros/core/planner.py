"""
Choose and run a planning method for a maneuver request; say which one was used.

``fitted`` uses the power laws where they apply (a start at rest, the surface as
target, a depth inside the fitted range) and falls back to the direct search elsewhere;
``search`` always searches the exponential family; ``min-time`` uses the rate-limited
near-time-optimal planner. Every returned plan has passed the exact ``|u|`` check.
"""

from dataclasses import dataclass, replace
import time

import numpy as np

from .fitted_laws import plan_with_laws
from .min_time import DEFAULT_RATE_LIMIT_PER_S, plan_min_time
from .plan import METHODS, Plan
from .search import ManeuverRequest, NoAdmissibleProfile, search_exponential
from .stops import plan_stop

REPLAN_MAX_DELAY_S = 120.0
"""How long a replan may follow the old plan looking for a continuous switch [s]."""
REPLAN_DELAY_STEP_S = 5.0


def laws_do_not_apply(request, laws):
    """Return why the fitted laws cannot plan ``request``, or ``None`` when they can."""
    if laws is None:
        return 'no fitted laws loaded'
    if request.start_velocity_mps != 0.0 or request.start_acceleration_mps2 != 0.0:
        return 'the start is not at rest'
    if request.target_depth_m != 0.0:
        return 'the target is not the surface'
    if request.start_u is not None:
        return 'the start command is prescribed'
    if laws.model.damping_per_s != request.model.damping_per_s:
        return 'the laws were fitted for another damping a'
    if not laws.covers(request.start_depth_m):
        lo, hi = laws.depth_range_m
        return f'{request.start_depth_m:g} m is outside the fitted range [{lo:g}, {hi:g}] m'
    return None


def plan_maneuver(request, method='fitted', laws=None,
                  rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S):
    """
    Plan ``request`` (a ``ManeuverRequest``) with ``method``; return a ``Plan``.

    The plan's ``note`` says why a fallback happened and how long planning took.
    Raises ``ValueError`` for an unknown method and ``NoAdmissibleProfile`` when no
    admissible maneuver of the method's family exists from the request's start.
    """
    if method not in METHODS:
        raise ValueError(f'unknown method {method!r}; choose one of {", ".join(METHODS)}')
    started = time.perf_counter()
    note = ''
    if method == 'fitted':
        reason = laws_do_not_apply(request, laws)
        if reason is None:
            try:
                trajectory = plan_with_laws(request, laws)
            except NoAdmissibleProfile as error:
                reason = str(error)
        if reason is not None:
            method, note = 'search', f'searched: {reason}'
    if method == 'search':
        trajectory = search_exponential(request).profile
    elif method == 'min-time':
        trajectory = plan_min_time(request, rate_limit_per_s)
    elapsed_ms = (time.perf_counter() - started) * 1e3
    note = '; '.join(filter(None, [note, f'planned in {elapsed_ms:.2f} ms']))
    return Plan(trajectory, method, request.limit, note)


@dataclass(frozen=True)
class Replan:
    """
    A plan that takes over from another in flight.

    ``switch_after_start_s`` is when it takes over, in seconds since the start of the plan
    in force; ``command_jump`` [m/s^3] is the step in ``u_ref`` there (0 when continuous).
    """

    plan: Plan
    switch_after_start_s: float
    command_jump: float


def _plan_from(request, method, rate_limit_per_s):
    """Return the trajectory for a replan: min-time, or the exponential search otherwise."""
    if method == 'min-time':
        return plan_min_time(request, rate_limit_per_s)
    return search_exponential(request).profile


def replan(active, since_start_s, target_depth_m, u_limit=None, method='search',
           max_delay_s=REPLAN_MAX_DELAY_S, delay_step_s=REPLAN_DELAY_STEP_S,
           rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S):
    """
    Plan from the reference of ``active`` (a trajectory) at ``since_start_s`` to a new target.

    The new plan starts from the reference state there and prescribes ``u_ref(0)`` equal
    to the old command, so the command has no step: with ``method`` ``'min-time'`` the
    rate-limited family ramps from it; otherwise (``'search'``, and ``'fitted'``, whose laws
    only plan from rest) the 8-term exponential profile. From some states that family
    has no admissible member; the switch is then tried later along the old plan, every
    ``delay_step_s`` up to ``max_delay_s``. If none works, the same switches are tried
    without the continuity condition: the command then steps, but stays within the limit,
    and ``command_jump`` says by how much. A switch after the old plan's end starts from
    rest at its target. ``target_depth_m`` ``None`` asks for the fastest stop instead
    (``stops.plan_stop``, whatever ``method``: it exists from every state within the limit).
    Raises ``NoAdmissibleProfile`` when no switch works at all (the old plan should go on).
    """
    if method not in METHODS:
        raise ValueError(f'unknown method {method!r}; choose one of {", ".join(METHODS)}')
    model = active.model
    limit = model.u_max if u_limit is None else u_limit
    family = 'min-time' if method == 'min-time' or target_depth_m is None else 'search'
    started = time.perf_counter()
    switches = [s for s in since_start_s + np.arange(0.0, max_delay_s + delay_step_s / 2,
                                                     delay_step_s)
                if s < active.duration_s] or [since_start_s]
    if target_depth_m is None:  # a stop is wanted now: later ones are the plan's own
        switches = switches[:1]
    for continuous in ((True,) if target_depth_m is None else (True, False)):
        for switch in switches:
            depth, velocity, acceleration = active.states(switch)
            old_u = float(active.u(switch))
            start_u = float(np.clip(old_u, -limit, limit)) if continuous else None
            request = ManeuverRequest(float(depth), 0.0, float(velocity), float(acceleration),
                                      start_u, model, limit)
            try:
                if target_depth_m is None:
                    trajectory = plan_stop(request)
                else:
                    trajectory = _plan_from(replace(request, target_depth_m=target_depth_m),
                                            family, rate_limit_per_s)
            except NoAdmissibleProfile:
                continue
            jump = abs(float(trajectory.u(0.0)) - old_u)
            if switch >= active.duration_s:
                note = 'the previous maneuver had ended'
            elif continuous:
                note = f'continuous replan, switch delayed {switch - since_start_s:g} s'
            else:
                note = (f'no continuous replan from here: the command steps by {jump:.3g}, '
                        f'switch delayed {switch - since_start_s:g} s')
            return Replan(_timed_plan(trajectory, family, limit, note, started), float(switch),
                          jump)
    where = 'a stop' if target_depth_m is None else f'{target_depth_m:g} m'
    raise NoAdmissibleProfile(f'no admissible maneuver to {where} from the '
                              'reference state within the delays tried; the plan in force '
                              'continues')


def plan_to_rest(active, since_start_s, u_limit=None):
    """
    Bring the vehicle to rest as fast as the limit allows, from the reference of ``active``.

    For a hold: the fastest stop (``stops.plan_stop``) from there, the command
    continuous, whatever method plans the maneuvers. Returns a ``Replan``; raises
    ``NoAdmissibleProfile`` when the reference is at rest with the command 0 already, or
    rises too fast to stop below the surface (the plan in force is then the stop).
    """
    return replan(active, since_start_s, None, u_limit, 'min-time')


def plan_to_surface(active, since_start_s, u_limit=None,
                    rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S):
    """
    Plan the fastest admissible maneuver to the surface from the reference of ``active``.

    ``replan`` to 0 m with the min-time planner, whatever method plans the maneuvers: it
    is near the physical minimum and planned in milliseconds. Returns a ``Replan``; raises
    ``NoAdmissibleProfile`` when none exists.
    """
    return replan(active, since_start_s, 0.0, u_limit, 'min-time',
                  rate_limit_per_s=rate_limit_per_s)


def _timed_plan(trajectory, method, limit, note, started):
    elapsed_ms = (time.perf_counter() - started) * 1e3
    return Plan(trajectory, method, limit, f'{note}; planned in {elapsed_ms:.2f} ms')
