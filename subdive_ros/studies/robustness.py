"""
Robustness Monte Carlo: open loop (the paper's feedforward) and closed loop on the same water.

Each run draws, from its own seeded generator (``default_rng([seed, run])``, so a run does
not depend on how runs are batched), the start depth (uniform), the start velocity
(uniform in ``+-start_velocity_mps``; the start acceleration is 0), the plant's ``a``
(uniform within ``+-damping_fraction`` of the planner's), the sign of a constant
disturbance of ``constant_disturbance_fraction * u_max``, a Gauss-Markov disturbance of
standard deviation ``slow_disturbance_fraction * u_max`` (``disturbances``), and the gauge
noise. Both modes fly that same plant, disturbance and start:

- open loop, the paper's mode: a plan to the surface at the full ``u_max``, flown by the
  held feedforward alone (no measurement used); ``u = 0`` after ``t_f``.
- closed loop: a plan to the standoff depth ``standoff_m`` with ``margin`` of ``u_max``
  left to the feedback (``tracking_controller``), and never above the standoff
  (``depth_floor_m = standoff_m``); after ``t_f`` the feedback holds the standoff.

Definitions (the README quotes them):

- **final** is ``t_final = t_f + hold_s`` of each run's own plan (``hold_s`` default 120 s of
  holding the target: with feedback the state has settled by then; open loop it drifts).
  Final errors are the true state at ``t_final`` minus the plan's target at rest.
- **surfaced** means ``|true depth(t_final)| <= surface_band_m`` (0.1 m): within 0.1 m of
  the surface.
- **broach** means the true depth is below 0 (above the surface) at any control sample
  (10 Hz) of ``[0, t_final]``.
- **standoff**: with 0.05 m of gauge noise, aiming the vehicle at depth 0 would put it above
  the surface about half the time. The closed loop aims at ``standoff_m`` (default 0.05 m,
  the middle of the 0.1 m band), and its reference never goes shallower than that; the
  filtered depth error (a few mm) then leaves more than 0.04 m on each side.

The runs are simulated in lockstep, as arrays (one filter per run, shared covariance),
in batches of ``batch_size`` runs.
"""

from dataclasses import dataclass, field
import time

import numpy as np

from ..control.state_estimator import DepthKalmanFilter, FilterNoise
from ..control.tracking_controller import DEFAULT_MARGIN, feedback_law, lqr_gain, planning_limit
from ..core.disturbances import (batch_zoh, disturbance_sequence, gauge_noise_sequence, step_batch,
                                 WaterConditions)
from ..core.model import DepthModel
from ..core.planner import plan_maneuver
from ..core.search import ManeuverRequest

MODES = ('open', 'closed')
ERROR_NAMES = ('depth_error_m', 'velocity_error_mps', 'acceleration_error_mps2')
SURFACE_BAND_M = 0.1
"""A run has surfaced when its final depth is within this distance of the surface [m]."""
HISTORY_PERIOD_S = 1.0
"""Spacing of kept histories [s]."""


@dataclass(frozen=True)
class Dispersions:
    """
    What varies from run to run (units in the names; fractions are of ``u_max`` or ``a``).

    Defaults are the issue's target scenario.
    """

    depth_range_m: tuple = (100.0, 1000.0)
    start_velocity_mps: float = 0.05
    damping_fraction: float = 0.2
    gauge_noise_std_m: float = 0.05
    constant_disturbance_fraction: float = 0.1
    slow_disturbance_fraction: float = 0.01
    slow_disturbance_time_constant_s: float = 600.0


@dataclass(frozen=True)
class RobustnessConfig:
    """
    How the runs are flown: control period [s], margin and standoff [m], hold [s].

    ``filter_noise`` tunes the closed loop's Kalman filter; ``gain`` its LQR gain
    (``None``: ``tracking_controller.lqr_gain``).
    """

    n_runs: int = 200
    seed: int = 0
    control_period_s: float = 0.1
    margin: float = DEFAULT_MARGIN
    standoff_m: float = 0.06
    hold_s: float = 120.0
    model: DepthModel = DepthModel()
    dispersions: Dispersions = Dispersions()
    filter_noise: FilterNoise = FilterNoise()
    gain: tuple = None
    keep_histories: bool = False
    batch_size: int = 100


@dataclass(frozen=True)
class RunDraw:
    """One run's draws: start, plant ``a`` [1/s], water, and its noise sequences."""

    start_state: np.ndarray
    conditions: WaterConditions
    rng: np.random.Generator = field(repr=False)


@dataclass(frozen=True, eq=False)
class ModeOutcome:
    """
    One mode over all runs; per-run arrays ``(n_runs,)``, ``final_errors`` ``(3, n_runs)``.

    ``final_depths_m`` the true depth at ``t_final``; ``min_depths_m`` the shallowest true
    depth over the run; ``saturated_share`` the share of control samples at ``|u| = u_max``.
    ``histories`` (on request): ``{'times_s', 'depth_m', 'u'}``, arrays ``(n_runs, n)``
    padded with NaN after each run's ``t_final``.
    """

    durations_s: np.ndarray
    final_errors: np.ndarray
    final_depths_m: np.ndarray
    min_depths_m: np.ndarray
    max_abs_u: np.ndarray
    saturated_share: np.ndarray
    histories: dict = None

    @property
    def surfaced(self):
        """Return per run whether the final depth is within ``SURFACE_BAND_M`` of 0."""
        return np.abs(self.final_depths_m) <= SURFACE_BAND_M

    @property
    def broached(self):
        """Return per run whether the true depth went below 0 at any sample."""
        return self.min_depths_m < 0.0


@dataclass(frozen=True, eq=False)
class RobustnessResult:
    """The draws, both modes' outcomes, and what it took."""

    config: RobustnessConfig
    start_states: np.ndarray
    plant_damping_per_s: np.ndarray
    constant_disturbance_mps3: np.ndarray
    open_loop: ModeOutcome
    closed_loop: ModeOutcome
    wall_time_s: float

    def to_dict(self):
        """Return the JSON-ready summary (see ``robustness_to_dict``)."""
        return robustness_to_dict(self)


def draw_run(config, index):
    """Return the ``RunDraw`` of run ``index`` (its own generator: reproducible, batch-free)."""
    spread = config.dispersions
    rng = np.random.default_rng([config.seed, index])
    depth = rng.uniform(*spread.depth_range_m)
    velocity = rng.uniform(-spread.start_velocity_mps, spread.start_velocity_mps)
    spread_a = rng.uniform(-spread.damping_fraction, spread.damping_fraction)
    damping = config.model.damping_per_s * (1.0 + spread_a)
    sign = 1.0 if rng.random() < 0.5 else -1.0
    u_max = config.model.u_max
    conditions = WaterConditions(
        gauge_noise_std_m=spread.gauge_noise_std_m,
        constant_disturbance_mps3=sign * spread.constant_disturbance_fraction * u_max,
        slow_disturbance_std_mps3=spread.slow_disturbance_fraction * u_max,
        slow_disturbance_time_constant_s=spread.slow_disturbance_time_constant_s,
        plant_damping_per_s=damping)
    return RunDraw(np.array([depth, velocity, 0.0]), conditions, rng)


def plan_both(config, start_state):
    """Return the (open, closed) loop trajectories from ``start_state`` (module docstring)."""
    depth, velocity, _ = start_state
    model = config.model
    open_plan = plan_maneuver(ManeuverRequest(depth, 0.0, velocity, model=model), 'search')
    closed_plan = plan_maneuver(ManeuverRequest(
        depth, config.standoff_m, velocity, model=model,
        u_limit=planning_limit(model, config.margin), depth_floor_m=config.standoff_m),
        'search')
    return open_plan.trajectory, closed_plan.trajectory


def _final_index(config, trajectory):
    """Return the control-sample index of ``t_final = t_f + hold_s``."""
    return int(np.ceil((trajectory.duration_s + config.hold_s) / config.control_period_s
                       - 1e-9))


def _feedforward(trajectory, times_s):
    """Return reference states ``(n + 1, 3)`` and held commands ``(n,)`` on ``times_s``."""
    reference = trajectory.states(times_s)
    damping = trajectory.model.damping_per_s
    period = times_s[1] - times_s[0]
    u_ff = (np.diff(reference[2]) + damping * np.diff(reference[1])) / period
    return reference.T, u_ff


def _padded(sequences, n_steps):
    """Return per-run sequences as ``(n_steps, n_runs)``, zero after each run's own length."""
    padded = np.zeros((n_steps, len(sequences)))
    for i, sequence in enumerate(sequences):
        padded[:sequence.size, i] = sequence
    return padded


class _Batch:
    """The precomputed inputs of a batch of runs, time-major ``(n_steps, ..., n_runs)``."""

    def __init__(self, config, draws):
        plans = [plan_both(config, d.start_state) for d in draws]
        self.durations = np.array([[p.duration_s for p in pair] for pair in plans]).T
        self.final_index = np.array([[_final_index(config, p) for p in pair]
                                     for pair in plans]).T
        n_steps = int(self.final_index.max())
        period = config.control_period_s
        times = period * np.arange(n_steps + 1)
        open_ff = [_feedforward(pair[0], times) for pair in plans]
        closed_ff = [_feedforward(pair[1], times) for pair in plans]
        self.u_open = np.array([f[1] for f in open_ff]).T
        self.u_closed = np.array([f[1] for f in closed_ff]).T
        self.reference = np.moveaxis(np.array([f[0] for f in closed_ff]), 0, -1)
        self.targets = np.array([[p.states(p.duration_s) for p in pair] for pair in plans])
        own = self.final_index.max(axis=0)
        self.noise = _padded([gauge_noise_sequence(d.conditions, n + 1, d.rng)
                              for d, n in zip(draws, own)], n_steps + 1)
        self.disturbance = _padded([disturbance_sequence(d.conditions, n, period, d.rng)
                                    for d, n in zip(draws, own)], n_steps)
        models = [d.conditions.plant_model(config.model) for d in draws]
        self.phi, self.gamma = batch_zoh(models, period)
        self.start = np.array([d.start_state for d in draws]).T
        self.times = times
        self.n_steps = n_steps


class _Tracker:
    """Running per-run statistics of one mode over ``[0, t_final]``."""

    def __init__(self, start, final_index, u_max, n_history):
        n_runs = start.shape[1]
        self.final_index = final_index
        self.u_max = u_max
        self.final = np.full((3, n_runs), np.nan)
        self.min_depth = start[0].copy()
        self.max_abs_u = np.zeros(n_runs)
        self.saturated = np.zeros(n_runs)
        self.history = tuple(np.full((n_history, n_runs), np.nan) for _ in range(2))

    def record(self, k, u, state_after):
        """Account for command ``u`` held over step ``k`` and the state at ``k + 1``."""
        active = k < self.final_index
        magnitude = np.where(active, np.abs(u), 0.0)
        self.max_abs_u = np.maximum(self.max_abs_u, magnitude)
        self.saturated += active & (magnitude >= self.u_max)
        self.min_depth = np.minimum(self.min_depth, np.where(active, state_after[0], np.inf))
        done = self.final_index == k + 1
        if np.any(done):
            self.final[:, done] = state_after[:, done]

    def keep(self, row, k, u, state):
        """Store depth and command at history ``row`` for the runs still flying at ``k``."""
        active = k <= self.final_index
        self.history[0][row] = np.where(active, state[0], np.nan)
        self.history[1][row] = np.where(active, u, np.nan)


def _simulate_batch(config, batch, gain):
    """Fly both modes of a batch in lockstep; return the two ``_Tracker``."""
    model, period = config.model, config.control_period_s
    stride = max(int(round(HISTORY_PERIOD_S / period)), 1)
    n_history = batch.n_steps // stride + 1 if config.keep_histories else 0
    trackers = [_Tracker(batch.start, batch.final_index[i], model.u_max, n_history)
                for i in range(2)]
    estimator = DepthKalmanFilter(model, period, batch.start, config.filter_noise)
    states = [batch.start.copy(), batch.start.copy()]
    for k in range(batch.n_steps):
        estimator.update(states[1][0] + batch.noise[k])
        estimate = estimator.estimate
        u_closed = feedback_law(batch.u_closed[k], batch.reference[k], estimate[:3],
                                estimate[3], gain, model.u_max)
        commands = (batch.u_open[k], u_closed)
        if n_history and k % stride == 0:
            for tracker, command, state in zip(trackers, commands, states):
                tracker.keep(k // stride, k, command, state)
        for i, command in enumerate(commands):
            states[i] = step_batch(batch.phi, batch.gamma, states[i], command,
                                   batch.disturbance[k])
            trackers[i].record(k, command, states[i])
        estimator.predict(u_closed)
    return trackers


def _outcome(config, batches, mode):
    """Merge the per-batch trackers of ``mode`` (0 open, 1 closed) into a ``ModeOutcome``."""
    durations = np.concatenate([b.durations[mode] for b, _ in batches])
    targets = np.concatenate([b.targets[:, mode] for b, _ in batches])
    final = np.concatenate([t[mode].final for _, t in batches], axis=1)
    histories = None
    if config.keep_histories:
        n_max = max(t[mode].history[0].shape[0] for _, t in batches)

        def pad(array):
            return np.vstack([array, np.full((n_max - array.shape[0], array.shape[1]),
                                             np.nan)]).T

        histories = {'times_s': HISTORY_PERIOD_S * np.arange(n_max),
                     'depth_m': np.vstack([pad(t[mode].history[0]) for _, t in batches]),
                     'u': np.vstack([pad(t[mode].history[1]) for _, t in batches])}
    n_samples = np.concatenate([b.final_index[mode] for b, _ in batches])
    return ModeOutcome(
        durations, final - targets.T, final[0],
        np.concatenate([t[mode].min_depth for _, t in batches]),
        np.concatenate([t[mode].max_abs_u for _, t in batches]),
        np.concatenate([t[mode].saturated for _, t in batches]) / n_samples, histories)


def run_robustness(config=RobustnessConfig()):
    """Run the robustness Monte Carlo of ``config``; return a ``RobustnessResult``."""
    started = time.perf_counter()
    gain = (lqr_gain(config.model, config.control_period_s) if config.gain is None
            else np.asarray(config.gain, dtype=float))
    draws = [draw_run(config, i) for i in range(config.n_runs)]
    batches = []
    for first in range(0, config.n_runs, config.batch_size):
        batch = _Batch(config, draws[first:first + config.batch_size])
        batches.append((batch, _simulate_batch(config, batch, gain)))
    start_states = np.array([d.start_state for d in draws]).T
    return RobustnessResult(
        config, start_states,
        np.array([d.conditions.plant_damping_per_s for d in draws]),
        np.array([d.conditions.constant_disturbance_mps3 for d in draws]),
        _outcome(config, batches, 0), _outcome(config, batches, 1),
        time.perf_counter() - started)


def _statistics(values):
    """Return ``{'mean', 'min', 'max'}`` of ``values`` as floats."""
    return {'mean': float(np.mean(values)), 'min': float(np.min(values)),
            'max': float(np.max(values))}


def mode_summary(outcome, u_max):
    """Return the JSON-ready table column of one ``ModeOutcome``."""
    summary = {name: _statistics(row) for name, row in zip(ERROR_NAMES, outcome.final_errors)}
    summary.update({
        'final_depth_m': _statistics(outcome.final_depths_m),
        'max_abs_u_mps3': float(np.max(outcome.max_abs_u)),
        'runs_over_u_max': int(np.count_nonzero(outcome.max_abs_u > u_max)),
        'surfaced_share': float(np.mean(outcome.surfaced)),
        'broached_runs': int(np.count_nonzero(outcome.broached)),
        'min_depth_m': float(np.min(outcome.min_depths_m)),
        'saturated_share': _statistics(outcome.saturated_share),
        'duration_s': _statistics(outcome.durations_s)})
    return summary


def targets_met(result):
    """Return the issue's closed-loop targets as ``{name: bool}`` (all runs surfaced...)."""
    closed, u_max = result.closed_loop, result.config.model.u_max
    return {'closed_loop_surfaced_every_run': bool(np.all(closed.surfaced)),
            'closed_loop_within_u_max': bool(np.all(closed.max_abs_u <= u_max)),
            'closed_loop_never_broached': bool(not np.any(closed.broached))}


def robustness_to_dict(result):
    """Return the JSON-ready summary of a ``RobustnessResult`` (both modes, the targets)."""
    config, spread = result.config, result.config.dispersions
    return {
        'runs': int(config.n_runs), 'seed': int(config.seed),
        'control_period_s': float(config.control_period_s), 'margin': float(config.margin),
        'standoff_m': float(config.standoff_m), 'hold_s': float(config.hold_s),
        'surface_band_m': SURFACE_BAND_M, 'u_max_mps3': float(config.model.u_max),
        'dispersions': {'depth_range_m': [float(v) for v in spread.depth_range_m],
                        'start_velocity_mps': spread.start_velocity_mps,
                        'damping_fraction': spread.damping_fraction,
                        'gauge_noise_std_m': spread.gauge_noise_std_m,
                        'constant_disturbance_fraction': spread.constant_disturbance_fraction,
                        'slow_disturbance_fraction': spread.slow_disturbance_fraction,
                        'slow_disturbance_time_constant_s':
                            spread.slow_disturbance_time_constant_s},
        'open_loop': mode_summary(result.open_loop, config.model.u_max),
        'closed_loop': mode_summary(result.closed_loop, config.model.u_max),
        'targets': targets_met(result), 'wall_time_s': float(result.wall_time_s)}


def _row(label, columns, fmt):
    """Return one table line: a label and one formatted cell per mode."""
    return f'{label:34s}' + ''.join(f'{fmt(c):>34s}' for c in columns)


def format_robustness_table(result):
    """Return the open-vs-closed loop table as text (for the CLI and the benchmark)."""
    summary = robustness_to_dict(result)
    columns = (summary['open_loop'], summary['closed_loop'])

    def stats(name, unit_format):
        return lambda c: ' / '.join(format(c[name][s], unit_format)
                                    for s in ('mean', 'min', 'max'))

    lines = [f'{summary["runs"]} runs, seed {summary["seed"]}; final = t_f + '
             f'{summary["hold_s"]:g} s; closed loop: margin {summary["margin"]:g}, '
             f'standoff {summary["standoff_m"]:g} m',
             _row('', ('open loop (paper)', 'closed loop (feedback)'), str),
             _row('  final errors mean / min / max', ('', ''), str),
             _row('    depth [m]', columns, stats('depth_error_m', '.3g')),
             _row('    velocity [m/s]', columns, stats('velocity_error_mps', '.2e')),
             _row('    acceleration [m/s^2]', columns, stats('acceleration_error_mps2', '.2e')),
             _row('  final depth [m]', columns, stats('final_depth_m', '.3g')),
             _row('  max |u| / u_max', columns,
                  lambda c: f'{c["max_abs_u_mps3"] / summary["u_max_mps3"]:.3f}'),
             _row('  share of samples saturated (max)', columns,
                  lambda c: f'{c["saturated_share"]["max"]:.2%}'),
             _row(f'  surfaced within {SURFACE_BAND_M:g} m', columns,
                  lambda c: f'{c["surfaced_share"]:.1%}'),
             _row('  broached runs (depth < 0)', columns, lambda c: str(c['broached_runs'])),
             _row('  shallowest true depth [m]', columns, lambda c: f'{c["min_depth_m"]:.3g}')]
    targets = summary['targets']
    lines.append('targets: ' + ', '.join(f'{k} {"yes" if v else "NO"}'
                                         for k, v in targets.items()))
    return '\n'.join(lines)


def plot_robustness(result, path, title=None):
    """
    Overlay every run, open loop (blue) and closed loop (red); write the PNG ``path``.

    Panels: (a) depth, (b) the last 300 s before ``t_final`` near the surface, (c) closed
    loop command, (d) open loop command, with ``+-u_max``. Needs ``keep_histories``.
    """
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    if result.closed_loop.histories is None:
        raise ValueError('the robustness result has no histories: run it with '
                         'keep_histories=True')
    u_max = result.config.model.u_max
    figure, axes = pyplot.subplots(2, 2, figsize=(11, 7.5))
    axes = axes.ravel()
    style = {'linewidth': 0.5, 'alpha': 0.4}
    for outcome, color in ((result.open_loop, 'tab:blue'), (result.closed_loop, 'tab:red')):
        history = outcome.histories
        axes[0].plot(history['times_s'], history['depth_m'].T, color=color, **style)
        _plot_final_approach(axes[1], outcome, color, style)
    for axis, outcome, name in ((axes[2], result.closed_loop, 'closed loop'),
                                (axes[3], result.open_loop, 'open loop')):
        axis.plot(outcome.histories['times_s'], outcome.histories['u'].T,
                  color='tab:red' if outcome is result.closed_loop else 'tab:blue', **style)
        for sign in (1.0, -1.0):
            axis.axhline(sign * u_max, color='k', linestyle=':', linewidth=1.0)
        axis.set_ylabel(f'{name} command u [m/s$^3$]')
        axis.set_xlabel('time [s]')
    axes[0].invert_yaxis()
    axes[0].set_ylabel('depth [m] (blue open, red closed)')
    axes[1].set_ylabel('depth [m], last 300 s')
    axes[1].set_xlabel('time - t_final [s]')
    axes[1].set_ylim(1.0, -0.5)
    for depth in (0.0, SURFACE_BAND_M):
        axes[1].axhline(depth, color='k', linestyle=':', linewidth=1.0)
    for axis in axes:
        axis.grid(True, alpha=0.3)
    figure.suptitle(title or f'Robustness: {result.config.n_runs} runs, open vs closed loop')
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    pyplot.close(figure)
    return path


def _plot_final_approach(axis, outcome, color, style):
    """Plot each run's depth over the last 300 s before its ``t_final`` (time re t_final)."""
    history = outcome.histories
    for depth in history['depth_m']:
        last = np.flatnonzero(np.isfinite(depth))[-1]
        t_final = history['times_s'][last]
        window = history['times_s'] >= t_final - 300.0
        axis.plot(history['times_s'][window] - t_final, depth[window], color=color, **style)
