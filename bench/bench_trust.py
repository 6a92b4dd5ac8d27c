"""
Benchmark what a ``TrustedSubscription`` costs the executor, against a plain subscription.

Prints the CPU time per executor wake-up of a node that holds, besides the subscription
woken ``MESSAGES`` times, either a plain subscription to ``plan`` or a trusted one (a
``Waitable`` the executor walks at every wake-up), and the cost of judging one message
(take with its gid, deserialize, the graph lookup cached per publisher) against a
plain callback. One process, DDS on loopback; timings on a shared machine are inflated.
"""

import os
import threading
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))

import rclpy  # noqa: E402 -- after the environment above
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from subdive_ros.nodes import interfaces as ifc  # noqa: E402
from subdive_ros.nodes.node_runtime import LeanNode  # noqa: E402
from subdive_ros.nodes.trust import TrustedSubscription  # noqa: E402

MESSAGES = 3000
PLANS = 200


def wake_ups(trusted):
    """Return CPU seconds per wake-up with a plain or trusted ``plan`` subscription beside."""
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    node = LeanNode('bench', context=context)
    received, done = [0], threading.Event()

    def on_number(_):
        received[0] += 1
        if received[0] == MESSAGES:
            done.set()
    node.create_subscription(Float64, 'numbers', on_number, ifc.STREAM_QOS)
    guarded = (TrustedSubscription(node, JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS,
                                   'planner', lambda _: None, lambda *_: None)
               if trusted else None)
    if not trusted:
        node.create_subscription(JointState, ifc.PLAN_TOPIC, lambda _: None, ifc.LATCHED_QOS)
    executor.add_node(node)
    publisher = node.create_publisher(Float64, 'numbers', ifc.STREAM_QOS)
    started = time.process_time()
    spinner = threading.Thread(target=lambda: executor.spin_until_future_complete(
        _event_future(done)), daemon=True)
    spinner.start()
    for value in range(MESSAGES):
        publisher.publish(Float64(data=float(value)))
        time.sleep(0.0002)  # one wake-up per message, not a burst taken at once
    assert done.wait(60.0), 'not every message arrived'
    spent = time.process_time() - started
    spinner.join(10.0)
    if guarded is not None:
        guarded.destroy()
    node.destroy_node()
    executor.shutdown()
    rclpy.shutdown(context=context)
    return spent / MESSAGES


def _event_future(event):
    """Return a future completed when ``event`` is set (polled by nobody: a thread sets it)."""
    from rclpy.task import Future
    future = Future()
    threading.Thread(target=lambda: (event.wait(60.0), future.set_result(True)),
                     daemon=True).start()
    return future


def judging():
    """Return wall seconds per plan judged (trusted source) and per plain plan callback."""
    results = {}
    for trusted in (False, True):
        context = rclpy.Context()
        rclpy.init(context=context)
        executor = SingleThreadedExecutor(context=context)
        node = LeanNode('planner', context=context)
        got, done = [0], threading.Event()

        def on_plan(_):
            got[0] += 1
            if got[0] == PLANS:
                done.set()
        guarded = (TrustedSubscription(node, JointState, ifc.PLAN_TOPIC, ifc.STREAM_QOS,
                                       'planner', on_plan, lambda *_: None)
                   if trusted else None)
        if not trusted:
            node.create_subscription(JointState, ifc.PLAN_TOPIC, on_plan, ifc.STREAM_QOS)
        executor.add_node(node)
        publisher = node.create_publisher(JointState, ifc.PLAN_TOPIC, ifc.STREAM_QOS)
        msg = ifc.plan_to_msg({f'field_{i}': float(i) for i in range(20)},
                              rclpy.time.Time(nanoseconds=1))
        spinner = threading.Thread(target=lambda: executor.spin_until_future_complete(
            _event_future(done)), daemon=True)
        spinner.start()
        started = time.perf_counter()
        for _ in range(PLANS):
            publisher.publish(msg)
            time.sleep(0.001)
        assert done.wait(60.0), 'not every plan arrived'
        results[trusted] = (time.perf_counter() - started - PLANS * 0.001) / PLANS
        spinner.join(10.0)
        if guarded is not None:
            guarded.destroy()
        node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)
    return results


def main():
    """Print the figures."""
    plain, trusted = wake_ups(False), wake_ups(True)
    print(f'CPU per wake-up, plain plan subscription beside: {plain * 1e6:.1f} us')
    print(f'CPU per wake-up, trusted plan subscription beside: {trusted * 1e6:.1f} us '
          f'(+{(trusted - plain) * 1e6:.1f} us)')
    judged = judging()
    print(f'per plan, plain callback: {judged[False] * 1e6:.0f} us wall; '
          f'trusted (gid, graph, deserialize): {judged[True] * 1e6:.0f} us wall')


if __name__ == '__main__':
    main()
