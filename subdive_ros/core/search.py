"""
Direct search for the fastest admissible profile of the exponential family.

For a start state and target, find the smallest ``t_f`` (and its ``k``) such that
``|u_ref| <= u_limit`` on all of ``[0, t_f]`` and, when asked, the reference depth never
rises above a floor (the surface). Instead of the paper's two nested loops over ``t_f``
and ``k``: ``lambda = k t_f`` fixes the shape, so ``u_ref`` for any ``t_f`` is a small
matrix product of unit profiles on a fixed grid; for each ``lambda`` the smallest
feasible ``t_f`` is bracketed and found by Brent's method, and ``lambda`` by a coarse scan
and a bounded Brent minimization. The winner is checked exactly (polynomial extremes)
and lengthened if the grid missed a sliver of violation: the guarantee rests on that
check, not on the grid.

``scipy.optimize`` is imported inside the functions that search, so that nodes that
never search (controller, plant) do not pay for it at start-up.
"""

from dataclasses import dataclass

import numpy as np

from .exponential_profile import (CONTINUOUS_START_TERMS, ExponentialProfile, PAPER_TERMS,
                                  unit_derivatives)
from .model import DepthModel

LAMBDA_RANGE = (-6.0, 6.0)
"""Shapes ``k t_f`` the search visits; beyond these the optimum never lies (t_f > 5x)."""
T_F_RANGE_S = (1.0, 1.0e5)
DEPTH_TOLERANCE_M = 1e-9
"""Round-off allowed below the depth floor (the profile ends exactly on it)."""
_INFEASIBLE_T_F_S = 1e12
"""Stands for 'no admissible t_f' in the minimization over shapes (inf upsets Brent)."""
_W_GRID = np.linspace(0.0, 1.0, 257)
_W_POWERS = _W_GRID[:, np.newaxis] ** np.arange(CONTINUOUS_START_TERMS + 1)
_T_SCAN = np.geomspace(*T_F_RANGE_S, 41)


class NoAdmissibleProfile(ValueError):
    """No profile of the family meets the limits from this start (for any searched t_f)."""


@dataclass(frozen=True)
class SearchResult:
    """The best profile found and what it cost to find it."""

    profile: ExponentialProfile
    evaluations: int

    @property
    def t_f_s(self):
        """Return the maneuver duration [s]."""
        return self.profile.t_f_s

    @property
    def k_per_s(self):
        """Return the shape constant k [1/s]."""
        return self.profile.k_per_s


@dataclass(frozen=True)
class ManeuverRequest:
    """
    Where a maneuver starts and ends, and the limits it must respect.

    Depths in metres (positive down), velocity m/s, acceleration m/s^2, commands m/s^3.
    ``start_u`` prescribes ``u_ref(0)`` (continuity on a replan) or is ``None``.
    ``depth_floor_m`` is the shallowest depth the reference may reach (0: never above the
    surface); ``None`` disables that constraint. ``u_limit`` defaults to ``model.u_max``.
    """

    start_depth_m: float
    target_depth_m: float = 0.0
    start_velocity_mps: float = 0.0
    start_acceleration_mps2: float = 0.0
    start_u: float = None
    model: DepthModel = DepthModel()
    u_limit: float = None
    depth_floor_m: float = 0.0

    def __post_init__(self):
        """Validate at the boundary, once, with a clear message."""
        numbers = {'start depth': self.start_depth_m, 'target depth': self.target_depth_m,
                   'start velocity': self.start_velocity_mps,
                   'start acceleration': self.start_acceleration_mps2}
        if self.start_u is not None:
            numbers['start u'] = self.start_u
        for name, value in numbers.items():
            if not np.isfinite(value):
                raise ValueError(f'{name} must be a finite number, got {value!r}')
        if self.u_limit is not None and not (0.0 < self.u_limit <= self.model.u_max):
            raise ValueError(f'u_limit must be in (0, u_max={self.model.u_max}], '
                             f'got {self.u_limit!r}')
        if self.start_u is not None and abs(self.start_u) > self.limit:
            raise ValueError(f'start u {self.start_u!r} is beyond the limit {self.limit!r}')

    @property
    def limit(self):
        """Return the bound on ``|u_ref|`` the plan must respect [m/s^3]."""
        return self.model.u_max if self.u_limit is None else self.u_limit

    @property
    def n_terms(self):
        """Return the number of exponential terms: 7, or 8 with a prescribed start command."""
        return PAPER_TERMS if self.start_u is None else CONTINUOUS_START_TERMS

    def profile(self, t_f_s, k_per_s):
        """Build the profile of this request for one ``(t_f, k)``."""
        return ExponentialProfile(t_f_s, k_per_s, self.start_depth_m, self.start_velocity_mps,
                                  self.start_acceleration_mps2, self.target_depth_m,
                                  self.start_u, self.model)

    def admissible(self, profile):
        """Check a profile exactly against the limit and the depth floor."""
        if profile.max_abs_u > self.limit:
            return False
        return self.depth_floor_m is None or (profile.min_depth_m
                                              >= self.depth_floor_m - DEPTH_TOLERANCE_M)


class _Shape:
    """All profiles of one ``lambda`` for a request, sampled on the ``w`` grid."""

    def __init__(self, request, lam):
        unit = unit_derivatives(lam, request.n_terms)
        vandermonde = _W_POWERS[:, :unit.shape[1]]
        on_grid = np.array([(vandermonde @ unit[r]).T for r in (0, 2, 3)])
        self.depth, self.d2, self.d3 = on_grid  # each (n_start, n_grid)
        self.request = request
        rate = [request.start_velocity_mps, request.start_acceleration_mps2]
        if request.start_u is not None:
            model = request.model
            rate.append(request.start_u - model.damping_per_s * request.start_acceleration_mps2)
        self.rates = np.array(rate)
        self.displacement = request.start_depth_m - request.target_depth_m
        self.damping = request.model.damping_per_s

    def _conditions(self, t_f):
        """Return condition vectors ``(n_start, n_t)`` for durations ``t_f`` ``(n_t,)``."""
        powers = t_f[np.newaxis, :] ** np.arange(1, len(self.rates) + 1)[:, np.newaxis]
        first = np.full((1, t_f.size), self.request.start_depth_m - self.request.target_depth_m)
        return np.vstack([first, self.rates[:, np.newaxis] * powers])

    def excess(self, t_f):
        """
        Sample the violations over durations ``t_f`` ``(n_t,)``: ``(u_excess, depth_excess)``.

        ``u_excess = max |u| / limit - 1``; ``depth_excess`` is how far the reference dips
        below the depth floor, scaled to the displacement (``-inf`` without a floor).
        A duration is admissible where both are <= 0.
        """
        t_f = np.atleast_1d(np.asarray(t_f, dtype=float))
        conditions = self._conditions(t_f).T
        a = self.request.model.damping_per_s
        u = conditions @ self.d3 + (a * t_f)[:, np.newaxis] * (conditions @ self.d2)
        u_excess = np.max(np.abs(u), axis=1) / (self.request.limit * t_f ** 3) - 1.0
        floor = self.request.depth_floor_m
        if floor is None:
            return u_excess, np.full_like(u_excess, -np.inf)
        depth = conditions @ self.depth + self.request.target_depth_m
        scale = max(abs(self.request.start_depth_m - self.request.target_depth_m), 1.0)
        return u_excess, (floor - DEPTH_TOLERANCE_M - np.min(depth, axis=1)) / scale

    def _u_excess_at(self, t_f):
        """Return ``u_excess`` of ``excess`` for one duration, without the array overhead."""
        conditions = self.rates * t_f ** np.arange(1, len(self.rates) + 1)
        conditions = np.concatenate(((self.displacement,), conditions))
        u = conditions @ self.d3 + (self.damping * t_f) * (conditions @ self.d2)
        return np.max(np.abs(u)) / (self.request.limit * t_f ** 3) - 1.0

    def shortest_t_f(self):
        """
        Return the smallest sampled-admissible ``t_f`` [s], or ``inf`` if none in range.

        The first admissible duration of a geometric scan brackets the answer. Inside the
        bracket the limit on ``u`` is usually what binds: Brent's method finds where it
        starts to hold. Where the depth floor binds instead (its violation is flat, useless
        to interpolate), bisection on both constraints finishes the job.
        """
        u_excess, depth_excess = self.excess(_T_SCAN)
        feasible = np.flatnonzero((u_excess <= 0.0) & (depth_excess <= 0.0))
        if feasible.size == 0:
            return np.inf
        first = feasible[0]
        if first == 0:
            return _T_SCAN[0]
        lo, hi = _T_SCAN[first - 1], _T_SCAN[first]
        # The scan and the pointwise check may disagree in the last bits at the bracket's
        # ends: Brent's method needs the sign change, the bisection below does not.
        if u_excess[first - 1] > 0.0 and self._u_excess_at(lo) > 0.0 >= self._u_excess_at(hi):
            from scipy.optimize import brentq
            t_u = brentq(self._u_excess_at, lo, hi, rtol=1e-10)
            if self.excess(t_u)[1][0] <= 0.0:
                return t_u
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            u_mid, depth_mid = self.excess(mid)
            if u_mid[0] <= 0.0 and depth_mid[0] <= 0.0:
                hi = mid
            else:
                lo = mid
        return hi


def search_exponential(request, lambda_range=LAMBDA_RANGE, n_lambda=17):
    """
    Find the fastest admissible exponential profile for ``request`` (a ``ManeuverRequest``).

    Returns a ``SearchResult``; raises ``NoAdmissibleProfile`` when no ``(t_f, k)`` in the
    searched ranges gives an admissible profile.
    """
    evaluations = 0

    def t_f_of(lam):
        nonlocal evaluations
        evaluations += 1
        return min(_Shape(request, lam).shortest_t_f(), _INFEASIBLE_T_F_S)

    grid = np.linspace(*lambda_range, n_lambda)
    times = np.array([t_f_of(lam) for lam in grid])
    best = int(np.argmin(times))
    if times[best] >= _INFEASIBLE_T_F_S:
        raise NoAdmissibleProfile('no profile of the exponential family keeps |u| within '
                                  f'{request.limit:g} (and depth >= the floor) from this start')
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, n_lambda - 1)]
    from scipy.optimize import minimize_scalar
    refined = minimize_scalar(t_f_of, bounds=(lo, hi), method='bounded',
                              options={'xatol': 1e-5})
    if refined.fun < times[best]:
        lam, t_f = refined.x, refined.fun
    else:
        lam, t_f = grid[best], times[best]
    profile = stretch_until_admissible(request, lam, t_f)
    return SearchResult(profile, evaluations)


def stretch_until_admissible(request, lam, t_f_s, max_stretches=20):
    """
    Return the profile of shape ``lam`` at ``t_f_s``, lengthened until ``|u|`` is admissible.

    ``|u_ref|`` falls like ``1/t_f^p`` with ``p`` between 2 and 3 at a fixed shape, so
    scaling ``t_f`` by the square root of the excess ratio is enough in one step, or two;
    the overshoot is then taken back with the local ``p`` measured from those steps.
    Raises ``NoAdmissibleProfile`` if the profile still fails the exact check for another
    reason (the depth floor), which lengthening does not mend.
    """
    profile = request.profile(t_f_s, lam / t_f_s)
    first = profile
    for _ in range(max_stretches):
        if profile.max_abs_u <= request.limit:
            break
        t_f_s *= (profile.max_abs_u / request.limit) ** 0.5 * (1.0 + 1e-12)
        profile = request.profile(t_f_s, lam / t_f_s)
    if profile is not first and profile.max_abs_u > 0.0:
        power = np.log(first.max_abs_u / profile.max_abs_u) / np.log(t_f_s / first.t_f_s)
        tight_t_f = t_f_s * (profile.max_abs_u / request.limit) ** (1.0 / power) * (1 + 1e-12)
        tight = request.profile(tight_t_f, lam / tight_t_f)
        if tight.max_abs_u <= request.limit:
            profile = tight
    if not request.admissible(profile):
        raise NoAdmissibleProfile('no admissible profile of this shape: the reference would '
                                  'rise above the depth floor')
    return profile


def paper_grid_search(start_depth_m, model=DepthModel(), t_f_step_s=1.0, k_step_per_s=1e-5,
                      k_range_per_s=(1e-4, 2e-3), t_f_start_s=100.0, sample_period_s=1.0):
    """
    Run the paper's direct search, faithfully: two nested loops over ``t_f`` and ``k``.

    For increasing ``t_f`` (step ``t_f_step_s``) and every ``k`` of the grid, solve the
    7x7 system in ``t`` and sample ``u_ref`` every ``sample_period_s``; the first ``t_f``
    with an admissible ``k`` wins. Kept as the yardstick for ``search_exponential`` (see
    ``bench/``): it is slow, and its answer is only as fine as its grids. Its ``k`` grid
    starts at 1e-4 1/s: below ``k t_f ~ 0.05`` the system in ``t`` is so badly conditioned
    that its solution is noise, and noise can pass the sampled check.
    """
    ks = np.arange(k_range_per_s[0], k_range_per_s[1] + k_step_per_s / 2, k_step_per_s)
    powers = np.arange(1, PAPER_TERMS + 1)
    t_f = t_f_start_s
    while t_f < T_F_RANGE_S[1]:
        times = np.arange(0.0, t_f + sample_period_s / 2, sample_period_s)
        for k in ks:
            exponent = np.outer(powers * k, [0.0, t_f])
            rows = np.vstack([np.exp(exponent[:, 0]), powers * k, (powers * k) ** 2,
                              np.exp(exponent[:, 1]), powers * k * np.exp(exponent[:, 1]),
                              (powers * k) ** 2 * np.exp(exponent[:, 1]),
                              (powers * k) ** 3 * np.exp(exponent[:, 1])])
            rhs = np.array([start_depth_m, 0, 0, 0, 0, 0, 0], dtype=float)
            coefficients = np.linalg.solve(rows, rhs)
            rates = powers * k
            u = (np.exp(np.outer(times, rates)) * (rates ** 3 + model.damping_per_s * rates ** 2)
                 ) @ coefficients
            if np.max(np.abs(u)) <= model.u_max:
                return t_f, k
        t_f += t_f_step_s
    raise NoAdmissibleProfile('grid search found no admissible (t_f, k)')
