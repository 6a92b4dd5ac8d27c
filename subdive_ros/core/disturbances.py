"""
What real water brings to the plant: gauge noise, buoyancy errors, a model mismatch.

Every effect is off by default (``WaterConditions()`` is the paper's ideal plant):

- depth-gauge noise: white, Gaussian, ``gauge_noise_std_m`` [m] per sample;
- a constant disturbance ``constant_disturbance_mps3`` [m/s^3], added to the command ``u``
  (a buoyancy error: the plant obeys ``h''' + a h'' = u + d``);
- a slowly varying disturbance, also added to ``u``: a first-order Gauss-Markov process
  of stationary standard deviation ``slow_disturbance_std_mps3`` [m/s^3] and correlation
  time ``slow_disturbance_time_constant_s`` [s], discretized exactly at the control
  period (``d[k+1] = rho d[k] + std sqrt(1 - rho^2) w[k]``, ``rho = exp(-T / tau)``) and
  started from its stationary distribution;
- a model mismatch: the plant's ``a`` is ``plant_damping_per_s`` [1/s] instead of the
  planner's (``None``: the same as the planner's).

The true plant is stepped with the exact zero-order hold of its own ``a``, the command and
the disturbance both held over each period. Randomness comes from a seeded
``numpy.random.Generator``. ``WaterPlant`` steps one vehicle (the plant node); the
``*_sequence`` and ``batch_zoh`` helpers serve runs in lockstep (the robustness runs).
"""

from dataclasses import dataclass, replace

import numpy as np

from .model import DepthModel


@dataclass(frozen=True)
class WaterConditions:
    """
    The disturbances of one run (units in the names; module docstring for the meaning).

    All zero or ``None`` by default: an ideal plant.
    """

    gauge_noise_std_m: float = 0.0
    constant_disturbance_mps3: float = 0.0
    slow_disturbance_std_mps3: float = 0.0
    slow_disturbance_time_constant_s: float = 300.0
    plant_damping_per_s: float = None

    def __post_init__(self):
        """Refuse numbers that describe no water."""
        for name in ('gauge_noise_std_m', 'slow_disturbance_std_mps3'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
        if not np.isfinite(self.constant_disturbance_mps3):
            raise ValueError('constant_disturbance_mps3 must be finite, got '
                             f'{self.constant_disturbance_mps3!r}')
        if not (np.isfinite(self.slow_disturbance_time_constant_s)
                and self.slow_disturbance_time_constant_s > 0.0):
            raise ValueError('slow_disturbance_time_constant_s must be finite and > 0, got '
                             f'{self.slow_disturbance_time_constant_s!r}')

    def plant_model(self, model):
        """Return the true plant's ``DepthModel``: ``model`` with this water's ``a``."""
        if self.plant_damping_per_s is None:
            return model
        return replace(model, damping_per_s=self.plant_damping_per_s)


def disturbance_sequence(conditions, n_steps, period_s, rng):
    """
    Return the disturbance held over each of ``n_steps`` periods, ``(n_steps,)`` [m/s^3].

    The constant part plus the Gauss-Markov part (exact discretization at ``period_s``).
    Draws ``n_steps`` normals from ``rng`` only when the slow part is on.
    """
    constant = np.full(n_steps, conditions.constant_disturbance_mps3)
    std = conditions.slow_disturbance_std_mps3
    if std == 0.0 or n_steps == 0:
        return constant
    from scipy.signal import lfilter  # here: scipy.signal costs the plant node 0.6 s to import
    rho = np.exp(-period_s / conditions.slow_disturbance_time_constant_s)
    shocks = rng.standard_normal(n_steps)
    shocks[1:] *= np.sqrt(1.0 - rho ** 2)
    return constant + std * lfilter([1.0], [1.0, -rho], shocks)


def gauge_noise_sequence(conditions, n_samples, rng):
    """Return ``n_samples`` depth-gauge errors [m] (zeros, and no draw, when noise is off)."""
    if conditions.gauge_noise_std_m == 0.0:
        return np.zeros(n_samples)
    return conditions.gauge_noise_std_m * rng.standard_normal(n_samples)


def batch_zoh(models, period_s):
    """
    Return stacked ZOH matrices ``(phi (n, 3, 3), gamma (n, 3))`` of ``models`` at ``period_s``.

    One ``(Phi, Gamma)`` per model (e.g. per run's plant ``a``), for ``step_batch``.
    """
    transitions = np.array([m.zoh_matrices(period_s) for m in models])
    return transitions[:, :, :3], transitions[:, :, 3]


def step_batch(phi, gamma, states, u, disturbance):
    """
    Advance the states ``(3, n)`` of ``n`` plants by one period; return ``(3, n)``.

    ``x[k+1] = Phi x[k] + Gamma (u[k] + d[k])``, exact for ``u`` ``(n,)`` [m/s^3] and the
    disturbance ``(n,)`` [m/s^3] held over the period; ``phi``/``gamma`` from ``batch_zoh``.
    """
    return np.einsum('nij,jn->in', phi, states) + gamma.T * (u + disturbance)


class WaterPlant:
    """
    One true plant in ``WaterConditions``: exact ZOH steps, noisy depth readings.

    ``model`` is the planner's; the plant uses ``conditions.plant_model(model)``. The
    Gauss-Markov part of the disturbance starts from its stationary distribution and is
    advanced once per ``step``. ``rng`` is a ``numpy.random.Generator`` (or a seed).
    """

    def __init__(self, conditions, model=DepthModel(), period_s=0.1,
                 initial_state=(0.0, 0.0, 0.0), rng=None):
        self.conditions = conditions
        self.model = conditions.plant_model(model)
        self.period_s = float(period_s)
        transition = self.model.zoh_matrices(self.period_s)
        self._phi, self._gamma = transition[:, :3], transition[:, 3]
        self.state = np.array(initial_state, dtype=float)
        self.time_s = 0.0
        self._rng = np.random.default_rng(rng)
        self._rho = np.exp(-self.period_s / conditions.slow_disturbance_time_constant_s)
        self._slow = conditions.slow_disturbance_std_mps3 * self._rng.standard_normal()

    @property
    def disturbance_mps3(self):
        """Return the disturbance held over the coming period [m/s^3]."""
        return self.conditions.constant_disturbance_mps3 + self._slow

    def step(self, u):
        """Hold command ``u`` [m/s^3] over one period; return the new true state ``(3,)``."""
        self.state = self._phi @ self.state + self._gamma * (float(u) + self.disturbance_mps3)
        self.time_s += self.period_s
        std = self.conditions.slow_disturbance_std_mps3
        shock = self._rng.standard_normal() if std > 0.0 else 0.0
        self._slow = self._rho * self._slow + std * np.sqrt(1.0 - self._rho ** 2) * shock
        return self.state.copy()

    def measure_depth_m(self):
        """Return one depth-gauge reading [m]: the true depth plus the gauge noise."""
        noise = self.conditions.gauge_noise_std_m
        return float(self.state[0] + (noise * self._rng.standard_normal() if noise else 0.0))
