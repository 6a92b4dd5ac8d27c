"""
Three pulses of alternating sign with ramps at a bounded rate: the smooth planners' family.

Pulse ``i`` of parameter ``levels[i]`` [m/s^3] peaks at ``min(level, limit)`` and holds
the limit for ``max(level - limit, 0) / rate`` seconds; every ramp runs at the full rate,
the first from the command in force. ``min_time`` solves three levels for a target,
``stops`` two for a stop (the third 0). Units: s, m/s^3, rates m/s^3 per s.
"""

import numpy as np

from .ramps import end_state, newton, relative_start, residual_scale
from .rate_limited import RateLimitedProfile


def _first_ramp(levels, sign, limit, start_u):
    """Return the signed change [m/s^3] of the first ramp, from ``start_u`` to the first peak."""
    return sign * min(float(levels[0]), limit) - start_u


def pulse_durations(levels, limit, rate_per_s, sign=1.0, start_u=0.0):
    """
    Return the 7 interval durations [s] of three pulses and their derivative ``(7, 3)``.

    Pulse ``i`` with parameter ``levels[i]`` [m/s^3] peaks at ``min(level, limit)`` and
    holds it for ``max(level - limit, 0) / rate`` seconds; ramps run at the full rate.
    Intervals: ramp, hold, ramp, hold, ramp, hold, ramp; the first ramp starts from
    ``start_u`` (the command in force), the first pulse has the sign ``sign``.
    """
    levels = np.asarray(levels, dtype=float)
    peaks = np.minimum(levels, limit)
    holds = np.maximum(levels - limit, 0.0) / rate_per_s
    d_peak = (levels < limit).astype(float)
    d_hold = (levels > limit) / rate_per_s
    ramp = np.array([[0, 0, 0], [1, 1, 0], [0, 1, 1], [0, 0, 1]], dtype=float) / rate_per_s
    durations = np.empty(7)
    durations[0::2] = ramp @ peaks
    durations[1::2] = holds
    derivative = np.zeros((7, 3))
    derivative[0::2] = ramp * d_peak
    derivative[1::2] = np.diag(d_hold)
    first = _first_ramp(levels, sign, limit, start_u)
    durations[0] = abs(first) / rate_per_s
    derivative[0, 0] = np.sign(first) * sign * d_peak[0] / rate_per_s
    return durations, derivative


def slope_jumps(levels, sign, limit, rate_per_s, start_u):
    """Return the changes of ``du/dt`` [m/s^4] at the starts of the 7 intervals."""
    first = _first_ramp(levels, sign, limit, start_u)
    lead = (np.sign(first) or sign) * rate_per_s
    rest = sign * rate_per_s * np.array([-1.0, 1.0, 1.0, -1.0, -1.0])
    return np.concatenate(((lead, -lead), rest))


def pulse_guess(bound, limit, rate_per_s):
    """Return pulse parameters [m/s^3] whose areas match the bound's pulses."""
    areas = limit * np.asarray(bound.segment_durations_s)
    full = limit * limit / rate_per_s
    return np.where(areas < full, np.sqrt(np.maximum(areas, 0.0) * rate_per_s),
                    limit + rate_per_s * (areas - full) / limit)


def knots(levels, sign, limit, rate_per_s, start_u=0.0):
    """Return the knot times [s] and values [m/s^3] of the pulses, zero-length ones merged."""
    durations, _ = pulse_durations(levels, limit, rate_per_s, sign, start_u)
    peaks = sign * np.minimum(levels, limit) * np.array([1.0, -1.0, 1.0])
    times = np.concatenate(((0.0,), np.cumsum(durations)))
    values = np.concatenate(((start_u,), np.repeat(peaks, 2), (0.0,)))
    knot_t, knot_u = [0.0], [start_u]
    for t, u in zip(times[1:], values[1:]):
        if t > knot_t[-1]:
            knot_t.append(t)
            knot_u.append(u)
        elif len(knot_u) > 1:
            knot_u[-1] = u
    knot_u[-1] = 0.0
    return knot_t, knot_u


def command_in_force(request):
    """Return the command the plan starts from [m/s^3]: ``request.start_u``, or 0."""
    return 0.0 if request.start_u is None else float(request.start_u)


def solve_pulses(request, sign, guess, rate_per_s):
    """Return the pulse parameters [m/s^3] that stop on the target, or None."""
    start, limit, model = relative_start(request), request.limit, request.model
    start_u = command_in_force(request)

    def residual_and_jacobian(levels):
        durations, derivative = pulse_durations(levels, limit, rate_per_s, sign, start_u)
        jumps = slope_jumps(levels, sign, limit, rate_per_s, start_u)
        end, jacobian = end_state(model, start, durations, jumps, 1, start_u)
        return end, jacobian @ derivative

    total = pulse_durations(guess, limit, rate_per_s, sign, start_u)[0].sum()
    return newton(residual_and_jacobian, guess, residual_scale(start, max(total, 1.0)))


def pulse_profile(request, levels, sign, rate_per_s):
    """Return the ``RateLimitedProfile`` of solved pulse levels."""
    knot_t, knot_u = knots(levels, sign, request.limit, rate_per_s, command_in_force(request))
    return RateLimitedProfile(knot_t, knot_u, request.start_depth_m,
                              request.start_velocity_mps, request.start_acceleration_mps2,
                              request.target_depth_m, rate_per_s, request.model)


def above_floor(request, profile):
    """Return whether ``profile`` keeps to the request's depth floor."""
    floor = request.depth_floor_m
    return floor is None or profile.never_above(floor)
