"""
The launch-free mission runner: four node processes, one surfacing maneuver, a summary.

``run_mission`` starts ``recorder``, ``planner``, ``controller`` and ``plant`` as separate
processes (``python -c 'from subdive_ros.<name>_node import main; ...' --ros-args
--params-file config/subdive.yaml -p use_sim_time:=true``), DDS kept on loopback
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a domain of its own. Its own node (a
private context) waits on events, never on fixed sleeps. The plant, the time source,
starts last, once the others are in the graph: a clock running from the start would have
the lockstep (or the plant's free run) take the two cores while the others import and
discover (it made start-up take 4-5 s). Then it waits for the planner and the plant
matched on ``initial_depth``, the plant's lockstep ``on`` (the controller answers its
ticks), the planner's ``clock: running`` and the recorder ``ready`` on ``/diagnostics``
(each node reports these at once), publishes the initial depth, takes the plan, follows
simulated time (the stamps of those reports) until it passes ``plan start + t_f +
settle_s``, stops the nodes (plant first, so the streams end; then controller and planner
together; the recorder last, once its counts stop moving; SIGINT, then SIGTERM, then
SIGKILL), reads the bag back and returns a ``MissionSummary``.

Every process is stopped in every outcome (``try``/``finally``). The runner subscribes
to every recorded topic with ``raw=True`` (the streams without a callback: read out of
their DDS queues as it waits): what it received over DDS from the plan on
(the maneuver; before it, a publisher may not yet have matched the recorder's
subscriptions even though the recorder sees the publisher) must be, byte for byte, in
the bag (``lost_messages``).

The process helpers are public for tests and benchmarks that run the nodes themselves
(fault injection, soak): ``start_node`` / ``start_nodes`` and ``stop_node`` /
``stop_nodes``, with ``write_params_file`` for their parameters.
"""

from collections import Counter
from dataclasses import asdict, dataclass, field
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

from .arguments import (DEEPEST_OCEAN_M, depth_arg, domain_id_arg, positive_arg,
                        real_time_factor_arg)
from .fitted_laws import default_laws_path
from .plan import METHODS

CONFIG_FILE_NAME = 'subdive.yaml'
DISCOVERY_PROFILE = 'fastdds_discovery.xml'
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
"""Where Fast DDS 2 (Jazzy) and 3 look for the default XML profile."""
NODES = ('recorder', 'planner', 'controller', 'plant')
"""The four nodes, in the runner's start order (the time source last)."""
STOP_ORDER = (('plant',), ('controller', 'planner'), ('recorder',))
"""Who is stopped when: the streams' source first, the recorder last; a group together."""
STREAM_TOPICS = ('depth', 'state', 'u_ref', 'reference')
RECORDED_TOPICS = ('depth', 'state', 'u_ref', 'reference', 'plan', '/diagnostics')
DEFAULT_REAL_TIME_FACTOR = 200.0
DEFAULT_TIMEOUT_S = 300.0
STARTUP_TIMEOUT_S = 90.0
STOP_TIMEOUTS_S = (15.0, 5.0)
QUEUE_DEPTH = 100000
GRAPH_POLL_S = 0.05
"""How often the runner's waits look again [s, wall]: the ROS graph notifies nobody, and
the witness is read out at each look."""


class MissionError(RuntimeError):
    """The mission could not run to its end (a node died, an event never came)."""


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


@dataclass
class MissionSummary:
    """
    What one mission did, read back from the bag (times in simulated seconds).

    ``surfacing_time_s`` is counted from the plan start until ``|depth| < 0.1 m`` for
    good; ``final_*`` is the last state sample, at or after ``plan start + t_f + settle``;
    ``max_abs_u`` is over every recorded ``u_ref``. ``bag_counts``: messages per topic in
    the bag; ``received_counts``: what the runner received over DDS;
    ``lost_messages``: messages the runner received from the plan on that the bag lacks
    (0 everywhere: nothing lost). ``achieved_real_time_factor``: simulated over wall
    seconds during the maneuver.
    """

    depth_m: float
    method: str
    t_f_s: float
    k_per_s: float
    plan_start_s: float
    surfacing_time_s: float
    final_depth_m: float
    final_velocity_mps: float
    final_acceleration_mps2: float
    max_abs_u: float
    max_abs_u_received: float
    u_max: float
    real_time_factor: float
    achieved_real_time_factor: float
    wall_time_s: float
    startup_wall_s: float
    maneuver_wall_s: float
    bag_counts: dict
    received_counts: dict
    lost_messages: dict
    bag_path: str = ''
    plot_path: str = ''
    node_pids: dict = field(default_factory=dict)
    plan_fields: dict = field(default_factory=dict, repr=False)
    received: dict = field(default_factory=dict, repr=False)

    def to_dict(self):
        """Return the JSON-ready summary (without the raw messages)."""
        data = asdict(self)
        data.pop('received')
        return _json_safe(data)

    def report(self):
        """Return the human-readable summary."""
        counts = ', '.join(f'{t} {n}' for t, n in self.bag_counts.items())
        lost = sum(self.lost_messages.values())
        return '\n'.join([
            f'mission from {self.depth_m:g} m: method {self.method}, t_f = {self.t_f_s:.3f} s'
            + ('' if math.isnan(self.k_per_s) else f', k = {self.k_per_s:.6g} 1/s'),
            f'surfaced (|depth| < 0.1 m) after {self.surfacing_time_s:.2f} s',
            f'final depth {self.final_depth_m:+.3e} m, velocity {self.final_velocity_mps:+.3e}'
            f' m/s, acceleration {self.final_acceleration_mps2:+.3e} m/s^2',
            f'max |u_ref| {self.max_abs_u:.6e} m/s^3 (u_max {self.u_max:.6e})',
            f'wall time {self.wall_time_s:.2f} s (start-up {self.startup_wall_s:.2f} s, '
            f'maneuver {self.maneuver_wall_s:.2f} s), real-time factor {self.real_time_factor:g}'
            f' (achieved {self.achieved_real_time_factor:.1f})',
            f'bag {self.bag_path or "(temporary)"}: {counts}; lost messages: {lost}'])


def _json_safe(value):
    """Replace non-finite floats (NaN: not reached, no such field) by ``None``, recursively."""
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def run_mission(depth_m=100.0, bag_dir=None, plot_path=None,
                real_time_factor=DEFAULT_REAL_TIME_FACTOR, domain_id=None, method='fitted',
                timeout_s=DEFAULT_TIMEOUT_S, settle_s=1.0, log_dir=None):
    """
    Fly one surfacing maneuver from ``depth_m`` [m] in the four-node pipeline.

    ``bag_dir``: the bag directory to create (default: a temporary one, removed after);
    ``plot_path``: a PNG of depth, velocity, acceleration and u against time, from the
    bag; ``real_time_factor``: the plant's pacing (0: as fast as the handshake allows);
    ``domain_id``: default ``pick_domain_id()``; ``timeout_s``: wall bound for the whole
    run; ``log_dir``: where the nodes' output goes (default: temporary). Raises
    ``MissionError`` if the mission does not complete; every process is stopped anyway.
    """
    _check_depth(depth_m)
    if method not in METHODS:
        raise ValueError(f'method must be one of {", ".join(METHODS)}, not {method!r}')
    wall_start = time.monotonic()
    domain_id = pick_domain_id() if domain_id is None else int(domain_id)
    scratch = Path(tempfile.mkdtemp(prefix='subdive_mission_'))
    bag_path = Path(bag_dir) if bag_dir is not None else scratch / 'bag'
    if bag_path.exists():
        raise ValueError(f'bag directory {bag_path} exists already')
    log_path = Path(log_dir) if log_dir is not None else scratch / 'logs'
    log_path.mkdir(parents=True, exist_ok=True)
    params_file = write_params_file(scratch / 'mission.yaml', {
        'plant': {'real_time_factor': float(real_time_factor),
                  'initial_depth_m': float(depth_m)},
        'planner': {'method': method},
        'recorder': {'bag_path': str(bag_path), 'status_period_s': 0.1}})
    processes = {}
    try:
        with _RunnerNode(domain_id) as runner:
            runner.processes = processes
            startup = wall_start + min(STARTUP_TIMEOUT_S, timeout_s)
            for name in NODES:
                if name == 'plant':
                    runner.wait_nodes_up(startup)
                processes[name] = start_node(name, params_file, domain_id, log_path)
            outcome = runner.fly(depth_m, timeout_s, settle_s, wall_start)
            stop_nodes(processes, runner.finish)
        summary = _summarize(outcome, bag_path, depth_m, real_time_factor, wall_start)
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


def _check_depth(depth_m):
    """Raise ``ValueError`` unless ``0 < depth_m <= DEEPEST_OCEAN_M`` and finite."""
    if not (isinstance(depth_m, (int, float)) and math.isfinite(depth_m)
            and 0.0 < depth_m <= DEEPEST_OCEAN_M):
        raise ValueError(f'depth must be a finite number in (0, {DEEPEST_OCEAN_M:g}] m, '
                         f'not {depth_m!r}')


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


def write_params_file(path, overrides):
    """
    Write ``config/subdive.yaml`` with ``{node: {parameter: value}}`` overrides to ``path``.

    One file rather than ``--params-file`` plus ``-p``: rclpy (Jazzy) gives the file
    precedence over ``-p``, so a ``-p`` for a parameter the file sets is silently lost.
    """
    import yaml
    with open(config_file(), encoding='utf-8') as stream:
        params = yaml.safe_load(stream)
    for node, values in overrides.items():
        params.setdefault(node, {}).setdefault('ros__parameters', {}).update(values)
    params.setdefault('/**', {}).setdefault('ros__parameters', {})['use_sim_time'] = True
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(params, stream, sort_keys=False)
    return path


def start_node(name, params_file, domain_id, log_path, log_name=None):
    """
    Start one node process with the mission's parameter file; return the ``Popen``.

    ``name`` is one of ``NODES``; its output (stdout and stderr) goes to
    ``log_path / log_name`` (default ``<name>.log``; give a restarted node a name of its
    own to keep the first log), kept on the ``Popen`` as ``log_path``.
    """
    command = [sys.executable, '-c',
               f'import sys; from subdive_ros.{name}_node import main; sys.exit(main())',
               '--ros-args', '--params-file', str(params_file), '-p', 'use_sim_time:=true']
    log_file = Path(log_path) / (log_name or f'{name}.log')
    log = open(log_file, 'w', encoding='utf-8')
    try:
        process = subprocess.Popen(command, env=_node_environment(domain_id), stdout=log,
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


def _log_tail(process, lines=15):
    """Return the last lines of a node's output."""
    try:
        text = Path(process.log_path).read_text(encoding='utf-8', errors='replace')
    except OSError:
        return ''
    return '\n'.join(text.splitlines()[-lines:])


class SpunNode:
    """
    One rclpy node in a private context of its own, spun in a daemon thread.

    A context manager: ``__enter__`` starts the context (``dds_environment``: discovery on
    this machine; ``domain_id``), makes the node ``node_name`` and the endpoints that a
    subclass makes in ``_create_endpoints``, and spins; ``__exit__`` undoes it all. The
    mission runner and the tests' probes are such nodes.
    """

    def __init__(self, node_name, domain_id):
        self.node_name = node_name
        self.domain_id = domain_id

    def __enter__(self):
        """Start the context, the node and its spinning thread."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from .node_runtime import LeanNode
        updates = dds_environment()
        saved = {name: os.environ.get(name) for name in updates}
        os.environ.update(updates)
        try:
            self.context = rclpy.Context()
            rclpy.init(context=self.context, domain_id=self.domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
            try:  # the DDS participant, which reads the profile, comes with the first node
                self.node = LeanNode(self.node_name, context=self.context)
            except BaseException:
                rclpy.try_shutdown(context=self.context)
                raise
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name)
                else:
                    os.environ[name] = value
        try:
            self._create_endpoints()
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
            self._thread = threading.Thread(target=self._spin, daemon=True,
                                            name=self.node_name)
            self._thread.start()
        except BaseException:
            rclpy.try_shutdown(context=self.context)
            raise
        return self

    def __exit__(self, *exc_info):
        """Stop spinning, destroy the node, shut the context down."""
        import rclpy
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=5.0)

    def _spin(self):
        from rclpy.executors import ExternalShutdownException
        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def _create_endpoints(self):
        """Make the node's publishers and subscriptions (a subclass's job)."""
        raise NotImplementedError


class _RunnerNode(SpunNode):
    """
    The runner's own rclpy node: what the mission needs to see, over DDS.

    The plan and ``/diagnostics`` come to callbacks (their reports say when the nodes are
    ready and, stamped by the recorder's and the plant's clocks, what the simulated time
    is). The streams, several messages a tick, are witnessed by the subscriptions of a
    second node that is never spun: ``take_witnessed`` reads their DDS queues out while
    the runner waits (at least every ``GRAPH_POLL_S``) and at the end, rather than one
    Python callback per message, which took a fifth of the pipeline's CPU.
    """

    def __init__(self, domain_id):
        super().__init__('mission_runner', domain_id)
        self.processes = {}
        self._condition = threading.Condition()
        self.raw = {topic: [] for topic in RECORDED_TOPICS}
        self.statuses = {}
        self.plan = None
        self.recorder_counts = []
        self._matched = 0

    def _create_endpoints(self):
        from rclpy.event_handler import PublisherEventCallbacks
        from rclpy.qos import HistoryPolicy, QoSProfile
        from std_msgs.msg import Float64

        from . import interfaces as ifc
        from .node_runtime import LeanNode
        from .recorder_node import message_class
        types = {'depth': 'std_msgs/msg/Float64', 'u_ref': 'std_msgs/msg/Float64',
                 'state': 'trajectory_msgs/msg/JointTrajectory',
                 'reference': 'trajectory_msgs/msg/JointTrajectory',
                 'plan': 'sensor_msgs/msg/JointState',
                 '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
        self.types = {topic: message_class(name) for topic, name in types.items()}
        self._witness = LeanNode('mission_witness', context=self.context)
        self._witnessed = {}
        for topic in RECORDED_TOPICS:
            base = ifc.LATCHED_QOS if topic == 'plan' else ifc.STREAM_QOS
            qos = QoSProfile(depth=QUEUE_DEPTH, history=HistoryPolicy.KEEP_LAST,
                             reliability=base.reliability, durability=base.durability)
            if topic in STREAM_TOPICS:
                self._witnessed[topic] = self._witness.create_subscription(
                    self.types[topic], topic, lambda _: None, qos, raw=True)
            else:
                self.node.create_subscription(self.types[topic], topic, self._on_raw(topic),
                                              qos, raw=True)
        self.initial_depth_pub = self.node.create_publisher(
            Float64, ifc.INITIAL_DEPTH_TOPIC, ifc.COMMAND_QOS,
            event_callbacks=PublisherEventCallbacks(matched=self._on_matched))

    def _on_matched(self, info):
        with self._condition:
            self._matched = info.current_count
            self._condition.notify_all()

    def _on_raw(self, topic):
        from rclpy.serialization import deserialize_message

        from .interfaces import msg_to_plan_fields, stamp_to_ns
        msg_type = self.types[topic]

        def on_message(data):
            with self._condition:
                self.raw[topic].append(bytes(data))
                if topic == 'plan':
                    self.plan = msg_to_plan_fields(deserialize_message(data, msg_type))
                elif topic == '/diagnostics':
                    msg = deserialize_message(data, msg_type)
                    for status in msg.status:
                        values = {kv.key: kv.value for kv in status.values}
                        self.statuses[status.name] = (stamp_to_ns(msg.header.stamp), values)
                        if status.name == 'recorder':
                            self.recorder_counts.append(
                                {t: v for t, v in values.items()
                                 if t.startswith('/') and t != '/diagnostics'})
                self._condition.notify_all()
        return on_message

    def _wait(self, what, predicate, deadline):
        """
        Wait until ``predicate()`` (under the lock) or raise; fail fast if a node dies.

        The witness is read out at every look (``GRAPH_POLL_S`` at most): a DDS reader
        holds at most 5000 samples (Fast DDS's default limit), 12 s of a stream here.
        """
        with self._condition:
            while not predicate():
                self.take_witnessed()
                for name, process in self.processes.items():
                    if process.poll() is not None:
                        raise MissionError(f'{name} exited ({process.returncode}) while '
                                           f'waiting for {what}:\n{_log_tail(process)}')
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    raise MissionError(f'timed out waiting for {what}')
                self._condition.wait(min(remaining, GRAPH_POLL_S))

    def _subscribers_of(self, topic):
        return {info.node_name for info in self.node.get_subscriptions_info_by_topic(topic)}

    def __exit__(self, *exc_info):
        """Destroy the witness node, then the runner's node and context."""
        self._witness.destroy_node()
        return super().__exit__(*exc_info)

    def take_witnessed(self):
        """Move what the witness subscriptions have queued into ``raw`` (in arrival order)."""
        with self._condition:
            for topic, subscription in self._witnessed.items():
                with subscription.handle:
                    taken = subscription.handle.take_message(subscription.msg_type, True)
                    while taken is not None:
                        self.raw[topic].append(bytes(taken[0]))
                        taken = subscription.handle.take_message(subscription.msg_type, True)

    def _sim_now_ns(self):
        """Return the simulated time [ns] of the latest plant or recorder report."""
        return max(self.statuses.get(name, (0, {}))[0] for name in ('plant', 'recorder'))

    def _reported(self, name, key):
        """Return the value of ``key`` in node ``name``'s last ``/diagnostics`` status."""
        return self.statuses.get(name, (0, {}))[1].get(key)

    def wait_nodes_up(self, deadline):
        """Wait until planner, controller and recorder have made their subscriptions."""
        from . import interfaces as ifc
        self._wait('planner, controller and recorder up', lambda: all(
            name in self._subscribers_of(topic) for name, topic in (
                ('planner', ifc.INITIAL_DEPTH_TOPIC), ('controller', ifc.PLAN_TOPIC),
                ('recorder', ifc.DIAGNOSTICS_TOPIC))), deadline)

    def fly(self, depth_m, timeout_s, settle_s, wall_start):
        """Wait for the nodes, publish the initial depth, follow the maneuver to its end."""
        from std_msgs.msg import Float64
        startup = wall_start + min(STARTUP_TIMEOUT_S, timeout_s)
        deadline = wall_start + timeout_s
        self._wait('planner and plant on initial_depth', lambda: self._matched >= 2 and {
            'planner', 'plant'} <= self._subscribers_of('initial_depth'), startup)
        self._wait('the plant in lockstep with the controller',
                   lambda: self._reported('plant', 'lockstep') == 'on', startup)
        self._wait('the planner on simulated time',
                   lambda: self._reported('planner', 'clock') == 'running', startup)
        self._wait('recorder ready', lambda: self._reported('recorder', 'ready') == 'true',
                   startup)
        self._wait('the witness matched to the streams', lambda: all(
            sub.get_publisher_count() > 0 for sub in self._witnessed.values()), startup)
        self.initial_depth_pub.publish(Float64(data=float(depth_m)))
        self._wait('the plan', lambda: self.plan is not None, startup)
        self.take_witnessed()
        with self._condition:  # the lost-message check covers the maneuver from here on
            self.ready_index = {topic: len(msgs) for topic, msgs in self.raw.items()}
        startup_wall = time.monotonic() - wall_start
        fields, start_ns = self.plan
        if not math.isclose(fields.get('start_depth', math.nan), depth_m, rel_tol=1e-12):
            raise MissionError(f'the plan starts at {fields.get("start_depth")} m, '
                               f'not {depth_m} m')
        end_ns = start_ns + round((_duration_s(fields) + settle_s) * 1e9)
        self._wait('simulated time at the plan start', lambda: self._sim_now_ns() >= start_ns,
                   deadline)
        maneuver_wall = time.monotonic()
        self._wait('the end of the maneuver', lambda: self._sim_now_ns() >= end_ns, deadline)
        maneuver_wall = time.monotonic() - maneuver_wall
        return {'fields': fields, 'start_ns': start_ns, 'end_ns': end_ns,
                'maneuver_wall_s': maneuver_wall, 'startup_wall_s': startup_wall,
                'runner': self}

    def finish(self):
        """Wait for the recorder to write everything, then read out the witness."""
        self.wait_recorder_drained()
        self.take_witnessed()

    def wait_recorder_drained(self, timeout_s=30.0):
        """Wait (bounded) until two recorder reports in a row show the same counts."""
        deadline = time.monotonic() + timeout_s
        with self._condition:
            seen = len(self.recorder_counts)
        try:
            self._wait_quiet(lambda: len(self.recorder_counts) >= seen + 2
                             and self.recorder_counts[-1] == self.recorder_counts[-2],
                             deadline)
        except MissionError:
            pass  # the bag is still closed cleanly; the count check reports any loss

    def _wait_quiet(self, predicate, deadline):
        with self._condition:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self.processes['recorder'].poll() is not None:
                    raise MissionError('recorder did not settle')
                self._condition.wait(min(remaining, 0.5))


def read_bag(bag_path, decode=None):
    """
    Return ``{topic: [(bag timestamp ns, raw bytes, message)]}`` read with rosbags.

    ``decode``: the topics whose messages are deserialized (default all; the others get
    ``None``, which halves the read of a mission's bag).
    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores
    typestore = get_typestore(Stores.ROS2_JAZZY)
    topics = {}
    with Reader(bag_path) as reader:
        for connection, timestamp, raw in reader.messages():
            message = (typestore.deserialize_cdr(raw, connection.msgtype)
                       if decode is None or connection.topic in decode else None)
            topics.setdefault(connection.topic, []).append((timestamp, bytes(raw), message))
    return topics


def _missing(received, recorded):
    """
    Return how many of ``received`` the bag lacks, counted as multisets of raw messages.

    Not by aligning the two in order: the runner may itself drop a message under load,
    and an alignment would then count every message before that gap as lost.
    """
    remaining = Counter(recorded)
    missing = 0
    for raw in received:
        if remaining[raw] > 0:
            remaining[raw] -= 1
        else:
            missing += 1
    return missing


def _duration_s(fields):
    """Return the plan's duration [s] (``interfaces`` imports rclpy: only when flying)."""
    from .interfaces import plan_duration_s
    return plan_duration_s(fields)


def _summarize(outcome, bag_path, depth_m, real_time_factor, wall_start):
    """
    Build the ``MissionSummary`` from the runner's view and the bag read back.

    Its wall time runs from ``wall_start`` to here, the bag read back included.
    """
    import numpy as np

    from .simulation import reach_time_s
    runner, fields, start_ns = outcome['runner'], outcome['fields'], outcome['start_ns']
    bag = read_bag(bag_path, decode=('/state', '/u_ref'))

    def topic_of(name):
        return name if name.startswith('/') else f'/{name}'

    lost = {name: _missing(runner.raw[name][runner.ready_index[name]:],
                           [raw for _, raw, _ in bag.get(topic_of(name), [])])
            for name in STREAM_TOPICS + ('plan',)}
    times, states = state_series(bag)
    window = times >= start_ns * 1e-9
    last = np.flatnonzero(times <= outcome['end_ns'] * 1e-9 + 1e-9)[-1]
    u_values = [m.data for _, _, m in bag.get('/u_ref', [])]
    from rclpy.serialization import deserialize_message
    received_u = [deserialize_message(raw, runner.types['u_ref']).data
                  for raw in runner.raw.get('u_ref', [])]
    return MissionSummary(
        depth_m=float(depth_m), method=METHODS[int(fields['method'])], t_f_s=_duration_s(fields),
        k_per_s=fields.get('k', math.nan), plan_start_s=start_ns * 1e-9,
        surfacing_time_s=reach_time_s(times[window] - start_ns * 1e-9, states[0, window]),
        final_depth_m=float(states[0, last]), final_velocity_mps=float(states[1, last]),
        final_acceleration_mps2=float(states[2, last]),
        max_abs_u=float(np.max(np.abs(u_values))) if u_values else math.nan,
        max_abs_u_received=float(np.max(np.abs(received_u))) if received_u else math.nan,
        u_max=fields.get('u_limit', math.nan), real_time_factor=float(real_time_factor),
        achieved_real_time_factor=(outcome['end_ns'] - start_ns) * 1e-9 / max(
            outcome['maneuver_wall_s'], 1e-9),
        wall_time_s=time.monotonic() - wall_start, startup_wall_s=outcome['startup_wall_s'],
        maneuver_wall_s=outcome['maneuver_wall_s'], bag_counts={t: len(m) for t, m in bag.items()},
        received_counts={topic_of(t): len(m) for t, m in runner.raw.items()},
        lost_messages={topic_of(t): n for t, n in lost.items()}, plan_fields=dict(fields),
        received={t: list(m) for t, m in runner.raw.items()})


def state_series(bag):
    """Return state times ``(n,)`` [s, simulated] and states ``(4, n)`` (with u) from a bag."""
    import numpy as np
    samples = [(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, *m.points[0].positions,
                *m.points[0].velocities, *m.points[0].accelerations, *m.points[0].effort)
               for _, _, m in bag.get('/state', [])]
    array = np.array(samples, dtype=float).reshape(-1, 5).T
    return array[0], array[1:]


def plot_mission(bag_path, plot_path, summary):
    """Plot depth, velocity, acceleration and u against time since the plan start."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np
    bag = read_bag(bag_path)
    times, states = state_series(bag)
    t0 = summary.plan_start_s
    keep = (times >= t0 - 5.0) & (times <= t0 + summary.t_f_s + 5.0)
    u_times = np.array([ts * 1e-9 for ts, _, _ in bag.get('/u_ref', [])])
    u_values = np.array([m.data for _, _, m in bag.get('/u_ref', [])])
    u_keep = (u_times >= t0 - 5.0) & (u_times <= t0 + summary.t_f_s + 5.0)
    figure, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 9))
    labels = ('depth [m]', 'velocity [m/s]', 'acceleration [m/s$^2$]')
    for axis, signal_values, label in zip(axes, states, labels):
        axis.plot(times[keep] - t0, signal_values[keep])
        axis.set_ylabel(label)
        axis.grid(True)
    axes[3].step(u_times[u_keep] - t0, u_values[u_keep], where='post', label='u_ref (bag)')
    axes[3].step(times[keep] - t0, states[3, keep], where='pre', label='u applied (state)',
                 alpha=0.6)
    axes[3].axhline(summary.u_max, color='k', linestyle=':', linewidth=0.8)
    axes[3].axhline(-summary.u_max, color='k', linestyle=':', linewidth=0.8)
    axes[3].set_ylabel('u [m/s$^3$]')
    axes[3].set_xlabel('time since plan start [s, simulated]')
    axes[3].legend(loc='best')
    axes[3].grid(True)
    axes[0].set_title(f'{summary.depth_m:g} m mission: t_f = {summary.t_f_s:.1f} s, '
                      f'{summary.method}')
    figure.tight_layout()
    figure.savefig(plot_path, dpi=100)
    plt.close(figure)


def add_mission_arguments(parser):
    """Add the ``subdive mission`` options to ``parser`` and set its handler."""
    parser.add_argument('--depth', type=depth_arg, default=100.0,
                        help='start depth [m, positive down], (0, 11000] (default 100)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--bag', metavar='DIR', default=None,
                        help='keep the rosbag2 (MCAP) bag in DIR (must not exist)')
    parser.add_argument('--plot', metavar='FILE.png', default=None,
                        help='plot depth, velocity, acceleration and u from the bag')
    parser.add_argument('--rtf', type=real_time_factor_arg,
                        default=DEFAULT_REAL_TIME_FACTOR,
                        help='real-time factor of the simulated plant (0: unpaced; '
                        f'default {DEFAULT_REAL_TIME_FACTOR:g})')
    parser.add_argument('--method', choices=METHODS, default='fitted',
                        help='planning method (default fitted)')
    parser.add_argument('--domain-id', type=domain_id_arg, default=None,
                        help='ROS_DOMAIN_ID of the mission (default: $ROS_DOMAIN_ID, else '
                        'one from the pid)')
    parser.add_argument('--timeout', type=positive_arg, default=DEFAULT_TIMEOUT_S,
                        help=f'wall-time bound [s] (default {DEFAULT_TIMEOUT_S:g})')
    parser.set_defaults(handler=mission_command)
    return parser


def mission_command(args):
    """Run ``subdive mission``: print the summary (or JSON); return the exit status."""
    import json
    try:  # a ValueError or OSError is the CLI's to report (exit 2), as for every command
        summary = run_mission(args.depth, bag_dir=args.bag, plot_path=args.plot,
                              real_time_factor=args.rtf, domain_id=args.domain_id,
                              method=args.method, timeout_s=args.timeout)
    except MissionError as error:
        print(f'subdive mission: failed: {error}', file=sys.stderr)
        return 1
    print(json.dumps(summary.to_dict()) if args.json else summary.report())
    return 0
