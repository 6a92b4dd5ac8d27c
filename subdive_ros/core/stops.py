"""
The fastest stop from any state: at rest as soon as the limit allows, the command continuous.

Every stop the package makes flies this: a hold, a controller's own stop and the plant's
failsafe. ``stop_bound`` is the physical minimum, a bang-bang command with one switch that
brings velocity and acceleration to zero (the end depth free). ``plan_stop`` flies the same
two pulses with ramps, from the command in force, at a rate that makes a ramp
``STOP_RAMP_SHARE`` of the bound's duration: the command is continuous, the stop within a
few per cent of the bound, and it is planned in milliseconds. It keeps to the depth
floor (the surface); a vehicle that rises too fast to stop below it has no such stop.
Units: s, m (positive down), m/s, m/s^2, ``u`` m/s^3, rates m/s^3 per s.
"""

from dataclasses import replace
import math

import numpy as np
from scipy.optimize import brentq  # loaded with the module: a stop is needed at once

from .bang_bang import BangBangBound, refined_scan, SCAN_SHAPE
from .min_time import FALLBACK_LEVELS
from .pulses import command_in_force, pulse_durations, pulse_guess, pulse_profile, slope_jumps
from .ramps import end_state, END_TOLERANCE, newton, relative_start, residual_scale
from .ramps import step_responses, transitions
from .rate_limited import DEFAULT_RATE_LIMIT_PER_S, RateLimitedProfile
from .search import DEPTH_TOLERANCE_M, NoAdmissibleProfile

STOP_RAMP_SHARE = 0.002
"""A stop's ramp from 0 to the limit takes this share of the bound's duration [-]."""
MIN_STOP_SCALE_S = 1.0
"""The duration a stop's ramps are measured against at rest with a command in force [s]."""


def at_rest(request):
    """Return whether the request starts at rest (velocity and acceleration negligible)."""
    start = relative_start(request)
    return bool(np.all(np.abs(start[1:]) <= 1e-3 * np.array(END_TOLERANCE[1:])))


def _stop_miss(start, damping_per_s, sign, limit, total_s):
    """
    Return the velocity left at ``total_s`` [s] by the bang-bang stop of that total time.

    The command is ``sign * limit`` until the switch, ``-sign * limit`` for the last ``tau``
    seconds; ``tau`` follows in closed form from a zero end acceleration:
    ``A(tau) = (c exp(-a T) / (sign limit) + A(T)) / 2``, ``A(t) = (1 - exp(-a t)) / a``.
    Returns ``(miss [m/s], tau [s], feasible)`` for an array of total times.
    """
    a = damping_per_s
    acc_step, vel_step, _ = step_responses(a, total_s)
    with np.errstate(all='ignore'):
        half = 0.5 * (start[2] * np.exp(-a * total_s) / (sign * limit) + acc_step)
        tau = half if a == 0.0 else -np.log1p(-a * half) / a
        miss = (start[1] + start[2] * acc_step
                + sign * limit * (vel_step - 2.0 * step_responses(a, tau)[1]))
    feasible = np.isfinite(miss) & (half >= 0.0) & (tau <= total_s)
    return miss, tau, feasible


def _stop_samples(start, damping_per_s, sign, limit):
    """
    Return total times [s] to scan, refined where the closed-form switch becomes feasible.

    The scale is the time the limit needs to undo the velocity and the acceleration; near a
    feasibility edge (a start close to the switching curve) three rounds of geometric
    sub-grids resolve the root to about 3e-6 relative.
    """
    scale = max(math.sqrt(abs(start[1]) / limit), abs(start[2]) / limit, 1e-9)
    return refined_scan(scale * SCAN_SHAPE,
                        lambda samples: _stop_miss(start, damping_per_s, sign, limit, samples)[2])


def _stop_time(start, damping_per_s, sign, limit):
    """Return the shortest total time [s] of a bang-bang stop of ``sign``, or ``None``."""
    samples = _stop_samples(start, damping_per_s, sign, limit)
    miss, _, feasible = _stop_miss(start, damping_per_s, sign, limit, samples)
    brackets = np.flatnonzero(feasible[:-1] & feasible[1:] & (np.sign(miss[:-1]) != np.sign(
        miss[1:])))
    if brackets.size == 0:
        return None
    lo, hi = samples[brackets[0]], samples[brackets[0] + 1]
    return brentq(lambda t: _stop_miss(start, damping_per_s, sign, limit, np.array([t]))[0][0],
                  lo, hi, xtol=1e-12 * hi, rtol=4 * np.finfo(float).eps)


def stop_bound(request):
    """
    Return the minimum-time stop from ``request``'s start, a ``BangBangBound`` of two pulses.

    ``+-request.limit`` with one switch, ending with zero velocity and acceleration; the end
    depth is free (``request.target_depth_m`` and ``start_u`` are ignored: a bang-bang may
    jump). For each first sign the switch follows from the total time in closed form
    (``_stop_miss``), which a scan and Brent's method fix. The third pulse has zero length.
    Raises ``NoAdmissibleProfile`` at rest.
    """
    if at_rest(request):
        raise NoAdmissibleProfile('already at rest: no stop to bound')
    start, limit = relative_start(request), request.limit
    damping = request.model.damping_per_s
    best = None
    for sign in (1.0, -1.0):
        total = _stop_time(start, damping, sign, limit)
        if total is not None and (best is None or total < best[0]):
            best = (total, sign)
    if best is None:
        raise NoAdmissibleProfile('no bang-bang command with one switch stops from here')
    total, sign = best
    tau = float(_stop_miss(start, damping, sign, limit, np.array([total]))[1][0])
    switch = min(max(total - tau, 0.0), total)
    return BangBangBound(float(total), (switch, float(total)),
                         (sign * limit, -sign * limit, sign * limit))


def stop_rate_per_s(request, bound=None):
    """
    Return the ramp rate [m/s^3 per s] of a stop: a ramp to the limit is short beside the bound.

    It takes ``STOP_RAMP_SHARE`` of the bound's duration, and at most a quarter of its first
    pulse when that is shorter (a start close to the switching curve: the smooth stop must
    still reverse the command in force within that pulse), but never less than
    ``STOP_RAMP_SHARE ** 2`` of the duration. Without a bound (at rest, a command in force)
    the duration is ``MIN_STOP_SCALE_S``. Never below the planners' default rate.
    """
    if bound is None:
        return max(DEFAULT_RATE_LIMIT_PER_S, request.limit / (STOP_RAMP_SHARE * MIN_STOP_SCALE_S))
    ramp_s = STOP_RAMP_SHARE * bound.total_time_s
    first_s = bound.segment_durations_s[0]
    if 0.0 < first_s < 4.0 * ramp_s:
        ramp_s = max(first_s / 4.0, STOP_RAMP_SHARE * ramp_s)
    return max(DEFAULT_RATE_LIMIT_PER_S, request.limit / ramp_s)


def _solve_stop(request, sign, guess, rate_per_s):
    """Return two pulse levels [m/s^3] that bring velocity and acceleration to 0, or None."""
    start, limit, model = relative_start(request), request.limit, request.model
    start_u = command_in_force(request)

    def residual_and_jacobian(two_levels):
        levels = np.append(two_levels, 0.0)
        durations, derivative = pulse_durations(levels, limit, rate_per_s, sign, start_u)
        jumps = slope_jumps(levels, sign, limit, rate_per_s, start_u)
        end, jacobian = end_state(model, start, durations, jumps, 1, start_u)
        return end[1:], (jacobian @ derivative)[1:, :2]

    total = pulse_durations(np.append(guess, 0.0), limit, rate_per_s, sign, start_u)[0].sum()
    free_depth = np.array([0.0, start[1], start[2]])  # the end depth is free: no weight
    return newton(residual_and_jacobian, guess, residual_scale(free_depth, max(total, 1.0))[1:])


def _stop_profile(request, levels, sign, rate_per_s):
    """Return the stop of two solved levels as a ``RateLimitedProfile`` ending where it stops."""
    levels = np.append(levels, 0.0)
    start_u = command_in_force(request)
    durations, _ = pulse_durations(levels, request.limit, rate_per_s, sign, start_u)
    jumps = slope_jumps(levels, sign, request.limit, rate_per_s, start_u)
    end, _ = end_state(request.model, relative_start(request), durations, jumps, 1, start_u)
    stop = replace(request, target_depth_m=request.target_depth_m + float(end[0]))
    return stop, pulse_profile(stop, levels, sign, rate_per_s)


def bound_min_depth_m(request, bound, samples=257):
    """
    Return the shallowest depth [m] the bang-bang ``bound`` reaches from ``request``'s start.

    The fastest stop is also the one that rises least: a smooth stop rises at least this
    high, so when this is above the floor no smooth stop keeps to it.
    """
    state = np.array([request.start_depth_m, request.start_velocity_mps,
                      request.start_acceleration_mps2])
    lowest = state[0]
    edges = (0.0, *bound.switch_times_s, bound.total_time_s)
    for t0_s, t1_s, u in zip(edges[:-1], edges[1:], bound.u_levels):
        if t1_s <= t0_s:
            continue
        matrices = transitions(request.model.damping_per_s, np.linspace(0.0, t1_s - t0_s,
                                                                        samples))
        states = matrices @ np.concatenate((state, (u, 0.0)))
        lowest, state = min(lowest, float(states[:, 0].min())), states[-1]
    return lowest


def _keeps_floor(request, profile):
    """
    Return whether a stop keeps to the request's depth floor (``None``: no floor).

    First the cheap bound on the rise, ``|v| T + |c| T^2 / 2 + U T^3 / 6`` over the stop's
    duration ``T``; the sampled certificate (``never_above``) only when that is too close.
    """
    floor = request.depth_floor_m
    if floor is None:
        return True
    time_s = profile.duration_s
    rise = (abs(request.start_velocity_mps) * time_s
            + abs(request.start_acceleration_mps2) * time_s ** 2 / 2
            + request.limit * time_s ** 3 / 6)
    return request.start_depth_m - rise >= floor or profile.never_above(floor)


def _candidates(request, bound, rate_per_s):
    """Yield ``(sign, two levels)``: the bound's pulses first, then uniform levels."""
    sign = float(np.sign(bound.u_levels[0]))
    yield sign, pulse_guess(bound, request.limit, rate_per_s)[:2]
    for sign in (sign, -sign):
        for levels in FALLBACK_LEVELS[:4]:
            yield sign, np.array(levels[:2]) * request.limit


def _ramp_then_stop(request):
    """
    Return the stop from rest with a command in force: ramp it to 0, then stop what it drove.

    At rest the bound is 0 (a bang-bang jumps to 0) and the two-pulse family is degenerate;
    the ramp (at the rate of a stop of ``MIN_STOP_SCALE_S``) leaves a small velocity and
    acceleration that a regular stop, planned from there, undoes.
    """
    rate_per_s = stop_rate_per_s(request)
    start_u = command_in_force(request)
    ramp_s = abs(start_u) / rate_per_s
    start = [request.start_depth_m, request.start_velocity_mps, request.start_acceleration_mps2]
    depth, velocity, acceleration = transitions(request.model.damping_per_s, ramp_s)[0] @ (
        start + [start_u, -start_u / ramp_s])
    after = replace(request, start_depth_m=float(depth), start_velocity_mps=float(velocity),
                    start_acceleration_mps2=float(acceleration), start_u=0.0)
    knot_times_s, knot_u, target_m = [0.0, ramp_s], [start_u, 0.0], float(depth)
    if not at_rest(after):
        rest = plan_stop(after)
        knot_times_s = np.concatenate(([0.0], ramp_s + rest.knot_times_s))
        knot_u = np.concatenate(([start_u], rest.knot_u))
        target_m, rate_per_s = rest.target_depth_m, max(rate_per_s, rest.rate_limit_per_s)
    return RateLimitedProfile(knot_times_s, knot_u, request.start_depth_m,
                              request.start_velocity_mps, request.start_acceleration_mps2,
                              target_m, rate_per_s, request.model)


def plan_stop(request):
    """
    Plan the fastest smooth stop from ``request``'s start: a ``RateLimitedProfile``.

    Two pulses from ``request.start_u`` (0 if ``None``), within ``request.limit``, ramped at
    ``stop_rate_per_s``, bring velocity and acceleration to zero; the profile's target is
    where that leaves the vehicle. The solution from the bound's pulses is taken when it
    keeps to ``request.depth_floor_m``, otherwise the fastest of the other starts that
    does. Raises ``NoAdmissibleProfile`` at rest with the command already 0, and when the
    vehicle rises too fast to stop below the floor (the fastest stop is also the one that
    rises least: ``depth_floor_m=None`` then gives it).
    """
    if at_rest(request):
        if command_in_force(request) == 0.0:
            raise NoAdmissibleProfile('already at rest: no stop to plan')
        return _ramp_then_stop(request)
    bound = stop_bound(request)
    floor = request.depth_floor_m
    if floor is not None:
        lowest = bound_min_depth_m(request, bound)
        if lowest < floor - DEPTH_TOLERANCE_M:
            raise NoAdmissibleProfile(f'rising too fast to stop below the depth floor '
                                      f'{floor:g} m: the fastest stop rises to {lowest:.3f} m')
    rate_per_s = stop_rate_per_s(request, bound)
    best, risen = None, None
    for index, (sign, guess) in enumerate(_candidates(request, bound, rate_per_s)):
        levels = _solve_stop(request, sign, guess, rate_per_s)
        if levels is None:
            continue
        try:
            stop, profile = _stop_profile(request, levels, sign, rate_per_s)
        except ValueError:  # Newton's tolerance short of the profile's end check: not a stop
            continue
        if not _keeps_floor(stop, profile):
            risen = profile if risen is None else risen
            continue
        if index == 0:
            return profile
        if best is None or profile.duration_s < best.duration_s:
            best = profile
    if best is not None:
        return best
    if risen is not None:
        raise NoAdmissibleProfile(f'rising too fast to stop below the depth floor '
                                  f'{request.depth_floor_m:g} m: the fastest stop rises to '
                                  f'{risen.min_depth_m:.3f} m')
    raise NoAdmissibleProfile('no smooth stop found from here')
