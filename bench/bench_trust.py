"""
Benchmark what a ``TrustedSubscription`` costs the executor, against a plain subscription.

Prints the CPU time per executor wake-up of a node that holds, besides the subscription
woken ``MESSAGES`` times, either a plain subscription to ``plan`` or a trusted one (a
``Waitable`` the executor walks at every wake-up), and the cost of judging one message
(take with its gid, deserialize, the graph lookup cached per publisher) against a
plain callback. One process, DDS on loopback; timings on a shared machine are inflated.
"""

import contextlib
import os
import threading
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from domains import bench_domain_id  # noqa: E402 -- after the environment above
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from subdive_ros.nodes import interfaces as ifc  # noqa: E402
from subdive_ros.runtime.node_runtime import LeanNode  # noqa: E402
from subdive_ros.runtime.trust import TrustedSubscription  # noqa: E402

os.environ.setdefault('ROS_DOMAIN_ID', str(bench_domain_id()))  # read by rclpy.init
MESSAGES = 3000
PLANS = 200


@contextlib.contextmanager
def spun_node(name, trusted, on_plan, plan_qos, done):
    """
    Yield a node in a context of its own, spun until ``done``, with a ``plan`` subscription.

    The subscription is plain or a ``TrustedSubscription`` (trusting ``planner``);
    ``on_plan`` gets its messages. Everything is torn down at exit.
    """
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    node = LeanNode(name, context=context)
    guarded = None
    if trusted:
        guarded = TrustedSubscription(node, JointState, ifc.PLAN_TOPIC, plan_qos, 'planner',
                                      on_plan, lambda *_: None)
    else:
        node.create_subscription(JointState, ifc.PLAN_TOPIC, on_plan, plan_qos)
    executor.add_node(node)
    spinner = threading.Thread(target=lambda: executor.spin_until_future_complete(
        _event_future(done)), daemon=True)
    try:
        yield node, spinner
    finally:
        if spinner.ident is not None:  # started: it ends once ``done`` is set
            spinner.join(10.0)
        if guarded is not None:
            guarded.destroy()
        node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)


def counter(total, done):
    """Return a callback that sets ``done`` at its ``total``-th call."""
    count = [0]

    def on_message(_):
        count[0] += 1
        if count[0] == total:
            done.set()
    return on_message


def wake_ups(trusted):
    """Return CPU seconds per wake-up with a plain or trusted ``plan`` subscription beside."""
    done = threading.Event()
    with spun_node('bench', trusted, lambda _: None, ifc.LATCHED_QOS, done) as (node, spinner):
        node.create_subscription(Float64, 'numbers', counter(MESSAGES, done), ifc.STREAM_QOS)
        publisher = node.create_publisher(Float64, 'numbers', ifc.STREAM_QOS)
        started = time.process_time()
        spinner.start()
        for value in range(MESSAGES):
            publisher.publish(Float64(data=float(value)))
            time.sleep(0.0002)  # one wake-up per message, not a burst taken at once
        assert done.wait(60.0), 'not every message arrived'
        spent = time.process_time() - started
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
        done = threading.Event()
        with spun_node('planner', trusted, counter(PLANS, done), ifc.STREAM_QOS,
                       done) as (node, spinner):
            publisher = node.create_publisher(JointState, ifc.PLAN_TOPIC, ifc.STREAM_QOS)
            msg = ifc.plan_to_msg({f'field_{i}': float(i) for i in range(20)},
                                  rclpy.time.Time(nanoseconds=1))
            spinner.start()
            started = time.perf_counter()
            for _ in range(PLANS):
                publisher.publish(msg)
                time.sleep(0.001)
            assert done.wait(60.0), 'not every plan arrived'
            results[trusted] = (time.perf_counter() - started - PLANS * 0.001) / PLANS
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
