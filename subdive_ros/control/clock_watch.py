"""
Is the node's clock one clock? Backward jumps and extra ``/clock`` publishers, free of rclpy.

A node on simulated time trusts ``/clock`` blindly: two plants publishing the global
``/clock`` in one domain make every node's time jump between two timelines, so a plan
stamped on one is flown on the other, and a restarted plant starts its clock again from 0.
Neither shows in the messages; both show to the node:

- a **backward jump** of the node's clock (rclpy's jump callback, ``on_jump``): the times
  of every plan known are on a timeline that is gone;
- **more than one publisher** on ``/clock`` (a graph query, ``on_publishers``): time is
  ambiguous as long as they are there.

``ClockWatch.fault(now_s)`` says why the clock cannot be trusted now (``None``: it can).
"""

import math

CLOCK_SETTLE_S = 2.0
"""Steady seconds after the last backward jump during which the clock is still distrusted."""


class ClockWatch:
    """
    What a node knows of its clock: backward jumps and the publishers of ``/clock``.

    The clock is distrusted while more than one publisher is there, and for ``settle_s``
    (steady clock) after the last backward jump, so that a run of jumps between two
    timelines stays one fault rather than a flicker. Each observation returns the
    ``(level, text)`` events to report, naming the cause, only when something changed.
    """

    def __init__(self, settle_s=CLOCK_SETTLE_S):
        if not (isinstance(settle_s, float) and math.isfinite(settle_s) and settle_s >= 0.0):
            raise ValueError(f'settle_s must be a finite number of seconds >= 0, got {settle_s!r}')
        self.settle_s = settle_s
        self.publishers = ()
        self.backward_jumps = 0
        self.last_jump = ''
        self._jump_until_s = None

    def on_jump(self, delta_ns, now_ns, now_s):
        """
        Take a jump of ``delta_ns`` landing at ``now_ns`` (node clock), seen at ``now_s`` (steady).

        Returns the events: an ERROR for the first backward jump of a run (one within
        ``settle_s`` of the last is counted, not reported again), nothing for a forward one.
        """
        if delta_ns >= 0:
            return []
        first = self._jump_until_s is None or now_s >= self._jump_until_s
        self.backward_jumps += 1
        self.last_jump = (f'clock jumped back {-delta_ns * 1e-9:.3f} s to t={now_ns * 1e-9:.3f} s'
                          f' (backward jump {self.backward_jumps})')
        self._jump_until_s = now_s + self.settle_s
        return [('error', self.last_jump)] if first else []

    def on_publishers(self, names):
        """Take the names of the ``/clock`` publishers seen now; return events on a change."""
        names = tuple(sorted(names))
        if names == self.publishers:
            return []
        before, self.publishers = self.publishers, names
        if len(names) > 1:
            return [('error', f'{len(names)} publishers on /clock: {", ".join(names)}: '
                              'simulated time is ambiguous')]
        if len(before) > 1:
            return [('info', f'one clock again ({", ".join(names) or "no publisher"})')]
        return []

    def fault(self, now_s):
        """Return why the clock cannot be trusted at steady time ``now_s``, or ``None``."""
        if len(self.publishers) > 1:
            return f'{len(self.publishers)} publishers on /clock ({", ".join(self.publishers)})'
        if self._jump_until_s is not None and now_s < self._jump_until_s:
            return self.last_jump
        return None

    def status(self, now_s):
        """Return the figures for ``/diagnostics``."""
        fault = self.fault(now_s)
        return {'clock_status': 'ok' if fault is None else f'distrusted: {fault}',
                'clock_publishers': ', '.join(self.publishers),
                'clock_backward_jumps': self.backward_jumps, 'clock_last_jump': self.last_jump}
