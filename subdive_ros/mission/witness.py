"""
The runner's own view of a mission over DDS: a node in a private context, the witness.

``SpunNode`` is one rclpy node in a context of its own, spun in a thread (the runner,
the tests' probes and the benchmarks' listeners are such nodes). ``MissionWitness`` is the
runner's: it waits for the nodes to come up, publishes the initial depth, follows
simulated time to the end of the maneuver and keeps a raw copy of every recorded topic,
so that the summary can check the bag against what went over DDS.
"""

import math
import os
import threading
import time

from .processes import dds_environment, log_tail

STREAM_TOPICS = ('depth', 'state', 'u_ref', 'reference')
RECORDED_TOPICS = ('depth', 'state', 'u_ref', 'reference', 'plan', '/diagnostics')
TICKED_TOPICS = ('depth', 'state', 'u_ref')
"""The streams that flow at every tick before a plan: the recorder has heard each once
before the plan is asked for (see ``fly``)."""
STARTUP_TIMEOUT_S = 90.0
QUEUE_DEPTH = 100000
GRAPH_POLL_S = 0.05
"""How often the runner's waits look again [s, wall]: the ROS graph notifies nobody, and
the witness is read out at each look."""


class MissionError(RuntimeError):
    """The mission could not run to its end (a node died, an event never came)."""


class SpunNode:
    """
    One rclpy node in a private context of its own, spun in a daemon thread.

    A context manager: ``__enter__`` starts the context (``dds_environment``: discovery on
    this machine; ``domain_id``), makes the node ``node_name`` and the endpoints that a
    subclass makes in ``_create_endpoints``, and spins; ``__exit__`` undoes it all. The
    mission runner and the tests' probes are such nodes.
    """

    def __init__(self, node_name, domain_id, namespace=None):
        self.node_name = node_name
        self.domain_id = domain_id
        self.namespace = namespace

    def __enter__(self):
        """Start the context, the node and its spinning thread."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from ..runtime.node_runtime import LeanNode
        updates = dds_environment()
        saved = {name: os.environ.get(name) for name in updates}
        os.environ.update(updates)
        try:
            self.context = rclpy.Context()
            rclpy.init(context=self.context, domain_id=self.domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
            try:  # the DDS participant, which reads the profile, comes with the first node
                self.node = LeanNode(self.node_name, context=self.context,
                                     namespace=self.namespace)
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


class MissionWitness(SpunNode):
    """
    The runner's own rclpy node: what the mission needs to see, over DDS.

    The plan and ``/diagnostics`` come to callbacks (their reports say when the nodes are
    ready and, stamped by the recorder's and the plant's clocks, what the simulated time
    is). The streams, several messages a tick, are witnessed by the subscriptions of a
    second node that is never spun: ``take_witnessed`` reads their DDS queues out while
    the runner waits (at least every ``GRAPH_POLL_S``) and at the end, rather than one
    Python callback per message, which took a fifth of the pipeline's CPU.
    """

    def __init__(self, domain_id, namespace=None):
        super().__init__('mission_runner', domain_id, namespace)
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

        from ..nodes import interfaces as ifc
        from ..runtime.node_runtime import LeanNode
        from ..nodes.recorder_node import message_class
        types = {'depth': 'std_msgs/msg/Float64', 'u_ref': 'std_msgs/msg/Float64',
                 'state': 'trajectory_msgs/msg/JointTrajectory',
                 'reference': 'trajectory_msgs/msg/JointTrajectory',
                 'plan': 'sensor_msgs/msg/JointState',
                 '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
        self.types = {topic: message_class(name) for topic, name in types.items()}
        self._witness = LeanNode('mission_witness', context=self.context,
                                 namespace=self.namespace)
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

        from ..nodes.interfaces import msg_to_plan_fields, stamp_to_ns
        msg_type = self.types[topic]

        def on_message(data):
            with self._condition:
                self.raw[topic].append(bytes(data))
                if topic == 'plan':
                    self.plan = msg_to_plan_fields(deserialize_message(data, msg_type))
                elif topic == '/diagnostics':
                    msg = deserialize_message(data, msg_type)
                    for status in filter(self._of_this_vehicle, msg.status):
                        values = {kv.key: kv.value for kv in status.values}
                        self.statuses[status.name] = (stamp_to_ns(msg.header.stamp), values)
                        if status.name == 'recorder':
                            self.recorder_counts.append(
                                {t: v for t, v in values.items()
                                 if t.startswith('/') and t != '/diagnostics'})
                self._condition.notify_all()
        return on_message

    def _of_this_vehicle(self, status):
        """
        Tell whether a status is of a node of the witness's vehicle, or of the mission's.

        A node reports its full name as ``hardware_id``: in a fleet, the statuses of
        ``/sub2/plant`` are not those of ``/sub1/plant``; the recorder serves every vehicle.
        """
        node_namespace = status.hardware_id.rpartition('/')[0] or '/'
        return (not status.hardware_id.startswith('/') or status.name == 'recorder'
                or node_namespace == self.node.get_namespace())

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
                                           f'waiting for {what}:\n{log_tail(process)}')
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
        from ..runtime.node_runtime import taken_messages
        with self._condition:
            for topic, subscription in self._witnessed.items():
                self.raw[topic].extend(bytes(data) for data, _ in taken_messages(subscription))

    def _sim_now_ns(self):
        """Return the simulated time [ns] of the latest plant or recorder report."""
        return max(self.statuses.get(name, (0, {}))[0] for name in ('plant', 'recorder'))

    def _reported(self, name, key):
        """Return the value of ``key`` in node ``name``'s last ``/diagnostics`` status."""
        return self.statuses.get(name, (0, {}))[1].get(key)

    def wait_nodes_up(self, deadline):
        """Wait until planner, controller and recorder have made their subscriptions."""
        from ..nodes import interfaces as ifc
        self._wait('planner, controller and recorder up', lambda: all(
            name in self._subscribers_of(topic) for name, topic in (
                ('planner', ifc.INITIAL_DEPTH_TOPIC), ('controller', ifc.PLAN_TOPIC),
                ('recorder', ifc.DIAGNOSTICS_TOPIC))), deadline)

    def fly(self, depth_m, timeout_s, settle_s, wall_start):
        """
        Wait for the nodes, publish the initial depth, follow the maneuver to its end.

        The controller's depth subscription matches the plant's publisher on its own, too:
        it must have had its first reading (``depth_status`` fresh, reported at once)
        before the maneuver, or a feedback loop would start its filter without readings.
        The recorder's ``ready`` says that its readers have matched the publishers; each
        publisher matches the reader on its own, later: in a fleet of four the first 16-27
        states of two vehicles' maneuvers were missing from the bag (volatile streams sent
        before the world's writers knew the recorder). So the plan is asked for only once
        the recorder has received each ``TICKED_TOPICS`` stream of the vehicle.

        The maneuver has ended once a report is stamped after ``end_ns``: the plant's
        report stamped ``end_ns`` itself may come before the state of that tick is
        published (its time advances at the close of the tick before, the state goes out
        at the open of the next), and the runner stops the plant (the world) at once.
        """
        from std_msgs.msg import Float64

        from ..nodes.interfaces import plan_duration_s
        startup = wall_start + min(STARTUP_TIMEOUT_S, timeout_s)
        deadline = wall_start + timeout_s
        self._wait('planner and plant on initial_depth', lambda: self._matched >= 2 and {
            'planner', 'plant'} <= self._subscribers_of('initial_depth'), startup)
        self._wait('the plant in lockstep with the controller',
                   lambda: self._reported('plant', 'lockstep') == 'on', startup)
        self._wait('the controller hearing the depth',
                   lambda: self._reported('controller', 'depth_status') == 'fresh', startup)
        self._wait('the planner on simulated time',
                   lambda: self._reported('planner', 'clock') == 'running', startup)
        self._wait('recorder ready', lambda: self._reported('recorder', 'ready') == 'true',
                   startup)
        ticked = [self.node.resolve_topic_name(topic) for topic in TICKED_TOPICS]
        self._wait('the recorder receiving the streams', lambda: self.recorder_counts and all(
            int(self.recorder_counts[-1].get(topic, '0')) > 0 for topic in ticked), startup)
        self._wait('the witness matched to the streams', lambda: all(
            sub.get_publisher_count() > 0 for sub in self._witnessed.values()), startup)
        refused_before = self._reported('planner', 'rejected_inputs')
        self.initial_depth_pub.publish(Float64(data=float(depth_m)))
        self._wait('the plan', lambda: self.plan is not None or self._reported(
            'planner', 'rejected_inputs') != refused_before, startup)
        if self.plan is None:  # the planner reports a refusal at once: say it, don't time out
            raise MissionError('the planner refused the initial depth: '
                               f'{self._reported("planner", "last_rejection")}')
        self.take_witnessed()
        with self._condition:  # the lost-message check covers the maneuver from here on
            self.ready_index = {topic: len(msgs) for topic, msgs in self.raw.items()}
        startup_wall = time.monotonic() - wall_start
        fields, start_ns = self.plan
        if not math.isclose(fields.get('start_depth', math.nan), depth_m, rel_tol=1e-12):
            raise MissionError(f'the plan starts at {fields.get("start_depth")} m, '
                               f'not {depth_m} m')
        end_ns = start_ns + round((plan_duration_s(fields) + settle_s) * 1e9)
        self._wait('simulated time at the plan start', lambda: self._sim_now_ns() >= start_ns,
                   deadline)
        maneuver_wall = time.monotonic()
        self._wait('the end of the maneuver', lambda: self._sim_now_ns() > end_ns, deadline)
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
