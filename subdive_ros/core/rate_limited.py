"""
A continuous, rate-limited, piecewise-linear command and the maneuver it drives, exactly.

A real actuator cannot jump between +U and -U, so the smooth planners (``min_time``,
``stops``) plan commands that ramp at a bounded rate. ``RateLimitedProfile`` evaluates
such a command segment by segment, with the model's ramp transition in closed form, and is
exchanged in plans like the exponential profile (``plan.py``). Units: s, m (positive
down), m/s, m/s^2, ``u`` m/s^3, rate of change of ``u`` m/s^3 per s.
"""

from functools import cached_property

import numpy as np

from .model import DepthModel
from .ramps import END_TOLERANCE, transitions
from .search import DEPTH_TOLERANCE_M

DEFAULT_RATE_LIMIT_PER_S = 2.5e-6
"""Default bound on ``|du/dt|`` [m/s^3 per s]: 10 s from 0 to ``u_max``."""
FAMILY_CODE = 2.0
"""The number that names this family in a plan's fields (``plan.family_code``)."""
RATE_SLACK = 1e-9
"""Relative round-off allowed on the rate limit when a profile is rebuilt from numbers."""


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
