"""
The time-optimal bound: the bang-bang command that ends at rest on a target soonest.

For ``h''' + a h'' = u`` with ``|u| <= U`` the minimum time to stop at a target is
reached by a bang-bang command with at most two switches (the eigenvalues 0, 0, -a are
real); ``time_optimal_bound`` computes it exactly. It is the yardstick of the smooth
planners (``min_time``, ``stops``), which cannot jump between +U and -U.
"""

from dataclasses import dataclass

import numpy as np

from .ramps import end_state, END_TOLERANCE, newton, relative_start, residual_scale
from .ramps import step_responses
from .search import NoAdmissibleProfile

SCAN_SHAPE = np.geomspace(1e-2, 1e5, 181)
"""Total times scanned for the bound, in units of the start's own time scale."""


@dataclass(frozen=True)
class BangBangBound:
    """
    The time-optimal command: ``u_levels[i]`` from ``switch_times_s[i - 1]`` to the next.

    ``total_time_s`` [s] is the physical minimum; ``switch_times_s`` the two switches [s]
    (equal when a pulse vanishes), ``u_levels`` the three levels [m/s^3].
    """

    total_time_s: float
    switch_times_s: tuple
    u_levels: tuple

    @property
    def segment_durations_s(self):
        """Return the durations of the three constant-command pulses [s]."""
        edges = (0.0,) + tuple(self.switch_times_s) + (self.total_time_s,)
        return tuple(b - a for a, b in zip(edges[:-1], edges[1:]))

    def u(self, times_s):
        """Evaluate the bang-bang command [m/s^3] at ``times_s``; 0 outside the maneuver."""
        times_s = np.asarray(times_s, dtype=float)
        pulse = np.searchsorted(np.asarray(self.switch_times_s), times_s, side='right')
        inside = (times_s >= 0.0) & (times_s < self.total_time_s)
        return np.where(inside, np.asarray(self.u_levels)[np.minimum(pulse, 2)], 0.0)


def _bang_bang_scan(start, damping_per_s, sign, t_s):
    """
    Return the depth miss at times ``t_s`` of the bang-bang command that stops there.

    For a total time ``t`` the end velocity and acceleration fix the switches in closed
    form: with ``s1 >= s2`` the times to go at the switches, ``s1 - s2 = c3 + a c2`` and
    ``exp(-a s2) chi2(s1 - s2) = c3``, where ``chi2(s) = (1 - exp(-a s)) / a`` and ``c3``,
    ``c2`` are half the acceleration and velocity to undo. ``start`` and ``miss`` are in
    units of the limit (s^3, s^2, s). Returns ``(miss, s1 [s], s2 [s], feasible)``.
    """
    a = damping_per_s
    acc_step, vel_step, depth_step = step_responses(a, t_s)
    with np.errstate(all='ignore'):
        c3 = 0.5 * (acc_step + start[2] * np.exp(-a * t_s) / sign)
        c2 = 0.5 * (vel_step + (start[1] + start[2] * acc_step) / sign)
        gap = c3 + a * c2
        if a * np.max(t_s) < 1e-6:
            s2 = c2 / gap - 0.5 * gap
        else:
            s2 = np.log(step_responses(a, gap)[0] / c3) / a
        s1 = s2 + gap
        miss = (start[0] + start[1] * t_s + start[2] * vel_step
                + sign * (depth_step - 2.0 * step_responses(a, s1)[2]
                          + 2.0 * step_responses(a, s2)[2]))
    feasible = np.isfinite(miss) & (gap >= 0.0) & (s2 >= 0.0) & (s1 <= t_s)
    return miss, s1, s2, feasible


def _scan_samples(start, damping_per_s, sign):
    """
    Return total times [s] to scan, refined where the closed-form switches become feasible.

    ``start`` is in units of the limit, so the scale is the time the limit needs to undo
    each part of it. A moving start cannot stop before some time; near that edge the
    pulses of both signs are short and the root may sit between two coarse samples, so
    the edge is resolved by three rounds of geometric sub-grids (to about 3e-6 relative).
    """
    scale = max(abs(start[0]) ** (1 / 3), abs(start[1]) ** 0.5, abs(start[2]))
    return refined_scan(scale * SCAN_SHAPE,
                        lambda samples: _bang_bang_scan(start, damping_per_s, sign, samples)[3])


def refined_scan(samples, feasible_of, rounds=3):
    """
    Return ``samples`` (increasing) refined where ``feasible_of(samples)`` changes.

    Each round puts a geometric sub-grid of 64 points between every two neighbours that
    differ, so a root between them is bracketed tightly for Brent's method.
    """
    for _ in range(rounds):
        feasible = feasible_of(samples)
        edges = np.flatnonzero(feasible[1:] != feasible[:-1])
        if edges.size == 0:
            break
        refined = [np.geomspace(samples[e], samples[e + 1], 66)[1:-1] for e in edges]
        samples = np.sort(np.concatenate([samples] + refined))
    return samples


def _bang_bang_guess(start, damping_per_s, sign):
    """Return the pulse durations [s] of the stopping bang-bang of this ``sign``, or None."""
    samples = _scan_samples(start, damping_per_s, sign)
    miss, s1, s2, feasible = _bang_bang_scan(start, damping_per_s, sign, samples)
    brackets = np.flatnonzero(feasible[:-1] & feasible[1:]
                              & (np.sign(miss[:-1]) != np.sign(miss[1:])))
    if brackets.size == 0:
        return None
    lo, hi = samples[brackets[0]], samples[brackets[0] + 1]

    def miss_at(t):
        return _bang_bang_scan(start, damping_per_s, sign, np.array([t]))[0][0]

    from scipy.optimize import brentq
    total = brentq(miss_at, lo, hi, xtol=1e-9 * hi)
    _, s1, s2, _ = _bang_bang_scan(start, damping_per_s, sign, np.array([total]))
    return np.array([total - s1[0], s1[0] - s2[0], s2[0]])


def time_optimal_bound(request):
    """
    Return the minimum-time ``BangBangBound`` for a ``ManeuverRequest``.

    The command is ``+-request.limit`` with at most two switches, ending at rest on the
    target. For each first sign the switches follow in closed form from the total time,
    which a scan and Brent's method fix; Newton's method on the exact transition then
    polishes the three pulse lengths. ``start_u`` is ignored (a bang-bang may jump).
    Raises ``NoAdmissibleProfile`` if already at rest on the target (within
    ``END_TOLERANCE / 1000``).
    """
    start = relative_start(request)
    if np.all(np.abs(start) <= 1e-3 * np.array(END_TOLERANCE)):
        raise NoAdmissibleProfile('already at rest on the target: no maneuver to bound')
    model, limit = request.model, request.limit
    best = None
    for sign in (1.0, -1.0):
        guess = _bang_bang_guess(start / limit, model.damping_per_s, sign)
        if guess is None:
            continue
        jumps = sign * limit * np.array([1.0, -2.0, 2.0])
        solved = newton(lambda d: end_state(model, start, d, jumps, 0), guess,
                        residual_scale(start, guess.sum()))
        if solved is not None and (best is None or solved.sum() < best[0].sum()):
            best = (solved, sign)
    if best is None:
        raise NoAdmissibleProfile('no bang-bang command with two switches stops on the target')
    durations, sign = best
    switches = np.cumsum(durations)
    return BangBangBound(float(switches[2]), (float(switches[0]), float(switches[1])),
                         (sign * limit, -sign * limit, sign * limit))
