"""
How fast a depth maneuver can physically be, and a smooth planner that comes within 2 % of it.

Why: the paper's exponential family is smooth but gives away time, and without the true
limit nobody can say how much. For ``h''' + a h'' = u`` with ``|u| <= U`` the minimum
time to stop at a target is reached by a bang-bang command with at most two switches
(the eigenvalues 0, 0, -a are real); ``time_optimal_bound`` computes it exactly. A real
actuator cannot jump between +U and -U, so ``plan_min_time`` plans the same three pulses
with ramps at a bounded rate (trapezoids, or triangles when a pulse is too short to
reach the limit), starting from the command in force (``u(0) = u0``, so replans are
continuous), and solves their lengths so the vehicle ends exactly at rest on the target;
``plan_stop`` does the same with two pulses and a free end depth (the fastest stop).
``RateLimitedProfile`` evaluates that command exactly, segment by segment, with the
model's ramp transition in closed form, and is exchanged in plans like the exponential
one.

Units: times s, depths m (positive down), velocity m/s, acceleration m/s^2, ``u`` m/s^3,
rate of change of ``u`` m/s^4 (named ``..._per_s``: limit on ``du/dt`` per second).
scipy.optimize is imported where it is used, as in ``search``: a node that only flies
plans does not load it.
"""

from dataclasses import dataclass, replace
from functools import cached_property
import math

import numpy as np
from numpy.polynomial import polynomial as npoly

from .model import DepthModel
from .search import DEPTH_TOLERANCE_M, NoAdmissibleProfile

DEFAULT_RATE_LIMIT_PER_S = 2.5e-6
"""Default bound on ``|du/dt|`` [m/s^3 per s]: 10 s from 0 to ``u_max``."""
FAMILY_CODE = 2.0
"""Maneuver times the paper reports for its exponential scheme, by start depth [m]."""
END_TOLERANCE = (1e-6, 1e-9, 1e-11)
"""How far from rest on the target a profile may end: depth m, velocity m/s, acc m/s^2."""
RATE_SLACK = 1e-9
"""Relative round-off allowed on the rate limit when a profile is rebuilt from numbers."""
_FALLBACK_LEVELS = ((0.4, 0.4, 0.4), (1.0, 1.0, 1.0), (4.0, 4.0, 4.0), (16.0, 0.4, 0.4),
                    (0.4, 16.0, 0.4), (0.4, 0.4, 16.0))
"""Pulse levels, in units of the limit, tried when the bound's shape fails: uniform, then
one long pulse (a start command against the bound's first pulse, a stop close by)."""
_SCAN_SHAPE = np.geomspace(1e-2, 1e5, 181)
"""Total times scanned for the bound, in units of the start's own time scale."""
_PHI_SERIES = [1.0 / np.array([float(math.factorial(n + order)) for n in range(18)])
               for order in range(5)]
"""Taylor coefficients of ``phi_order``, to order 17: below 4e-15 relative for ``|z| < 1``."""


def _phi(order, z):
    """
    Return ``sum_n (-z)^n / (n + order)!`` for ``z = a t``: stable through ``z = 0``.

    ``t phi_1(a t)``, ``t^2 phi_2(a t)`` and ``t^3 phi_3(a t)`` are the responses of the
    model's acceleration, velocity and depth to a unit step of ``u`` [SI units]. Below
    ``|z| = 1`` the series (Horner), above it the closed form, which no longer cancels.
    """
    z = np.asarray(z, dtype=float)
    series = npoly.polyval(-z, _PHI_SERIES[order])
    with np.errstate(all='ignore'):
        head = npoly.polyval(-z, _PHI_SERIES[0][:order])
        direct = (-1.0) ** order * (np.exp(-z) - head) / z ** order
    return np.where(np.abs(z) < 1.0, series, direct)


def _step_responses(damping_per_s, t_s):
    """Return the step responses ``(acc, velocity, depth)`` at times ``t_s`` [s]."""
    t_s = np.asarray(t_s, dtype=float)
    z = damping_per_s * t_s
    return tuple(t_s ** k * _phi(k, z) for k in (1, 2, 3))


def transitions(damping_per_s, durations_s):
    """
    Return ``ramp_transition`` for many durations at once, in closed form: ``(n, 3, 5)``.

    ``M @ (x1, x2, x3, u0, r)`` is the state after ``duration`` under ``u = u0 + r t``.
    The entries are the responses ``t^k phi_k(a t)``, stable through ``a t = 0``; the
    tests check them against the matrix exponential of ``model.ramp_transition``. Used
    instead of it because the planners evaluate hundreds of transitions (``expm`` costs
    0.02 to 3 ms each) and because ``expm`` loses about 1e-10 relative over 1000 s.
    """
    t = np.atleast_1d(np.asarray(durations_s, dtype=float))
    z = damping_per_s * t
    acc_step, vel_step, depth_step = (t ** k * _phi(k, z) for k in (1, 2, 3))
    depth_ramp = t ** 4 * _phi(4, z)
    zeros, ones = np.zeros_like(t), np.ones_like(t)
    rows = [[ones, t, vel_step, depth_step, depth_ramp],
            [zeros, ones, acc_step, vel_step, depth_step],
            [zeros, zeros, np.exp(-z), acc_step, vel_step]]
    return np.moveaxis(np.array(rows), -1, 0)


def _end_state(model, start_state, durations_s, jumps, order, start_u=0.0):
    """
    Return the end state and its Jacobian with respect to ``durations_s``: ``(3,), (3, n)``.

    The input is ``u(t) = start_u + sum_j jumps_j (t - t_j)_+^order`` (order 0: steps,
    1: ramps), with knot ``t_j`` at the start of interval ``j``, the end at the sum of the
    durations. The response to each term is a column of the ramp transition, its
    derivative the column before it, so the Jacobian is exact.
    """
    durations_s = np.asarray(durations_s, dtype=float)
    total = float(np.sum(durations_s))
    to_go = total - np.concatenate(((0.0,), np.cumsum(durations_s)[:-1]))
    matrices = transitions(model.damping_per_s, np.concatenate(((total,), to_go)))
    unforced = matrices[0, :, :3] @ np.asarray(start_state, dtype=float)
    free = unforced + start_u * matrices[0, :, 3]
    jumps = np.asarray(jumps, dtype=float)[:, np.newaxis]
    response = matrices[1:, :, 3 + order] * jumps
    slope = matrices[1:, :, 2 + order] * jumps
    drift = model.a_matrix @ unforced + start_u * matrices[0, :, 2]
    jacobian = drift[:, np.newaxis] + np.cumsum(slope, axis=0).T
    return free + response.sum(axis=0), jacobian


def _relative_start(request):
    """Return the start state relative to the target at rest: ``(3,)`` [m, m/s, m/s^2]."""
    return np.array([request.start_depth_m - request.target_depth_m,
                     request.start_velocity_mps, request.start_acceleration_mps2])


def _newton(residual_and_jacobian, guess, scale, iterations=40):
    """
    Solve ``residual(x) = 0`` for ``x >= 0`` by damped, projected Newton steps.

    ``scale`` weighs the three residuals (depth, velocity, acceleration) into one merit.
    Returns the solution, or ``None`` when Newton stalls short of it.
    """
    x = np.maximum(np.asarray(guess, dtype=float), 0.0)
    residual, jacobian = residual_and_jacobian(x)
    for _ in range(iterations):
        merit = np.linalg.norm(scale * residual)
        step = np.linalg.lstsq(jacobian, -residual, rcond=None)[0]
        if merit < 1e-13 or np.all(np.abs(step) <= 1e-13 * np.abs(x)):
            break
        for damping in 0.5 ** np.arange(20):
            trial = np.maximum(x + damping * step, 0.0)
            trial_residual, trial_jacobian = residual_and_jacobian(trial)
            if np.linalg.norm(scale * trial_residual) < merit:
                break
        else:
            break
        x, residual, jacobian = trial, trial_residual, trial_jacobian
    return x if np.linalg.norm(scale * residual) < 1e-10 else None


def _residual_scale(start, time_s):
    """Return weights that make depth, velocity and acceleration errors comparable."""
    reach = max(abs(start[0]), abs(start[1]) * time_s, abs(start[2]) * time_s ** 2, 1e-3)
    return np.array([1.0, time_s, time_s ** 2]) / reach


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
    acc_step, vel_step, depth_step = _step_responses(a, t_s)
    with np.errstate(all='ignore'):
        c3 = 0.5 * (acc_step + start[2] * np.exp(-a * t_s) / sign)
        c2 = 0.5 * (vel_step + (start[1] + start[2] * acc_step) / sign)
        gap = c3 + a * c2
        if a * np.max(t_s) < 1e-6:
            s2 = c2 / gap - 0.5 * gap
        else:
            s2 = np.log(_step_responses(a, gap)[0] / c3) / a
        s1 = s2 + gap
        miss = (start[0] + start[1] * t_s + start[2] * vel_step
                + sign * (depth_step - 2.0 * _step_responses(a, s1)[2]
                          + 2.0 * _step_responses(a, s2)[2]))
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
    samples = scale * _SCAN_SHAPE
    for _ in range(3):
        feasible = _bang_bang_scan(start, damping_per_s, sign, samples)[3]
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
    start = _relative_start(request)
    if np.all(np.abs(start) <= 1e-3 * np.array(END_TOLERANCE)):
        raise NoAdmissibleProfile('already at rest on the target: no maneuver to bound')
    model, limit = request.model, request.limit
    best = None
    for sign in (1.0, -1.0):
        guess = _bang_bang_guess(start / limit, model.damping_per_s, sign)
        if guess is None:
            continue
        jumps = sign * limit * np.array([1.0, -2.0, 2.0])
        solved = _newton(lambda d: _end_state(model, start, d, jumps, 0), guess,
                         _residual_scale(start, guess.sum()))
        if solved is not None and (best is None or solved.sum() < best[0].sum()):
            best = (solved, sign)
    if best is None:
        raise NoAdmissibleProfile('no bang-bang command with two switches stops on the target')
    durations, sign = best
    switches = np.cumsum(durations)
    return BangBangBound(float(switches[2]), (float(switches[0]), float(switches[1])),
                         (sign * limit, -sign * limit, sign * limit))


class RateLimitedProfile:
    """
    A continuous piecewise-linear command and the maneuver it drives, evaluated exactly.

    ``knot_times_s`` (strictly increasing, from 0) and ``knot_u`` [m/s^3] (the command in
    force at the start, 0 at the end) define ``u``; ``|du/dt| <= rate_limit_per_s``. On
    each segment the state follows from the segment's start state by the ramp transition
    (``transitions``). Raises ``ValueError`` with the reason when the knots break these
    rules or the command does not end at rest on the target.
    """

    family = 'min-time'

    def __init__(self, knot_times_s, knot_u, start_depth_m, start_velocity_mps=0.0,
                 start_acceleration_mps2=0.0, target_depth_m=0.0,
                 rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S, model=DepthModel()):
        self.knot_times_s = np.array(knot_times_s, dtype=float)
        self.knot_u = np.array(knot_u, dtype=float)
        self.start_depth_m = float(start_depth_m)
        self.start_velocity_mps = float(start_velocity_mps)
        self.start_acceleration_mps2 = float(start_acceleration_mps2)
        self.target_depth_m = float(target_depth_m)
        self.rate_limit_per_s = float(rate_limit_per_s)
        self.model = model
        self._check_knots()
        self._rates = np.diff(self.knot_u) / np.diff(self.knot_times_s)
        self._segment_starts = self._propagate()
        self._check_end()

    def _check_knots(self):
        """Refuse knots that do not define an admissible smooth command."""
        times, u = self.knot_times_s, self.knot_u
        numbers = (self.start_depth_m, self.start_velocity_mps, self.start_acceleration_mps2,
                   self.target_depth_m, self.rate_limit_per_s)
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(u))
                and np.all(np.isfinite(numbers))):
            raise ValueError('profile numbers must be finite')
        if times.ndim != 1 or times.shape != u.shape or times.size < 2:
            raise ValueError('need at least two knots, each with a time and a u')
        if times[0] != 0.0 or np.any(np.diff(times) <= 0.0):
            raise ValueError('knot times must start at 0 s and increase strictly')
        if u[-1] != 0.0:
            raise ValueError('the command must end at 0')
        if not self.rate_limit_per_s > 0.0:
            raise ValueError(f'rate limit must be > 0, got {self.rate_limit_per_s!r}')
        allowed = (self.rate_limit_per_s * np.diff(times) * (1.0 + RATE_SLACK)
                   + 64 * np.finfo(float).eps * self.model.u_max)
        if np.any(np.abs(np.diff(u)) > allowed):
            raise ValueError(f'the command changes faster than {self.rate_limit_per_s:g}/s')
        if np.max(np.abs(u)) > self.model.u_max:
            raise ValueError(f'the command exceeds u_max={self.model.u_max:g}')

    def _propagate(self):
        """Return the state at the start of each segment and at the end: ``(n_knots, 3)``."""
        states = [np.array([self.start_depth_m, self.start_velocity_mps,
                            self.start_acceleration_mps2])]
        matrices = transitions(self.model.damping_per_s, np.diff(self.knot_times_s))
        for k, matrix in enumerate(matrices):
            states.append(matrix @ np.concatenate((states[-1], (self.knot_u[k], self._rates[k]))))
        return np.array(states)

    def _check_end(self):
        """Refuse a command that does not stop the vehicle on the target."""
        miss = self._segment_starts[-1] - np.array([self.target_depth_m, 0.0, 0.0])
        if np.any(np.abs(miss) > np.array(END_TOLERANCE)):
            raise ValueError('the command does not end at rest on the target: misses by '
                             f'{miss[0]:.3g} m, {miss[1]:.3g} m/s, {miss[2]:.3g} m/s^2')

    @property
    def duration_s(self):
        """Return the length of the maneuver [s]."""
        return float(self.knot_times_s[-1])

    @property
    def max_abs_u(self):
        """Return the exact ``max |u|`` [m/s^3]: the largest knot value (u is linear between)."""
        return float(np.max(np.abs(self.knot_u)))

    def _segment_of(self, times_s):
        """Return the segment index and the time into it for times inside the maneuver."""
        clipped = np.clip(times_s, 0.0, self.duration_s)
        index = np.searchsorted(self.knot_times_s, clipped, side='right') - 1
        index = np.minimum(index, self.knot_times_s.size - 2)
        return index, clipped - self.knot_times_s[index]

    def _state_on(self, segments, elapsed_s):
        """Return the exact states ``(n, 3)`` ``elapsed_s`` ``(n,)`` into ``segments`` ``(n,)``."""
        segments = np.atleast_1d(segments)
        drive = np.column_stack((self._segment_starts[segments], self.knot_u[segments],
                                 self._rates[segments]))
        matrices = transitions(self.model.damping_per_s, elapsed_s)
        return np.einsum('nij,nj->ni', matrices, drive)

    def states(self, times_s):
        """
        Evaluate depth, velocity, acceleration at ``times_s``: ``(3, n)`` (or ``(3,)``).

        Before 0 it is the start state, after ``duration_s`` the target at rest.
        """
        times_s = np.asarray(times_s, dtype=float)
        flat = times_s.ravel()
        index, elapsed = self._segment_of(flat)
        result = self._state_on(index, elapsed).T.reshape((3,) + times_s.shape)
        after = times_s > self.duration_s
        before = times_s < 0.0
        for row, (start, end) in enumerate(zip(self._segment_starts[0],
                                               (self.target_depth_m, 0.0, 0.0))):
            result[row] = np.where(before, start, np.where(after, end, result[row]))
        return result

    def u(self, times_s):
        """Evaluate the command [m/s^3] at ``times_s``; 0 outside ``[0, duration_s]``."""
        times_s = np.asarray(times_s, dtype=float)
        return np.interp(times_s, self.knot_times_s, self.knot_u, left=0.0, right=0.0)

    @cached_property
    def _u_integral_at_knots(self):
        """Return the integral of ``u`` from 0 to each knot [m/s^2]."""
        pieces = 0.5 * (self.knot_u[1:] + self.knot_u[:-1]) * np.diff(self.knot_times_s)
        return np.concatenate(((0.0,), np.cumsum(pieces)))

    def _u_integral_to(self, t_s):
        """Return the exact integral of ``u`` from 0 to ``t_s`` [m/s^2]."""
        index, elapsed = self._segment_of(np.asarray(t_s, dtype=float))
        return (self._u_integral_at_knots[index] + self.knot_u[index] * elapsed
                + 0.5 * self._rates[index] * elapsed ** 2)

    def u_integral(self, t0_s, t1_s):
        """Return the exact integral of ``u`` from ``t0_s`` to ``t1_s`` [m/s^2]."""
        return float(self._u_integral_to(t1_s) - self._u_integral_to(t0_s))

    @cached_property
    def min_depth_m(self):
        """
        Return the minimum depth over the maneuver [m], certified segment by segment.

        On a segment ``x3'`` has at most one zero (closed form), so ``x3`` has at most two
        monotone pieces, hence at most two zeros, found by Brent's method; between them
        ``x2`` is monotone and its zeros (Brent again) are the only interior candidates
        for the minimum of the depth, with the segment ends.
        """
        candidates = [self._segment_starts[:, 0].min()]
        for segment, duration in enumerate(np.diff(self.knot_times_s)):
            acceleration_zeros = self._zeros(segment, 2, self._jerk_zero(segment, duration),
                                             duration)
            for t in self._zeros(segment, 1, acceleration_zeros, duration):
                candidates.append(self._state_on(segment, t)[0, 0])
        return float(min(candidates))

    def never_above(self, floor_m, tolerance_m=DEPTH_TOLERANCE_M, n_samples=513):
        """
        Return whether the depth never rises above ``floor_m`` (less ``tolerance_m``) [m].

        First a cheap certificate: on a grid of ``n_samples`` times ``h`` apart, the depth
        between two samples is at least their minimum less ``h / 2`` times a bound on
        ``|velocity|`` there: the larger sampled speed plus ``h / 2`` times a bound on
        ``|acceleration|``, which follows from ``x3' = -a x3 + u`` and ``|u| <= max_abs_u``.
        Only when that does not settle it, the exact ``min_depth_m``.
        """
        times = np.linspace(0.0, self.duration_s, n_samples)
        half = 0.5 * (times[1] - times[0])
        shrink = 1.0 - half * self.model.damping_per_s
        if shrink > 0.0:
            depth, velocity, acceleration = self.states(times)
            acc_bound = (np.maximum(np.abs(acceleration[:-1]), np.abs(acceleration[1:]))
                         + half * self.max_abs_u) / shrink
            speed_bound = np.maximum(np.abs(velocity[:-1]), np.abs(velocity[1:])) + (
                half * acc_bound)
            lowest = np.minimum(depth[:-1], depth[1:]) - half * speed_bound
            if np.min(lowest) >= floor_m - tolerance_m:
                return True
        return self.min_depth_m >= floor_m - tolerance_m

    def _jerk_zero(self, segment, duration_s):
        """Return the interior zeros of ``x3'`` on a segment (0 or 1 of them) [s]."""
        a, rate = self.model.damping_per_s, self._rates[segment]
        lead = self.knot_u[segment] - a * self._segment_starts[segment, 2]
        if rate == 0.0:
            return []
        if a == 0.0:
            t = -lead / rate
        else:
            argument = -a * lead / rate
            t = np.log1p(argument) / a if argument > -1.0 else -1.0
        return [t] if 0.0 < t < duration_s else []

    def _zeros(self, segment, row, splits, duration_s):
        """Return the zeros of state ``row`` on a segment, monotone between ``splits``."""
        from scipy.optimize import brentq
        edges = [0.0] + sorted(splits) + [duration_s]
        zeros = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            f_lo, f_hi = self._state_on([segment, segment], [lo, hi])[:, row]
            if f_lo * f_hi < 0.0:
                zeros.append(brentq(lambda t: self._state_on(segment, t)[0, row], lo, hi,
                                    xtol=1e-12, rtol=1e-14))
        return zeros

    def to_fields(self):
        """Return the numbers that define this profile, by name (all floats)."""
        fields = {'start_depth': self.start_depth_m, 'start_velocity': self.start_velocity_mps,
                  'start_acceleration': self.start_acceleration_mps2,
                  'target_depth': self.target_depth_m, 'damping': self.model.damping_per_s,
                  'rate_limit': self.rate_limit_per_s,
                  'n_knots': float(self.knot_times_s.size)}
        for k, (t, u) in enumerate(zip(self.knot_times_s, self.knot_u)):
            fields[f'knot_t_{k}'] = float(t)
            fields[f'knot_u_{k}'] = float(u)
        return fields

    @classmethod
    def from_fields(cls, fields, model):
        """
        Rebuild a profile from ``to_fields`` output, checking it is what it claims to be.

        Raises ``ValueError`` (with the reason) for missing fields, a knot count that is
        not a whole number or disagrees with the knots given, a damping other than
        ``model``'s, and anything the constructor refuses.
        """
        try:
            n_knots = fields['n_knots']
            if not np.isfinite(n_knots) or n_knots != int(n_knots) or not 2 <= n_knots <= 1000:
                raise ValueError(f'knot count {n_knots!r} is not a whole number in [2, 1000]')
            n_knots = int(n_knots)
            if f'knot_t_{n_knots}' in fields or f'knot_u_{n_knots}' in fields:
                raise ValueError(f'plan has more knots than its n_knots={n_knots}')
            times = [fields[f'knot_t_{k}'] for k in range(n_knots)]
            u = [fields[f'knot_u_{k}'] for k in range(n_knots)]
            damping = fields['damping']
            numbers = (fields['start_depth'], fields['start_velocity'],
                       fields['start_acceleration'], fields['target_depth'],
                       fields['rate_limit'])
        except KeyError as missing:
            raise ValueError(f'plan lacks field {missing}') from None
        if not np.isclose(damping, model.damping_per_s, rtol=1e-9, atol=0.0):
            raise ValueError(f'plan made for damping a={damping}, this model has '
                             f'a={model.damping_per_s}')
        return cls(times, u, *numbers, model=model)


def _first_ramp(levels, sign, limit, start_u):
    """Return the signed change [m/s^3] of the first ramp, from ``start_u`` to the first peak."""
    return sign * min(float(levels[0]), limit) - start_u


def _pulse_durations(levels, limit, rate_per_s, sign=1.0, start_u=0.0):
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


def _slope_jumps(levels, sign, limit, rate_per_s, start_u):
    """Return the changes of ``du/dt`` [m/s^4] at the starts of the 7 intervals."""
    first = _first_ramp(levels, sign, limit, start_u)
    lead = (np.sign(first) or sign) * rate_per_s
    rest = sign * rate_per_s * np.array([-1.0, 1.0, 1.0, -1.0, -1.0])
    return np.concatenate(((lead, -lead), rest))


def _pulse_guess(bound, limit, rate_per_s):
    """Return pulse parameters [m/s^3] whose areas match the bound's pulses."""
    areas = limit * np.asarray(bound.segment_durations_s)
    full = limit * limit / rate_per_s
    return np.where(areas < full, np.sqrt(np.maximum(areas, 0.0) * rate_per_s),
                    limit + rate_per_s * (areas - full) / limit)


def _knots(levels, sign, limit, rate_per_s, start_u=0.0):
    """Return the knot times [s] and values [m/s^3] of the pulses, zero-length ones merged."""
    durations, _ = _pulse_durations(levels, limit, rate_per_s, sign, start_u)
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


def _start_u(request):
    """Return the command the plan starts from [m/s^3]: ``request.start_u``, or 0."""
    return 0.0 if request.start_u is None else float(request.start_u)


def _solve_pulses(request, sign, guess, rate_per_s):
    """Return the pulse parameters [m/s^3] that stop on the target, or None."""
    start, limit, model = _relative_start(request), request.limit, request.model
    start_u = _start_u(request)

    def residual_and_jacobian(levels):
        durations, derivative = _pulse_durations(levels, limit, rate_per_s, sign, start_u)
        jumps = _slope_jumps(levels, sign, limit, rate_per_s, start_u)
        end, jacobian = _end_state(model, start, durations, jumps, 1, start_u)
        return end, jacobian @ derivative

    total = _pulse_durations(guess, limit, rate_per_s, sign, start_u)[0].sum()
    return _newton(residual_and_jacobian, guess, _residual_scale(start, max(total, 1.0)))


def _profile(request, levels, sign, rate_per_s):
    """Return the ``RateLimitedProfile`` of solved pulse levels."""
    knot_t, knot_u = _knots(levels, sign, request.limit, rate_per_s, _start_u(request))
    return RateLimitedProfile(knot_t, knot_u, request.start_depth_m,
                              request.start_velocity_mps, request.start_acceleration_mps2,
                              request.target_depth_m, rate_per_s, request.model)


def _above_floor(request, profile):
    """Return whether ``profile`` keeps to the request's depth floor."""
    floor = request.depth_floor_m
    return floor is None or profile.never_above(floor)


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
        yield sign, _pulse_guess(bound, request.limit, rate_per_s)
    for sign in signs:
        for levels in _FALLBACK_LEVELS:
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
    start_u = _start_u(request)
    if np.all(np.abs(_relative_start(request)) <= 1e-3 * np.array(END_TOLERANCE)) and (
            start_u == 0.0):
        raise NoAdmissibleProfile('already at rest on the target: no maneuver to plan')
    best, risen = None, None
    for index, (sign, guess) in enumerate(_candidates(request, rate_limit_per_s)):
        if index == 1 and best is not None:
            break
        levels = _solve_pulses(request, sign, guess, rate_limit_per_s)
        if levels is None:
            continue
        profile = _profile(request, levels, sign, rate_limit_per_s)
        if not _above_floor(request, profile):
            risen = profile if risen is None else risen
        elif best is None or profile.duration_s < best.duration_s:
            best = profile
    if best is not None:
        return best
    if risen is not None:
        raise NoAdmissibleProfile(f'the min-time reference rises to {risen.min_depth_m:.3f} m,'
                                  f' above the depth floor {request.depth_floor_m:g} m')
    raise NoAdmissibleProfile('no rate-limited three-pulse command stops on the target')


def _solve_stop(request, sign, guess, rate_per_s):
    """Return two pulse levels [m/s^3] that bring velocity and acceleration to 0, or None."""
    start, limit, model = _relative_start(request), request.limit, request.model
    start_u = _start_u(request)

    def residual_and_jacobian(two_levels):
        levels = np.append(two_levels, 0.0)
        durations, derivative = _pulse_durations(levels, limit, rate_per_s, sign, start_u)
        jumps = _slope_jumps(levels, sign, limit, rate_per_s, start_u)
        end, jacobian = _end_state(model, start, durations, jumps, 1, start_u)
        return end[1:], (jacobian @ derivative)[1:, :2]

    total = _pulse_durations(np.append(guess, 0.0), limit, rate_per_s, sign, start_u)[0].sum()
    return _newton(residual_and_jacobian, guess, _residual_scale(start, max(total, 1.0))[1:])


def plan_stop(request, rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S):
    """
    Plan the fastest smooth stop from ``request``'s start: a ``RateLimitedProfile``.

    The end depth is free (``request.target_depth_m`` is ignored): two pulses from
    ``request.start_u`` with ramps at ``rate_limit_per_s`` bring velocity and acceleration
    to zero; the profile's target is where that leaves the vehicle. Both first signs are
    tried from several levels; the fastest one that keeps to the depth floor wins.
    Raises ``NoAdmissibleProfile`` when none does (or the start is at rest with u = 0).
    """
    if not (np.isfinite(rate_limit_per_s) and rate_limit_per_s > 0.0):
        raise ValueError(f'rate limit must be finite and > 0, got {rate_limit_per_s!r}')
    start = _relative_start(request)
    if np.all(np.abs(start[1:]) <= 1e-3 * np.array(END_TOLERANCE[1:])) and (
            _start_u(request) == 0.0):
        raise NoAdmissibleProfile('already at rest: no stop to plan')
    best = None
    for sign in (1.0, -1.0):
        for levels in _FALLBACK_LEVELS[:4]:
            two = _solve_stop(request, sign, np.array(levels[:2]) * request.limit,
                              rate_limit_per_s)
            if two is None:
                continue
            levels = np.append(two, 0.0)
            durations, _ = _pulse_durations(levels, request.limit, rate_limit_per_s, sign,
                                            _start_u(request))
            jumps = _slope_jumps(levels, sign, request.limit, rate_limit_per_s,
                                 _start_u(request))
            end, _ = _end_state(request.model, start, durations, jumps, 1, _start_u(request))
            stop = replace(request, target_depth_m=request.target_depth_m + float(end[0]))
            profile = _profile(stop, levels, sign, rate_limit_per_s)
            if _above_floor(stop, profile) and (best is None
                                                or profile.duration_s < best.duration_s):
                best = profile
    if best is None:
        raise NoAdmissibleProfile('no smooth stop from here keeps to the depth floor')
    return best
