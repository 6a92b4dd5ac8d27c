"""
Monte Carlo over the start depth (paper, section 6, Table 1 and Fig. 6).

Each run draws ``h0`` uniformly in ``depth_range_m`` from a seeded
``numpy.random.Generator``, plans a maneuver from rest at ``h0`` to the surface, and flies
it with a sampled feedforward controller (mean hold, exact ZOH; ``simulation``). The
final errors are the state at the end of the maneuver minus the target at rest (the
reference's end), as in the paper's Table 1. Per-run histories are kept only on request
(``keep_histories``), decimated, for Fig. 6.
"""

from dataclasses import dataclass
import time

import numpy as np

from .batch_engine import fly_feedforward_batch
from .batch_planning import plan_with_laws_batch
from .simulation import DEFAULT_TOLERANCE_M, simulate_feedforward
from ..core.fitted_laws import load_laws
from ..core.model import DepthModel
from ..core.planner import plan_maneuver
from ..core.search import ManeuverRequest

PAPER_TABLE_1 = {
    'depth_error_m': {'mean': -0.0293, 'min': -0.0693, 'max': -0.0035},
    'velocity_error_mps': {'mean': -2.28e-05, 'min': -4.178e-05, 'max': -5.482e-06},
    'acceleration_error_mps2': {'mean': -2.597e-10, 'min': -6.399e-10, 'max': -7.18e-11},
}
"""The paper's final-error statistics over 1000 runs, h0 in [100, 1000] m."""
PAPER_REACH_TIMES_S = (580.0, 1359.0)
ERROR_NAMES = tuple(PAPER_TABLE_1)
HISTORY_PERIOD_S = 1.0
"""Spacing of the kept per-run histories [s] (decimated from the control period)."""
BATCH_RUNS = 100
"""Runs flown together by the batch engine (memory: about 1 MB a run)."""


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """
    The outcome of ``run_monte_carlo``; per-run arrays are ``(n_runs,)``.

    ``final_errors`` is ``(3, n_runs)``: depth [m], velocity [m/s], acceleration [m/s^2].
    ``durations_s`` are the planned maneuver lengths, ``surfacing_times_s`` the simulated
    reach times (0.1 m band), ``max_abs_u`` [m/s^3] the largest command of each run.
    ``histories`` is a tuple of decimated ``SimulationResult`` or ``None``.
    """

    start_depths_m: np.ndarray
    final_errors: np.ndarray
    durations_s: np.ndarray
    surfacing_times_s: np.ndarray
    max_abs_u: np.ndarray
    methods: tuple
    u_max: float
    control_period_s: float
    seed: int
    wall_time_s: float
    histories: tuple = None

    @property
    def n_runs(self):
        """Return the number of runs."""
        return self.start_depths_m.size

    def error_statistics(self):
        """Return ``{name: {'mean', 'min', 'max'}}`` of the signed final errors (Table 1)."""
        return {name: {'mean': float(np.mean(row)), 'min': float(np.min(row)),
                       'max': float(np.max(row))}
                for name, row in zip(ERROR_NAMES, self.final_errors)}

    def to_dict(self):
        """Return the JSON-ready summary: Table 1 statistics, reach times, ``max |u|``."""
        summary = {'runs': int(self.n_runs), 'seed': int(self.seed),
                   'control_period_s': float(self.control_period_s),
                   'methods': sorted(set(self.methods)),
                   'start_depth_m': {'min': float(np.min(self.start_depths_m)),
                                     'max': float(np.max(self.start_depths_m))}}
        summary.update(self.error_statistics())
        summary.update({
            'max_abs_depth_error_m': float(np.max(np.abs(self.final_errors[0]))),
            'duration_s': {'min': float(np.min(self.durations_s)),
                           'max': float(np.max(self.durations_s))},
            'surfacing_time_s': {'min': float(np.min(self.surfacing_times_s)),
                                 'max': float(np.max(self.surfacing_times_s))},
            'max_abs_u_mps3': float(np.max(self.max_abs_u)), 'u_max_mps3': float(self.u_max),
            'runs_over_u_max': int(np.count_nonzero(self.max_abs_u > self.u_max)),
            'wall_time_s': float(self.wall_time_s)})
        return summary


def run_monte_carlo(n_runs=1000, depth_range_m=(100.0, 1000.0), seed=0, method='fitted',
                    control_period_s=0.1, model=DepthModel(), laws=None,
                    keep_histories=False, engine='loop'):
    """
    Plan and fly ``n_runs`` maneuvers from rest at uniform random depths to the surface.

    ``method`` goes to ``planner.plan_maneuver``; for ``'fitted'`` the laws default to
    ``fitted_laws.load_laws()``. Returns a ``MonteCarloResult`` (same seed, same runs).
    ``engine='batch'`` plans (fitted laws) and flies all runs as arrays
    (``batch_planning.plan_with_laws_batch``, ``batch_engine.fly_feedforward_batch``), in
    chunks of ``BATCH_RUNS``: the same numbers as the per-run ``'loop'`` to round-off,
    without histories.
    """
    started = time.perf_counter()
    if method == 'fitted' and laws is None:
        laws = load_laws()
    depths = np.random.default_rng(seed).uniform(*depth_range_m, size=n_runs)
    if engine == 'batch':
        return _batch_monte_carlo(depths, method, laws, model, control_period_s, seed, started)
    if engine != 'loop':
        raise ValueError(f'engine must be batch or loop, got {engine!r}')
    runs, methods, histories = [], [], []
    stride = max(int(round(HISTORY_PERIOD_S / control_period_s)), 1)
    for depth in depths:
        plan = plan_maneuver(ManeuverRequest(float(depth), model=model), method, laws)
        result = simulate_feedforward(plan.trajectory, model, control_period_s)
        runs.append((result.final_error, plan.trajectory.duration_s, result.surfacing_time_s,
                     result.max_abs_u))
        methods.append(plan.method)
        if keep_histories:
            histories.append(result.decimated(stride))
    errors, durations, reach, max_u = zip(*runs)
    return MonteCarloResult(depths, np.array(errors).T, np.array(durations), np.array(reach),
                            np.array(max_u), tuple(methods), model.u_max, control_period_s,
                            seed, time.perf_counter() - started,
                            tuple(histories) if keep_histories else None)


def _batch_monte_carlo(depths, method, laws, model, control_period_s, seed, started):
    """Return the ``MonteCarloResult`` of ``run_monte_carlo(engine='batch')``."""
    if method != 'fitted' or not all(laws.covers(d) for d in depths) or (
            laws.model.damping_per_s != model.damping_per_s):
        raise ValueError('the batch engine plans by the fitted laws, inside their range')
    parts = []
    for first in range(0, depths.size, BATCH_RUNS):
        plans = plan_with_laws_batch(depths[first:first + BATCH_RUNS], laws, model)
        errors, reach, max_u = fly_feedforward_batch(plans, model, control_period_s,
                                                     DEFAULT_TOLERANCE_M)
        parts.append((errors, plans.t_f_s, reach, max_u))
    errors, durations, reach, max_u = (np.concatenate(p, axis=-1) for p in zip(*parts))
    return MonteCarloResult(depths, errors, durations, reach, max_u,
                            ('fitted',) * depths.size, model.u_max, control_period_s, seed,
                            time.perf_counter() - started)
