"""
A ``SingleThreadedExecutor`` whose walk over the nodes costs less CPU (``LeanExecutor``).

It yields what rclpy's walk yields, in the same order (pending tasks, ready waitables,
then per node timers, subscriptions, guard conditions, clients, services), through
rclpy's own handlers, but: a callback group of rclpy's own kinds (or one whose class
sets ``answers_as_a_whole``) is asked once a walk, not once per entity; handles are held
without an ``ExitStack``; the wait set is kept while its entity counts stay the same;
running a callback does not trigger the executor's guard condition (this thread walks
next anyway); and a wait that rclpy's signal guard condition ended raises
``ExternalShutdownException`` at once, before the context is seen shut down.
It overrides rclpy's private ``_wait_for_ready_callbacks`` and ``_make_handler``: it
runs only on the rclpy versions ``executors.MIRRORED_RCLPY`` names;
``bench/bench_fleet.py --executors lean stock`` measures it beside rclpy's.
"""

import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.executors import (ConditionReachedException, ExternalShutdownException,
                             ShutdownException, SingleThreadedExecutor, TimeoutException,
                             TimeoutObject)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.task import Task
from rclpy.utilities import timeout_sec_to_nsec
from rclpy.waitable import NumberOfEntities

WHOLE_GROUPS = (MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup)
"""rclpy's callback groups, whose ``can_execute`` is the same for each of their entities.

A group of another class is asked once a walk if the class has ``answers_as_a_whole``
true, else about each entity."""


class _Walk:
    """
    The entities that one walk waits on, per node and per kind, and the handles it holds.

    Only entities that may run now are taken (``Executor.can_execute``), with one answer
    per group that answers as a whole.
    """

    KINDS = ('timers', 'subscriptions', 'guards', 'clients', 'services')

    def __init__(self, nodes):
        self._answers = {}
        self.per_node = []  # (node, {kind: entities})
        self.waitables = []  # (waitable, node)
        self._held = []
        for node in nodes:
            entities = {kind: self._runnable(getattr(node, kind)) for kind in self.KINDS}
            for guard in entities['guards']:  # triggered but not handled: trigger it again
                if guard._executor_triggered:
                    guard.trigger()
            self.per_node.append((node, entities))
            self.waitables.extend((waitable, node)
                                  for waitable in self._runnable(node.waitables))

    def _runnable(self, entities):
        """Return those of ``entities`` that may run now."""
        answers = self._answers
        runnable = []
        for entity in entities:
            if entity._executor_event:
                continue
            group = entity.callback_group
            answer = answers.get(group)
            if answer is None:
                answer = group.can_execute(entity)
                if type(group) in WHOLE_GROUPS or getattr(group, 'answers_as_a_whole', False):
                    answers[group] = answer
            if answer:
                runnable.append(entity)
        return runnable

    def held(self, kind):
        """Hold the handles of every node's ``kind``; return the entities still valid."""
        return [entity for _, entities in self.per_node for entity in entities[kind]
                if self.hold(entity.handle)]

    def hold(self, handle):
        """Hold ``handle`` (or a waitable) until ``release``; return whether it is valid."""
        try:
            handle.__enter__()
        except InvalidHandle:
            return False
        self._held.append(handle)
        return True

    def release(self):
        """Let go of every handle held, newest first."""
        held, self._held = self._held, []
        for handle in reversed(held):
            handle.__exit__(None, None, None)


class LeanExecutor(SingleThreadedExecutor):
    """A ``SingleThreadedExecutor`` whose walk costs less (see the module's docstring)."""

    def __init__(self, *, context=None):
        super().__init__(context=context)
        self._wait_set, self._wait_set_counts = None, None

    def _kept_wait_set(self, counts):
        """Return an empty wait set for ``counts`` entities, the last one if it fits."""
        if counts != self._wait_set_counts:
            self._wait_set = _rclpy.WaitSet(*counts, self._context.handle)
            self._wait_set_counts = counts
        self._wait_set.clear_entities()
        return self._wait_set

    def _make_handler(self, entity, node, take_from_wait_list):
        """
        Return the task that takes and runs ``entity``'s work: rclpy's, less its triggers.

        The walk that follows it is this thread's own, and sees the entity again.
        """
        entity._executor_event = True  # out of the walks until it is taken

        async def handler(entity, is_shutdown, work_tracker):
            if is_shutdown or not entity.callback_group.beginning_execution(entity):
                entity._executor_event = False
                return
            with work_tracker:
                call_coroutine = take_from_wait_list(entity)
                entity._executor_event = False
                try:
                    if call_coroutine is not None:
                        await call_coroutine()
                finally:
                    entity.callback_group.ending_execution(entity)

        task = Task(handler, (entity, self._is_shutdown, self._work_tracker), executor=self)
        with self._tasks_lock:
            self._tasks.append((task, entity, node))
        return task

    def _wait_for_ready_callbacks(self, timeout_sec=None, nodes=None,
                                  condition=lambda: False):
        """
        Yield ``(handler, entity, node)`` for callbacks ready to run, as rclpy's walk does.

        :raise TimeoutException: on timeout.
        :raise ShutdownException: once the executor is shut down.
        :raise ConditionReachedException: when ``condition()`` becomes true.
        """
        timeout_ns = timeout_sec_to_nsec(
            timeout_sec.timeout if isinstance(timeout_sec, TimeoutObject) else timeout_sec)
        deadline_ns = time.monotonic_ns() + timeout_ns if timeout_ns > 0 else None
        yielded_work = False
        while not yielded_work and not self._is_shutdown and not condition():
            nodes_to_use = self.get_nodes() if nodes is None else nodes
            with self._tasks_lock:
                tasks = list(self._tasks)
            if tasks:
                for task, entity, node in reversed(tasks):
                    if (not task.executing() and not task.done()
                            and (node is None or node in nodes_to_use)):
                        yielded_work = True
                        yield task, entity, node
                with self._tasks_lock:
                    self._tasks = [entry for entry in self._tasks
                                   if not entry[0].done() and not entry[0].cancelled()]
            walk = _Walk(nodes_to_use)
            try:
                ready, wait_set = self._wait(walk, 0 if timeout_ns == 0 else deadline_ns)
                for waitable, node in walk.waitables:
                    if waitable.is_ready(wait_set) and \
                            waitable.callback_group.can_execute(waitable):
                        yielded_work = True
                        yield (self._make_handler(waitable, node, self._take_waitable),
                               waitable, node)
            finally:
                walk.release()
            for node, entities in walk.per_node:
                for entity, take in self._ready_in_order(entities, ready):
                    if entity.callback_group.can_execute(entity):
                        yielded_work = True
                        yield self._make_handler(entity, node, take), entity, node
            if timeout_ns == 0 or (deadline_ns is not None
                                   and time.monotonic_ns() >= deadline_ns):
                raise TimeoutException()
        if self._is_shutdown:
            raise ShutdownException()
        if condition():
            raise ConditionReachedException()

    def _ready_in_order(self, entities, ready):
        """
        Yield ``(entity, take)`` for one node's ready entities, in rclpy's order.

        Timers, subscriptions, guard conditions, clients, services; a timer only if it is
        still ready (rcl reports a cancelled timer ready).
        """
        for timer in entities['timers']:
            if timer.handle in ready and timer.handle.is_timer_ready():
                yield timer, self._take_timer
        for subscription in entities['subscriptions']:
            if subscription.handle in ready:
                yield subscription, self._take_subscription
        for guard in entities['guards']:
            if guard._executor_triggered:
                yield guard, self._take_guard_condition
        for client in entities['clients']:
            if client.handle in ready:
                yield client, self._take_client
        for service in entities['services']:
            if service.handle in ready:
                yield service, self._take_service

    def _wait(self, walk, deadline_ns):
        """
        Wait on the walk's entities until one is ready, ``deadline_ns`` or a wake-up.

        ``deadline_ns``: ``None`` waits without a limit, 0 does not wait. Return the handles
        found ready and the wait set (which the waitables read); guard conditions found
        triggered are marked so. The walk holds every handle until its ``release``.

        :raise ExternalShutdownException: once the context is shut down, or a signal's
            guard condition woke the wait (its shutdown follows; see the module's docstring).
        """
        timers, subscriptions, guards, clients, services = (
            walk.held(kind) for kind in walk.KINDS)
        guards += [guard for guard in (self._guard, self._sigint_gc)
                   if guard is not None and walk.hold(guard.handle)]
        walk.waitables = [(waitable, node) for waitable, node in walk.waitables
                          if walk.hold(waitable)]
        waitables = [waitable for waitable, _ in walk.waitables]
        counts = NumberOfEntities(len(subscriptions), len(guards), len(timers), len(clients),
                                  len(services))
        for waitable in waitables:
            counts += waitable.get_num_entities()
        walk.hold(self._context.handle)
        wait_set = self._kept_wait_set(tuple(getattr(counts, name)
                                             for name in NumberOfEntities.__slots__))
        for subscription in subscriptions:
            wait_set.add_subscription(subscription.handle)
        for client in clients:
            wait_set.add_client(client.handle)
        for service in services:
            wait_set.add_service(service.handle)
        for timer in timers:
            wait_set.add_timer(timer.handle)
        for guard in guards:
            wait_set.add_guard_condition(guard.handle)
        for waitable in waitables:
            waitable.add_to_wait_set(wait_set)
        wait_set.wait(-1 if deadline_ns is None
                      else max(deadline_ns - time.monotonic_ns(), 0))
        if self._is_shutdown:
            raise ShutdownException()
        triggered = set(wait_set.get_ready_entities('guard_condition'))
        if not self._context.ok() or (self._sigint_gc is not None
                                      and self._sigint_gc.handle.pointer in triggered):
            raise ExternalShutdownException()
        ready = set()
        for kind, waited in (('subscription', subscriptions), ('timer', timers),
                             ('client', clients), ('service', services)):
            pointers = wait_set.get_ready_entities(kind)
            if pointers:
                pointers = set(pointers)
                ready.update(entity.handle for entity in waited
                             if entity.handle.pointer in pointers)
        for guard in guards:
            if guard.handle.pointer in triggered:
                guard._executor_triggered = True
        return ready, wait_set
