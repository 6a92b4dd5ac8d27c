"""
The per-run reference engine: one robustness run at a time, tick by tick, in plain objects.

Each mode of a run is a ``disturbances.WaterPlant`` (the plant node's class) driven by a
``tracking_controller.TrackingController`` (the controller's feedback law and filter):
the plant is read, the controller commands, the plant steps. Nothing is shared between
runs, nothing is vectorized: slow (about 1 s a run), and the yardstick that
``batch_engine`` must match to round-off (``--engine loop``).
"""

import numpy as np

from .batch_engine import ModeRuns
from ..control.tracking_controller import TrackingController
from ..core.disturbances import WaterPlant


def fly_run(trajectories, start_state, conditions, water_seed, model, period_s,
            final_index, gains, noise, history_stride=0):
    """
    Fly one run's open and closed loop; return ``(open ModeRuns, closed ModeRuns)``, n = 1.

    ``trajectories`` ``(open, closed)``; ``conditions`` the run's ``WaterConditions``;
    ``water_seed`` what ``numpy.random.default_rng`` takes for its water (both modes fly
    the same water); ``final_index`` ``(2,)`` the tick of ``t_final`` per mode; ``gains``
    the closed loop's ``GainSchedule``.
    """
    outcomes = []
    for mode, trajectory in enumerate(trajectories):
        plant = WaterPlant(conditions, model, period_s, start_state,
                           np.random.default_rng(water_seed))
        controller = TrackingController(trajectory, period_s, gains, noise, feedback=mode == 1,
                                        start_state=start_state)
        n_final = int(final_index[mode])
        depths, commands = np.empty(n_final + 1), np.empty(n_final)
        depths[0] = plant.state[0]
        for k in range(n_final):
            reading = plant.measure_depth_m()
            commands[k] = controller.command(k * period_s, reading)
            depths[k + 1] = plant.step(commands[k])[0]
        history = None
        if history_stride:
            ticks = np.arange(0, n_final + 1, history_stride)
            history = (depths[ticks][:, np.newaxis],
                       np.append(commands, np.nan)[ticks][:, np.newaxis])
        magnitude = np.abs(commands)
        outcomes.append(ModeRuns(
            plant.state[:, np.newaxis].copy(), np.array([depths.min()]),
            np.array([magnitude.max(initial=0.0)]),
            np.array([float(np.count_nonzero(magnitude >= model.u_max))]), history))
    return tuple(outcomes)
