"""
Pacing simulated time against the wall clock: the plant's and the world's tick loops.

``WallPacer`` says how long to wait after each tick so that ``step_ns`` of simulated time
take ``step_ns / real_time_factor`` of wall time (system monotonic clock). A loop that
falls behind is not made to catch up in a burst: it starts pacing again from now.
"""

import time


class WallPacer:
    """Deadline keeping for a tick loop at a real-time factor (0: unpaced)."""

    def __init__(self, now_s=time.monotonic):
        self._now_s = now_s
        self._next_s = now_s()

    def delay_s(self, step_ns, real_time_factor):
        """Return the wall seconds to wait before the next tick (0: none, or behind)."""
        self._next_s += step_ns * 1e-9 / real_time_factor if real_time_factor > 0.0 else 0.0
        delay = self._next_s - self._now_s()
        if delay > 0.0:
            return delay
        self._next_s = self._now_s()  # behind: no burst to catch up
        return 0.0
