"""
Robustness Monte Carlo: open loop (the paper's feedforward) and closed loop on the same water.

Each run draws from its own seeded generators (``draw_run``, ``water_seed``) its start
(depth uniform, velocity uniform in ``+-start_velocity_mps``, acceleration 0), its plant's
``a``, a constant disturbance of random sign, a Gauss-Markov one and the gauge noise
(``disturbances``). Open loop flies a plan to the surface at the full ``u_max`` by the held
feedforward alone (``u = 0`` after ``t_f``); closed loop a plan to the standoff
``standoff_m`` with ``margin`` of ``u_max`` left to the feedback (``tracking_controller``).

Definitions (the README quotes them): **final** is ``t_final = t_f + hold_s`` of each run's
plan, final errors the true state then minus the target at rest; **surfaced** means
``|depth(t_final)| <= SURFACE_BAND_M``; **broach** a true depth below 0 at any control
sample of ``[0, t_final]``. The standoff (0.058 m) keeps a vehicle whose gauge reads 0.05 m
of noise below the surface on every sample (``docs/studies.md``).
"""

from dataclasses import dataclass, field

import numpy as np

from .batch_planning import search_batch
from ..control.state_estimator import FilterNoise
from ..control.tracking_controller import as_schedule, DEFAULT_MARGIN, planning_limit
from ..core.disturbances import WaterConditions
from ..core.model import DepthModel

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

    ``filter_noise`` tunes the closed loop's Kalman filter; ``gain`` its LQR gain: a
    ``GainSchedule``, one gain ``(3,)``, or ``None`` (the controller's soft start,
    ``tracking_controller.gain_schedule``). ``batch_size`` runs make a chunk at most;
    ``engine`` is ``'compiled'`` (``compiled_engine``), ``'batch'`` (``batch_engine``) or
    ``'loop'`` (``loop_engine``, the per-run reference). None changes the result beyond
    round-off: each run has its own generators.
    """

    n_runs: int = 200
    seed: int = 0
    control_period_s: float = 0.1
    margin: float = DEFAULT_MARGIN
    standoff_m: float = 0.058
    hold_s: float = 120.0
    model: DepthModel = DepthModel()
    dispersions: Dispersions = Dispersions()
    filter_noise: FilterNoise = FilterNoise()
    gain: tuple = None
    keep_histories: bool = False
    batch_size: int = 2000
    engine: str = 'compiled'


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
    searched_runs: int = 0
    reflown_runs: int = 0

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


def water_seed(config, index):
    """Return the seed of run ``index``'s water (gauge noise, slow disturbance), both modes'."""
    return [config.seed, index, 1]


def final_index(config, duration_s):
    """Return the control-sample index of ``t_final = t_f + hold_s`` (array or number)."""
    ticks = np.ceil((np.asarray(duration_s) + config.hold_s) / config.control_period_s - 1e-9)
    return ticks.astype(int)


def plan_runs(config, start_states):
    """
    Plan both modes of runs starting at ``start_states`` ``(3, n)`` (module docstring).

    Returns ``(open, closed)`` ``batch_planning.ProfileBatch`` and the ``(2, n)`` mask of
    runs that the reference search planned. A run's plans depend on that run alone.
    """
    model = config.model
    opened, open_searched = search_batch(start_states, 0.0, model, model.u_max, 0.0)
    closed, closed_searched = search_batch(start_states, config.standoff_m, model,
                                           planning_limit(model, config.margin),
                                           config.standoff_m)
    return (opened, closed), np.array([open_searched, closed_searched])


def feedback_gain(config):
    """Return the closed loop's ``GainSchedule`` (``config.gain``, or the soft start)."""
    return as_schedule(config.gain, config.model, config.control_period_s)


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
                  lambda c: f'{c["saturated_share"]["max"]:.3%}'),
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
