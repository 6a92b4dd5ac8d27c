"""
A smooth near-time-optimal planner: within 2 % of the physical minimum, command continuous.

The paper's exponential family is smooth but gives away time, and without the true limit
nobody can say how much (``bang_bang.time_optimal_bound``). ``plan_min_time`` plans the
bound's three pulses with ramps at a bounded rate (``pulses``), starting from the command
in force (so replans are continuous), and solves their lengths so the vehicle ends
exactly at rest on the target. Units: s, m (positive down), m/s, m/s^2, ``u`` m/s^3.
"""

import numpy as np

from .bang_bang import BangBangBound, time_optimal_bound
from .pulses import above_floor, command_in_force, pulse_guess, pulse_profile, solve_pulses
from .ramps import END_TOLERANCE, relative_start
from .rate_limited import DEFAULT_RATE_LIMIT_PER_S, FAMILY_CODE, RateLimitedProfile
from .search import NoAdmissibleProfile

__all__ = ['BangBangBound', 'DEFAULT_RATE_LIMIT_PER_S', 'FAMILY_CODE', 'plan_min_time',
           'RateLimitedProfile', 'time_optimal_bound']

FALLBACK_LEVELS = ((0.4, 0.4, 0.4), (1.0, 1.0, 1.0), (4.0, 4.0, 4.0), (16.0, 0.4, 0.4),
                   (0.4, 16.0, 0.4), (0.4, 0.4, 16.0))
"""Pulse levels, in units of the limit, tried when the bound's shape fails: uniform, then
one long pulse (a start command against the bound's first pulse, a stop close by)."""


def _candidates(request, rate_per_s):
    """
    Yield ``(sign, levels)`` of stopping commands, the likeliest fastest first.

    First pulses of the bound's signs and areas (near the bound whenever it works); then
    both signs from uniform levels, for starts whose bound pulse is too short to be
    ramped into (small moves from fast starts, a start command against the first pulse).
    """
    try:
        bound = time_optimal_bound(request)
    except NoAdmissibleProfile:
        bound = None
    signs = (1.0, -1.0)
    if bound is not None:
        sign = float(np.sign(bound.u_levels[0]))
        signs = (sign, -sign)
        yield sign, pulse_guess(bound, request.limit, rate_per_s)
    for sign in signs:
        for levels in FALLBACK_LEVELS:
            yield sign, np.array(levels) * request.limit


def plan_min_time(request, rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S):
    """
    Plan a smooth near-time-optimal maneuver for a ``ManeuverRequest``: a ``RateLimitedProfile``.

    Three pulses of alternating signs, with ramps at ``rate_limit_per_s`` [m/s^3 per s]
    and holds at ``+-request.limit``, starting from ``request.start_u`` (0 if ``None``):
    their levels are solved by Newton's method on the exact end state, first from pulses
    of the bound's areas. When that solution is not admissible (it rises above
    ``request.depth_floor_m``) or does not exist, every other start is solved too and the
    fastest admissible solution wins. Raises ``NoAdmissibleProfile`` when none exists.
    """
    if not (np.isfinite(rate_limit_per_s) and rate_limit_per_s > 0.0):
        raise ValueError(f'rate limit must be finite and > 0, got {rate_limit_per_s!r}')
    start_u = command_in_force(request)
    if np.all(np.abs(relative_start(request)) <= 1e-3 * np.array(END_TOLERANCE)) and (
            start_u == 0.0):
        raise NoAdmissibleProfile('already at rest on the target: no maneuver to plan')
    best, risen = None, None
    for index, (sign, guess) in enumerate(_candidates(request, rate_limit_per_s)):
        if index == 1 and best is not None:
            break
        levels = solve_pulses(request, sign, guess, rate_limit_per_s)
        if levels is None:
            continue
        profile = pulse_profile(request, levels, sign, rate_limit_per_s)
        if not above_floor(request, profile):
            risen = profile if risen is None else risen
        elif best is None or profile.duration_s < best.duration_s:
            best = profile
    if best is not None:
        return best
    if risen is not None:
        raise NoAdmissibleProfile(f'the min-time reference rises to {risen.min_depth_m:.3f} m,'
                                  f' above the depth floor {request.depth_floor_m:g} m')
    raise NoAdmissibleProfile('no rate-limited three-pulse command stops on the target')
