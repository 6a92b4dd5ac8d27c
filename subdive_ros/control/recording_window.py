"""
Flow control between a simulated plant and the recorder, free of rclpy (thread-safe).

A reliable keep-last writer drops the oldest sample of its history when the history is
full, whether every reader has it or not, and no history depth suffices for a recorder
that a loaded machine deschedules. So the plant runs at most ``window`` samples of its
``state`` stream ahead of what the recorder reports having received
(``/recorder_progress``), and waits for it past that. The window is well under the
writer's history (``interfaces.STREAM_QOS``), so no sample is overwritten before the
recorder has it: recording is lossless by construction, and waiting changes no value of
the simulation. Before any recorder has reported, nothing waits.
"""

from collections import deque
import threading
import time


class RecordingWindow:
    """
    The plant's published ``state`` stamps that the recorder has not yet confirmed.

    A recorder that makes no progress for ``stall_s`` wall seconds (killed, or stopped by
    a write error) is stalled: the plant stops waiting for it, keeps only the last
    ``window`` stamps, and waits again once its progress resumes, so a dead recorder never
    stops the simulation.
    """

    def __init__(self, window=1000, stall_s=5.0):
        if window < 1 or not stall_s > 0.0:
            raise ValueError('window must be >= 1 sample and stall_s > 0 s')
        self.window = int(window)
        self.stall_s = float(stall_s)
        self._cond = threading.Condition()
        self._pending = deque()
        self._following = False
        self._stalled = False
        self._stopped = False
        self._progress_at = None
        self.waits = 0
        """How many ticks waited for the recorder (a figure for ``/diagnostics``)."""

    @property
    def following(self):
        """Return whether a recorder has reported (and the plant keeps within its window)."""
        return self._following

    @property
    def stalled(self):
        """Return whether the recorder made no progress for ``stall_s`` (no more waiting)."""
        return self._stalled

    def published(self, stamp_ns):
        """Note a ``state`` sample published at ``stamp_ns``."""
        with self._cond:
            if self._following:
                self._pending.append(stamp_ns)
                if self._stalled and len(self._pending) > self.window:
                    self._pending.popleft()

    def on_progress(self, stamp_ns):
        """Take the recorder's report: it has every ``state`` sample up to ``stamp_ns``."""
        with self._cond:
            self._following = True
            self._progress_at = time.monotonic()
            while self._pending and self._pending[0] <= stamp_ns:
                self._pending.popleft()
            self._stalled = False
            self._cond.notify_all()

    def await_room(self):
        """
        Block while the recorder is ``window`` samples behind; return whether it stalled now.

        The wait ends with progress (room), with ``stall_s`` wall seconds without progress
        (the recorder is declared stalled: the return is True, once) or with ``stop``.
        """
        with self._cond:
            if not self._following or self._stalled or len(self._pending) < self.window:
                return False
            self.waits += 1
            while not self._stopped and len(self._pending) >= self.window:
                left_s = self._progress_at + self.stall_s - time.monotonic()
                if left_s <= 0.0:
                    self._stalled = True
                    while len(self._pending) > self.window:
                        self._pending.popleft()
                    return True
                self._cond.wait(left_s)
            return False

    def stop(self):
        """Wake a wait for good (shutdown)."""
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
