"""
Helpers of the multi-process tests: a DDS domain of the test's own, kept on loopback.

Every test process and every node it starts gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
(nothing leaves loopback) and a ``ROS_DOMAIN_ID`` derived from the test name and the pid
(``domain_slices.domain_of``): runs side by side rarely meet, and the workers of one run never.

``Pipeline`` runs node processes for one test (``subdive_ros.mission.start_nodes``),
kills, signals and restarts them by pid, and stops every one it started (asserting them
gone); its ``Probe`` is the test's own node (a private context) that keeps what came over
DDS, in arrival order, for event waits (never sleeps).
"""

import os
import threading
import zlib

from domain_slices import domain_of
from subdive_ros.mission import read_bag, SpunNode

FIRST_DOMAIN_ID = 110
DOMAIN_COUNT = 100
"""Domains ``110 .. 209``: valid for Fast DDS (ids above 232 overflow its port range)."""


def domain_id_for(name):
    """Return a domain id of the test ``name`` in this process (stable within a run)."""
    key = zlib.crc32(f'{name}:{os.getpid()}'.encode())
    return domain_of(FIRST_DOMAIN_ID, DOMAIN_COUNT, key)


def ros_environment(domain_id, base=None):
    """Return a copy of ``base`` (default ``os.environ``) with DDS kept on this machine."""
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.pop('ROS_STATIC_PEERS', None)
    env['PYTHONUNBUFFERED'] = '1'
    return env


WAIT_S = 60.0
"""Generous wall-time bound [s] for any one expected event (waited on, never slept)."""
QUEUE_DEPTH = 100000
TOPIC_TYPES = {'plan': 'sensor_msgs/msg/JointState', 'u_ref': 'std_msgs/msg/Float64',
               'reference': 'trajectory_msgs/msg/JointTrajectory',
               'state': 'trajectory_msgs/msg/JointTrajectory',
               'depth': 'std_msgs/msg/Float64',
               'setpoint_pose': 'geometry_msgs/msg/PoseStamped',
               '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
DEFAULT_TOPICS = ('plan', 'u_ref', 'reference', 'state', '/diagnostics')


def relative_states(bag_path, start_s, namespace=''):
    """Return ``[(ns since the plan start, depth, velocity, acceleration, u)]`` from there on."""
    start_ns = round(start_s * 1e9)
    states = []
    for _, _, msg in read_bag(bag_path, decode=('/state',), namespace=namespace)['/state']:
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        point = msg.points[0]
        if stamp_ns >= start_ns:
            states.append((stamp_ns - start_ns, point.positions[0], point.velocities[0],
                           point.accelerations[0], point.effort[0]))
    return states


def assert_gone(pids):
    """Assert that none of ``{name: pid}`` is a live process."""
    alive = []
    for name, pid in pids.items():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        alive.append(f'{name} (pid {pid})')
    assert not alive, f'still running: {", ".join(alive)}'


class Probe(SpunNode):
    """
    The test's own node in a private context, spun in a thread: what came over DDS.

    Every message is kept with a sequence number of its arrival (``seq``), so that a test
    can ask for what came after a mark (``mark()``). Kept, per topic: ``plans``
    ``[(seq, fields, start_ns)]``, ``u_refs`` ``[(seq, u)]``, ``references`` and ``states``
    ``[(seq, stamp_ns, effort, since_start_s or depth)]``, ``true_states``
    ``[(stamp_ns, (depth, velocity, acceleration))]`` (``state``), ``depths`` ``[(seq, depth)]``,
    ``setpoints`` ``[(seq, stamp_ns, z)]`` (``setpoint_pose``), ``statuses``
    ``[(seq, stamp_ns, name, level, message, values)]``.
    """

    def __init__(self, domain_id, topics=DEFAULT_TOPICS):
        super().__init__('fault_probe', domain_id)
        self.topics = topics
        self.condition = threading.Condition()
        self.seq = 0
        self.plans, self.u_refs, self.references, self.states = [], [], [], []
        self.depths, self.setpoints, self.statuses = [], [], []
        self.true_states = []
        self._matched = {}

    def _create_endpoints(self):
        from rclpy.qos import HistoryPolicy, QoSProfile
        from subdive_ros.nodes import interfaces as ifc
        from subdive_ros.nodes.recorder_node import message_class
        handlers = {'plan': self._on_plan, 'u_ref': self._on_u_ref,
                    'reference': self._on_reference, 'state': self._on_state,
                    'depth': self._on_depth, 'setpoint_pose': self._on_setpoint,
                    '/diagnostics': self._on_diagnostics}
        for topic in self.topics:
            base = ifc.LATCHED_QOS if topic == 'plan' else ifc.STREAM_QOS
            qos = QoSProfile(depth=QUEUE_DEPTH, history=HistoryPolicy.KEEP_LAST,
                             reliability=base.reliability, durability=base.durability)
            self.node.create_subscription(message_class(TOPIC_TYPES[topic]), topic,
                                          handlers[topic], qos)

    def publisher(self, msg_type, topic, qos):
        """Return a publisher whose matched subscriptions ``matched(topic)`` counts."""
        from rclpy.event_handler import PublisherEventCallbacks

        def on_matched(info):
            with self.condition:
                self._matched[topic] = info.current_count
                self.condition.notify_all()
        return self.node.create_publisher(
            msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(matched=on_matched))

    def matched(self, topic):
        """Return how many subscriptions the probe's publisher on ``topic`` has matched."""
        return self._matched.get(topic, 0)

    def subscribers_of(self, topic):
        """Return the names of the nodes subscribed to ``topic``."""
        return {info.node_name for info in self.node.get_subscriptions_info_by_topic(topic)}

    def _keep(self, store, *item):
        with self.condition:
            self.seq += 1
            store.append((self.seq, *item))
            self.condition.notify_all()

    def _on_plan(self, msg):
        from subdive_ros.nodes.interfaces import msg_to_plan_fields
        try:
            fields, start_ns = msg_to_plan_fields(msg)
        except ValueError:
            fields, start_ns = None, None
        self._keep(self.plans, fields, start_ns)

    def _on_u_ref(self, msg):
        self._keep(self.u_refs, msg.data)

    def _on_reference(self, msg):
        from subdive_ros.nodes.interfaces import stamp_to_ns
        point = msg.points[0]
        since = point.time_from_start.sec + point.time_from_start.nanosec * 1e-9
        self._keep(self.references, stamp_to_ns(msg.header.stamp), point.effort[0], since)

    def _on_state(self, msg):
        from subdive_ros.nodes.interfaces import stamp_to_ns
        point = msg.points[0]
        self.true_states.append((stamp_to_ns(msg.header.stamp), (
            point.positions[0], point.velocities[0], point.accelerations[0])))
        self._keep(self.states, stamp_to_ns(msg.header.stamp), point.effort[0],
                   point.positions[0])

    def _on_depth(self, msg):
        self._keep(self.depths, msg.data)

    def _on_setpoint(self, msg):
        from subdive_ros.nodes.interfaces import stamp_to_ns
        self._keep(self.setpoints, stamp_to_ns(msg.header.stamp), msg.pose.position.z)

    def _on_diagnostics(self, msg):
        from subdive_ros.nodes.interfaces import diagnostic_values, stamp_to_ns
        for status in msg.status:
            self._keep(self.statuses, stamp_to_ns(msg.header.stamp), status.name,
                       int.from_bytes(status.level, 'little')
                       if isinstance(status.level, bytes) else int(status.level),
                       status.message, diagnostic_values(status))

    def mark(self):
        """Return the sequence number of the last message received so far."""
        with self.condition:
            return self.seq

    def sim_now_ns(self):
        """Return the stamp of the last ``state`` received [ns] (0 before any)."""
        with self.condition:
            return self.states[-1][1] if self.states else 0

    def status(self, name, predicate=lambda values: True, after=0):
        """Return the first ``(seq, stamp, name, level, message, values)`` after ``after``."""
        with self.condition:
            for item in self.statuses:
                if item[0] > after and item[2] == name and predicate(item[5]):
                    return item
        return None

    def last_values(self, name):
        """Return the values of node ``name``'s last ``/diagnostics`` status received."""
        with self.condition:
            return [item for item in self.statuses if item[2] == name][-1][5]


def answer(future, failure, timeout=WAIT_S):
    """Wait (bounded) for a service call's ``future``; return its result, or fail: ``failure``."""
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    assert done.wait(timeout), failure
    return future.result()


class Pipeline:
    """
    Node processes of one test, the probe that listens to them, and the faults it injects.

    ``nodes`` are started with ``subdive_ros.mission.start_nodes`` from a parameter file
    made by ``write_params_file(overrides, use_sim_time)``. ``kill``/``signal``/``restart``
    act on one node by its pid; ``wait`` fails the test (with the nodes' log tails) if a node that
    should run has exited or the event does not come. ``close`` stops every process ever
    started (also after a failure) and asserts them gone.
    """

    def __init__(self, tmp_path, name, overrides, nodes=('plant', 'controller', 'planner'),
                 topics=DEFAULT_TOPICS, use_sim_time=True):
        from subdive_ros.mission import write_params_file
        self.domain_id = domain_id_for(name)
        self.log_dir = tmp_path / 'logs'
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.params_file = write_params_file(tmp_path / 'params.yaml', overrides,
                                             use_sim_time)
        self.nodes = nodes
        self.topics = topics
        self.live = {}
        self.started = []
        self.probe = None
        self.clients = {}

    def __enter__(self):
        """Start the probe and the nodes."""
        from subdive_ros.mission import start_nodes
        self.probe = Probe(self.domain_id, self.topics).__enter__()
        try:
            self.live = start_nodes(self.params_file, self.domain_id, self.log_dir,
                                    self.nodes)
            self.started.extend(self.live.items())
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc_info):
        """Stop everything (see ``close``)."""
        self.close()

    def close(self):
        """Stop every process ever started, shut the probe down, assert them all gone."""
        from subdive_ros.mission import stop_node
        try:
            for _, process in reversed(self.started):
                stop_node(process)
        finally:
            if self.probe is not None:
                self.probe.__exit__(None, None, None)
                self.probe = None
        assert_gone({f'{name}#{i}': process.pid
                     for i, (name, process) in enumerate(self.started)})

    def log(self, process, lines=20):
        """Return the last ``lines`` of a process's output."""
        text = process.log_path.read_text(encoding='utf-8', errors='replace')
        return '\n'.join(text.splitlines()[-lines:])

    def wait(self, what, predicate, timeout=WAIT_S):
        """Wait (under the probe's lock) until ``predicate()``; fail the test otherwise."""
        import time
        deadline = time.monotonic() + timeout
        with self.probe.condition:
            while not predicate():
                for name, process in self.live.items():
                    if process.poll() is not None:
                        raise AssertionError(f'{name} exited ({process.returncode}) while '
                                             f'waiting for {what}:\n{self.log(process)}')
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    logs = '\n'.join(f'--- {n}:\n{self.log(p, 8)}' for n, p in self.live.items())
                    raise AssertionError(f'timed out ({timeout:g} s) waiting for {what}\n{logs}')
                self.probe.condition.wait(min(remaining, 0.25))

    def call(self, srv_type, service, request=None, timeout=WAIT_S):
        """
        Call ``service`` from the probe's own client; return the response (fail if none).

        The client is made at the first call of ``service`` and kept, so that a later call
        does not wait for a new client's discovery: 50-100 ms of a 0.5 s call under load,
        which is 3-5 s of simulated time unpaced.
        """
        client = self.clients.get(service)
        if client is None:
            client = self.clients[service] = self.probe.node.create_client(srv_type, service)
        assert client.wait_for_service(timeout_sec=timeout), f'no {service}'
        return answer(client.call_async(srv_type.Request() if request is None else request),
                      f'{service} did not answer in {timeout:g} s', timeout)

    def set_parameter(self, node_name, name, value):
        """Set one parameter of node ``node_name`` at run time, as ``ros2 param set`` does."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient
        client = AsyncParameterClient(self.probe.node, node_name)
        assert client.wait_for_services(timeout_sec=WAIT_S), f'no parameters of {node_name}'
        result = answer(client.set_parameters([Parameter(name, value=value)]),
                        f'{node_name}: setting {name} timed out').results[0]
        assert result.successful, f'{node_name}: {name} refused: {result.reason}'

    def kill(self, name, signum=None):
        """Send ``signum`` (default SIGKILL) to node ``name`` by its pid; reap it; return it."""
        import signal
        process = self.live.pop(name)
        os.kill(process.pid, signal.SIGKILL if signum is None else signum)
        process.wait(WAIT_S)
        return process

    def restart(self, name):
        """Start node ``name`` again (a log of its own); return its ``Popen``."""
        from subdive_ros.mission import start_node
        count = sum(1 for n, _ in self.started if n == name)
        process = start_node(name, self.params_file, self.domain_id, self.log_dir,
                             log_name=f'{name}.{count}.log')
        self.live[name] = process
        self.started.append((name, process))
        return process

    def wait_ready(self):
        """Wait until the planner and plant take ``initial_depth`` and the nodes are clocked."""
        from std_msgs.msg import Float64
        from subdive_ros.nodes import interfaces as ifc
        self.initial_depth = self.probe.publisher(Float64, ifc.INITIAL_DEPTH_TOPIC,
                                                  ifc.COMMAND_QOS)
        takers = {'planner', 'plant'} & set(self.nodes)
        self.wait('initial_depth subscribers', lambda: self.probe.matched(
            ifc.INITIAL_DEPTH_TOPIC) >= len(takers) and takers <= self.probe.subscribers_of(
                ifc.INITIAL_DEPTH_TOPIC))
        for name in {'planner', 'controller'} & set(self.nodes):
            self.wait(f'{name} on simulated time', lambda name=name: any(
                item[1] > 0 for item in self.probe.statuses if item[2] == name))
        if 'recorder' in self.nodes:
            self.wait('recorder ready', lambda: self.probe.status(
                'recorder', lambda v: v.get('ready') == 'true') is not None)

    def plan_publisher(self):
        """
        Return a ``plan`` publisher of the probe: the test is the planner.

        Returned once the nodes take ``initial_depth``, the plant and the controller are
        matched to it and the lockstep is on.
        """
        from sensor_msgs.msg import JointState
        from subdive_ros.nodes import interfaces as ifc
        plans = self.probe.publisher(JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        self.wait_ready()
        self.wait('plan subscribers', lambda: self.probe.matched(ifc.PLAN_TOPIC) >= 2)
        self.wait('the lockstep', lambda: self.probe.status(
            'plant', lambda v: v['lockstep'] == 'on') is not None)
        return plans

    def fly(self, depth_m):
        """Publish ``initial_depth`` and return the plan ``(fields, start_ns)`` it brings."""
        from std_msgs.msg import Float64
        count = len(self.probe.plans)
        self.initial_depth.publish(Float64(data=float(depth_m)))
        self.wait('the plan', lambda: len(self.probe.plans) > count)
        _, fields, start_ns = self.probe.plans[-1]
        return fields, start_ns

    def wait_sim(self, what, t_ns, timeout=WAIT_S):
        """Wait until a ``state`` stamped at or after ``t_ns`` has come."""
        self.wait(what, lambda: self.probe.sim_now_ns() >= t_ns, timeout)
