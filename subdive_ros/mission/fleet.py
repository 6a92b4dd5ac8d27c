"""
A fleet mission: one vehicle per depth, one simulated world, one bag.

``run_fleet`` starts the recorder, each vehicle's planner and controller in its namespace
(``-r __ns:=/sub1``; ``vehicle_process`` ``combined``: one ``vehicle`` process,
``separate``: a ``planner`` and a ``controller`` process) and, once they are all in the
graph, the ``world`` node, which simulates every vehicle and drives the one ``/clock``.
One ``MissionWitness`` per vehicle, each in a thread of its own, flies it as
``run_mission`` flies one; every summary is read from the one bag. The sections of
``config/subdive.yaml`` are renamed ``/**/<node>`` so that they reach namespaced nodes.

Bad input (a bad depth, a repeated or invalid namespace, more than ``MAX_FLEET``
vehicles) raises ``ValueError`` before anything starts. Every process is stopped in
every outcome; a vehicle whose node dies or does not come up is named in the error.
"""

from dataclasses import dataclass
import json
from pathlib import Path
import re
import shutil
import tempfile
import threading
import time

from .plot import plot_bag
from .processes import pick_domain_id, start_node, stop_together, write_params_file
from .runner import _check_depth, check_depth_source, DEFAULT_REAL_TIME_FACTOR, DEFAULT_TIMEOUT_S
from .summary import summarize
from .witness import MissionError, MissionWitness, STARTUP_TIMEOUT_S
from ..core.plan import METHODS

MAX_FLEET = 8
"""Most vehicles ``subdive mission`` flies: one or two processes each, on a 2-core machine."""
FLEET_COMMAND_WAIT_S = 2.0
"""Wall seconds each vehicle's plant waits for its controller's answer (0.5 s alone): with
two processes per vehicle on 2 cores a loaded controller can wait longer than 0.5 s for
the CPU, and a missed answer has the plant free-run a tick on the last command, which
breaks the bit-identity. Only a dead controller makes anyone wait it."""
FLEET_PLAN_WAIT_S = 10.0
"""Wall seconds the world holds the clock for a plan after an ``initial_depth`` (2 s
alone): under heavy load a plan can take longer than 2 s, and a clock that ran on past its
start would have the vehicle fly it from its middle. Only a dead planner makes anyone
wait it."""
FLEET_RECORDER_QUEUE = 20000
"""The recorder's queue per topic [messages] (1000 alone): one recorder serves every
vehicle, and on a loaded machine (load average 23, 4 vehicles) a queue of 1000 overflowed
while it was descheduled (2 messages lost); 20000 is about 4 minutes at 4 vehicles."""
RECORDER_DRAIN_S = 120.0
"""Wall seconds the runner gives the recorder to write what it has queued (30 s alone)."""
VEHICLE_NODES = ('planner', 'controller')
VEHICLE_PROCESSES = {'combined': ('vehicle',), 'separate': VEHICLE_NODES}
"""The node processes of one vehicle per layout: ``vehicle`` runs both nodes in one."""
DEFAULT_VEHICLE_PROCESS = 'combined'
"""The layout ``subdive mission`` uses: one DDS participant per vehicle instead of two, the
same results to the bit, and 8-32 % less CPU per vehicle tick in ``bench/bench_fleet.py``'s
alternating runs (README, Scaling)."""
VEHICLE_TOPICS = ('depth', 'state', 'u_ref', 'reference', 'plan', 'plan_in_force')
_NAMESPACE = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')


def fleet_namespaces(count, namespaces=None):
    """
    Return the namespaces of ``count`` vehicles (default ``sub1`` .. ``subN``), checked.

    Raises ``ValueError`` for more than ``MAX_FLEET``, a count that does not match the
    names given, an invalid name or a repeated one.
    """
    if not 1 <= count <= MAX_FLEET:
        raise ValueError(f'{count} vehicles: a fleet mission flies 1 to {MAX_FLEET}')
    names = [f'sub{index + 1}' for index in range(count)] if namespaces is None else [
        name.strip('/') for name in namespaces]
    if len(names) != count:
        raise ValueError(f'{len(names)} namespaces for {count} depths')
    for name in names:
        if not _NAMESPACE.match(name):
            raise ValueError(f'namespace {name!r} is not a ROS name (a letter, then letters, '
                             'digits or _)')
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ValueError(f'namespace repeated: {", ".join(repeated)}')
    return names


@dataclass
class FleetSummary:
    """
    What a fleet mission did: one ``MissionSummary`` per vehicle, with its namespace.

    ``missed_answers``: per vehicle, the ticks its plant waited for in vain (0: in
    lockstep throughout, so the result is the vehicle's alone, to the bit).
    """

    namespaces: list
    vehicles: list
    wall_time_s: float
    missed_answers: list
    bag_path: str = ''
    plot_path: str = ''

    def to_dict(self):
        """Return the JSON-ready summary: ``vehicles`` (a single mission's keys + namespace)."""
        return {'vehicles': [dict(summary.to_dict(), namespace=f'/{name}', missed_answers=missed)
                             for name, summary, missed in zip(self.namespaces, self.vehicles,
                                                              self.missed_answers)],
                'wall_time_s': self.wall_time_s, 'bag_path': self.bag_path,
                'plot_path': self.plot_path}

    def report(self):
        """Return the human-readable summary, vehicle by vehicle."""
        lines = []
        for name, summary, missed in zip(self.namespaces, self.vehicles, self.missed_answers):
            lines += [f'/{name}: {line}' for line in summary.report().splitlines()]
            lines.append(f'/{name}: answers the plant missed (lockstep broken): {missed}')
        lines.append(f'fleet of {len(self.vehicles)}: wall time {self.wall_time_s:.2f} s'
                     + (f', plot {self.plot_path}' if self.plot_path else ''))
        return '\n'.join(lines)

    def to_json(self):
        """Return the summary as one JSON line."""
        return json.dumps(self.to_dict())


def fleet_params_file(path, namespaces, depths_m, real_time_factor, method, bag_path,
                      depth_source='depth'):
    """Write the fleet's parameter file: the config, per-node sections as ``/**/<node>``."""
    import yaml
    topics = [f'/{name}/{topic}' for name in namespaces for topic in VEHICLE_TOPICS]
    write_params_file(path, {'planner': {'method': method, 'depth_source': depth_source},
                             'controller': {'depth_source': depth_source},
                             'plant': {'command_wait_s': FLEET_COMMAND_WAIT_S,
                                       'plan_wait_s': FLEET_PLAN_WAIT_S},
                             'recorder': {'bag_path': str(bag_path), 'status_period_s': 0.1,
                                          'queue_depth': FLEET_RECORDER_QUEUE,
                                          'topics': topics + ['/diagnostics']}})
    with open(path, encoding='utf-8') as stream:
        params = yaml.safe_load(stream)
    for node in ('planner', 'controller', 'plant'):
        params[f'/**/{node}'] = params.pop(node)
    params['world'] = {'ros__parameters': {
        'vehicles': list(namespaces), 'initial_depths_m': [float(d) for d in depths_m],
        'real_time_factor': float(real_time_factor)}}
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(params, stream, sort_keys=False)
    return path


def run_fleet(depths_m, namespaces=None, bag_dir=None, plot_path=None,
              real_time_factor=DEFAULT_REAL_TIME_FACTOR, domain_id=None, method='fitted',
              timeout_s=DEFAULT_TIMEOUT_S, settle_s=1.0, log_dir=None, depth_source='depth',
              vehicle_process=DEFAULT_VEHICLE_PROCESS):
    """
    Fly one vehicle per depth of ``depths_m`` in one world; return a ``FleetSummary``.

    Arguments as ``run_mission``'s; ``namespaces`` default ``sub1`` .. ``subN``;
    ``vehicle_process`` one of ``VEHICLE_PROCESSES`` (the result is the same). Raises
    ``ValueError`` for bad input (nothing started), ``MissionError`` if a vehicle's
    mission does not complete (every process stopped anyway).
    """
    for depth_m in depths_m:
        _check_depth(depth_m)
    names = fleet_namespaces(len(depths_m), namespaces)
    if method not in METHODS:
        raise ValueError(f'method must be one of {", ".join(METHODS)}, not {method!r}')
    check_depth_source(depth_source)
    if vehicle_process not in VEHICLE_PROCESSES:
        raise ValueError(f'vehicle_process must be one of {", ".join(VEHICLE_PROCESSES)}, '
                         f'not {vehicle_process!r}')
    wall_start = time.monotonic()
    domain_id = pick_domain_id() if domain_id is None else int(domain_id)
    scratch = Path(tempfile.mkdtemp(prefix='subdive_fleet_'))
    bag_path = Path(bag_dir) if bag_dir is not None else scratch / 'bag'
    try:
        if bag_path.exists():
            raise ValueError(f'bag directory {bag_path} exists already')
        log_path = Path(log_dir) if log_dir is not None else scratch / 'logs'
        log_path.mkdir(parents=True, exist_ok=True)
        params_file = fleet_params_file(scratch / 'fleet.yaml', names, depths_m,
                                        real_time_factor, method, bag_path, depth_source)
        outcomes = _fly(names, VEHICLE_PROCESSES[vehicle_process], depths_m, params_file,
                        domain_id, log_path, timeout_s, settle_s, wall_start)
        summaries = [summarize(outcome, bag_path, depth_m, real_time_factor, wall_start,
                               namespace=f'/{name}')
                     for name, depth_m, outcome in zip(names, depths_m, outcomes)]
        missed = [int(outcome['runner'].statuses.get('plant', (0, {}))[1].get(
            'missed_answers', -1)) for outcome in outcomes]
        fleet = FleetSummary(names, summaries, time.monotonic() - wall_start, missed)
        if bag_dir is not None:
            fleet.bag_path = str(bag_path)
        if plot_path is not None:
            plot_bag(bag_path, plot_path)
            fleet.plot_path = str(plot_path)
        return fleet
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _fly(names, vehicle_nodes, depths_m, params_file, domain_id, log_path, timeout_s, settle_s,
         wall_start):
    """Start the fleet's processes (``vehicle_nodes`` per vehicle), fly, stop; the outcomes."""
    processes = {}
    witnesses = []
    try:
        processes['recorder'] = start_node('recorder', params_file, domain_id, log_path)
        for name in names:
            for node in vehicle_nodes:
                processes[f'/{name}/{node}'] = start_node(
                    node, params_file, domain_id, log_path, log_name=f'{name}_{node}.log',
                    ros_args=('-r', f'__ns:=/{name}'))
        for name in names:
            witness = MissionWitness(domain_id, namespace=f'/{name}').__enter__()
            witnesses.append(witness)
            witness.processes = processes
        startup = wall_start + min(STARTUP_TIMEOUT_S, timeout_s)
        for name, witness in zip(names, witnesses):
            _as_vehicle(name, witness.wait_nodes_up, startup)
        processes['world'] = start_node('world', params_file, domain_id, log_path)
        outcomes = _fly_all(names, depths_m, witnesses, timeout_s, settle_s, wall_start,
                            lambda: stop_together([processes['world']]))
        stop_together([processes['world']])
        stop_together([processes[f'/{name}/{node}'] for name in names
                       for node in vehicle_nodes])
        witnesses[0].wait_recorder_drained(timeout_s=RECORDER_DRAIN_S)
        for witness in witnesses:
            witness.take_witnessed()
        stop_together([processes['recorder']])
        return outcomes
    finally:
        stop_together(list(processes.values()))
        for witness in witnesses:
            witness.__exit__(None, None, None)


def _as_vehicle(name, call, *args):
    """
    Run ``call(*args)``; a ``MissionError`` says which vehicle it was.

    The vehicle whose node died (``/sub2/planner exited ...``, seen by any witness), else
    the one whose witness failed; a shared node (world, recorder) is no vehicle's.
    """
    try:
        return call(*args)
    except MissionError as error:
        text = str(error)
        if text.startswith(('world ', 'recorder ')):
            raise
        vehicle = text.split(' ')[0].rpartition('/')[0] if text.startswith('/') else f'/{name}'
        raise MissionError(f'vehicle {vehicle}: {text}') from error


def _fly_all(names, depths_m, witnesses, timeout_s, settle_s, wall_start, on_failure):
    """
    Fly every vehicle's maneuver at once (a thread each); return their outcomes in order.

    The first failure calls ``on_failure`` (which stops the world, so that every other
    vehicle's wait ends at once) and is the error raised. Interrupted (SIGTERM, Ctrl-C),
    the threads are abandoned to the caller's cleanup.
    """
    outcomes, errors = [None] * len(names), []
    lock, abandoned = threading.Lock(), threading.Event()

    def fly(index):
        try:
            outcomes[index] = _as_vehicle(names[index], witnesses[index].fly, depths_m[index],
                                          timeout_s, settle_s, wall_start)
        except MissionError as error:
            with lock:
                errors.append(error)
                first = len(errors) == 1
            if first:
                on_failure()
        except Exception:  # noqa: B902 -- the witness torn down under it (see below)
            if not abandoned.is_set():
                raise

    threads = [threading.Thread(target=fly, args=(index,), name=f'fly_{name}')
               for index, name in enumerate(names)]
    for thread in threads:
        thread.start()
    try:
        for thread in threads:
            thread.join()
    except BaseException:  # SIGTERM (SystemExit) or Ctrl-C: the caller stops every process
        abandoned.set()  # and closes the witnesses, whose threads then end without a word
        raise
    if errors:
        raise errors[0]
    return outcomes
