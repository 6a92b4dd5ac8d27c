"""
Benchmark one ``Inbox.wait`` against a wait set made afresh for each wait.

The recorder's intake waits on some 25 subscriptions, once or more per message it
records. Made for each wait, a wait set costs the handles of all of them taken and let go,
and the set itself allocated (what ``Inbox.wait`` did before it kept its set, and what
rclpy's executor does at each wake-up). Prints the CPU time of the reading thread per
wait, both ways in one run, alternating in blocks, woken by the inbox's guard condition
(no message, so no callback is timed), and their ratio. One process, DDS on loopback.
Run: ``.venv/bin/python bench/bench_inbox_wait.py``.
"""

from contextlib import ExitStack
import os
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from domains import bench_domain_id  # noqa: E402 -- after the environment above
import rclpy  # noqa: E402
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from subdive_ros.runtime.inbox import Inbox  # noqa: E402
from subdive_ros.runtime.node_runtime import LeanNode  # noqa: E402

os.environ.setdefault('ROS_DOMAIN_ID', str(bench_domain_id()))  # read by rclpy.init
SUBSCRIPTIONS = 25
WAITS = 5000
BLOCKS = 4


def wait_afresh(subscriptions, guard, context):
    """Wait once on a wait set made for this wait (the handles taken, then let go)."""
    with ExitStack() as handles:
        for handle in (guard.handle, context.handle):
            handles.enter_context(handle)
        wait_set = _rclpy.WaitSet(len(subscriptions), 1, 0, 0, 0, 0, context.handle)
        wait_set.clear_entities()
        for subscription in subscriptions:
            handles.enter_context(subscription.handle)
            wait_set.add_subscription(subscription.handle)
        wait_set.add_guard_condition(guard.handle)
        wait_set.wait(-1)
        return wait_set.get_ready_entities('subscription')


def cpu_us_per_wait(wait, wake):
    """Return the thread's CPU microseconds per ``wait()``, each after a ``wake()``."""
    start = time.thread_time()
    for _ in range(WAITS):
        wake()
        wait()
    return (time.thread_time() - start) / WAITS * 1e6


def main():
    """Print the CPU per wait of both, side by side."""
    rclpy.init()
    node = LeanNode('bench_inbox_wait')
    try:
        inbox = Inbox(node)
        subscriptions = [inbox.subscribe(Float64, f'topic_{index}', 10, lambda _: None,
                                         raw=True) for index in range(SUBSCRIPTIONS)]
        guard = node.create_guard_condition(lambda: None)
        kept, afresh = [], []
        for _ in range(BLOCKS):
            kept.append(cpu_us_per_wait(inbox.wait, inbox.wake))
            afresh.append(cpu_us_per_wait(
                lambda: wait_afresh(subscriptions, guard, node.context), guard.trigger))
        inbox.destroy()
        print(f'{SUBSCRIPTIONS} subscriptions, {BLOCKS} x {WAITS} waits each way, '
              'CPU us per wait (blocks)')
        print('made afresh  ' + '  '.join(f'{value:6.1f}' for value in afresh))
        print('Inbox (kept) ' + '  '.join(f'{value:6.1f}' for value in kept))
        print(f'afresh / kept: {min(afresh) / min(kept):.2f} (best blocks)')
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
