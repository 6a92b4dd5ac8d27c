"""
The lean walk: what rclpy's own executor runs, in its order, for less CPU a walk.

rclpy's ``SingleThreadedExecutor`` is the oracle: the same nodes and the same events,
spun by each, must run the same callbacks in the same order. Then what a walk must still
do alone: time out, run tasks and coroutines, forget a destroyed entity, ask a group
that is not one of rclpy's own about each entity. Every node process of the package runs
under it (``run_nodes``), so the multi-process tests drive it too.
"""

import contextlib
import threading
import time

import pytest
import rclpy
from rclpy.callback_groups import CallbackGroup, MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.task import Future
from std_msgs.msg import Float64

import ros_helpers as rh  # noqa: I100 -- sets the DDS environment before rclpy starts
from subdive_ros.runtime.lean_executor import LeanExecutor
from subdive_ros.runtime.node_runtime import LeanNode

EXECUTORS = {'rclpy': SingleThreadedExecutor, 'lean': LeanExecutor}
QOS = QoSProfile(depth=50)


@pytest.fixture
def context():
    """Yield a private, initialized ``rclpy.Context`` (the test's domain, loopback only)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


@contextlib.contextmanager
def spun_by(executor, node):
    """Add ``node`` to ``executor``; at the end, shut the executor down, destroy the node."""
    executor.add_node(node)
    try:
        yield executor
    finally:
        executor.shutdown()
        node.destroy_node()


def matched(node, topic, subscriptions):
    """
    Return a publisher of ``node`` on ``topic``, matched to its ``subscriptions``.

    Within one participant, Fast DDS matches endpoints as they are made, so that a
    message published now is queued on each of them before any executor spins.
    """
    publisher = node.create_publisher(Float64, topic, QOS)
    assert publisher.get_subscription_count() == subscriptions
    return publisher


def spin_until_idle(executor, idle_walks=3):
    """Spin without waiting until ``idle_walks`` walks in a row ran nothing of ``log``."""
    idle = 0
    while idle < idle_walks:
        before = len(executor.log)
        executor.spin_once(timeout_sec=0)
        idle = idle + 1 if len(executor.log) == before else 0


def flown(context, make_executor):
    """
    Return the callbacks run, in order, for one scripted set of events.

    One node (the order of several is a set's): a subscription on each of two topics, a
    second one on the first topic in a group of its own, a guard condition and a one-shot
    timer. Messages are queued before the spin (delivered within the participant), so
    that both executors see the same ready entities at their first walk.
    """
    executor = make_executor(context=context)
    executor.log = log = []
    node = LeanNode('flown', context=context, start_parameter_services=False)

    def logged(name):
        return lambda msg=None: log.append((name, getattr(msg, 'data', None)))

    node.create_subscription(Float64, 'a', logged('a'), QOS)
    node.create_subscription(Float64, 'b', logged('b'), QOS)
    node.create_subscription(Float64, 'a', logged('a, own group'), QOS,
                             callback_group=MutuallyExclusiveCallbackGroup())
    guard = node.create_guard_condition(logged('guard'))
    timer = node.create_timer(0.0, lambda: (log.append(('timer', None)), timer.cancel()))
    publishers = [matched(node, topic, count) for topic, count in (('a', 2), ('b', 1))]
    for value in range(3):
        publishers[0].publish(Float64(data=float(value)))
        publishers[1].publish(Float64(data=10.0 + value))
    guard.trigger()
    with spun_by(executor, node):
        spin_until_idle(executor)
    return log


def test_the_lean_walk_runs_what_rclpy_runs_in_the_same_order(context):
    rclpy_log = flown(context, SingleThreadedExecutor)
    lean_log = flown(context, LeanExecutor)
    assert len(rclpy_log) == 3 + 3 + 3 + 1 + 1, rclpy_log
    assert lean_log == rclpy_log


@pytest.mark.parametrize('kind', sorted(EXECUTORS))
def test_spin_once_with_nothing_ready_returns_after_its_timeout(context, kind):
    """
    With nothing ready, ``spin_once`` returns, and not before its timeout.

    A timeout of 0 must return too (a wait without a limit would not); how soon either
    returns is a latency, which the machine's load decides: not asserted here.
    """
    node = LeanNode('idle', context=context, start_parameter_services=False)
    with spun_by(EXECUTORS[kind](context=context), node) as executor:
        for timeout_s in (0.3, 0.0):  # the first wait takes the wake-up of add_node
            spinning = threading.Thread(target=executor.spin_once,
                                        kwargs={'timeout_sec': timeout_s}, daemon=True)
            started = time.monotonic()
            spinning.start()
            spinning.join(timeout=rh.WAIT_S)
            assert not spinning.is_alive(), f'spin_once({timeout_s}) did not return'
            assert time.monotonic() - started >= timeout_s


def test_a_coroutine_task_awaits_a_future_that_a_timer_completes(context):
    executor = LeanExecutor(context=context)
    node = LeanNode('tasks', context=context, start_parameter_services=False)
    done_by_timer = Future(executor=executor)
    timer = node.create_timer(0.01, lambda: (done_by_timer.set_result(42.0), timer.cancel()))

    async def twice():
        return 2.0 * await done_by_timer

    with spun_by(executor, node):
        task = executor.create_task(twice)
        executor.spin_until_future_complete(task, timeout_sec=rh.WAIT_S)
    assert task.done()
    assert task.result() == 84.0


def test_a_destroyed_subscription_is_not_waited_on_and_the_others_go_on(context):
    executor = LeanExecutor(context=context)
    executor.log = []
    node = LeanNode('destroying', context=context, start_parameter_services=False)
    node.create_subscription(Float64, 'kept', lambda msg: executor.log.append(
        ('kept', msg.data)), QOS)
    gone = node.create_subscription(Float64, 'gone', lambda msg: executor.log.append(
        ('gone', msg.data)), QOS)
    publishers = {topic: matched(node, topic, 1) for topic in ('kept', 'gone')}
    with spun_by(executor, node):
        spin_until_idle(executor)
        assert node.destroy_subscription(gone)
        for publisher in publishers.values():
            publisher.publish(Float64(data=1.0))
        spin_until_idle(executor)
    assert executor.log == [('kept', 1.0)]


class _OnlyNamed(CallbackGroup):
    """A group of the test's own whose answer depends on the entity: one topic may run."""

    def __init__(self, topic):
        super().__init__()
        self.topic = topic

    def can_execute(self, entity):
        """Let only the subscription to ``topic`` run."""
        return entity.topic_name == self.topic

    def beginning_execution(self, entity):
        """Run only the subscription to ``topic``."""
        return self.can_execute(entity)

    def ending_execution(self, entity):
        """Nothing to undo."""


def test_a_group_that_is_not_rclpys_own_is_asked_about_each_entity(context):
    executor = LeanExecutor(context=context)
    executor.log = []
    node = LeanNode('grouped', context=context, start_parameter_services=False)
    group = _OnlyNamed('/allowed')
    for topic in ('refused', 'allowed'):
        node.create_subscription(Float64, topic, lambda msg, topic=topic: executor.log.append(
            (topic, msg.data)), QOS, callback_group=group)
    for topic in ('refused', 'allowed'):
        matched(node, topic, 1).publish(Float64(data=2.0))
    with spun_by(executor, node):
        spin_until_idle(executor)
    assert executor.log == [('allowed', 2.0)]


def test_a_callback_run_costs_one_wait_not_two(context):
    """
    The thread that ran a callback walks next: no trigger of its own makes that wait empty.

    rclpy's handler triggers the executor's guard condition twice per callback, and the
    wait after each callback returned at once with nothing to do (3.4 waits a tick in a
    vehicle, 2.3 without those triggers). Each message here is sent once the previous
    one has been taken, so each needs a wake-up of its own.
    """
    executor = LeanExecutor(context=context)
    node = LeanNode('counted', context=context, start_parameter_services=False)
    taken = threading.Semaphore(0)
    node.create_subscription(Float64, 'counted', lambda _: taken.release(), QOS)
    publisher = matched(node, 'counted', 1)
    waits = []
    wait = executor._wait
    executor._wait = lambda *args: (waits.append(None), wait(*args))[1]
    messages = 20
    with spun_by(executor, node):
        spinning = threading.Thread(target=executor.spin, daemon=True)
        spinning.start()
        for value in range(messages):
            publisher.publish(Float64(data=float(value)))
            assert taken.acquire(timeout=rh.WAIT_S), f'message {value} was not taken'
        waited = len(waits)
    spinning.join(timeout=rh.WAIT_S)
    assert messages <= waited <= messages + 2


def test_a_signal_ends_the_spin_even_before_the_context_is_shut_down(context):
    """
    The signal thread of rclpy triggers the signal guard conditions, then shuts down.

    A wait woken in between found the context still up and waited again, for ever (a
    recorder that never closed its bag after SIGINT). The trigger alone, the context up,
    is that moment held still: the lean walk ends its spin; rclpy's walks on.
    """
    results = {}
    for kind in ('rclpy', 'lean'):
        node = LeanNode(f'signalled_{kind}', context=context, start_parameter_services=False)
        with spun_by(EXECUTORS[kind](context=context), node) as executor:
            executor._sigint_gc.trigger()
            try:
                executor.spin_once(timeout_sec=0.5)
                results[kind] = 'spun on'
            except ExternalShutdownException:
                results[kind] = 'ended'
        assert context.ok()
    assert results == {'rclpy': 'spun on', 'lean': 'ended'}
