"""
Depth requests, coalesced: cheap checks on arrival, only the latest valid one kept.

A storm of requests (thousands a second) must not make the planner fall behind or grow:
each arriving request is checked in O(1) (``depth_refusal``) and, if valid, replaces
the one of its kind pending (which is counted as superseded). One slot per kind, not one
in all: DDS keeps the order of messages within a topic, not across topics, so a late
``initial_depth`` of a storm must not silently replace a ``target_depth`` sent after it.
The planner takes at most one request per period (``RequestQueue.take``: the pending one
that arrived first, so the newest has the last word) and plans it or refuses it for a
reason only known then (a maneuver in force, no vehicle state). Memory is a slot per
kind and a few counters, whatever the rate. The counts always add up:
``received == planned + refused + superseded + pending``.

No rclpy here: plain Python, tested with plain pytest.
"""

from dataclasses import dataclass
import math
import threading

INITIAL_DEPTH = 'initial_depth'
"""Start at rest at this depth [m] and surface (the paper's maneuver)."""
TARGET_DEPTH = 'target_depth'
"""Go from the vehicle's current state (or the plan in force) to this depth [m]."""


@dataclass(frozen=True)
class DepthRequest:
    """One accepted request: its kind (``INITIAL_DEPTH`` or ``TARGET_DEPTH``) and depth [m]."""

    kind: str
    depth_m: float

    def describe(self):
        """Return the request as the operator sent it, e.g. ``target_depth 300.0``."""
        return f'{self.kind} {self.depth_m!r}'


def depth_refusal(kind, depth_m, max_depth_m):
    """
    Return why a request of ``kind`` for ``depth_m`` [m, positive down] is refused, or None.

    Not finite, deeper than ``max_depth_m``, negative (above the surface), or for
    ``initial_depth`` zero (a start at the surface has nothing to surface from); a
    ``target_depth`` of 0 is the surface and valid.
    """
    if not isinstance(depth_m, float) or not math.isfinite(depth_m):
        return 'the depth is not a finite number'
    if kind == INITIAL_DEPTH and depth_m <= 0.0:
        return 'the depth must be > 0 m (positive down; 0 is the surface)'
    if depth_m < 0.0:
        return 'the target must be >= 0 m (positive down; 0 is the surface)'
    if depth_m > max_depth_m:
        return f'deeper than max_operating_depth_m = {max_depth_m:g} m'
    return None


class RequestQueue:
    """
    One pending request per kind and the counts of what became of every request received.

    Safe to call from several threads (a multi-threaded executor): a lock guards the slot
    and the counters, held for a few operations only.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._pending = {}  # kind -> (arrival number, DepthRequest)
        self.received = 0
        self.planned = 0
        self.refused = 0
        self.superseded = 0
        self.last_refusal = ''
        self.last_was_refused = False

    def offer(self, kind, depth_m, max_depth_m):
        """
        Check a request on arrival; keep it as the pending one or refuse it.

        Returns ``None`` when kept (a request of the same kind pending before is
        superseded), else the refusal text (also kept as ``last_refusal``).
        """
        reason = depth_refusal(kind, depth_m, max_depth_m)
        with self._lock:
            self.received += 1
            if reason is not None:
                return self._refused(DepthRequest(kind, depth_m), reason)
            if kind in self._pending:
                self.superseded += 1
            self._pending[kind] = (self.received, DepthRequest(kind, depth_m))
            return None

    def take(self):
        """Return the pending request that arrived first (and empty its slot), or ``None``."""
        with self._lock:
            if not self._pending:
                return None
            kind = min(self._pending, key=lambda k: self._pending[k][0])
            return self._pending.pop(kind)[1]

    def refuse(self, request, reason):
        """Count a taken request as refused for ``reason``; return the refusal text."""
        with self._lock:
            return self._refused(request, reason)

    def note_planned(self):
        """Count a taken request as planned."""
        with self._lock:
            self.planned += 1
            self.last_was_refused = False

    def counts(self):
        """Return the counters and the pending request (for diagnostics), consistently."""
        with self._lock:
            return {'requests_received': self.received, 'requests_planned': self.planned,
                    'requests_refused': self.refused, 'requests_superseded': self.superseded,
                    'requests_pending': len(self._pending)}

    def _refused(self, request, reason):
        """Count a refusal (lock held) and return its text."""
        self.refused += 1
        self.last_refusal = f'{request.describe()} refused: {reason}'
        self.last_was_refused = True
        return self.last_refusal


class StartupGrace:
    """
    A starting planner's wait to learn the plan in force, on a steady clock [s].

    A planner restarted mid-maneuver learns the plan in force from the latched
    ``plan_in_force`` once discovery completes; until then, or ``grace_s``, it keeps
    requests waiting rather than plan as if the vehicle were idle.

    Over when a plan is seen or ``grace_s`` after ``now_s``, whichever comes first; a grace
    of 0 is over at once. ``update`` returns ``True`` exactly once: when the wait ends.
    """

    def __init__(self, grace_s, now_s):
        if not (isinstance(grace_s, float) and math.isfinite(grace_s) and grace_s >= 0.0):
            raise ValueError(f'startup_grace_s must be a finite number of seconds >= 0, '
                             f'got {grace_s!r}')
        self.grace_s = grace_s
        self._until_s = now_s + grace_s
        self.over = grace_s == 0.0
        self.ended_by = 'no grace' if self.over else None

    def update(self, now_s, plan_seen=False):
        """Advance the wait to ``now_s``; return whether it ended now (a plan or the time)."""
        if self.over or not (plan_seen or now_s >= self._until_s):
            return False
        self.over = True
        self.ended_by = 'a plan' if plan_seen else f'{self.grace_s:g} s without a plan'
        return True
