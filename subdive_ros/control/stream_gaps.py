"""
Gaps in recorded streams, free of rclpy: which topic fell silent, from when, until when.

A recorder on another host than the vehicle loses its streams while the link is down;
the vehicle flies on. ``StreamGaps`` is told of every message (topic, bag timestamp,
wall time) and asked, now and then, which streams are silent: a topic that has carried at
least ``MIN_MESSAGES`` (a stream, not a latched one-off like ``plan``) and has had nothing
for ``timeout_s`` wall seconds has a gap open. The next message closes it; the closed gap
says where it is in the bag (the bag timestamps of the last message before and the first
after) and how long it lasted in wall time.
"""

MIN_MESSAGES = 10
"""Messages a topic must have carried before its silence counts as a gap."""
KEPT_GAPS = 20
"""Closed gaps kept for the report (the newest)."""


class StreamGaps:
    """Silences of the streams a recorder writes (call from one thread at a time)."""

    def __init__(self, timeout_s):
        self.timeout_s = timeout_s
        self._last = {}
        self._counts = {}
        self.open = {}
        """``{topic: (wall s of its last message, its bag timestamp ns)}`` while silent."""
        self.closed = []
        """``(topic, bag ns before, bag ns after, wall s silent)`` of each gap, oldest first."""

    def on_message(self, topic, stamp_ns, wall_s):
        """Take one message of ``topic`` (bag timestamp ``stamp_ns``, at ``wall_s``)."""
        gap = self.open.pop(topic, None)
        if gap is not None:
            self.closed = (self.closed + [(topic, gap[1], stamp_ns, wall_s - gap[0])])[
                -KEPT_GAPS:]
        self._last[topic] = (wall_s, stamp_ns)
        self._counts[topic] = self._counts.get(topic, 0) + 1

    def check(self, wall_s):
        """Open a gap for every stream silent for ``timeout_s``; return the open ones."""
        for topic, (last_wall, stamp_ns) in self._last.items():
            if (topic not in self.open and self._counts[topic] >= MIN_MESSAGES
                    and wall_s - last_wall > self.timeout_s):
                self.open[topic] = (last_wall, stamp_ns)
        return dict(self.open)

    def report(self, wall_s):
        """Return ``{'silent_topics': ..., 'gaps': ...}``: the open gaps and the closed ones."""
        silent = ', '.join(f'{topic} for {wall_s - last:.1f} s' for topic, (last, _)
                           in sorted(self.check(wall_s).items()))
        gaps = '; '.join(f'{topic} bag {before * 1e-9:.3f}..{after * 1e-9:.3f} s '
                         f'({silent_s:.1f} s wall)'
                         for topic, before, after, silent_s in self.closed)
        return {'silent_topics': silent, 'gaps': gaps}
