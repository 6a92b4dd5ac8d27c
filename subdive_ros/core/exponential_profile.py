"""
The paper's exponential reference profile, generalised to any start state and target.

The displacement from the target is ``x1ref(t) - h_target = sum_{m=1..n} C_m exp(m k t)``,
``n = 7`` (the paper), or ``n = 8`` when ``u_ref(0)`` is also prescribed (a replan that
keeps the command continuous). At ``t = 0`` the state is the start state; at ``t = t_f``
the vehicle is at the target at rest (``x2 = x3 = x3' = 0``, so ``u(t_f) = 0``).

Written in ``t`` the basis is nearly collinear (``k t_f`` is small), so the profile is held
in another basis of the same space: with ``lambda = k t_f``, ``z = exp(lambda t / t_f)`` and
``w = (z - 1) / expm1(lambda)`` in ``[0, 1]``, the displacement is ``(1 + eps w) q(w)``,
``eps = expm1(lambda)``, ``q`` a polynomial of degree ``n - 1``. Every derivative, and
``u_ref``, is a polynomial in ``w``; since ``w(t)`` is monotone, the extremes of ``u_ref``
over ``[0, t_f]`` come exactly from polynomial roots, with no sampling.
"""

from functools import cached_property

import numpy as np
from numpy.polynomial import polynomial as npoly

from .model import DepthModel

PAPER_TERMS = 7
CONTINUOUS_START_TERMS = 8


def _mu(lam):
    """``lambda / expm1(lambda)``, continuous (= 1) at ``lambda = 0``."""
    return 1.0 if lam == 0.0 else lam / np.expm1(lam)


def _derivative_operator(lam, degree):
    """Matrix of ``d/ds = (mu + lambda w) d/dw`` on power coefficients of degree ``degree``."""
    mu = _mu(lam)
    size = degree + 1
    operator = np.zeros((size, size))
    for j in range(1, size):
        operator[j - 1, j] += mu * j
        operator[j, j] += lam * j
    return operator


def normalized_time_to_w(lam, s):
    """Map normalized time ``s = t / t_f`` in ``[0, 1]`` to ``w`` in ``[0, 1]``."""
    s = np.asarray(s, dtype=float)
    if lam == 0.0:
        return s
    return np.expm1(lam * s) / np.expm1(lam)


def extreme_abs(coefficients, lo=0.0, hi=1.0):
    """Return the exact ``max |p(w)|`` of a power-basis polynomial over ``[lo, hi]``."""
    return float(np.max(np.abs(npoly.polyval(_critical_points(coefficients, lo, hi),
                                             coefficients))))


def extreme_min(coefficients, lo=0.0, hi=1.0):
    """Return the exact ``min p(w)`` of a power-basis polynomial over ``[lo, hi]``."""
    return float(np.min(npoly.polyval(_critical_points(coefficients, lo, hi), coefficients)))


def _critical_points(coefficients, lo, hi):
    """
    Return the endpoints and the stationary points inside ``[lo, hi]``.

    Coefficients too small to matter on ``[0, 1]`` are dropped first (near ``k t_f = 0``
    the top ones are ~1e-35 and would send the eigenvalue solver's roots to 1e31, costing
    the real ones their accuracy); the roots found are then polished by Newton steps,
    and both versions are kept.
    Every root's real part is kept, complex or not: a nearly double real root may come
    back with a small imaginary part, and an extra candidate point can only make the
    extreme more accurate, never wrong.
    """
    derivative = npoly.polyder(coefficients)
    scale = np.max(np.abs(derivative), initial=0.0)
    significant = np.flatnonzero(np.abs(derivative) > 1e-15 * scale)
    points = [lo, hi]
    if significant.size and significant[-1] > 0:
        derivative = derivative[:significant[-1] + 1]
        real = npoly.polyroots(derivative).real
        real = real[(real > lo) & (real < hi)]
        points.extend(real)
        second = npoly.polyder(derivative)
        for _ in range(2):
            slope = npoly.polyval(real, second)
            step = np.divide(npoly.polyval(real, derivative), slope,
                             out=np.zeros_like(real), where=slope != 0.0)
            real = np.clip(real - step, lo, hi)
        points.extend(real)
    return np.asarray(points)


def unit_derivatives(lam, n_terms=PAPER_TERMS):
    """
    Return the profiles for unit start conditions at ``lambda = k t_f``.

    Shape ``(4, n_terms + 1, n_terms - 4)``.

    Entry ``[r, :, j]`` holds the power coefficients in ``w`` of ``D^r P`` (``D = d/ds``)
    for the profile whose ``j``-th start condition (displacement, ``D P``, ``D^2 P``, and
    with 8 terms ``D^3 P``, at ``s = 0``) is 1 and the others 0; the end conditions
    ``P = D P = D^2 P = D^3 P = 0`` at ``s = 1`` hold for all. A profile is the
    combination of these columns by its ``condition_vector``.
    """
    n = n_terms
    eps = np.expm1(lam)
    basis = np.zeros((n + 1, n))  # column j: (1 + eps w) w^j
    basis[np.arange(n), np.arange(n)] = 1.0
    basis[np.arange(1, n + 1), np.arange(n)] = eps
    operator = _derivative_operator(lam, n)
    ders = [basis]
    for _ in range(3):
        ders.append(operator @ ders[-1])
    n_start = n - 4
    rows = np.array([d[0, :] for d in ders[:n_start]] + [d.sum(axis=0) for d in ders])
    rhs = np.zeros((n, n_start))
    rhs[np.arange(n_start), np.arange(n_start)] = 1.0
    q = np.linalg.solve(rows, rhs)
    return np.array([d @ q for d in ders])


class ExponentialProfile:
    """
    One reference maneuver of the exponential family, evaluated exactly.

    Times are seconds from the start of the maneuver. Depths in metres (positive down),
    velocity m/s, acceleration m/s^2, jerk and ``u`` m/s^3. ``k`` is in 1/s; any sign.
    Raises ``ValueError`` for conditions that define no profile (non-finite numbers,
    ``t_f <= 0``).
    """

    def __init__(self, t_f_s, k_per_s, start_depth_m, start_velocity_mps=0.0,
                 start_acceleration_mps2=0.0, target_depth_m=0.0, start_u=None,
                 model=DepthModel()):
        values = (t_f_s, k_per_s, start_depth_m, start_velocity_mps,
                  start_acceleration_mps2, target_depth_m)
        if not all(np.isfinite(v) for v in values) or (start_u is not None
                                                       and not np.isfinite(start_u)):
            raise ValueError('profile conditions must be finite numbers')
        if t_f_s <= 0.0:
            raise ValueError(f't_f must be > 0 s, got {t_f_s!r}')
        self.t_f_s = float(t_f_s)
        self.k_per_s = float(k_per_s)
        self.start_depth_m = float(start_depth_m)
        self.start_velocity_mps = float(start_velocity_mps)
        self.start_acceleration_mps2 = float(start_acceleration_mps2)
        self.target_depth_m = float(target_depth_m)
        self.start_u = None if start_u is None else float(start_u)
        self.model = model
        self.n_terms = PAPER_TERMS if start_u is None else CONTINUOUS_START_TERMS
        self.lam = self.k_per_s * self.t_f_s
        self._derivatives = self._solve()

    family = 'exponential'

    def to_fields(self):
        """
        Return the numbers that define this profile, by name (all floats).

        ``start_u`` is NaN for a paper profile (7 terms). The paper's ``C_m`` are added
        for people reading a plan; ``from_fields`` recomputes them and checks they agree.
        """
        fields = {'t_f': self.t_f_s, 'k': self.k_per_s, 'start_depth': self.start_depth_m,
                  'start_velocity': self.start_velocity_mps,
                  'start_acceleration': self.start_acceleration_mps2,
                  'target_depth': self.target_depth_m,
                  'start_u': np.nan if self.start_u is None else self.start_u,
                  'damping': self.model.damping_per_s}
        if self.lam != 0.0:
            fields.update({f'C{m}': float(c)
                           for m, c in enumerate(self.paper_coefficients(), start=1)})
        return fields

    @classmethod
    def from_fields(cls, fields, model):
        """
        Rebuild a profile from ``to_fields`` output, checking it is what it claims to be.

        Raises ``ValueError`` (with the reason) for missing or non-finite numbers, a
        damping other than ``model``'s, or coefficients that disagree with the profile.
        """
        try:
            start_u = fields['start_u']
            profile = cls(fields['t_f'], fields['k'], fields['start_depth'],
                          fields['start_velocity'], fields['start_acceleration'],
                          fields['target_depth'], None if np.isnan(start_u) else start_u,
                          model)
            damping = fields['damping']
        except KeyError as missing:
            raise ValueError(f'plan lacks field {missing}') from None
        if not np.isclose(damping, model.damping_per_s, rtol=1e-9, atol=0.0):
            raise ValueError(f'plan made for damping a={damping}, this model has '
                             f'a={model.damping_per_s}')
        carried = [fields[f'C{m}'] for m in range(1, profile.n_terms + 1) if f'C{m}' in fields]
        if carried:
            expected = profile.paper_coefficients()
            if len(carried) != len(expected) or not np.allclose(
                    carried, expected, rtol=1e-6, atol=1e-9 * np.max(np.abs(expected))):
                raise ValueError('plan coefficients C_m disagree with its t_f, k and states')
        return profile

    def _solve(self):
        """Return ``D^r P`` coefficients, ``r = 0..3``, for this profile's conditions."""
        unit = unit_derivatives(self.lam, self.n_terms)
        return list(unit @ self.condition_vector())

    def condition_vector(self):
        """
        Return the right-hand side of the conditions in normalized time, ``(n_terms - 4,)``.

        ``(h0 - h_target, v0 t_f, acc0 t_f^2[, jerk0 t_f^3])`` with ``jerk0 = u0 - a acc0``:
        the start command fixes the start jerk, a condition independent of ``t_f``.
        """
        t_f = self.t_f_s
        vector = [self.start_depth_m - self.target_depth_m, self.start_velocity_mps * t_f,
                  self.start_acceleration_mps2 * t_f ** 2]
        if self.start_u is not None:
            jerk = self.start_u - self.model.damping_per_s * self.start_acceleration_mps2
            vector.append(jerk * t_f ** 3)
        return np.array(vector)

    @property
    def duration_s(self):
        """Return the length of the maneuver [s]."""
        return self.t_f_s

    @cached_property
    def u_polynomial(self):
        """Return ``u_ref`` as power coefficients in ``w`` [m/s^3]."""
        d2, d3 = self._derivatives[2], self._derivatives[3]
        return d3 / self.t_f_s ** 3 + self.model.damping_per_s * d2 / self.t_f_s ** 2

    @cached_property
    def max_abs_u(self):
        """Return the exact ``max |u_ref|`` over ``[0, t_f]`` [m/s^3]."""
        return extreme_abs(self.u_polynomial)

    @cached_property
    def min_depth_m(self):
        """Return the exact minimum reference depth on ``[0, t_f]`` [m] (< 0: above water)."""
        return extreme_min(self._derivatives[0]) + self.target_depth_m

    def _w(self, times_s):
        """Clip times to the maneuver and map them to ``w``."""
        s = np.clip(np.asarray(times_s, dtype=float) / self.t_f_s, 0.0, 1.0)
        return normalized_time_to_w(self.lam, s)

    def states(self, times_s):
        """
        Evaluate depth, velocity, acceleration at ``times_s``: ``(3, n)`` (or ``(3,)``).

        Before 0 it is the start state, after ``t_f`` the target at rest.
        """
        times_s = np.asarray(times_s, dtype=float)
        w = self._w(times_s)
        t_f = self.t_f_s
        depth = npoly.polyval(w, self._derivatives[0]) + self.target_depth_m
        velocity = npoly.polyval(w, self._derivatives[1]) / t_f
        acceleration = npoly.polyval(w, self._derivatives[2]) / t_f ** 2
        before = times_s < 0.0
        if np.any(before):
            start = (self.start_depth_m, self.start_velocity_mps, self.start_acceleration_mps2)
            depth, velocity, acceleration = (np.where(before, s, v) for s, v in
                                             zip(start, (depth, velocity, acceleration)))
        return np.array([depth, velocity, acceleration])

    def jerk(self, times_s):
        """Evaluate the reference jerk ``x3ref'`` [m/s^3] at ``times_s`` (0 outside [0, t_f])."""
        times_s = np.asarray(times_s, dtype=float)
        inside = (times_s >= 0.0) & (times_s <= self.t_f_s)
        value = npoly.polyval(self._w(times_s), self._derivatives[3]) / self.t_f_s ** 3
        return np.where(inside, value, 0.0)

    def u(self, times_s):
        """``u_ref = x3ref' + a x3ref`` [m/s^3] at ``times_s``; 0 outside ``[0, t_f]``."""
        times_s = np.asarray(times_s, dtype=float)
        inside = (times_s >= 0.0) & (times_s <= self.t_f_s)
        return np.where(inside, npoly.polyval(self._w(times_s), self.u_polynomial), 0.0)

    def u_integral(self, t0_s, t1_s):
        """
        Return the exact ``integral of u_ref`` from ``t0_s`` to ``t1_s`` [m/s^2].

        From ``u = x3' + a x3``: ``x3(t1) - x3(t0) + a (x2(t1) - x2(t0))``. Outside the
        maneuver ``u = 0``, and the clipping of ``states`` makes the formula hold there too.
        """
        ends = self.states(np.array([t0_s, t1_s], dtype=float))
        return (ends[2, 1] - ends[2, 0]) + self.model.damping_per_s * (ends[1, 1] - ends[1, 0])

    def paper_coefficients(self):
        """
        Return the paper's ``C_1..C_n`` of ``x1ref - h_target = sum C_m exp(m k t)`` [m].

        For small ``k t_f`` these are huge and alternate in sign (the reason the profile is
        not evaluated through them); they are reported to compare with Eqs. (9)-(15).
        """
        if self.lam == 0.0:
            raise ValueError('k = 0: the profile is a polynomial, it has no exponential form')
        eps = np.expm1(self.lam)
        composed = np.zeros(1)
        for c in self._derivatives[0][::-1]:  # Horner: P((z - 1) / eps) as a polynomial in z
            composed = npoly.polyadd(npoly.polymul(composed, [-1.0 / eps, 1.0 / eps]), [c])
        return np.asarray(composed[1:self.n_terms + 1])
