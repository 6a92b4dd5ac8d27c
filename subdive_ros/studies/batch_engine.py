"""
The numpy batch engine: many robustness runs at once, as arrays of shape ``(..., n_runs)``.

It flies what the per-run reference (``loop_engine``) flies, from the same draws and
plans, to round-off (``test_batch_engine``): each run's exact ZOH plant (``(3, 3, n)``), its
water read from its own generator in ``WaterPlant``'s order (``_Water``, blocks of
``BLOCK_STEPS`` ticks), one Kalman filter per run whose gain, independent of the data, is
shared (``filter_gains``; a run whose gate refuses a reading is reported ``gated`` and
flown again by the reference), and ``tracking_controller.feedback_law`` itself. Every
operation across runs is element by element (no BLAS product, whose rounding depends on
how many runs it sees): a run's numbers do not depend on its chunk. References and
feedforward are evaluated a block at a time; the filter, feedback and plant step tick by
tick, for the runs not yet ended (flown longest first). Memory is ``O(BLOCK_STEPS x
n_runs)``. ``compiled_engine`` flies the same runs in machine code, one at a time.
"""

from dataclasses import dataclass
import math

import numpy as np
from scipy.signal import lfilter

from .simulation import reach_time_s
from ..control.state_estimator import discretize, N_STATES
from ..control.tracking_controller import feedback_law

BLOCK_STEPS = 512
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


def batch_transitions(damping_per_s, period_s, terms=24):
    """
    Return per-run ZOH ``Phi`` ``(3, 3, n)`` and ``Gamma`` ``(3, n)`` for plant ``a`` ``(n,)``.

    The chain ``x1' = x2, x2' = x3, x3' = -a x3 + u`` has ``Phi = [[1, T, T^2 f2], [0, 1,
    T f1], [0, 0, exp(-a T)]]`` and ``Gamma = (T^3 f3, T^2 f2, T f1)`` with ``f_j(x) = sum_n
    (-x)^n / (n + j)!`` at ``x = a T``: the series, summed to round-off (``a T`` is about
    5e-4), matches ``DepthModel.zoh_matrices`` (a matrix exponential per run, which
    would cost more than the whole flight) to 1e-15.
    """
    x = np.asarray(damping_per_s, dtype=float) * period_s
    series = {}
    for j in (1, 2, 3):
        total, term = np.zeros_like(x), np.full_like(x, 1.0 / math.factorial(j))
        for n in range(terms):
            total = total + term
            term = term * (-x) / (n + j + 1)
        series[j] = total
    t = period_s
    phi = np.zeros((3, 3, x.size))
    phi[0, 0] = phi[1, 1] = 1.0
    phi[0, 1] = t
    phi[0, 2] = t ** 2 * series[2]
    phi[1, 2] = t * series[1]
    phi[2, 2] = np.exp(-x)
    gamma = np.array([t ** 3 * series[3], t ** 2 * series[2], t * series[1]])
    return phi, gamma


def filter_gains(model, period_s, noise, n_steps):
    """
    Return the update gains ``(n_steps, 4)`` and innovation variances ``(n_steps,)`` [m^2].

    The filter's recursion from its start (``DepthKalmanFilter``), every reading accepted:
    it does not depend on the data, so all runs share it. It is the same for every chunk
    of a campaign, so the longest one computed is kept (``_GAINS``) and extended when a
    chunk flies longer; a prefix of it is what a shorter recursion would give.
    """
    key = (model, float(period_s), noise)
    start = (np.empty((0, N_STATES)), np.empty(0), np.diag(np.square(noise.initial_std)))
    gains, variances, covariance = _GAINS.get(key, start)
    done = variances.size
    if n_steps > done:
        transition, _, process = discretize(model, noise, period_s)
        variance_r = noise.gauge_noise_std_m ** 2
        gains = np.vstack([gains, np.empty((n_steps - done, N_STATES))])
        variances = np.concatenate([variances, np.empty(n_steps - done)])
        joseph_base, unit = np.eye(N_STATES), np.eye(N_STATES)[0]
        for k in range(done, n_steps):
            variances[k] = covariance[0, 0] + variance_r
            gain = covariance[:, 0] / variances[k]
            gains[k] = gain
            joseph = joseph_base - np.outer(gain, unit)
            covariance = joseph @ covariance @ joseph.T + np.outer(gain, gain) * variance_r
            covariance = transition @ covariance @ transition.T + process
        _GAINS[key] = (gains, variances, covariance)
    return gains[:n_steps], variances[:n_steps]


_GAINS = {}
"""The longest ``filter_gains`` recursion so far, with its covariance, per filter."""


class _Water:
    """The gauge noise and disturbance of each run, drawn block by block from its generator."""

    def __init__(self, rngs, conditions, period_s):
        self.rngs = rngs
        self.noise_std = conditions.gauge_noise_std_m
        self.slow_std = conditions.slow_disturbance_std_mps3
        self.rho = np.exp(-period_s / conditions.slow_disturbance_time_constant_s)
        self.columns = int(self.noise_std > 0.0) + int(self.slow_std > 0.0)
        self.slow = self.slow_std * np.array([rng.standard_normal() for rng in rngs])

    def block(self, n_steps, runs):
        """
        Return gauge errors [m] and slow disturbances [m/s^3], each ``(n_steps, runs)``.

        Only the first ``runs`` generators are read: the others' runs have ended.
        """
        self.slow = self.slow[:runs]
        draws = np.zeros((runs, n_steps, 2))
        if self.columns:
            raw = np.empty((runs, n_steps, self.columns))
            for rng, out in zip(self.rngs[:runs], raw):
                rng.standard_normal(out=out)
            if self.noise_std > 0.0:
                draws[:, :, 0] = raw[:, :, 0]
            if self.slow_std > 0.0:
                draws[:, :, 1] = raw[:, :, -1]
        noise = self.noise_std * draws[:, :, 0].T
        shocks = self.slow_std * np.sqrt(1.0 - self.rho ** 2) * draws[:, :, 1].T
        slow = np.empty((n_steps, runs))
        slow[0] = self.slow
        if n_steps > 1:
            slow[1:] = lfilter([1.0], [1.0, -self.rho], shocks[:-1], axis=0,
                               zi=(self.rho * self.slow)[np.newaxis])[0]
        self.slow = self.rho * slow[-1] + shocks[-1]
        return noise, slow


def _diagonals(matrix):
    """
    Return the diagonals of the upper triangular ``matrix`` ``(r, r[, n])``: ``(r, r[, n])``.

    Row ``s`` holds ``matrix[i, i + s]`` for ``i < r - s``, zeros after (``ValueError`` if
    ``matrix`` has an entry below its diagonal: the chain's transitions have none).
    """
    size = matrix.shape[0]
    below = np.tril(np.moveaxis(matrix, (0, 1), (-2, -1)), -1)
    if np.any(below != 0.0):
        raise ValueError('the transition is not upper triangular')
    diagonals = np.zeros(matrix.shape)
    for s in range(size):
        diagonals[s, :size - s] = matrix[np.arange(size - s), np.arange(s, size)]
    return diagonals


def _triangular_step(diagonals, inputs, state, drive, out):
    """
    Write ``M x + g w`` to ``out`` ``(r, ...)``: ``diagonals`` of ``M``, ``state`` ``x``.

    ``state`` ``(2 r - 1, ...)`` holds ``x`` in its first ``r`` rows and zeros after, so
    that diagonal ``s`` multiplies ``state[s:s + r]``: ``2 r + 1`` array operations for all
    rows, where ``(M[:, :, np.newaxis] * x).sum(axis=1) + g w`` takes a ``(r, r, n)``
    temporary. The sum is taken in the same order, column by column then the input (the
    entries below the diagonal add ``0 x``): each value is that one's to the bit.
    """
    size = diagonals.shape[0]
    np.multiply(diagonals[0], state[:size], out=out)
    for s in range(1, size):
        out += diagonals[s] * state[s:s + size]
    out += inputs * drive


def fly_chunk(plans, start_states, plant_damping_per_s, constant_disturbance_mps3, rngs,
              conditions, model, period_s, final_index, gains, noise, history_stride=0):
    """
    Fly open and closed loop for one chunk; return ``(open ModeRuns, closed ModeRuns, gated)``.

    ``plans`` ``(open, closed)`` ``batch_planning.ProfileBatch``; ``start_states`` ``(3, n)``;
    ``final_index`` ``(2, n)`` the tick of ``t_final`` per mode; ``gains`` the LQR's
    ``tracking_controller.GainSchedule`` (the same age, so the same gain, for every run);
    ``noise`` the ``FilterNoise``; ``history_stride`` > 0 keeps depth and command every
    that many ticks. ``gated`` ``(n,)`` marks the runs whose filter would have refused a
    reading before their ``t_final``.

    The runs are flown longest first (``_fly_sorted``), so that those still flying are the
    first columns: a block computes only those, not every run up to the longest one's end.
    """
    order = np.argsort(-final_index.max(axis=0), kind='stable')
    opened, closed, gated = _fly_sorted(
        tuple(plan.take(order) for plan in plans), start_states[:, order],
        plant_damping_per_s[order], constant_disturbance_mps3[order],
        [rngs[i] for i in order], conditions, model, period_s, final_index[:, order], gains,
        noise, history_stride)
    back = np.argsort(order)
    return _taken(opened, back), _taken(closed, back), gated[back]


def _taken(runs, index):
    """Return the ``ModeRuns`` of runs ``index`` of ``runs``."""
    histories = None if runs.histories is None else tuple(h[:, index] for h in runs.histories)
    return ModeRuns(runs.final_states[:, index], runs.min_depths_m[index],
                    runs.max_abs_u[index], runs.saturated_samples[index], histories)


def _fly_sorted(plans, start_states, plant_damping_per_s, constant_disturbance_mps3, rngs,
                conditions, model, period_s, final_index, gains, noise, history_stride):
    """
    ``fly_chunk`` for runs sorted by their last tick, longest first.

    A block flies the runs whose last tick is at or after its first one (those after are
    done: their outcomes are kept, nothing they would do later is used).
    """
    runs = start_states.shape[1]
    last_tick = final_index.max(axis=0)
    phi, gamma = batch_transitions(plant_damping_per_s, period_s)
    plant_diagonals = np.repeat(_diagonals(phi)[:, :, np.newaxis], 2, axis=2)
    plant_inputs = np.repeat(gamma[:, np.newaxis], 2, axis=1)
    n_steps = int(last_tick[0])
    filter_update, variances = filter_gains(model, period_s, noise, n_steps)
    transition, input_vector, _ = discretize(model, noise, period_s)
    filter_diagonals = _diagonals(transition)[:, :, np.newaxis]
    filter_inputs = input_vector[:, np.newaxis]
    water = _Water(rngs, conditions, period_s)
    plants = np.zeros((2, 5, 2, runs))
    plants[0, :3] = start_states[:, np.newaxis]
    estimates = np.zeros((2, 2 * N_STATES - 1, runs))
    estimates[0, :3] = start_states
    drive = np.empty((2, runs))
    stats = [_Statistics(start_states[0], final_index[i], model.u_max, n_steps,
                         history_stride) for i in range(2)]
    gated = np.zeros(runs, dtype=bool)
    now = 0
    for first in range(0, n_steps, BLOCK_STEPS):
        count = min(BLOCK_STEPS, n_steps - first)
        active = int(np.count_nonzero(last_tick >= first))
        plants, estimates, drive = (plants[..., :active], estimates[..., :active],
                                    drive[:, :active])
        block_diagonals, block_inputs = plant_diagonals[..., :active], plant_inputs[..., :active]
        times = period_s * np.arange(first, first + count + 1)
        u_open = np.clip(np.diff(plans[0].take(slice(active)).held_integrand(times), axis=0)
                         / period_s, -model.u_max, model.u_max)
        reference = plans[1].take(slice(active)).states(times)
        u_ff = np.diff(reference[2] + model.damping_per_s * reference[1], axis=0) / period_s
        gauge, slow = water.block(count, active)
        disturbance = constant_disturbance_mps3[:active] + slow
        commands = np.empty((2, count, active))
        depths = np.empty((count, 2, active))
        innovations = np.empty((count, active))
        for j in range(count):
            k = first + j
            plant, estimate = plants[now], estimates[now]
            stats[0].keep(k, plant[0, 0], None)
            stats[1].keep(k, plant[0, 1], None)
            innovation = plant[0, 1] + gauge[j] - estimate[0]
            innovations[j] = innovation
            estimate[:N_STATES] += np.multiply.outer(filter_update[k], innovation)
            u = feedback_law(u_ff[j], reference[:, j], estimate[:3], estimate[3],
                             gains.gain(k * period_s), model.u_max)
            np.add(u_open[j], disturbance[j], out=drive[0])
            np.add(u, disturbance[j], out=drive[1])
            now = 1 - now
            _triangular_step(block_diagonals, block_inputs, plant, drive, plants[now, :3])
            _triangular_step(filter_diagonals, filter_inputs, estimate, u,
                             estimates[now, :N_STATES])
            commands[1, j], depths[j] = u, plants[now, 0]
            for mode, command in ((0, u_open[j]), (1, u)):
                stats[mode].keep(k, None, command)
                stats[mode].final(k + 1, plants[now, :3, mode])
        commands[0] = u_open
        if noise.gate_sigmas is not None:
            bound = noise.gate_sigmas * np.sqrt(variances[first:first + count])
            flying = (first + np.arange(count))[:, np.newaxis] < final_index[1, :active]
            gated[:active] |= np.any(flying & (np.abs(innovations) > bound[:, np.newaxis]),
                                     axis=0)
        for mode in (0, 1):
            stats[mode].block(first, commands[mode], depths[:, mode])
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
        """
        Keep the depth (before the step) or the command of tick ``k`` in the history.

        ``depth`` or ``u`` ``(m,)`` are the first ``m`` runs' (the others have ended).
        """
        if not self.stride or k % self.stride:
            return
        row = k // self.stride
        if depth is not None:
            self.history[0][row, :depth.size] = np.where(k <= self.final_index[:depth.size],
                                                         depth, np.nan)
        if u is not None:
            self.history[1][row, :u.size] = np.where(k < self.final_index[:u.size], u, np.nan)

    def block(self, first, commands, depths):
        """Account for ticks ``first..`` of a block: commands and depths ``(ticks, m)``."""
        runs = commands.shape[1]
        ticks = first + np.arange(commands.shape[0])[:, np.newaxis]
        active = ticks < self.final_index[:runs]
        magnitude = np.where(active, np.abs(commands), 0.0)
        self.max_abs_u[:runs] = np.maximum(self.max_abs_u[:runs], magnitude.max(axis=0))
        self.saturated[:runs] += np.count_nonzero(active & (magnitude >= self.u_max), axis=0)
        self.min_depth[:runs] = np.minimum(self.min_depth[:runs],
                                           np.where(active, depths, np.inf).min(axis=0))

    def result(self):
        """Return the ``ModeRuns``."""
        return ModeRuns(self.final_states, self.min_depth, self.max_abs_u, self.saturated,
                        self.history if self.stride else None)


def fly_feedforward_batch(plans, model, period_s, tolerance_m):
    """
    Fly ``plans`` (a ``ProfileBatch``) open loop on the ideal ``model``, sampled at ``period_s``.

    ``simulation.simulate_feedforward`` with ``hold='mean'`` for every run at once: the
    held commands of all periods, then the exact ZOH recurrence split as
    ``simulation.zoh_response`` splits it (one filter, two running sums), along time for
    all runs. Returns final errors ``(3, n)``, reach times ``(n,)`` [s] and ``max |u|``
    ``(n,)``; each run ends at its own ``ceil(t_f / period)``.
    """
    periods = np.maximum(np.ceil(plans.t_f_s / period_s - 1e-9).astype(int), 1)
    n_max = int(periods.max())
    times = period_s * np.arange(n_max + 1)
    reference = plans.states(times)
    u = np.diff(reference[2] + model.damping_per_s * reference[1], axis=0) / period_s
    runs = np.arange(plans.t_f_s.size)
    u[np.arange(n_max)[:, np.newaxis] >= periods] = 0.0
    transition = model.zoh_matrices(period_s)
    phi, gamma = transition[:, :3], transition[:, 3]
    x1, x2, x3 = plans.start_states
    acceleration = np.vstack([x3, lfilter([gamma[2]], [1.0, -phi[2, 2]], u, axis=0,
                                          zi=(phi[2, 2] * x3)[np.newaxis])[0]])
    velocity = x2 + np.vstack([np.zeros(runs.size), np.cumsum(
        phi[1, 2] * acceleration[:-1] + gamma[1] * u, axis=0)])
    depth = x1 + np.vstack([np.zeros(runs.size), np.cumsum(
        phi[0, 1] * velocity[:-1] + phi[0, 2] * acceleration[:-1] + gamma[0] * u, axis=0)])
    final = np.array([depth[periods, runs], velocity[periods, runs],
                      acceleration[periods, runs]])
    target = reference[:, periods, runs]
    reach = np.array([reach_time_s(times[:n + 1], depth[:n + 1, i], target[0, i], tolerance_m)
                      for i, n in enumerate(periods)])
    return final - target, reach, np.max(np.abs(u), axis=0)
