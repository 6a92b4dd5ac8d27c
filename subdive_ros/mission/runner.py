"""
The launch-free mission runner: four node processes, one surfacing maneuver, a summary.

``run_mission`` starts ``recorder``, ``planner`` and ``controller`` as processes
(``processes.start_node``), then the plant: the time source starts last, so that a
running clock does not take the CPU from nodes still importing and discovering. Its
witness (``witness.MissionWitness``) waits on events, never on fixed sleeps: every node
ready on ``/diagnostics``, the lockstep on. It publishes the initial depth, follows
simulated time past ``plan start + t_f + settle_s``, and stops the nodes (plant first, so
that the streams end; the recorder last, once its counts stop moving; SIGINT, then
SIGTERM, then SIGKILL), in every outcome. It returns the ``MissionSummary`` read from
the bag, whose ``lost_messages`` compares, byte for byte, what the witness received over
DDS from the plan on with what the bag holds.
"""

import math
from pathlib import Path
import shutil
import tempfile
import time

from .plot import plot_mission
from .processes import NODES, pick_domain_id, start_node, stop_nodes, write_params_file
from .summary import summarize
from .witness import MissionError, MissionWitness, STARTUP_TIMEOUT_S
from ..core.model import DEEPEST_OCEAN_M
from ..core.plan import METHODS

DEFAULT_REAL_TIME_FACTOR = 200.0
DEPTH_SOURCES = ('depth', 'pressure', 'odometry')
"""The nodes' ``depth_source`` values (``control.depth_sources.SOURCES``, below this layer)."""
DEFAULT_TIMEOUT_S = 300.0


def run_mission(depth_m=100.0, bag_dir=None, plot_path=None,
                real_time_factor=DEFAULT_REAL_TIME_FACTOR, domain_id=None, method='fitted',
                timeout_s=DEFAULT_TIMEOUT_S, settle_s=1.0, log_dir=None, plant_parameters=None,
                depth_source='depth', parameters=None, wall_clock=False):
    """
    Fly one surfacing maneuver from ``depth_m`` [m] in the four-node pipeline.

    ``bag_dir``: the bag directory to create (default: a temporary one, removed after);
    ``plot_path``: a PNG of depth, velocity, acceleration and u against time, from the
    bag; ``real_time_factor``: the plant's pacing (0: as fast as the handshake allows);
    ``domain_id``: default ``pick_domain_id()``; ``timeout_s``: wall bound for the whole
    run; ``log_dir``: where the nodes' output goes (default: temporary);
    ``plant_parameters``: more plant parameters (a fleet's waits, to compare);
    ``depth_source``: where controller and planner read the depth (``depth``, ``pressure``
    or ``odometry``, all of which the plant publishes); ``parameters``: more
    ``{node: {parameter: value}}`` for the params file (e.g. the controller's ``mode``);
    ``wall_clock``: fly in real time as on a vehicle (``use_sim_time: false`` everywhere,
    the plant on its own timer, ``drive_clock: false``; ``real_time_factor`` unused). Raises
    ``MissionError`` if the mission does not complete; every process is stopped anyway.
    """
    _check_depth(depth_m)
    if method not in METHODS:
        raise ValueError(f'method must be one of {", ".join(METHODS)}, not {method!r}')
    check_depth_source(depth_source)
    wall_start = time.monotonic()
    domain_id = pick_domain_id() if domain_id is None else int(domain_id)
    if bag_dir is not None and Path(bag_dir).exists():
        raise ValueError(f'bag directory {bag_dir} exists already')
    scratch = Path(tempfile.mkdtemp(prefix='subdive_mission_'))
    processes = {}
    try:  # from here on, every outcome removes the scratch directory
        bag_path = Path(bag_dir) if bag_dir is not None else scratch / 'bag'
        log_path = Path(log_dir) if log_dir is not None else scratch / 'logs'
        log_path.mkdir(parents=True, exist_ok=True)
        overrides = {
            'plant': {'real_time_factor': float(real_time_factor),
                      'initial_depth_m': float(depth_m), **(plant_parameters or {})},
            'planner': {'method': method, 'depth_source': depth_source},
            'controller': {'depth_source': depth_source},
            'recorder': {'bag_path': str(bag_path), 'status_period_s': 0.1}}
        if wall_clock:
            overrides['plant']['drive_clock'] = False
            real_time_factor = 1.0
        for node, values in (parameters or {}).items():
            overrides.setdefault(node, {}).update(values)
        params_file = write_params_file(scratch / 'mission.yaml', overrides,
                                        use_sim_time=not wall_clock)
        with MissionWitness(domain_id) as runner:
            runner.processes = processes
            startup = wall_start + min(STARTUP_TIMEOUT_S, timeout_s)
            for name in NODES:
                if name == 'plant':
                    runner.wait_nodes_up(startup)
                processes[name] = start_node(name, params_file, domain_id, log_path)
            outcome = runner.fly(depth_m, timeout_s, settle_s, wall_start)
            stop_nodes(processes, runner.finish)
        summary = summarize(outcome, bag_path, depth_m, real_time_factor, wall_start)
        summary.clock = 'wall' if wall_clock else 'simulated'
        summary.node_pids = {name: process.pid for name, process in processes.items()}
        if bag_dir is not None:
            summary.bag_path = str(bag_path)
        if plot_path is not None:
            plot_mission(bag_path, plot_path, summary)
            summary.plot_path = str(plot_path)
        return summary
    except MissionError as error:
        error.node_pids = {name: process.pid for name, process in processes.items()}
        raise
    finally:
        stop_nodes(processes)
        shutil.rmtree(scratch, ignore_errors=True)


def check_depth_source(depth_source):
    """Raise ``ValueError`` unless ``depth_source`` is one the nodes read."""
    if depth_source not in DEPTH_SOURCES:
        raise ValueError(f'depth source must be one of {", ".join(DEPTH_SOURCES)}, '
                         f'not {depth_source!r}')


def _check_depth(depth_m):
    """Raise ``ValueError`` unless ``0 < depth_m <= DEEPEST_OCEAN_M`` and finite."""
    if not (isinstance(depth_m, (int, float)) and math.isfinite(depth_m)
            and 0.0 < depth_m <= DEEPEST_OCEAN_M):
        raise ValueError(f'depth must be a finite number in (0, {DEEPEST_OCEAN_M:g}] m, '
                         f'not {depth_m!r}')
