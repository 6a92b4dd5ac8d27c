"""Tests of trusted sources: messages judged by their publisher's gid against the graph."""

import threading
from types import SimpleNamespace

import pytest
from std_msgs.msg import Float64

import ros_helpers as rh  # noqa: I100 -- sets the DDS environment before rclpy starts
from subdive_ros.nodes import interfaces as ifc
from subdive_ros.runtime.node_runtime import LeanNode
from subdive_ros.runtime.trust import (fully_qualified, publisher_nodes, PublisherWatch,
                                       resolve_node, TrustedSubscription, UNKNOWN_NODE)

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('namespace, name, expected', [
    ('/', 'planner', '/planner'), ('/sub1', 'planner', '/sub1/planner'),
    ('/sub1/', 'planner', '/sub1/planner')])
def test_fully_qualified_names(namespace, name, expected):
    assert fully_qualified(namespace, name) == expected


class Judged:
    """What a ``TrustedSubscription`` delivered and refused, with a waiter."""

    def __init__(self):
        self.delivered, self.refused = [], []
        self.condition = threading.Condition()

    def deliver(self, msg):
        with self.condition:
            self.delivered.append(msg.data)
            self.condition.notify_all()

    def refuse(self, msg, source, reason):
        with self.condition:
            self.refused.append((msg.data, source, reason))
            self.condition.notify_all()

    def wait(self, predicate):
        with self.condition:
            return self.condition.wait_for(predicate, rh.WAIT_S)


def test_only_the_trusted_nodes_messages_are_delivered_in_order_others_refused_by_name():
    with rh.ros_session() as session:
        owner = session.add(LeanNode, node_name='owner', namespace='/sub1')
        assert resolve_node(owner, 'alice') == '/sub1/alice'
        assert resolve_node(owner, '/alice') == '/alice'
        judged = Judged()
        subscription = TrustedSubscription(owner, Float64, 'numbers', ifc.COMMAND_QOS,
                                           'alice', judged.deliver, judged.refuse)
        try:
            assert subscription.topic == '/sub1/numbers'
            publishers = {}
            for name in ('alice', 'bob'):
                node = rclpy_node(session, name)
                publishers[name] = rh.MatchedPublisher(node, Float64, 'numbers',
                                                       ifc.COMMAND_QOS)
                assert publishers[name].wait_matched()
            for value in (1.0, 2.0, 3.0):
                publishers['alice'].publish(Float64(data=value))
            publishers['bob'].publish(Float64(data=-1.0))
            assert judged.wait(lambda: len(judged.delivered) == 3 and judged.refused)
            assert judged.delivered == [1.0, 2.0, 3.0]
            assert judged.refused == [(-1.0, '/sub1/bob', 'not from /sub1/alice')]
            assert publisher_nodes(owner, '/sub1/numbers') == ['/sub1/alice', '/sub1/bob']
            watch = PublisherWatch(owner, '/sub1/numbers')
            assert watch.others({'/sub1/alice'}) == ['/sub1/bob']
        finally:
            subscription.destroy()


def rclpy_node(session, name):
    """Return a plain node ``name`` in the session's namespace ``/sub1``, spun."""
    import rclpy
    node = rclpy.create_node(name, namespace='/sub1', context=session.context)
    session.nodes.append(node)
    session.executor.add_node(node)
    return node


class _Graph:
    """A node's view of the graph as discovery fills it in: counted before named."""

    def __init__(self):
        self.publishers = []

    def count_publishers(self, topic):
        return len(self.publishers)

    def get_publishers_info_by_topic(self, topic):
        return [SimpleNamespace(node_namespace=namespace, node_name=name)
                for namespace, name in self.publishers]


def test_a_publisher_counted_before_the_graph_named_it_is_named_at_the_next_look():
    graph = _Graph()
    watch = PublisherWatch(graph, '/plan')
    graph.publishers = [('/', 'stranger'), ('_NODE_NAMESPACE_UNKNOWN_', UNKNOWN_NODE)]
    unnamed = f'_NODE_NAMESPACE_UNKNOWN_/{UNKNOWN_NODE}'
    assert watch.others({'/planner'}) == ['/stranger', unnamed]
    graph.publishers = [('/', 'stranger'), ('/', 'planner')]  # as many: now named
    assert watch.others({'/planner'}) == ['/stranger']


def test_a_publisher_the_graph_does_not_name_yet_is_waited_for_then_refused_in_time():
    with rh.ros_session() as session:
        owner = session.add(LeanNode, node_name='owner', namespace='/sub1')
        real_graph = owner.get_publishers_info_by_topic
        named, asked = threading.Event(), threading.Semaphore(0)

        def graph(topic):  # the graph as discovery has it: alice unnamed until ``named``
            asked.release()
            return real_graph(topic) if named.is_set() else []
        owner.get_publishers_info_by_topic = graph
        judged, late = Judged(), Judged()
        waits = TrustedSubscription(owner, Float64, 'numbers', ifc.COMMAND_QOS, 'alice',
                                    judged.deliver, judged.refuse, identify_timeout_s=60.0)
        gives_up = TrustedSubscription(owner, Float64, 'numbers', ifc.COMMAND_QOS, 'alice',
                                       late.deliver, late.refuse, identify_timeout_s=0.3)
        try:
            alice = rh.MatchedPublisher(rclpy_node(session, 'alice'), Float64, 'numbers',
                                        ifc.COMMAND_QOS)
            assert alice.wait_matched(count=2)
            alice.publish(Float64(data=1.0))
            alice.publish(Float64(data=2.0))
            assert late.wait(lambda: len(late.refused) == 2)
            assert all(source != '/sub1/alice' and 'within 0.3 s' in reason
                       for _, source, reason in late.refused)
            for _ in range(4):  # asked again and again while unnamed: it waits, in order
                assert asked.acquire(timeout=rh.WAIT_S)
            assert judged.delivered == [] and judged.refused == []
            named.set()
            assert judged.wait(lambda: judged.delivered == [1.0, 2.0])
            assert judged.refused == [] and late.delivered == []
        finally:
            waits.destroy()
            gives_up.destroy()


def test_a_subscription_destroyed_while_an_executor_waits_is_left_out_of_the_wait():
    # rclpy's executor (Jazzy) enters every waitable, counts only those that entered, and
    # then calls add_to_wait_set on all of them: a destroyed one must add nothing and take
    # nothing (it ended the executor thread of a test whose node was destroyed mid-spin).
    from rclpy.exceptions import InvalidHandle
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    with rh.ros_session() as session:
        owner = LeanNode('owner', context=session.context)  # not spun: the test is the executor
        session.nodes.append(owner)
        judged = Judged()
        held = TrustedSubscription(owner, Float64, 'numbers', ifc.COMMAND_QOS, 'alice',
                                   judged.deliver, judged.refuse)
        gone = TrustedSubscription(owner, Float64, 'numbers', ifc.COMMAND_QOS, 'alice',
                                   judged.deliver, judged.refuse)
        held.__enter__()
        held.destroy()  # in use by a wait: destroyed only when the wait releases it
        gone.destroy()
        with pytest.raises(InvalidHandle):
            gone.__enter__()
        wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, session.context.handle)
        wait_set.clear_entities()
        held.add_to_wait_set(wait_set)
        gone.add_to_wait_set(wait_set)
        wait_set.wait(0)
        assert not held.is_ready(wait_set) and not gone.is_ready(wait_set)
        held.__exit__(None, None, None)
        with pytest.raises(InvalidHandle):
            held.__enter__()
        assert held.take_data() == [] and gone.take_data() == []
        assert judged.delivered == [] and judged.refused == []
