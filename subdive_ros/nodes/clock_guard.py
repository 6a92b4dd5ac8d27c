"""
A node's watch on its own clock: rclpy's jump callback and a graph query of ``/clock``.

``ClockGuard(node, on_events)`` fills a ``control.clock_watch.ClockWatch``:

- a jump callback on the node's clock (``Clock.create_jump_callback`` with a
  ``JumpThreshold`` of any backward jump, 1 ns) reports every jump back, the moment the
  new time is set (before a timer of the new time fires);
- a steady-clock timer (1 Hz) asks the ROS graph who publishes ``/clock``
  (``get_publishers_info_by_topic``): more than one publisher makes time ambiguous.

``on_events(events, backward)`` gets the ``(level, text)`` events to report, and whether
the clock just jumped back (a controller drops its plans then). ``fault()`` says why the
clock cannot be trusted now (``None``: it can).
"""

import time

from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration

from . import interfaces as ifc
from ..control.clock_watch import ClockWatch

GRAPH_PERIOD_S = 1.0
"""How often the publishers of ``/clock`` are counted [s, steady clock]."""


class ClockGuard:
    """Backward jumps of a node's clock and the publishers of ``/clock``, reported."""

    def __init__(self, node, on_events):
        self.watch = ClockWatch()
        self._node = node
        self._on_events = on_events
        self._jump_handle = node.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=False), post_callback=self._on_jump)
        node.create_timer(GRAPH_PERIOD_S, self._count_publishers,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_jump(self, jump):
        """Take a jump of the node's clock (called as the new time is set)."""
        delta_ns = jump.delta.nanoseconds
        events = self.watch.on_jump(delta_ns, self._node.get_clock().now().nanoseconds,
                                    time.monotonic())
        if delta_ns < 0:
            self._on_events(events, True)

    def _count_publishers(self):
        """Ask the graph who publishes ``/clock``; report a change."""
        names = [f'{info.node_namespace.rstrip("/")}/{info.node_name}'
                 for info in self._node.get_publishers_info_by_topic(ifc.CLOCK_TOPIC)]
        events = self.watch.on_publishers(names)
        if events:
            self._on_events(events, False)

    def fault(self):
        """Return why the clock cannot be trusted now, or ``None``."""
        return self.watch.fault(time.monotonic())

    def status(self):
        """Return the clock's figures for ``/diagnostics``."""
        return self.watch.status(time.monotonic())
