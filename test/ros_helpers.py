"""
Helpers for in-process node tests: DDS on loopback, a domain per process, no sleeping.

Importing this module sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
``ROS_DOMAIN_ID`` in 1 .. 100 picked from the process id (``domain_slices.domain_of``: test runs
side by side rarely meet, and the workers of one run never); import it before anything
initialises rclpy.
"""

import contextlib
import os
import threading

from domain_slices import domain_of

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(domain_of(1, 100, os.getpid()))

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402, I100 -- after the environment
import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.event_handler import PublisherEventCallbacks  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.task import Future  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from subdive_ros.nodes import interfaces as ifc  # noqa: E402
from subdive_ros.nodes.interfaces import diagnostic_values  # noqa: E402
from subdive_ros.runtime.executors import make_executor  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

WAIT_S = 20.0
"""Generous bound for any single expected event (never slept: waited on)."""
PLANT_RIG_U = 1e-5
"""The command [m/s^3] a ``plant_rig``'s responder answers every tick with."""


def overrides(**values):
    """Return ``parameter_overrides`` for a node from keyword values."""
    return [Parameter(name, value=value) for name, value in values.items()]


@contextlib.contextmanager
def ros_session(executor_class=None):
    """
    Yield a ``Session``: a private context with an executor spinning in a thread.

    ``executor_class``: the executor (default: the nodes' own, ``make_executor``'s).
    Everything is torn down at exit: nodes destroyed, executor stopped, context shut down.
    """
    session = Session(executor_class)
    try:
        yield session
    finally:
        session.close()


class Session:
    """
    A private rclpy context, its executor thread, and the nodes added to it.

    The executor is the nodes' own (``run_nodes``): ``make_executor``'s, so that
    ``SUBDIVE_EXECUTOR=stock`` runs the tests under rclpy's ``SingleThreadedExecutor``.
    """

    def __init__(self, executor_class=None):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = (make_executor(context=self.context) if executor_class is None
                         else executor_class(context=self.context))
        self.nodes = []
        self._stop = Future()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        """Spin until ``close`` (or the context's shutdown)."""
        try:
            self.executor.spin_until_future_complete(self._stop)
        except ExternalShutdownException:
            pass

    def add(self, node_class, **kwargs):
        """Create ``node_class`` in this context, spin it, and return it."""
        node = node_class(context=self.context, **kwargs)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def probe(self, name='probe'):
        """Return a plain node for the test's own publishers and subscriptions."""
        node = rclpy.create_node(name, context=self.context)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def destroy(self, node):
        """
        Remove ``node`` and destroy it on the executor's own thread, between two callbacks.

        Destroyed from the test's thread while the executor spins, a node could be in the
        middle of a timer callback (its publisher then raised ``InvalidHandle``) or have
        its entities in the wait set being built: either ended the executor thread, and
        nothing more was received (seen in CI, killing a controller mid-maneuver). An
        executor task runs alone, and the node is gone from the next wait.
        """
        if node in self.nodes:
            self.nodes.remove(node)
        done = threading.Event()

        def remove_and_destroy():
            self.executor.remove_node(node)
            node.destroy_node()
            done.set()
        if not self._thread.is_alive():
            return remove_and_destroy()
        self.executor.create_task(remove_and_destroy)
        assert done.wait(WAIT_S), 'the executor did not get to destroy the node'

    def close(self):
        """
        Destroy the nodes, end the spin, then shut the executor and the context down.

        The spin ends first (its future done), so that no walk is in progress when
        ``executor.shutdown`` destroys the executor's guard conditions (rclpy's walk then
        raises ``AttributeError``) or the context goes (``RCLError``).
        """
        for node in reversed(list(self.nodes)):
            self.destroy(node)
        self._stop.set_result(None)
        self._thread.join(timeout=WAIT_S)
        self.executor.shutdown(timeout_sec=5.0)
        rclpy.shutdown(context=self.context)


class Collector:
    """
    Subscription callback that keeps messages and wakes a waiter on a condition.

    ``wait_for(predicate)`` blocks (bounded) until ``predicate(messages)`` is true.
    """

    def __init__(self):
        self.messages = []
        self._condition = threading.Condition()

    def __call__(self, msg):
        """Keep ``msg`` and wake the waiters."""
        with self._condition:
            self.messages.append(msg)
            self._condition.notify_all()

    def wait_for(self, predicate=bool, timeout=WAIT_S):
        """Return whether ``predicate(messages)`` became true within ``timeout`` seconds."""
        with self._condition:
            return self._condition.wait_for(lambda: predicate(self.messages), timeout)

    def snapshot(self):
        """Return a copy of the messages so far."""
        with self._condition:
            return list(self.messages)


class MatchedPublisher:
    """A publisher whose test can wait until its subscribers are matched (no polling)."""

    def __init__(self, node, msg_type, topic, qos):
        self._condition = threading.Condition()
        self._count = 0
        self.publisher = node.create_publisher(
            msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(matched=self._matched))

    def _matched(self, info):
        """Record the number of matched subscriptions."""
        with self._condition:
            self._count = info.current_count
            self._condition.notify_all()

    def wait_matched(self, count=1, timeout=WAIT_S):
        """Return whether at least ``count`` subscriptions matched within ``timeout``."""
        with self._condition:
            return self._condition.wait_for(lambda: self._count >= count, timeout)

    def wait_count(self, count, timeout=WAIT_S):
        """Return whether exactly ``count`` subscriptions are matched within ``timeout``."""
        with self._condition:
            return self._condition.wait_for(lambda: self._count == count, timeout)

    def publish(self, msg):
        """Publish ``msg``."""
        self.publisher.publish(msg)


def answered(futures, timeout_s=WAIT_S):
    """Wait (bounded) until every future (a service call's) is done; return their results."""
    for future in futures:
        done = threading.Event()
        future.add_done_callback(lambda _, done=done: done.set())
        assert done.wait(timeout_s), 'a request was not answered'
    return [future.result() for future in futures]


def subscribe(node, msg_type, topic, qos):
    """Subscribe ``node`` to ``topic`` and return the ``Collector`` of its messages."""
    collector = Collector()
    node.create_subscription(msg_type, topic, collector, qos)
    return collector


def statuses(collector, name):
    """Return the diagnostic statuses named ``name`` among a ``/diagnostics`` collector's."""
    return [status for array in collector.snapshot() for status in array.status
            if status.name == name]


def wait_status(collector, name, predicate, timeout=WAIT_S):
    """Wait until a ``/diagnostics`` status named ``name`` has values meeting ``predicate``."""
    def seen(messages):
        return any(status.name == name and predicate(diagnostic_values(status))
                   for array in messages for status in array.status)
    return collector.wait_for(seen, timeout)


class Responder:
    """Answer every ``/clock`` tick with ``u_ref = command`` (``None``: stay silent)."""

    def __init__(self, node, command=PLANT_RIG_U):
        self.command = command
        self._publisher = node.create_publisher(Float64, ifc.U_REF_TOPIC, ifc.COMMAND_QOS)
        node.create_subscription(Clock, ifc.CLOCK_TOPIC, self._on_clock, ifc.CLOCK_QOS)

    def _on_clock(self, msg):
        """Publish the command for this tick."""
        if self.command is not None:
            self._publisher.publish(Float64(data=self.command))


def plant_rig(session, **params):
    """Start a plant (RTF 50 unless given) and a probe that answers and listens."""
    from subdive_ros.nodes.plant_node import PlantNode
    params.setdefault('real_time_factor', 50.0)
    params.setdefault('plan_wait_s', 0.0)
    plant = session.add(PlantNode, parameter_overrides=overrides(**params))
    probe = session.probe()
    responder = Responder(probe)
    states = subscribe(probe, JointTrajectory, ifc.STATE_TOPIC, ifc.STREAM_QOS)
    diagnostics = subscribe(probe, DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                            ifc.DIAGNOSTICS_QOS)
    return plant, probe, responder, states, diagnostics


def unpack_states(messages):
    """Return stamps [ns], states ``(n, 3)`` and efforts ``(n,)`` of state messages."""
    stamps = np.array([ifc.stamp_to_ns(m.header.stamp) for m in messages])
    unpacked = [ifc.msg_to_state(m) for m in messages]
    return (stamps, np.array([s for s, _ in unpacked]), np.array([u for _, u in unpacked]))
