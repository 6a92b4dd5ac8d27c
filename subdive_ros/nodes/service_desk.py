"""
Services that the executor walks only while a request waits (``ServiceDeskExecutor``).

At every wake-up, rclpy's executor rebuilds its wait set from every entity of every node
it spins, and a node of this package has 13-14 services: six parameter services, five
lifecycle services, the type-description service and its own. They are idle all
mission long, yet they were 27 of the 46 entities that a ``vehicle`` walked at each of
its ~4 wake-ups a tick. With the services left out of the walk until a request comes,
the walk took 215-245 us instead of 339 us a wake-up (CPU time of the thread, blocking
excluded; README, Scaling).

``ServiceDeskExecutor`` is a ``SingleThreadedExecutor`` that hands the services of each
node it is given to a ``ServiceDesk``. The desk's thread waits on those services alone
(a wait set of its own, which only reports that a request waits: it takes nothing).
When one does, the desk opens: its callback group lets the executor see the services,
and it wakes the executor. The executor then takes and answers the request in its own
thread, as before, so a service callback never runs beside the node's other callbacks.
Once the executor has run a service callback, the desk closes and its thread waits
again; a second request that came meanwhile opens it again at once. The two never wait
on a service at the same time: the thread waits only while the desk is closed, and the
executor sees the services only while it is open.
"""

from contextlib import ExitStack
import threading

from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.executors import SingleThreadedExecutor
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


class _OpenOnRequest(CallbackGroup):
    """The desk's callback group: executable only while the desk is open."""

    def __init__(self, desk):
        super().__init__()
        self._desk = desk

    def can_execute(self, entity):
        """Return whether the desk is open (a request waits)."""
        return self._desk.is_open()

    def beginning_execution(self, entity):
        """Let the executor run the service while the desk is open."""
        return self._desk.is_open()

    def ending_execution(self, entity):
        """Close the desk: a service callback has run."""
        self._desk.served()


class ServiceDesk:
    """
    The services of some nodes, waited on by a thread of their own until a request comes.

    ``wake`` is called (from the desk's thread) when the desk opens: the executor's
    ``wake``, so that its next walk sees the services.
    """

    def __init__(self, context, wake):
        self._context = context
        self._wake_executor = wake
        self._group = _OpenOnRequest(self)
        self._lock = threading.Lock()
        self._services = {}  # service -> the callback group it had
        self._open = threading.Event()
        self._closed = threading.Event()
        self._idle = threading.Event()  # set when the desk closes after a request
        self._wake = GuardCondition(None, None, context=context)
        self._thread = None
        context.on_shutdown(self._stop)

    def add(self, node):
        """Take over the services ``node`` has now (it keeps them; only the group changes)."""
        with self._lock:
            for service in node.services:
                if service not in self._services:
                    self._services[service] = service.callback_group
                    service.callback_group = self._group
                    self._group.add_entity(service)
            if self._thread is None and not self._closed.is_set():
                self._thread = threading.Thread(target=self._run, daemon=True,
                                                name='service_desk')
                self._thread.start()
        self._wake.trigger()

    def give_back(self, node):
        """Return ``node``'s services to the callback groups they had."""
        with self._lock:
            for service in list(node.services):
                group = self._services.pop(service, None)
                if group is not None:
                    service.callback_group = group
        self._wake.trigger()

    def is_open(self):
        """Return whether a request waits for the executor."""
        return self._open.is_set()

    def served(self):
        """Close the desk (the executor ran a service callback); its thread waits again."""
        self._open.clear()
        self._idle.set()

    def close(self):
        """Stop the desk's thread and wait for it to end; the services stay where they are."""
        self._stop()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join()

    def _stop(self):
        """Tell the desk's thread to end (also at the context's shutdown, under its lock)."""
        self._closed.set()
        self._idle.set()
        self._wake.trigger()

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
        """Wait on the services (and the wake-up); return whether a request waits."""
        with self._lock:
            services = list(self._services)
        with ExitStack() as handles:
            handles.enter_context(self._wake.handle)
            handles.enter_context(self._context.handle)
            held = []
            for service in services:
                try:
                    handles.enter_context(service.handle)
                except InvalidHandle:  # destroyed with its node: nothing more to wait on
                    with self._lock:
                        self._services.pop(service, None)
                    continue
                held.append(service)
            wait_set = _rclpy.WaitSet(0, 1, 0, 0, len(held), 0, self._context.handle)
            wait_set.clear_entities()
            for service in held:
                wait_set.add_service(service.handle)
            wait_set.add_guard_condition(self._wake.handle)
            wait_set.wait(-1)
            return bool(wait_set.get_ready_entities('service')) and not self._closed.is_set()


class ServiceDeskExecutor(SingleThreadedExecutor):
    """A ``SingleThreadedExecutor`` whose nodes' services wait at a ``ServiceDesk``."""

    def __init__(self, *, context=None):
        super().__init__(context=context)
        self._desk = ServiceDesk(self._context, self.wake)

    def add_node(self, node):
        """Add ``node``, its services to the desk; return whether it was added."""
        added = super().add_node(node)
        if added:
            self._desk.add(node)
        return added

    def remove_node(self, node):
        """Remove ``node``; its services go back to their own callback groups."""
        super().remove_node(node)
        self._desk.give_back(node)

    def shutdown(self, timeout_sec=None):
        """Close the desk, then shut down as a ``SingleThreadedExecutor`` does."""
        self._desk.close()
        return super().shutdown(timeout_sec)
