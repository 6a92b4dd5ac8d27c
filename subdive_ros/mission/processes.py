"""
The mission's node processes: their environment, parameters, start and stop.

Each node runs as its own process (``python -c 'from subdive_ros.nodes.<name>_node import
main; ...' --ros-args --params-file ...``; the file sets ``use_sim_time``), DDS kept on loopback
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a domain of its own. Public for tests and
benchmarks that run the nodes themselves (fault injection, soak): ``start_node`` /
``start_nodes`` and ``stop_node`` / ``stop_nodes``, with ``write_params_file`` for their
parameters.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from ..core.fitted_laws import default_laws_path

CONFIG_FILE_NAME = 'subdive.yaml'
DISCOVERY_PROFILE = 'fastdds_discovery.xml'
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
"""Where Fast DDS 2 (Jazzy) and 3 look for the default XML profile."""
NODES = ('recorder', 'planner', 'controller', 'plant')
"""The four nodes, in the runner's start order (the time source last)."""
STOP_ORDER = (('plant',), ('controller', 'planner'), ('recorder',))
"""Who is stopped when: the streams' source first, the recorder last; a group together."""
STOP_TIMEOUTS_S = (15.0, 5.0)


def config_file(name=CONFIG_FILE_NAME):
    """
    Return the path of ``config/<name>`` where the package's data files are installed.

    The same lookup as ``fitted_laws.default_laws_path`` (ament index, source tree, pip
    prefix): the YAML files are installed side by side.
    """
    path = default_laws_path().with_name(name)
    if not path.is_file():
        raise FileNotFoundError(f'{name} not found beside {default_laws_path()}')
    return path


def pick_domain_id():
    """Return ``ROS_DOMAIN_ID`` if set, else one from the pid (runs side by side differ)."""
    value = os.environ.get('ROS_DOMAIN_ID', '')
    return int(value) if value.strip().isdigit() else 150 + os.getpid() % 80


def dds_environment():
    """
    Return the environment DDS needs here: discovery on loopback, the runner's profile.

    The Fast DDS profile (``config/fastdds_discovery.xml``: faster re-announcements, for
    a start-up that does not wait 3 s on a missed discovery) unless one is set already.
    """
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    if not any(os.environ.get(name) for name in PROFILE_VARIABLES):
        env.update(dict.fromkeys(PROFILE_VARIABLES, str(config_file(DISCOVERY_PROFILE))))
    return env


def _node_environment(domain_id):
    """Return the environment of a node process: ``dds_environment``, the mission's domain."""
    env = dict(os.environ)
    env.update(dds_environment())
    env.update({'ROS_DOMAIN_ID': str(domain_id), 'PYTHONUNBUFFERED': '1'})
    return env


def write_params_file(path, overrides, use_sim_time=True):
    """
    Write ``config/subdive.yaml`` with ``{node: {parameter: value}}`` overrides to ``path``.

    One file rather than ``--params-file`` plus ``-p``: rclpy (Jazzy) gives the file
    precedence over ``-p`` for the parameters it names under a node, so a ``-p`` for one
    of them is silently lost. ``use_sim_time`` is set for every node (``/**``): ``False``
    for the wall clock; ``start_node`` passes no ``-p`` of its own, which would override
    the wildcard.
    """
    import yaml
    with open(config_file(), encoding='utf-8') as stream:
        params = yaml.safe_load(stream)
    for node, values in overrides.items():
        params.setdefault(node, {}).setdefault('ros__parameters', {}).update(values)
    params.setdefault('/**', {}).setdefault('ros__parameters', {})['use_sim_time'] = (
        use_sim_time)
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(params, stream, sort_keys=False)
    return path


def start_node(name, params_file, domain_id, log_path, log_name=None, ros_args=(),
               environment=None, command_prefix=()):
    """
    Start one node process with the mission's parameter file; return the ``Popen``.

    ``name`` is one of ``NODES`` (or ``world``); its output (stdout and stderr) goes to
    ``log_path / log_name`` (default ``<name>.log``; give a restarted node a name of its
    own to keep the first log), kept on the ``Popen`` as ``log_path``. ``ros_args`` are
    appended after ``--ros-args`` (``('-r', '__ns:=/sub1')`` for a vehicle's node);
    ``environment`` updates the node's environment last (a test's own DDS settings);
    ``command_prefix`` runs it under another command (``ip netns exec HOST``).
    """
    command = [*command_prefix, sys.executable, '-c',
               f'import sys; from subdive_ros.nodes.{name}_node import main; sys.exit(main())',
               '--ros-args', '--params-file', str(params_file), *ros_args]
    log_file = Path(log_path) / (log_name or f'{name}.log')
    log = open(log_file, 'w', encoding='utf-8')
    try:
        env = _node_environment(domain_id)
        env.update(environment or {})
        process = subprocess.Popen(command, env=env, stdout=log,
                                   stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    finally:
        log.close()
    process.log_path = log_file
    return process


def start_nodes(params_file, domain_id, log_path, names=NODES):
    """
    Start the node processes ``names`` (default all four); return ``{name: Popen}``.

    DDS on loopback in domain ``domain_id``, parameters from ``params_file`` (see
    ``write_params_file``), one log per node in ``log_path``. If one fails to start, the
    ones already started are stopped before the error propagates. The caller stops them
    with ``stop_nodes`` (in a ``finally``).
    """
    processes = {}
    try:
        for name in names:
            processes[name] = start_node(name, params_file, domain_id, log_path)
    except BaseException:
        stop_nodes(processes)
        raise
    return processes


def stop_nodes(processes, before_recorder=None):
    """
    Stop every process of ``{name: Popen}`` in ``STOP_ORDER`` (then any other); return codes.

    A group of ``STOP_ORDER`` is stopped together (``stop_together``); already-exited
    processes are only reaped. ``before_recorder`` is called once every other node is
    stopped: the runner waits there until the recorder's counts stop moving (everything
    published is written). Returns ``{name: exit status}``.
    """
    known = {name for group in STOP_ORDER for name in group}
    codes = {}
    for group in STOP_ORDER + (tuple(n for n in processes if n not in known),):
        names = [name for name in group if name in processes]
        if 'recorder' in names and before_recorder is not None:
            before_recorder()
        codes.update(zip(names, stop_together([processes[name] for name in names])))
    return codes


def stop_node(process):
    """Stop one process (SIGINT, then SIGTERM, then SIGKILL); return its exit status."""
    return stop_together([process])[0]


def stop_together(processes):
    """
    Stop processes at once: SIGINT to all, then SIGTERM, then SIGKILL; return exit statuses.

    Each signal goes to those still running and is given ``STOP_TIMEOUTS_S`` in all (not
    each): stopping three nodes takes as long as the slowest, not the sum.
    """
    for signum, timeout_s in zip((signal.SIGINT, signal.SIGTERM), STOP_TIMEOUTS_S):
        running = [process for process in processes if process.poll() is None]
        for process in running:
            process.send_signal(signum)
        deadline = time.monotonic() + timeout_s
        for process in running:
            try:
                process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    for process in processes:
        if process.poll() is None:
            process.kill()
    return [process.wait() for process in processes]


def rss_kib(pid):
    """Return a process's resident set size [KiB] from ``/proc/<pid>/status``."""
    with open(f'/proc/{pid}/status', encoding='ascii') as status:
        for line in status:
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    raise RuntimeError(f'no VmRSS for process {pid}')


def log_tail(process, lines=15):
    """Return the last lines of a node's output."""
    try:
        text = Path(process.log_path).read_text(encoding='utf-8', errors='replace')
    except OSError:
        return ''
    return '\n'.join(text.splitlines()[-lines:])
