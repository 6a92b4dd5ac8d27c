"""
The paper's comparison (section 4, Fig. 4): linear state feedback ``u = -K (x - x_target)``.

Gains (the paper prints none): pole placement with a triple real pole at ``-omega``
[1/s], ``K = (omega^3, 3 omega^2, 3 omega - a)``. Critically damped: from rest the depth
error is ``e0 (1 + tau + tau^2 / 2) exp(-tau)``, ``tau = omega t``, monotone, so a
maneuver to the surface never broaches. Unsaturated, from rest, the command is
``u(t) = e0 omega^2 exp(-tau) (omega (-1 + 2 tau - tau^2 / 2) + a (tau^2 / 2 - tau))``,
largest at ``t = 0``: ``omega^3 e0`` (``unsaturated_peak`` finds it numerically). The
default ``omega`` (``default_omega_per_s``), ``(u_max / e0)^(1/3)``, is the fastest whose
unsaturated maneuver from ``e0`` = 100 m keeps ``|u| <= u_max``; ``saturate=True`` clips
the command to ``+-u_max``. "Reached" is ``simulation.reach_time_s`` (0.1 m by default).
"""

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from .simulation import DEFAULT_TOLERANCE_M, simulate_linear_baseline
from ..core.model import DepthModel

PAPER_SURFACING_TIMES_S = (1359.0, 1652.0)
"""The paper's linear-controller times from 100 m: abstract, and section 4 ("around")."""
PEAK_SEARCH_TAU = 40.0
"""Span of ``tau = omega t`` over which ``unsaturated_peak`` looks for the extreme."""


def triple_pole_gains(omega_per_s, damping_per_s):
    """Return ``K = (omega^3, 3 omega^2, 3 omega - a)`` ``(3,)``: all poles at ``-omega``."""
    return np.array([omega_per_s ** 3, 3.0 * omega_per_s ** 2, 3.0 * omega_per_s - damping_per_s])


def default_omega_per_s(model=DepthModel(), depth_error_m=100.0):
    """Return the fastest triple pole [1/s] keeping ``|u| <= u_max`` unsaturated from rest."""
    return float(np.cbrt(model.u_max / abs(depth_error_m)))


def unsaturated_u(model, omega_per_s, depth_error_m, times_s):
    """Return the unsaturated command [m/s^3] from rest at ``depth_error_m`` (closed form)."""
    tau = omega_per_s * np.asarray(times_s, dtype=float)
    shape = (omega_per_s * (-1.0 + 2.0 * tau - 0.5 * tau ** 2)
             + model.damping_per_s * (0.5 * tau ** 2 - tau))
    return depth_error_m * omega_per_s ** 2 * np.exp(-tau) * shape


def unsaturated_peak(model, omega_per_s, depth_error_m=100.0):
    """
    Return ``(time_s, max |u|)`` of the unsaturated command from rest, found numerically.

    A dense scan of ``tau`` in ``[0, PEAK_SEARCH_TAU]`` refined by a bounded minimization
    around the best sample (the extreme may sit on the boundary ``t = 0``).
    """
    times = np.linspace(0.0, PEAK_SEARCH_TAU / omega_per_s, 4001)
    magnitude = np.abs(unsaturated_u(model, omega_per_s, depth_error_m, times))
    best = int(np.argmax(magnitude))
    lo, hi = times[max(best - 1, 0)], times[min(best + 1, times.size - 1)]
    refined = minimize_scalar(
        lambda t: -abs(unsaturated_u(model, omega_per_s, depth_error_m, t)),
        bounds=(lo, hi), method='bounded', options={'xatol': 1e-9 * hi})
    if -refined.fun > magnitude[best]:
        return float(refined.x), float(-refined.fun)
    return float(times[best]), float(magnitude[best])


def analytic_reach_time_s(omega_per_s, depth_error_m=100.0, tolerance_m=DEFAULT_TOLERANCE_M):
    """Return when the unsaturated continuous ``|e(t)|`` falls to ``tolerance_m`` for good [s]."""
    ratio = tolerance_m / abs(depth_error_m)
    if ratio >= 1.0:
        return 0.0
    tau = brentq(lambda x: (1.0 + x + 0.5 * x ** 2) * np.exp(-x) - ratio, 0.0, 200.0,
                 xtol=1e-12)
    return tau / omega_per_s


@dataclass(frozen=True)
class LinearBaseline:
    """
    Triple-pole state feedback on ``model``, optionally saturated at ``model.u_max``.

    ``omega_per_s`` [1/s] places all three closed-loop poles at ``-omega``.
    """

    omega_per_s: float
    model: DepthModel = DepthModel()
    saturate: bool = True

    def __post_init__(self):
        """Refuse a pole that is not a finite, stable one."""
        if not (np.isfinite(self.omega_per_s) and self.omega_per_s > 0.0):
            raise ValueError(f'omega must be finite and > 0 1/s, got {self.omega_per_s!r}')

    @property
    def gains(self):
        """Return ``K`` ``(3,)``: [m/s^3 per m, per m/s, per m/s^2]."""
        return triple_pole_gains(self.omega_per_s, self.model.damping_per_s)

    @property
    def closed_loop_matrix(self):
        """Return ``A - B K`` (unsaturated closed loop)."""
        return self.model.a_matrix - np.outer(self.model.b_vector, self.gains)

    def command(self, states, target_depth_m=0.0):
        """Return ``u`` [m/s^3] for states ``(3,)`` or ``(3, n)`` (clipped when saturated)."""
        states = np.asarray(states, dtype=float)
        target = np.array([target_depth_m, 0.0, 0.0]).reshape((3,) + (1,) * (states.ndim - 1))
        u = -np.tensordot(self.gains, states - target, axes=1)
        if self.saturate:
            return np.clip(u, -self.model.u_max, self.model.u_max)
        return u


def reach_time_from_depth_s(baseline, start_depth_m=100.0, tolerance_m=DEFAULT_TOLERANCE_M,
                            control_period_s=None, duration_s=None):
    """
    Simulate ``baseline`` from rest at ``start_depth_m`` to the surface; return the reach time [s].

    ``duration_s`` defaults to three times the unsaturated analytic time (NaN if the depth
    is still outside ``tolerance_m`` at the end).
    """
    if duration_s is None:
        duration_s = 3.0 * analytic_reach_time_s(baseline.omega_per_s, start_depth_m,
                                                 tolerance_m)
    result = simulate_linear_baseline(baseline, start_depth_m, duration_s=duration_s,
                                      control_period_s=control_period_s,
                                      tolerance_m=tolerance_m)
    return result.surfacing_time_s
