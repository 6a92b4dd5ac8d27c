"""
The exponential profiles of many runs at once: construction, exact checks, search, laws.

One row per run: ``lam`` ``(n,)`` is ``k t_f``; a profile's derivatives are ``(n, 4,
n_terms + 1)`` power coefficients in ``w`` of ``D^r P``, ``r = 0..3``, built operation for
operation as ``exponential_profile`` builds one. Both planners end on the exact check
(polynomial extremes) that every plan passes:

- ``plan_with_laws_batch``: the fitted laws and ``search.stretch_until_admissible``, step
  for step (the paper's Table 1 Monte Carlo).
- ``search_batch``: the fastest admissible profile from ``(h0, v0, 0)`` (the robustness
  study's): all runs advance together over a grid of shapes, golden-section refinement,
  and per shape the shortest ``t_f`` by a secant in ``log t_f`` on a 257-point ``w`` grid
  (its peak compiled, ``_compiled_peaks``); a run it cannot settle is planned by
  ``search.search_exponential`` itself. A run's answer depends on that run alone.
"""

import copy

import numpy as np

from .jit import AVAILABLE, jit
from ..core.exponential_profile import PAPER_TERMS
from ..core.search import DEPTH_TOLERANCE_M, ManeuverRequest, search_exponential

W_GRID = np.linspace(0.0, 1.0, 257)
"""The sampled check's ``w`` grid (the reference search's; a coarser one moved the optimum
by 3e-5 of ``t_f``, measured)."""
LAMBDA_GRID = np.array([-0.5, 0.0, 0.25, 0.5, 0.75, 1.0, 1.5])
"""Shapes scanned first; the robustness optima lie near 0.35-0.45 (measured)."""
GOLDEN_ITERATIONS = 24
SECANT_ITERATIONS = 30
SECANT_TOLERANCE = 1e-12
"""Converged when the step in ``log t_f`` is below this."""
MAX_STRETCHES = 20
CACHED_VALUES = 32768
"""Values of a profile evaluated together (``ProfileBatch.states``): 256 kB."""


def _mu(lam):
    """``lambda / expm1(lambda)`` per run, 1 at 0."""
    eps = np.expm1(lam)
    return np.divide(lam, eps, out=np.ones_like(lam), where=lam != 0.0)


def unit_derivatives_batch(lam, n_terms=PAPER_TERMS):
    """Return ``unit_derivatives`` of each ``lam`` (``exponential_profile``): ``(n, 4, 8, 3)``."""
    lam = np.asarray(lam, dtype=float)
    n, size = n_terms, n_terms + 1
    runs = lam.size
    eps = np.expm1(lam)
    basis = np.zeros((runs, size, n))
    basis[:, np.arange(n), np.arange(n)] = 1.0
    basis[:, np.arange(1, size), np.arange(n)] = eps[:, np.newaxis]
    operator = np.zeros((runs, size, size))
    j = np.arange(1, size)
    operator[:, j - 1, j] += _mu(lam)[:, np.newaxis] * j
    operator[:, j, j] += lam[:, np.newaxis] * j
    ders = [basis]
    for _ in range(3):
        ders.append(operator @ ders[-1])
    n_start = n - 4
    rows = np.concatenate([np.stack([d[:, 0, :] for d in ders[:n_start]], axis=1),
                           np.stack([d.sum(axis=1) for d in ders], axis=1)], axis=1)
    rhs = np.zeros((n, n_start))
    rhs[np.arange(n_start), np.arange(n_start)] = 1.0
    q = np.linalg.solve(rows, np.broadcast_to(rhs, (runs, n, n_start)))
    return np.stack([d @ q for d in ders], axis=1)


class ProfileBatch:
    """
    Exponential profiles of ``n`` runs (7 terms): ``t_f`` ``(n,)`` [s], ``k`` ``(n,)`` [1/s].

    Start ``(depth, velocity, acceleration)`` and target depth per run; ``lam = k t_f`` as
    ``ExponentialProfile`` computes it. ``states(times)`` evaluates ``(3, ..., n)``.
    """

    def __init__(self, t_f_s, k_per_s, start_states, target_depth_m, model):
        self.t_f_s = np.asarray(t_f_s, dtype=float)
        self.k_per_s = np.asarray(k_per_s, dtype=float)
        self.start_states = np.asarray(start_states, dtype=float)
        self.target_depth_m = np.broadcast_to(np.asarray(target_depth_m, dtype=float),
                                              self.t_f_s.shape)
        self.model = model
        self.lam = self.k_per_s * self.t_f_s
        t_f = self.t_f_s
        conditions = np.stack([self.start_states[0] - self.target_depth_m,
                               self.start_states[1] * t_f, self.start_states[2] * t_f ** 2],
                              axis=1)
        unit = unit_derivatives_batch(self.lam)
        self.derivatives = (unit @ conditions[:, np.newaxis, :, np.newaxis])[..., 0]
        self._eps = np.expm1(self.lam)

    def take(self, index):
        """Return the profiles of runs ``index`` (indexes or a slice), without rebuilding them."""
        part = copy.copy(self)
        for name in ('t_f_s', 'k_per_s', 'target_depth_m', 'lam', 'derivatives', '_eps'):
            setattr(part, name, getattr(self, name)[index])
        part.start_states = self.start_states[:, index]
        return part

    @property
    def u_polynomial(self):
        """Return ``u_ref`` as power coefficients in ``w`` ``(n, 8)`` [m/s^3]."""
        t_f = self.t_f_s[:, np.newaxis]
        return (self.derivatives[:, 3] / t_f ** 3
                + self.model.damping_per_s * self.derivatives[:, 2] / t_f ** 2)

    def max_abs_u(self):
        """Return the exact ``max |u_ref|`` per run [m/s^3]."""
        return extreme_batch(self.u_polynomial, absolute=True)

    def min_depth_m(self):
        """Return the exact minimum reference depth per run [m]."""
        return extreme_batch(self.derivatives[:, 0], absolute=False) + self.target_depth_m

    def _w(self, times_s):
        """Return ``w`` ``(len(times), n)`` at ``times_s``, clipped to ``[0, t_f]``."""
        times = np.asarray(times_s, dtype=float)[:, np.newaxis]
        s = np.clip(times / self.t_f_s, 0.0, 1.0)
        safe_eps = np.where(self.lam == 0.0, 1.0, self._eps)
        return np.where(self.lam == 0.0, s, np.expm1(self.lam * s) / safe_eps)

    def states(self, times_s):
        """
        Return depth, velocity, acceleration ``(3, len(times), n)`` at ``times_s`` ``(m,)``.

        Times are clipped to ``[0, t_f]`` of each run (after ``t_f``: the target at rest).
        """
        times = np.asarray(times_s, dtype=float)
        t_f = self.t_f_s[:, np.newaxis]
        coefficients = (self.derivatives[:, 0], self.derivatives[:, 1] / t_f,
                        self.derivatives[:, 2] / t_f ** 2)
        out = np.empty((3, times.size, t_f.size))
        for rows in self._slices(times.size):
            w = self._w(times[rows])
            for row, polynomial in enumerate(coefficients):
                _horner(polynomial, w, out[row, rows])
        out[0] += self.target_depth_m
        return out

    def held_integrand(self, times_s):
        """
        Return ``x3 + a x2`` ``(len(times), n)`` at ``times_s`` [m/s^2].

        Its difference over a period divided by the period is the held command
        (``plan.held_command``), from one polynomial instead of two.
        """
        times = np.asarray(times_s, dtype=float)
        t_f = self.t_f_s[:, np.newaxis]
        coefficients = (self.derivatives[:, 2] / t_f ** 2
                        + self.model.damping_per_s * self.derivatives[:, 1] / t_f)
        out = np.empty((times.size, t_f.size))
        for rows in self._slices(times.size):
            _horner(coefficients, self._w(times[rows]), out[rows])
        return out

    def _slices(self, n_times):
        """
        Return slices of ``n_times`` times, ``CACHED_VALUES`` values or so each.

        Horner's rule passes over its ``(times, n)`` values twice a coefficient: in slices
        small enough to stay in the CPU cache, a block of 512 ticks of 2000 runs costs a
        quarter less (measured).
        """
        step = max(CACHED_VALUES // max(self.t_f_s.size, 1), 1)
        return [slice(first, first + step) for first in range(0, n_times, step)]


def _horner(coefficients, w, out):
    """Write each run's polynomial ``coefficients`` ``(n, m)`` at ``w`` ``(..., n)`` to ``out``."""
    out[...] = coefficients[:, -1]
    for c in coefficients[:, -2::-1].T:
        out *= w
        out += c


def extreme_batch(coefficients, absolute):
    """
    Return per run the exact ``max |p|`` (``absolute``) or ``min p`` of ``p(w)`` on [0, 1].

    Mirrors ``exponential_profile._critical_points``: endpoints, the real parts of the
    derivative's roots inside, and those roots polished by two Newton steps.
    """
    coefficients = np.asarray(coefficients, dtype=float)
    runs, size = coefficients.shape
    derivative = coefficients[:, 1:] * np.arange(1, size)
    scale = np.max(np.abs(derivative), axis=1, keepdims=True)
    derivative = np.where(np.abs(derivative) > 1e-15 * scale, derivative, 0.0)
    lead = derivative[:, -1:]
    lead = np.where(lead == 0.0, 1e-300, lead)
    degree = size - 2
    companion = np.zeros((runs, degree, degree))
    companion[:, np.arange(1, degree), np.arange(degree - 1)] = 1.0
    companion[:, :, -1] = -derivative[:, :-1] / lead
    roots = np.linalg.eigvals(companion).real
    inside = (roots > 0.0) & (roots < 1.0)
    second = derivative[:, 1:] * np.arange(1, degree + 1)
    polished = np.where(inside, roots, 0.5)
    for _ in range(2):
        slope = _polyval_rows(polished, second)
        value = _polyval_rows(polished, derivative)
        step = np.divide(value, slope, out=np.zeros_like(value), where=slope != 0.0)
        polished = np.clip(polished - step, 0.0, 1.0)
    candidates = np.concatenate([np.zeros((runs, 1)), np.ones((runs, 1)),
                                 np.where(inside, roots, 0.0),
                                 np.where(inside, polished, 0.0)], axis=1)
    values = _polyval_rows(candidates, coefficients)
    return np.max(np.abs(values), axis=1) if absolute else np.min(values, axis=1)


def _polyval_rows(points, coefficients):
    """Evaluate each row's polynomial ``coefficients`` ``(n, m)`` at its ``points`` ``(n, p)``."""
    value = np.broadcast_to(coefficients[:, -1:], points.shape).copy()
    for c in coefficients[:, -2::-1].T:
        value *= points
        value += c[:, np.newaxis]
    return value


def plan_with_laws_batch(start_depths_m, laws, model, u_limit=None):
    """
    Plan from rest at ``start_depths_m`` ``(n,)`` to the surface by ``laws``: ``ProfileBatch``.

    ``fitted_laws.plan_with_laws`` per run, vectorized: the law's ``(t_f, k t_f)``, then
    ``t_f`` stretched until the exact ``max |u| <= limit`` exactly as
    ``search.stretch_until_admissible`` does. Raises ``ValueError`` if a run's depth floor
    (the surface) fails: that run needs the search.
    """
    depths = np.asarray(start_depths_m, dtype=float)
    limit = model.u_max if u_limit is None else u_limit
    starts = np.stack([depths, np.zeros_like(depths), np.zeros_like(depths)])
    t_f = np.asarray(laws.t_f(depths), dtype=float)
    lam = np.asarray(laws.k(depths), dtype=float) * t_f

    def build(durations):
        return ProfileBatch(durations, lam / durations, starts, 0.0, model)

    first = build(t_f)
    first_max = first.max_abs_u()
    profile, peak, stretched = first, first_max, np.zeros(depths.size, dtype=bool)
    for _ in range(MAX_STRETCHES):
        over = peak > limit
        if not np.any(over):
            break
        t_f = np.where(over, t_f * (peak / limit) ** 0.5 * (1.0 + 1e-12), t_f)
        stretched |= over
        profile = build(t_f)
        peak = profile.max_abs_u()
    tighten = stretched & (peak > 0.0)
    if np.any(tighten):
        with np.errstate(divide='ignore', invalid='ignore'):
            power = np.log(first_max / peak) / np.log(t_f / first.t_f_s)
            tight_t_f = t_f * (peak / limit) ** (1.0 / power) * (1 + 1e-12)
        tight_t_f = np.where(tighten, tight_t_f, t_f)
        tight = build(tight_t_f)
        keep = tighten & (tight.max_abs_u() <= limit)
        t_f = np.where(keep, tight_t_f, t_f)
        profile = build(t_f)
    if np.any(profile.min_depth_m() < -DEPTH_TOLERANCE_M):
        raise ValueError('a fitted-law profile rises above the surface: plan it by search')
    return profile


class _Shapes:
    """Unit profiles of per-run shapes ``lam`` sampled on a ``w`` grid (a0 = 0 starts)."""

    def __init__(self, lam, runs):
        lam = np.broadcast_to(np.asarray(lam, dtype=float), (runs,))
        unique = np.unique(lam)
        if unique.size == runs:
            unique = lam
        unit = unit_derivatives_batch(unique)
        powers = W_GRID[np.newaxis, :] ** np.arange(PAPER_TERMS + 1)[:, np.newaxis]
        on_grid = np.swapaxes(unit[:, [0, 2, 3]][:, :, :, :2], -1, -2) @ powers
        if unique is not lam:
            on_grid = on_grid[np.searchsorted(unique, lam)]
        self.depth, self.d2, self.d3 = (on_grid[:, r] for r in range(3))  # (n, 2, grid)


def _shortest_t_f(shapes, displacement, velocity, target, limit, floor, damping, guess_s=None):
    """
    Return per run the shortest ``t_f`` with sampled ``|u| <= limit``, and whether it is sure.

    ``u t_f^3 = A + t_f B + t_f^2 C`` on the grid; the secant solves ``log max |u| = log
    limit`` in ``log t_f``, from ``guess_s`` ``(n,)`` if given (a nearby shape's answer).
    A run stops at its own convergence (its answer does not depend on the others').
    Not sure: no convergence, or the depth floor fails there.
    """
    d, v = displacement[:, np.newaxis], velocity[:, np.newaxis]
    if AVAILABLE:
        terms = (displacement, velocity, damping, shapes.d3, shapes.d2)

        def peaks(t):
            return _compiled_peaks(*terms, t)
    else:
        a_term = d * shapes.d3[:, 0]
        b_term = v * shapes.d3[:, 1] + damping * d * shapes.d2[:, 0]
        c_term = damping * v * shapes.d2[:, 1]

        def peaks(t):
            t = t[:, np.newaxis]
            return np.max(np.abs(a_term + t * (b_term + t * c_term)), axis=1)

    def residual(log_t):
        return np.log(peaks(np.exp(log_t)) / limit) - 3.0 * log_t

    if guess_s is None:
        x0 = np.log(peaks(np.zeros(d.shape[0])) / limit) / 3.0
        x1 = x0 + 0.1
    else:
        x0 = np.log(guess_s)
        x1 = x0 + 1e-3
    h0, h1 = residual(x0), residual(x1)
    converged = np.zeros(x0.shape, dtype=bool)
    for _ in range(SECANT_ITERATIONS):
        slope = h1 - h0
        step = np.divide(h1 * (x1 - x0), slope, out=np.zeros_like(h1), where=slope != 0.0)
        step = np.where(converged, 0.0, np.clip(step, -1.0, 1.0))
        x0, h0 = np.where(converged, x0, x1), np.where(converged, h0, h1)
        x1 = x1 - step
        converged |= np.abs(step) < SECANT_TOLERANCE
        if np.all(converged):
            break
        h1 = residual(x1)
    t_f = np.exp(x1)
    depth = (d * shapes.depth[:, 0] + v * t_f[:, np.newaxis] * shapes.depth[:, 1]
             + target[:, np.newaxis])
    floor_ok = np.min(depth, axis=1) >= floor - DEPTH_TOLERANCE_M
    return t_f, converged & floor_ok & np.isfinite(t_f)


@jit
def _compiled_peaks(displacement, velocity, damping, d3, d2, t):
    """
    Return per run ``max |u t_f^3|`` on the grid at ``t_f = t`` (``_shortest_t_f``).

    The numpy expression's operations in its order, run by run: the same values, without
    its four ``(n, grid)`` temporaries a call.
    """
    runs, size = d3.shape[0], d3.shape[2]
    out = np.empty(runs)
    for i in range(runs):
        d, v, time = displacement[i], velocity[i], t[i]
        damped_d, damped_v = damping * d, damping * v
        peak = -np.inf
        for j in range(size):
            a_term = d * d3[i, 0, j]
            b_term = v * d3[i, 1, j] + damped_d * d2[i, 0, j]
            c_term = damped_v * d2[i, 1, j]
            value = abs(a_term + time * (b_term + time * c_term))
            if value > peak or value != value:
                peak = value
        out[i] = peak
    return out


def search_batch(start_states, target_depth_m, model, u_limit, depth_floor_m):
    """
    Return the fastest admissible profiles (``ProfileBatch``) and the runs searched per run.

    ``start_states`` ``(3, n)`` with zero start accelerations; one target, limit and floor
    for all. The second value is the boolean mask of runs planned by
    ``search.search_exponential`` (see the module docstring).
    """
    starts = np.asarray(start_states, dtype=float)
    runs = starts.shape[1]
    if np.any(starts[2] != 0.0):
        raise ValueError('search_batch plans starts at zero acceleration')
    target = np.full(runs, float(target_depth_m))
    displacement, velocity = starts[0] - target, starts[1]
    args = (displacement, velocity, target, u_limit, depth_floor_m, model.damping_per_s)
    grid_t = [_shortest_t_f(_Shapes(lam, runs), *args) for lam in LAMBDA_GRID]
    durations = np.stack([np.where(sure, t, np.inf) for t, sure in grid_t])
    best = np.argmin(durations, axis=0)
    fallback = (best == 0) | (best == LAMBDA_GRID.size - 1) | ~np.isfinite(
        durations[best, np.arange(runs)])
    lo = LAMBDA_GRID[np.clip(best - 1, 0, None)]
    hi = LAMBDA_GRID[np.clip(best + 1, None, LAMBDA_GRID.size - 1)]
    ratio = (np.sqrt(5.0) - 1.0) / 2.0

    guess = durations[best, np.arange(runs)]
    guess = np.where(np.isfinite(guess), guess, 1000.0)

    def objective(lam):
        t, sure = _shortest_t_f(_Shapes(lam, runs), *args, guess)
        return np.where(sure, t, np.inf)

    left, right = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    f_left, f_right = objective(left), objective(right)
    for _ in range(GOLDEN_ITERATIONS):
        go_left = f_left < f_right
        lo, hi = np.where(go_left, lo, left), np.where(go_left, right, hi)
        new = np.where(go_left, hi - ratio * (hi - lo), lo + ratio * (hi - lo))
        f_new = objective(new)
        left, right, f_left, f_right = (np.where(go_left, new, right),
                                        np.where(go_left, left, new),
                                        np.where(go_left, f_new, f_right),
                                        np.where(go_left, f_left, f_new))
    lam = np.where(f_left <= f_right, left, right)
    t_f, sure = _shortest_t_f(_Shapes(lam, runs), *args, guess)
    fallback |= ~sure
    t_f = np.where(fallback, 1.0, t_f)
    profile = ProfileBatch(t_f, lam / t_f, starts, target, model)
    peak = profile.max_abs_u()
    power = np.full(runs, 2.5)
    for _ in range(MAX_STRETCHES):
        over = (peak > u_limit) & ~fallback
        if not np.any(over):
            break
        longer = np.where(over, t_f * (peak / u_limit) ** (1.0 / power) * (1.0 + 1e-12), t_f)
        profile = ProfileBatch(longer, lam / longer, starts, target, model)
        new_peak = profile.max_abs_u()
        with np.errstate(divide='ignore', invalid='ignore'):
            measured = np.log(peak / new_peak) / np.log(longer / t_f)
        power = np.where(over & np.isfinite(measured) & (measured > 0.5), measured, power)
        t_f, peak = longer, new_peak
    fallback |= (peak > u_limit) | (profile.min_depth_m() < depth_floor_m - DEPTH_TOLERANCE_M)
    k = lam / t_f
    for i in np.flatnonzero(fallback):
        reference = search_exponential(ManeuverRequest(
            float(starts[0, i]), float(target[i]), float(starts[1, i]), model=model,
            u_limit=u_limit, depth_floor_m=depth_floor_m)).profile
        t_f[i], k[i] = reference.t_f_s, reference.k_per_s
    if np.any(fallback):
        profile = ProfileBatch(t_f, k, starts, target, model)
    return profile, fallback
