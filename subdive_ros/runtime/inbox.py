"""
Subscriptions that a thread of the node reads itself, not the executor (``Inbox``).

Two threads wait for their messages anyway: a plant's tick thread (the controller's
answer to each ``/clock``) and the recorder's intake (each message to the writer).
Their subscriptions stay on their node, so the ROS graph and remaps see them as any
other, but in a callback group that no executor runs: the thread waits on a wait set
of its own over just those subscriptions and calls their callbacks itself, and the
executor neither wakes for their messages nor walks them.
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

    answers_as_a_whole = True  # never, for each entity: the lean walk asks once

    def can_execute(self, entity):
        """Return ``False``: the entity is left out of every executor's wait set."""
        return False

    def beginning_execution(self, entity):
        """Return ``False``: never run by an executor."""
        return False

    def ending_execution(self, entity):
        """Do nothing (never begun)."""


class _KeptWaitSet:
    """
    A wait set over an ``Inbox``'s subscriptions, kept from one wait to the next.

    Made again only when ``subscribe`` adds one: making a wait set and holding the handles
    of 25 subscriptions for each wait costs several times the CPU of a kept one (the
    recorder's intake waits once or more per message). The handles
    stay held, so that their entities cannot be destroyed under the wait set, until
    ``release``, which only the thread that waits on it (``reader``) may call while it
    lives.
    """

    def __init__(self, entries, wake, context):
        self.entries = entries
        self.reader = threading.current_thread()
        self._held = ExitStack()
        try:
            self._held.enter_context(wake.handle)
            self._held.enter_context(context.handle)
            self._handles = [subscription.handle for subscription, _, _ in entries]
            for handle in self._handles:
                self._held.enter_context(handle)
            self._wait_set = _rclpy.WaitSet(len(entries), 1, 0, 0, 0, 0, context.handle)
        except BaseException:
            self._held.close()
            raise
        self._entry_of = {handle.pointer: entry for handle, entry in zip(self._handles, entries)}

    def wait(self, wake, timeout_ns):
        """Wait (``timeout_ns``, -1: no limit); return the entries found ready, in order."""
        wait_set = self._wait_set
        wait_set.clear_entities()
        for handle in self._handles:
            wait_set.add_subscription(handle)
        wait_set.add_guard_condition(wake.handle)
        wait_set.wait(timeout_ns)
        return [self._entry_of[ready] for ready in wait_set.get_ready_entities('subscription')]

    def release(self):
        """Let go of the handles."""
        self._held.close()


class Inbox:
    """A node's subscriptions read by the one thread that calls ``take`` or ``wait``."""

    def __init__(self, node):
        self._node = node
        self._group = _NotExecuted()
        self._lock = threading.Lock()
        self._entries = []  # (subscription, callback, with_info)
        self._kept = None  # the reading thread's _KeptWaitSet
        self._wake = GuardCondition(None, None, context=node.context)
        # A wait ends with rclpy.shutdown(). A signal shuts rcl down without calling this
        # (rclpy#532): the owner's close or destroy wakes its thread then.
        node.context.on_shutdown(self.wake)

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
        context = self._node.context
        if not context.ok():
            return False
        if self._kept is None or self._kept.entries is not self._entries:
            self._release()
            self._kept = _KeptWaitSet(self._entries, self._wake, context)
        self._take(self._kept.wait(self._wake, -1 if timeout_s is None
                                   else timeout_sec_to_nsec(max(timeout_s, 0.0))))
        return context.ok()

    def _release(self):
        """Let go of the kept wait set and its handles (from the thread that waited on it)."""
        kept, self._kept = self._kept, None
        if kept is not None:
            kept.release()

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
        """
        Release the wait set, destroy the wake-up guard (the subscriptions go with the node).

        Call it from the reading thread or once that thread has ended: a thread still in a
        ``wait`` keeps the wait set and its handles (the process is ending anyway).
        """
        kept = self._kept
        if kept is not None and kept.reader is not threading.current_thread() \
                and kept.reader.is_alive():
            return
        self._release()
        guard, self._wake = self._wake, None
        if guard is not None:
            guard.destroy()
