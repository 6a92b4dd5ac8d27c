"""
The Inbox: subscriptions read by a thread of the node's own, on a wait set kept between waits.

In process: a reading thread of the test's own, as the recorder's intake and the plant's
tick thread are, and a probe of the test's own publishing.
"""

import threading

from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

import ros_helpers as rh  # noqa: I100 -- sets the DDS environment before rclpy starts
from subdive_ros.runtime.inbox import Inbox
from subdive_ros.runtime.node_runtime import LeanNode

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


class Reader:
    """A thread that waits on an ``Inbox`` until stopped, and what it took (``Collector``s)."""

    def __init__(self, inbox):
        self.inbox = inbox
        self.collected = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def subscribe(self, topic):
        """Subscribe the inbox to ``topic`` (from the calling thread, as the recorder does)."""
        collector = self.collected[topic] = rh.Collector()

        def took(msg):
            assert threading.current_thread() is self._thread, 'a callback ran off the reader'
            collector(msg)
        self.inbox.subscribe(Float64, topic, QOS, took)

    def _run(self):
        while not self._stop.is_set() and self.inbox.wait():
            pass

    def start(self):
        """Start waiting."""
        self._thread.start()

    def wait_values(self, topic, values):
        """Return whether ``topic``'s values are ``values`` within ``rh.WAIT_S``."""
        return self.collected[topic].wait_for(lambda msgs: [m.data for m in msgs] == values)

    def stop(self):
        """End the thread's waits and wait until it has ended."""
        self._stop.set()
        self.inbox.wake()
        self._thread.join(rh.WAIT_S)
        assert not self._thread.is_alive(), 'the reader did not end'


def reading(session, name, topic):
    """
    Return a node, a probe, a ``Reader`` of the node's ``Inbox`` on ``topic``, a publisher.

    Once the reader has taken the publisher's first message (1.0).
    """
    node = session.add(LeanNode, node_name=name)
    probe = session.probe()
    reader = Reader(Inbox(node))
    reader.subscribe(topic)
    publisher = rh.MatchedPublisher(probe, Float64, topic, QOS)
    reader.start()
    assert publisher.wait_count(1)
    publisher.publish(Float64(data=1.0))
    assert reader.wait_values(topic, [1.0])
    return node, probe, reader, publisher


def test_a_subscription_added_during_a_wait_is_read_and_the_kept_wait_set_lets_go():
    with rh.ros_session() as session:
        node, probe, reader, first = reading(session, 'inbox_reader', 'first')
        reader.subscribe('second')  # the reader is in a wait on a set without it
        second = rh.MatchedPublisher(probe, Float64, 'second', QOS)
        assert second.wait_count(1)
        second.publish(Float64(data=2.0))
        first.publish(Float64(data=3.0))
        assert reader.wait_values('second', [2.0])
        assert reader.wait_values('first', [1.0, 3.0])

        reader.stop()
        reader.inbox.destroy()
        session.destroy(node)  # its readers leave DDS only once no wait set holds them
        assert first.wait_count(0), 'the node is destroyed but its reader of first stays'
        assert second.wait_count(0), 'the node is destroyed but its reader of second stays'


def test_the_kept_wait_set_holds_its_readers_until_destroy():
    with rh.ros_session() as session:
        node, probe, reader, held = reading(session, 'inbox_holder', 'held')
        reader.stop()
        session.destroy(node)
        probe.create_subscription(Float64, 'held', lambda _: None, QOS)
        assert held.wait_count(2), 'the probe reader never matched'
        reader.inbox.destroy()
        assert held.wait_count(1), 'the released reader never left DDS'
