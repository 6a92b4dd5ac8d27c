"""
What real water brings to the plant: gauge noise, buoyancy errors, a model mismatch.

Every effect is off by default (``WaterConditions()`` is the paper's ideal plant):
white Gaussian depth-gauge noise (``gauge_noise_std_m``); a constant disturbance added to
the command (``constant_disturbance_mps3``: a buoyancy error, ``h''' + a h'' = u + d``); a
slowly varying one, a first-order Gauss-Markov process (``slow_disturbance_std_mps3``,
``slow_disturbance_time_constant_s``) discretized exactly at the control period and
started from its stationary distribution; and a plant damping ``plant_damping_per_s``
other than the planner's.

The true plant is stepped with the exact zero-order hold of its own ``a``, command and
disturbance held over each period, from a seeded ``numpy.random.Generator``.
``WaterPlant`` steps one vehicle; ``studies.batch_engine`` reads the same generator in
the same order for many runs at once.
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
        return self._hold(u, self.period_s, self._phi, self._gamma, self._rho)

    def hold(self, u, duration_s):
        """
        Hold command ``u`` [m/s^3] over ``duration_s`` [s] of any length, exactly.

        For a plant on the wall clock, whose intervals between events (timer ticks, commands
        arriving) are not whole periods: the ZOH transition of that duration, and the
        Gauss-Markov disturbance advanced by its exact decay over it. Returns the new true
        state ``(3,)``.
        """
        transition = self.model.zoh_matrices(duration_s)
        rho = np.exp(-duration_s / self.conditions.slow_disturbance_time_constant_s)
        return self._hold(u, duration_s, transition[:, :3], transition[:, 3], rho)

    def change_command_since(self, du, duration_s):
        """
        Make a change of command ``du`` [m/s^3] count from ``duration_s`` [s] ago, exactly.

        The plant is linear: having held ``u + du`` instead of ``u`` over the last
        ``duration_s`` adds the ZOH response of ``du`` over that time. For a plant on the
        wall clock that learns of a command when it arrives but applies it from when it was
        sent. Returns the new true state ``(3,)``.
        """
        self.state = self.state + self.model.zoh_matrices(duration_s)[:, 3] * float(du)
        return self.state.copy()

    def _hold(self, u, duration_s, phi, gamma, rho):
        """Advance the state and the slow disturbance over ``duration_s`` with ``u`` held."""
        self.state = phi @ self.state + gamma * (float(u) + self.disturbance_mps3)
        self.time_s += duration_s
        std = self.conditions.slow_disturbance_std_mps3
        shock = self._rng.standard_normal() if std > 0.0 else 0.0
        self._slow = rho * self._slow + std * np.sqrt(1.0 - rho ** 2) * shock
        return self.state.copy()

    def measure_depth_m(self):
        """Return one depth-gauge reading [m]: the true depth plus the gauge noise."""
        noise = self.conditions.gauge_noise_std_m
        return float(self.state[0] + (noise * self._rng.standard_normal() if noise else 0.0))
