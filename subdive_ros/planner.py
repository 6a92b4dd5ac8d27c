"""
Choose and run a planning method for a maneuver request; say which one was used.

``fitted`` uses the power laws where they apply (a start at rest, the surface as
target, a depth inside the fitted range) and falls back to the direct search elsewhere;
``search`` always searches the exponential family; ``min-time`` uses the rate-limited
near-time-optimal planner. Every returned plan has passed the exact ``|u|`` check.
"""

import time

from .fitted_laws import plan_with_laws
from .min_time import DEFAULT_RATE_LIMIT_PER_S, plan_min_time
from .plan import METHODS, Plan
from .search import NoAdmissibleProfile, search_exponential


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
