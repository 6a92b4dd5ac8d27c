"""
Subscriptions that a thread of the node reads itself, not the executor (``Inbox``).

rclpy's executor walks every entity of every node it spins (parameter, lifecycle and
type-description services, timers, subscriptions) at each of its wake-ups, and wakes up
for each message that comes alone. Two threads wait for their messages anyway: a plant's
tick thread, which publishes ``/clock`` and waits for the controller's answer (``u_ref``
and ``reference``), and the recorder's intake, which only hands each message to the
writer. A world of four vehicles woke its executor for each of 8 answers a tick, over
some 70 entities; read here instead, the world's CPU fell by 36-41 % and the recorder's
by 14-19 %, side by side (README, Scaling). Their subscriptions stay on their node (the ROS
graph shows ``/sub1/plant`` subscribed to ``/sub1/u_ref``, remaps act on them as on any
other), in a callback group that no executor runs; the thread waits on a wait set of its
own over just those subscriptions and calls their callbacks itself.
"""

from contextlib import ExitStack
import threading

from rclpy.callback_groups import CallbackGroup
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.utilities import timeout_sec_to_nsec

from .node_runtime import taken_messages


class _NotExecuted(CallbackGroup):
    """A callback group whose entities no executor waits on or runs."""

    def can_execute(self, entity):
        """Return ``False``: the entity is left out of every executor's wait set."""
        return False

    def beginning_execution(self, entity):
        """Return ``False``: never run by an executor."""
        return False

    def ending_execution(self, entity):
        """Do nothing (never begun)."""


class Inbox:
    """A node's subscriptions read by the one thread that calls ``take`` or ``wait``."""

    def __init__(self, node):
        self._node = node
        self._group = _NotExecuted()
        self._lock = threading.Lock()
        self._entries = []  # (subscription, callback, with_info)
        self._wake = GuardCondition(None, None, context=node.context)
        node.context.on_shutdown(self.wake)  # a wait ends with the context (a signal)

    def subscribe(self, msg_type, topic, qos, callback, with_info=False, raw=False):
        """
        Subscribe ``callback(msg)`` (``callback(msg, info)`` with ``with_info``) on the node.

        ``info`` is the message info rclpy gives an executed callback (``source_timestamp``);
        ``raw``: the serialized bytes instead of a message. May be called from any thread:
        a ``wait`` in progress returns, so that the next one waits on this one too.
        """
        subscription = self._node.create_subscription(msg_type, topic, callback, qos,
                                                      callback_group=self._group, raw=raw)
        with self._lock:
            self._entries = self._entries + [(subscription, callback, with_info)]
        self.wake()
        return subscription

    def take(self):
        """Call the callbacks of every message received so far, topic by topic, in order."""
        self._take(self._entries)

    def wait(self, timeout_s=None):
        """
        Wait for a message (or ``wake``), then take it; return ``False`` once shut down.

        ``timeout_s``: at most this many wall seconds (``None``: until something comes).
        Only the subscriptions that the wait found ready are taken from: the recorder's
        intake waits on some 25 of them and is woken for most messages alone, and trying
        each of them at every wake-up cost more than the wait. A message that comes to
        another one meanwhile makes the next wait return at once.
        """
        entries = self._entries
        context = self._node.context
        if not context.ok():
            return False
        with ExitStack() as handles:
            for handle in (self._wake.handle, context.handle):
                handles.enter_context(handle)
            wait_set = _rclpy.WaitSet(len(entries), 1, 0, 0, 0, 0, context.handle)
            wait_set.clear_entities()
            for subscription, _, _ in entries:
                handles.enter_context(subscription.handle)
                wait_set.add_subscription(subscription.handle)
            wait_set.add_guard_condition(self._wake.handle)
            wait_set.wait(-1 if timeout_s is None else timeout_sec_to_nsec(max(timeout_s, 0.0)))
            ready = set(wait_set.get_ready_entities('subscription'))
            ready_entries = [entry for entry in entries if entry[0].handle.pointer in ready]
        self._take(ready_entries)
        return context.ok()

    @staticmethod
    def _take(entries):
        """Call the callbacks of every message received on ``entries``, topic by topic."""
        for subscription, callback, with_info in entries:
            for msg, info in taken_messages(subscription):
                if with_info:
                    callback(msg, info)
                else:
                    callback(msg)

    def wake(self):
        """End a ``wait`` in progress at once (a new subscription, or shutdown)."""
        if self._wake is not None:
            self._wake.trigger()

    def destroy(self):
        """Destroy the wake-up guard condition (the subscriptions go with the node)."""
        guard, self._wake = self._wake, None
        guard.destroy()
