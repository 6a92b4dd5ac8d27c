"""
What every node of the package shares at run time: its base class and its ``main()``.

Each node is a ``LeanNode`` and runs under ``run_node`` (or, several in one process,
``run_nodes``), spun by the executor ``executors.make_executor`` picks. ``LatestMessage``
reads a topic on demand, without an executor.
"""

import signal
import sys

import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.signals import SignalHandlerOptions

from .executors import make_executor


class LeanNode(Node):
    """
    A ``Node`` whose publishers and subscriptions get no QoS-event handlers by default.

    rclpy gives every endpoint two default handlers (incompatible QoS, incompatible type)
    that only log, and its executor walks every handler of the node on every wake-up: at
    the lockstep's rate that walk was a quarter of each tick (``bench/bench_mission.py``:
    the 575 s maneuver took 16 s of wall time with them, 12-14 s without). An endpoint
    given ``event_callbacks`` keeps its handlers: the inputs an operator publishes by hand
    pass ``SubscriptionEventCallbacks()`` to keep the incompatible-QoS warning.
    """

    def create_publisher(self, *args, event_callbacks=None, **kwargs):
        """Create a publisher; without ``event_callbacks``, one with no event handlers."""
        return super().create_publisher(*args, event_callbacks=event_callbacks or (
            PublisherEventCallbacks(use_default_callbacks=False)), **kwargs)

    def create_subscription(self, *args, event_callbacks=None, **kwargs):
        """Create a subscription; without ``event_callbacks``, one with no event handlers."""
        return super().create_subscription(*args, event_callbacks=event_callbacks or (
            SubscriptionEventCallbacks(use_default_callbacks=False)), **kwargs)


def taken_messages(subscription):
    """
    Yield ``(message, info)`` for every sample queued on a subscription no executor takes.

    Taken one by one, oldest first, without a callback (raw bytes for a ``raw``
    subscription); ``info`` is the message info (``source_timestamp``, ...).
    """
    with subscription.handle:
        taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
        while taken is not None:
            yield taken
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)


class LatestMessage:
    """
    The newest message on a topic, read when a node needs it rather than at each arrival.

    A keep-last-1 subscription of a companion node (``<node>_<suffix>``, same namespace
    and context, so the same remappings) that no executor spins: DDS keeps the newest
    sample and ``take`` reads it. For a stream read only now and then (the planner's
    vehicle state, published every tick, used when a ``target_depth`` is planned) this
    saves the executor wake-up of every message: a fifth of the planner's CPU at the
    lockstep's rate (``bench/bench_mission.py``).
    """

    def __init__(self, node, msg_type, topic, qos, suffix):
        self._node = LeanNode(f'{node.get_name()}_{suffix}', namespace=node.get_namespace(),
                              context=node.context, start_parameter_services=False,
                              parameter_overrides=[Parameter('use_sim_time', value=False)])
        self._subscription = self._node.create_subscription(
            msg_type, topic, lambda _: None, QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=1, reliability=qos.reliability,
                durability=qos.durability))

    def take(self):
        """Return the newest message received since the last ``take``, or ``None``."""
        latest = None
        for latest, _ in taken_messages(self._subscription):
            pass
        return latest

    def destroy(self):
        """Destroy the companion node."""
        self._node.destroy_node()


def _leave_sigint_to_rclpy(signum, frame):
    """Do nothing: rclpy's own SIGINT handler, which runs first, shuts the context down."""


def run_node(node_class, args=None, startup_errors=()):
    """Run one node until Ctrl-C or SIGTERM (the Jazzy ``main()``); see ``run_nodes``."""
    return run_nodes((node_class,), args, startup_errors)


def run_nodes(node_classes, args=None, startup_errors=()):
    """
    Run nodes in one executor until Ctrl-C or SIGTERM, then shut down cleanly.

    The executor is ``make_executor``'s: a ``ServiceDeskExecutor``, which walks the nodes'
    services only while a request waits, or rclpy's ``SingleThreadedExecutor``
    (``SUBDIVE_EXECUTOR=stock``, or an rclpy version the lean one does not mirror).

    One node per process is the usual ``main()``; several (``node_classes``, made in that
    order, destroyed in the reverse) is what a component container does: one context, so
    one DDS participant, and one executor for all of them (``nodes/vehicle_node.py``).
    Every node gets the process's arguments (``--ros-args``: remaps, ``-p``, params file).
    rclpy's signal handlers (SIGINT and SIGTERM, installed by ``rclpy.init``) shut the
    context down, which ends the spin with ``ExternalShutdownException``: both signals
    take the same clean path, without a traceback. The executor is made before the nodes,
    first thing after ``init``: a signal that lands while rclpy would otherwise be making
    it inside ``spin`` leaves a half-built executor whose finalizer prints a traceback.
    For the same reason SIGINT gets a Python handler that does nothing before ``init``:
    rclpy's handler chains to the one it replaces, and Python's default raises
    ``KeyboardInterrupt`` wherever the main thread is, even inside rclpy's ``Task``
    constructor (whose finalizer then prints ``AttributeError``); with the no-op, the
    shutdown arrives only as ``ExternalShutdownException`` from the spin.
    A node that cannot start (a bad parameter in a params file, or one of
    ``startup_errors``) ends the process with status 1 and one line of error naming it;
    the nodes made before it are destroyed. Returns the exit status.
    """
    signal.signal(signal.SIGINT, _leave_sigint_to_rclpy)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.ALL)
    nodes, node_class, executor = [], node_classes[0], None
    try:
        executor = make_executor()
        for node_class in node_classes:
            nodes.append(node_class())
            executor.add_node(nodes[-1])
        executor.spin()
    except ExternalShutdownException:
        pass
    except (ParameterException, ValueError, OSError, *startup_errors) as error:
        if rclpy.ok():
            print(f'{node_class.__name__}: cannot start: {error}', file=sys.stderr)
            return 1
    except Exception:  # a callback that ran into the shutdown a signal started
        if rclpy.ok():
            raise
    finally:
        if executor is not None:
            executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
