"""
The batch engine: many robustness runs at once, as arrays of shape ``(..., n_runs)``.

It flies exactly what the per-run reference (``loop_engine``: ``WaterPlant`` and
``TrackingController``, the node's own classes, one run after another) flies, from the
same draws and plans, and gives the same outcomes to round-off (``test_batch_engine``):

- the plant: each run's exact ZOH transition ``(3, 3, n)`` (its own ``a``), the command
  and the disturbance held over each period;
- the water: each run's own generator (``robustness.water_rng``) read in the order
  ``WaterPlant`` reads it (the slow disturbance's start, then per tick the gauge noise and
  the slow part's shock), in blocks of ``BLOCK_STEPS`` ticks;
- the closed loop: one Kalman filter per run, states ``(4, n)``; the covariance and so the
  gain do not depend on the data and are shared. A run whose reading the gate refuses (an
  8-sigma innovation: never seen) would need a covariance of its own: it is reported in
  ``gated`` and the caller flies it again with the reference;
- the command: ``tracking_controller.feedback_law`` with ``feedback_weight``, the very
  functions the controller and the node call.

The references and feedforward commands of a block are evaluated for all its ticks at
once; only the filter, the feedback and the plant step tick by tick. Memory is
``O(BLOCK_STEPS x n_runs)``, whatever the maneuver's length.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.signal import lfilter

from ..control.state_estimator import discretize, N_STATES
from ..control.tracking_controller import feedback_law, feedback_weight

BLOCK_STEPS = 256
"""Ticks evaluated together (references, noise, statistics) [ticks]."""


@dataclass(frozen=True, eq=False)
class ModeRuns:
    """
    One mode over the runs of a chunk, per-run arrays ``(n,)`` (``final_states`` ``(3, n)``).

    The ``robustness.ModeOutcome`` fields, before the targets are subtracted; ``histories``
    ``(depth_m, u)`` ``(n_history, n)`` or ``None``.
    """

    final_states: np.ndarray
    min_depths_m: np.ndarray
    max_abs_u: np.ndarray
    saturated_samples: np.ndarray
    histories: tuple = None


def batch_transitions(damping_per_s, period_s):
    """Return per-run ZOH ``Phi`` ``(3, 3, n)`` and ``Gamma`` ``(3, n)`` for plant ``a`` ``(n,)``."""
    augmented = np.zeros((damping_per_s.size, 5, 5))
    augmented[:, 0, 1] = augmented[:, 1, 2] = augmented[:, 2, 3] = augmented[:, 3, 4] = 1.0
    augmented[:, 2, 2] = -damping_per_s
    transition = expm(augmented * period_s)[:, :3, :4]
    return np.moveaxis(transition[:, :, :3], 0, -1), transition[:, :, 3].T


def filter_gains(model, period_s, noise, n_steps):
    """
    Return the update gains ``(n_steps, 4)`` and innovation variances ``(n_steps,)`` [m^2].

    The filter's recursion from its start (``DepthKalmanFilter``), every reading accepted:
    it does not depend on the data, so all runs share it.
    """
    transition, _, process = discretize(model, noise, period_s)
    variance_r = noise.gauge_noise_std_m ** 2
    covariance = np.diag(np.square(noise.initial_std))
    gains, variances = np.empty((n_steps, N_STATES)), np.empty(n_steps)
    joseph_base, unit = np.eye(N_STATES), np.eye(N_STATES)[0]
    for k in range(n_steps):
        variances[k] = covariance[0, 0] + variance_r
        gain = covariance[:, 0] / variances[k]
        gains[k] = gain
        joseph = joseph_base - np.outer(gain, unit)
        covariance = joseph @ covariance @ joseph.T + np.outer(gain, gain) * variance_r
        covariance = transition @ covariance @ transition.T + process
    return gains, variances


class _Water:
    """The gauge noise and disturbance of each run, drawn block by block from its generator."""

    def __init__(self, rngs, conditions, period_s):
        self.rngs = rngs
        self.noise_std = conditions.gauge_noise_std_m
        self.slow_std = conditions.slow_disturbance_std_mps3
        self.rho = np.exp(-period_s / conditions.slow_disturbance_time_constant_s)
        self.columns = int(self.noise_std > 0.0) + int(self.slow_std > 0.0)
        self.slow = self.slow_std * np.array([rng.standard_normal() for rng in rngs])

    def block(self, n_steps):
        """Return gauge errors [m] and slow disturbances [m/s^3], each ``(n_steps, n)``."""
        runs = len(self.rngs)
        draws = np.zeros((n_steps, runs, 2))
        if self.columns:
            raw = np.stack([rng.standard_normal((n_steps, self.columns)) for rng in self.rngs],
                           axis=1)
            if self.noise_std > 0.0:
                draws[:, :, 0] = raw[:, :, 0]
            if self.slow_std > 0.0:
                draws[:, :, 1] = raw[:, :, -1]
        noise = self.noise_std * draws[:, :, 0]
        shocks = self.slow_std * np.sqrt(1.0 - self.rho ** 2) * draws[:, :, 1]
        slow = np.empty((n_steps, runs))
        slow[0] = self.slow
        if n_steps > 1:
            slow[1:] = lfilter([1.0], [1.0, -self.rho], shocks[:-1], axis=0,
                               zi=(self.rho * self.slow)[np.newaxis])[0]
        self.slow = self.rho * slow[-1] + shocks[-1]
        return noise, slow


def fly_chunk(plans, start_states, plant_damping_per_s, constant_disturbance_mps3, rngs,
              conditions, model, period_s, final_index, gain, noise, ramp_s,
              history_stride=0):
    """
    Fly open and closed loop for one chunk; return ``(open ModeRuns, closed ModeRuns, gated)``.

    ``plans`` ``(open, closed)`` ``batch_planning.ProfileBatch``; ``start_states`` ``(3, n)``;
    ``final_index`` ``(2, n)`` the tick of ``t_final`` per mode; ``gain`` the LQR ``K``;
    ``noise`` the ``FilterNoise``; ``ramp_s`` the feedback ramp (``feedback_weight``);
    ``history_stride`` > 0 keeps depth and command every that many ticks.
    """
    runs = start_states.shape[1]
    phi, gamma = batch_transitions(plant_damping_per_s, period_s)
    n_steps = int(final_index.max())
    gains, variances = filter_gains(model, period_s, noise, n_steps)
    transition, input_vector, _ = discretize(model, noise, period_s)
    gate = None if noise.gate_sigmas is None else noise.gate_sigmas * np.sqrt(variances)
    water = _Water(rngs, conditions, period_s)
    states = [start_states.copy(), start_states.copy()]
    estimate = np.vstack([start_states, np.zeros(runs)])
    stats = [_Statistics(start_states[0], final_index[i], model.u_max, n_steps,
                         history_stride) for i in range(2)]
    gated = np.zeros(runs, dtype=bool)
    damping = model.damping_per_s
    for first in range(0, n_steps, BLOCK_STEPS):
        count = min(BLOCK_STEPS, n_steps - first)
        times = period_s * np.arange(first, first + count + 1)
        references = [plan.states(times) for plan in plans]
        u_ff = [(np.diff(r[2], axis=0) + damping * np.diff(r[1], axis=0)) / period_s
                for r in references]
        gauge, slow = water.block(count)
        disturbance = constant_disturbance_mps3 + slow
        commands = np.empty((2, count, runs))
        depths = np.empty((2, count, runs))
        for j in range(count):
            k = first + j
            for mode in (0, 1):
                stats[mode].keep(k, states[mode][0], None)
            innovation = states[1][0] + gauge[j] - estimate[0]
            if gate is not None:
                gated |= np.abs(innovation) > gate[k]
            estimate += np.multiply.outer(gains[k], innovation)
            u_closed = feedback_law(u_ff[1][j], references[1][:, j], estimate[:3], estimate[3],
                                    gain, model.u_max, feedback_weight(k * period_s, ramp_s))
            u_open = np.clip(u_ff[0][j], -model.u_max, model.u_max)
            for mode, u in ((0, u_open), (1, u_closed)):
                x = states[mode]
                states[mode] = (phi * x[np.newaxis]).sum(axis=1) + gamma * (u + disturbance[j])
                commands[mode, j] = u
                depths[mode, j] = states[mode][0]
                stats[mode].keep(k, None, u)
                stats[mode].final(k + 1, states[mode])
            estimate = transition @ estimate + np.multiply.outer(input_vector, u_closed)
        for mode in (0, 1):
            stats[mode].block(first, commands[mode], depths[mode])
    return stats[0].result(), stats[1].result(), gated


class _Statistics:
    """Per-run statistics of one mode over ``[0, t_final]``, accumulated block by block."""

    def __init__(self, start_depths, final_index, u_max, n_steps, stride):
        runs = start_depths.size
        self.final_index = final_index
        self.u_max = u_max
        self.final_states = np.full((3, runs), np.nan)
        self.min_depth = start_depths.copy()
        self.max_abs_u = np.zeros(runs)
        self.saturated = np.zeros(runs)
        self.stride = stride
        n_history = n_steps // stride + 1 if stride else 0
        self.history = (np.full((n_history, runs), np.nan), np.full((n_history, runs), np.nan))
        self._finals = {}
        for index in np.unique(final_index):
            self._finals[int(index)] = np.flatnonzero(final_index == index)

    def final(self, k, state):
        """Record the state at tick ``k`` for the runs whose ``t_final`` it is."""
        done = self._finals.get(k)
        if done is not None:
            self.final_states[:, done] = state[:, done]

    def keep(self, k, depth, u):
        """Keep the depth (before the step) or the command of tick ``k`` in the history."""
        if not self.stride or k % self.stride:
            return
        row = k // self.stride
        if depth is not None:
            self.history[0][row] = np.where(k <= self.final_index, depth, np.nan)
        if u is not None:
            self.history[1][row] = np.where(k < self.final_index, u, np.nan)

    def block(self, first, commands, depths):
        """Account for ticks ``first..`` of a block: commands and the depths after them."""
        ticks = first + np.arange(commands.shape[0])[:, np.newaxis]
        active = ticks < self.final_index
        magnitude = np.where(active, np.abs(commands), 0.0)
        self.max_abs_u = np.maximum(self.max_abs_u, magnitude.max(axis=0))
        self.saturated += np.count_nonzero(active & (magnitude >= self.u_max), axis=0)
        self.min_depth = np.minimum(self.min_depth,
                                    np.where(active, depths, np.inf).min(axis=0))

    def result(self):
        """Return the ``ModeRuns``."""
        return ModeRuns(self.final_states, self.min_depth, self.max_abs_u, self.saturated,
                        self.history if self.stride else None)
