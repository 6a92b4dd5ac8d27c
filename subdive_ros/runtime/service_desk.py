"""
Services and QoS events, walked by the executor only while one waits (``ServiceDeskExecutor``).

A node has some 13 services (parameters, lifecycle, type description, its own) that are
idle all mission long, yet rclpy's executor puts them in its wait set at every wake-up.
``ServiceDeskExecutor`` hands them, and the nodes' QoS-event handlers, to a
``ServiceDesk``: a thread that waits on them alone and only reports that one is ready.
Then the desk opens (its callback group lets the executor see them) and wakes the
executor, which takes the request and runs its callback in its own thread, as before.
Once it has run one, the desk closes and its thread waits again. The two never wait on
an entity at the same time: the thread waits only while the desk is closed, and the
executor sees its entities only while it is open.
"""

from contextlib import ExitStack
import threading

from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import EventHandler
from rclpy.exceptions import InvalidHandle
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from .lean_executor import LeanExecutor


class _OpenOnRequest(CallbackGroup):
    """The desk's callback group: executable only while the desk is open."""

    answers_as_a_whole = True  # the same for each entity: the lean walk asks once

    def __init__(self, desk):
        super().__init__()
        self._desk = desk

    def can_execute(self, entity):
        """Return whether the desk is open (a request waits)."""
        return self._desk.is_open()

    def beginning_execution(self, entity):
        """Let the executor run the entity's callback while the desk is open."""
        return self._desk.is_open()

    def ending_execution(self, entity):
        """Close the desk: one of its callbacks has run."""
        self._desk.served()


class ServiceDesk:
    """
    The services and QoS-event handlers of some nodes, waited on by a thread of their own.

    ``wake`` is called (from the desk's thread) when the desk opens: the executor's
    ``wake``, so that its next walk sees them.
    """

    def __init__(self, context, wake):
        self._context = context
        self._wake_executor = wake
        self._group = _OpenOnRequest(self)
        self._lock = threading.Lock()
        self._released = threading.Condition(self._lock)  # the thread's wait has ended
        self._entities = {}  # service or event handler -> the callback group it had
        self._waiting_on = frozenset()  # the entities of the thread's wait in progress
        self._open = threading.Event()
        self._closed = threading.Event()
        self._idle = threading.Event()  # set when the desk closes after a request
        self._wake = GuardCondition(None, None, context=context)
        self._thread = None
        context.on_shutdown(self._stop)

    def add(self, node):
        """
        Take over the services and event handlers ``node`` has now (only their group).

        Only while no executor walks them: a node not yet added to one.
        """
        with self._lock:
            for entity in _desk_entities(node):
                if entity not in self._entities:
                    self._entities[entity] = entity.callback_group
                    entity.callback_group = self._group
                    self._group.add_entity(entity)
            if self._thread is None and not self._closed.is_set():
                self._thread = threading.Thread(target=self._run, daemon=True,
                                                name='service_desk')
                self._thread.start()
        self._wake.trigger()

    def give_back(self, node):
        """
        Return ``node``'s services and event handlers to the callback groups they had.

        Once the desk's thread has left any wait on them: then another executor may walk
        them.
        """
        entities = _desk_entities(node)
        with self._lock:
            for entity in entities:
                group = self._entities.pop(entity, None)
                if group is not None:
                    entity.callback_group = group
            self._wake.trigger()
            while (not self._closed.is_set() and threading.current_thread() is not self._thread
                   and not self._waiting_on.isdisjoint(entities)):
                self._released.wait()

    def is_open(self):
        """Return whether a request (or an event) waits for the executor."""
        return self._open.is_set()

    def served(self):
        """Close the desk (the executor ran one of its callbacks); its thread waits again."""
        self._open.clear()
        self._idle.set()

    def close(self):
        """Stop the desk's thread and wait for it to end; the entities stay in its group."""
        self._stop()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join()

    def _stop(self):
        """Tell the desk's thread to end (also at the context's shutdown, under its lock)."""
        self._closed.set()
        self._idle.set()
        self._wake.trigger()
        with self._lock:
            self._released.notify_all()

    def _run(self):
        """Wait for a request; open the desk and wake the executor; wait until it served."""
        while not self._closed.is_set():
            try:
                waits = self._request_waits()
            except (InvalidHandle, _rclpy.RCLError):
                if self._context.ok():
                    raise
                break  # the context was shut down before the desk heard of it
            if not waits:
                continue
            self._idle.clear()
            self._open.set()
            self._wake_executor()
            self._idle.wait()
        self._open.clear()

    def _request_waits(self):
        """Wait on the desk's entities (and the wake-up); return whether one is ready."""
        with self._lock:
            entities = list(self._entities)
            self._waiting_on = frozenset(entities)
        try:
            return self._wait_on(entities)
        finally:
            with self._lock:
                self._waiting_on = frozenset()
                self._released.notify_all()

    def _wait_on(self, entities):
        """Wait on ``entities`` (and the wake-up); return whether one of them is ready."""
        with ExitStack() as handles:
            handles.enter_context(self._wake.handle)
            handles.enter_context(self._context.handle)
            services, events = [], []
            for entity in entities:
                try:
                    handles.enter_context(entity if isinstance(entity, EventHandler)
                                          else entity.handle)
                except InvalidHandle:  # destroyed with its node: nothing more to wait on
                    with self._lock:
                        self._entities.pop(entity, None)
                    continue
                (events if isinstance(entity, EventHandler) else services).append(entity)
            wait_set = _rclpy.WaitSet(0, 1, 0, 0, len(services), len(events),
                                      self._context.handle)
            wait_set.clear_entities()
            for service in services:
                wait_set.add_service(service.handle)
            for event in events:
                event.add_to_wait_set(wait_set)
            wait_set.add_guard_condition(self._wake.handle)
            wait_set.wait(-1)
            ready = (bool(wait_set.get_ready_entities('service'))
                     or any(event.is_ready(wait_set) for event in events))
            return ready and not self._closed.is_set()


def _desk_entities(node):
    """Return the entities of ``node`` that wait at a desk: services, QoS-event handlers."""
    return list(node.services) + [waitable for waitable in node.waitables
                                  if isinstance(waitable, EventHandler)]


class ServiceDeskExecutor(LeanExecutor):
    """
    A ``SingleThreadedExecutor`` whose nodes' services and QoS events wait at a desk.

    A node's entities go to the desk when the node is added, before the executor can
    walk them: those it makes later stay in the executor's walk, as with rclpy's own
    executor (moved meanwhile, an event handler could be in the executor's wait set and
    the desk's at once).
    """

    def __init__(self, *, context=None):
        super().__init__(context=context)
        self._desk = ServiceDesk(self._context, self.wake)

    def add_node(self, node):
        """Add ``node``, its services and event handlers to the desk; return if it was."""
        if node in self.get_nodes():
            return False
        self._desk.add(node)
        return super().add_node(node)

    def remove_node(self, node):
        """Remove ``node``; its desk's entities go back to their own callback groups."""
        super().remove_node(node)
        self._desk.give_back(node)

    def shutdown(self, timeout_sec=None):
        """Close the desk, then shut down as a ``SingleThreadedExecutor`` does."""
        self._desk.close()
        return super().shutdown(timeout_sec)
