"""Tests of the nodes' shared base: endpoints without event handlers, the on-demand reader."""

import pytest
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from std_msgs.msg import Float64

import ros_helpers as rh  # noqa: I100 -- sets the DDS environment before rclpy starts
from subdive_ros.nodes import interfaces as ifc
from subdive_ros.runtime.node_runtime import LatestMessage, LeanNode


def test_lean_endpoints_have_no_event_handlers_unless_given_callbacks():
    with rh.ros_session() as session:
        node = session.add(LeanNode, node_name='lean')
        lean_sub = node.create_subscription(Float64, 'a', lambda _: None, 10)
        lean_pub = node.create_publisher(Float64, 'a', 10)
        kept_sub = node.create_subscription(Float64, 'b', lambda _: None, 10,
                                            event_callbacks=SubscriptionEventCallbacks())
        kept_pub = node.create_publisher(Float64, 'b', 10,
                                         event_callbacks=PublisherEventCallbacks())
        assert lean_sub.event_handlers == [] and lean_pub.event_handlers == []
        assert len(kept_sub.event_handlers) == 2 and len(kept_pub.event_handlers) == 2


def test_latest_message_takes_the_newest_message_once_and_is_not_spun():
    with rh.ros_session() as session:
        owner = session.add(LeanNode, node_name='owner')
        reader = LatestMessage(owner, Float64, 'numbers', ifc.STREAM_QOS, 'reader')
        try:
            publisher = rh.MatchedPublisher(session.probe(), Float64, 'numbers',
                                            ifc.STREAM_QOS)
            assert publisher.wait_matched()
            assert reader.take() is None
            for value in (1.0, 2.0, 3.0):
                publisher.publish(Float64(data=value))
            assert publisher.publisher.wait_for_all_acked(Duration(seconds=rh.WAIT_S))
            taken = reader.take()  # no executor has delivered it: it waits in DDS
            assert taken is not None and taken.data == 3.0
            assert reader.take() is None
            assert 'owner_reader' in owner.get_node_names()
        finally:
            reader.destroy()


@pytest.mark.parametrize('name', ['planner', 'controller', 'plant', 'vehicle'])
def test_a_node_that_cannot_start_exits_1_with_one_line(tmp_path, name):
    from mission_helpers import domain_id_for
    from subdive_ros.mission import start_node, stop_node, write_params_file
    params = write_params_file(tmp_path / 'params.yaml', {
        node: {'damping_per_s': -1.0} for node in ('planner', 'controller', 'plant')})
    process = start_node(name, params, domain_id_for(f'node_runtime_{name}'), tmp_path)
    try:
        assert process.wait(60.0) == 1
    finally:
        stop_node(process)
    assert 'cannot start' in process.log_path.read_text(encoding='utf-8')
