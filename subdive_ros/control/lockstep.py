"""
The plant's lockstep handshake with the controller, free of rclpy (thread-safe).

The plant's tick thread publishes ``/clock = t_k`` and then waits (bounded in wall time)
for the controller's answer: a ``u_ref`` received since that clock and -- while the
controller publishes references -- its ``reference`` stamped ``t_k`` whose effort is that
same command (the controller publishes both in one timer callback). The reference makes
a late command harmless: a ``u_ref`` meant for ``t_{k-1}`` that arrives after ``t_k`` was
published cannot pass for the answer to ``t_k``. With no answer in time the plant holds
the last command and free-runs until a ``u_ref`` arrives again. After an ``initial_depth``
reset the clock also waits (bounded) for the plan it triggers, and after a plan that came
before its ``initial_depth``, for that ``initial_depth`` (``expect``, ``arrived``).
"""

import threading
import time


class Lockstep:
    """Shared state of the subscription callbacks and the tick thread."""

    def __init__(self):
        self._cond = threading.Condition()
        self._stopped = False
        self.tick_ns = 0
        self.command = 0.0
        self.command_ns = None
        """Simulated time [ns] at which the last ``u_ref`` arrived (``None``: never)."""
        self.answering = False
        """Whether the controller answers ticks (False: free-run until a command comes)."""
        self.missed = 0
        self._fresh = False
        self._effort = None
        self._references = False
        self._deadlines = {}
        """What the clock is to hold for (``'plan'``, ``'reset'``) -> until when [s, monotonic]."""
        self._holding = None
        """What the tick thread holds the clock for now (``await_arrival``), if anything."""

    def begin_tick(self, tick_ns):
        """Start tick ``t_k``: what arrives from now on answers it."""
        with self._cond:
            self.tick_ns, self._fresh, self._effort = tick_ns, False, None

    def on_command(self, u):
        """Take a (finite) ``u_ref``."""
        with self._cond:
            self.command, self.command_ns, self._fresh, self.answering = (
                u, self.tick_ns, True, True)
            self._cond.notify_all()

    def on_reference(self, stamp_ns, effort):
        """Take the controller's reference stamped ``stamp_ns`` with command ``effort``."""
        with self._cond:
            self._references = True
            if stamp_ns == self.tick_ns:
                self._effort = effort
                self._cond.notify_all()

    def await_answer(self, wait_s, receive=None):
        """
        Return the command for the current tick, waiting at most ``wait_s`` wall seconds.

        ``receive(timeout_s)``: what delivers the answers to this thread, if they come to
        it rather than from another thread's callbacks (the plant's tick thread reading
        its ``Inbox``): called at once with 0 (so a controller that answers again is
        heard while free-running), then, until the answer or the deadline, with the
        time left; it returns once something arrived or the time is up, false once
        nothing more can come (shut down).
        """
        def answered():
            return self._stopped or self._fresh and (not self._references
                                                     or self._effort == self.command)
        if receive is not None:
            deadline, timeout_s = time.monotonic() + wait_s, 0.0
            while receive(timeout_s):
                timeout_s = deadline - time.monotonic()
                with self._cond:
                    if timeout_s <= 0.0 or not self.answering or answered():
                        break
        with self._cond:
            if self.answering and wait_s > 0.0 and not self._cond.wait_for(
                    answered, wait_s if receive is None else 0.0):
                self.missed += 1
                self.answering = self._references = False
            return self.command

    def expect(self, what, wait_s):
        """Hold the clock for ``what`` (``'plan'``, ``'reset'``) at most ``wait_s`` wall s."""
        with self._cond:
            self._deadlines[what] = time.monotonic() + wait_s

    def expected(self, what):
        """Return whether the clock is to hold for ``what`` (``expect``, not yet arrived)."""
        with self._cond:
            return what in self._deadlines

    def holding(self, what):
        """
        Return whether the tick thread holds the clock for ``what`` now.

        True from just before ``announce`` to the end of the wait: a report that says so
        is stamped with the held tick. ``expected`` may turn true at any time in another
        thread, while a tick that will not hold is being published.
        """
        with self._cond:
            return self._holding == what

    def arrived(self, what):
        """Release a clock held for ``what`` by ``expect``."""
        with self._cond:
            self._deadlines.pop(what, None)
            self._cond.notify_all()

    def await_arrival(self, what, announce=None):
        """
        Block while ``what`` is expected (bounded by its deadline), then expect it no more.

        ``announce()`` is called (without the lock) once a hold begins, before the wait.
        """
        with self._cond:
            if what not in self._deadlines:
                return
            self._holding = what
        try:
            if announce is not None:
                announce()
            with self._cond:
                deadline = self._deadlines.get(what)
                if deadline is not None:
                    self._cond.wait_for(lambda: what not in self._deadlines or self._stopped,
                                        max(0.0, deadline - time.monotonic()))
                    self._deadlines.pop(what, None)
        finally:
            with self._cond:
                self._holding = None

    def stop(self):
        """Wake every wait for good (shutdown)."""
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
