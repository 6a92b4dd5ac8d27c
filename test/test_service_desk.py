"""
The service desk: services and QoS events left out of the executor's walk until one waits.

In process, under a ``ServiceDeskExecutor`` whichever executor ``SUBDIVE_EXECUTOR``
picks; then the package's ``vehicle`` as its own process, asked by a probe of the test's own.
"""

import threading

from lifecycle_msgs.srv import GetState
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import EventHandler, SubscriptionEventCallbacks
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

import ros_helpers as rh  # noqa: I100 -- sets the DDS environment before rclpy starts
from subdive_ros.nodes.controller_node import ControllerNode
from subdive_ros.runtime.node_runtime import LeanNode
from subdive_ros.runtime.service_desk import ServiceDeskExecutor

BURST = 16
"""
Requests sent at once, half to each of two services, to a desk that opens for one at a time.

At most 10 to one service: a service's requests have keep-last-10 history by default
(``lifecycle_msgs`` services and ``std_srvs`` ones alike), so 12 ``get_state`` requests at
once lost one or two of them with rclpy's own executor too.
"""


def walked(executor, services):
    """Return the services that the executor's next walk would put in its wait set."""
    return [service for service in services if executor.can_execute(service)]


def on_executor(session, action):
    """Run ``action()`` on the session's executor thread, between two callbacks."""
    done = threading.Event()
    session.executor.create_task(lambda: (action(), done.set()))
    assert done.wait(rh.WAIT_S), 'the executor did not run the task'


def get_parameters(client, *names):
    """Send a ``GetParameters`` request for ``names``; return its future."""
    return client.call_async(GetParameters.Request(names=list(names)))


def test_idle_services_are_not_walked_and_requests_are_answered():
    with rh.ros_session(ServiceDeskExecutor) as session:
        node = session.add(LeanNode, node_name='desk')
        node.declare_parameter('depth_m', 12.5)
        executor, services = session.executor, list(node.services)
        assert len(services) == 7  # six parameter services and the type description
        probe = session.probe()
        client = probe.create_client(GetParameters, '/desk/get_parameters')
        assert client.wait_for_service(timeout_sec=rh.WAIT_S)
        assert walked(executor, services) == []
        (reply,) = rh.answered([get_parameters(client, 'depth_m')])
        assert reply.values[0].double_value == 12.5
        on_executor(session, lambda: None)  # the desk closed as the callback ended
        assert walked(executor, services) == []


def test_an_incompatible_publisher_is_reported_through_the_desk():
    with rh.ros_session(ServiceDeskExecutor) as session:
        node = LeanNode('desk', context=session.context)
        reported = threading.Event()
        node.create_subscription(
            Float64, 'numbers', lambda _: None,
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
            event_callbacks=SubscriptionEventCallbacks(
                incompatible_qos=lambda _: reported.set()))
        session.nodes.append(node)
        session.executor.add_node(node)  # its event handlers go to the desk as it is added
        handlers = [w for w in node.waitables if isinstance(w, EventHandler)]
        assert handlers and walked(session.executor, handlers) == []
        session.probe().create_publisher(
            Float64, 'numbers', QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        assert reported.wait(rh.WAIT_S), 'the incompatible-QoS event never reached its callback'
        on_executor(session, lambda: None)
        assert walked(session.executor, handlers) == []


def test_an_entity_made_after_the_node_was_added_stays_in_the_walk():
    with rh.ros_session(ServiceDeskExecutor) as session:
        node = session.add(LeanNode, node_name='desk')
        later = node.create_service(GetState, 'later', lambda request, response: response)
        assert walked(session.executor, [later]) == [later]
        client = session.probe().create_client(GetState, '/later')
        assert client.wait_for_service(timeout_sec=rh.WAIT_S)
        rh.answered([client.call_async(GetState.Request())])


def test_a_burst_of_requests_to_two_services_is_answered_in_full():
    with rh.ros_session(ServiceDeskExecutor) as session:
        node = session.add(LeanNode, node_name='desk')
        node.declare_parameter('count', 0)
        probe = session.probe()
        getter = probe.create_client(GetParameters, '/desk/get_parameters')
        setter = probe.create_client(SetParameters, '/desk/set_parameters')
        assert getter.wait_for_service(timeout_sec=rh.WAIT_S)
        assert setter.wait_for_service(timeout_sec=rh.WAIT_S)
        futures = []
        for value in range(BURST // 2):
            futures.append(setter.call_async(SetParameters.Request(parameters=[ParameterMsg(
                name='count', value=ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                   integer_value=value))])))
            futures.append(get_parameters(getter, 'count'))
        replies = rh.answered(futures)
        assert all(reply.results[0].successful for reply in replies[0::2])
        assert len(replies) == BURST
        assert node.get_parameter('count').value == BURST // 2 - 1


def test_a_removed_node_gets_its_services_back_in_their_own_groups():
    with rh.ros_session(ServiceDeskExecutor) as session:
        node = session.add(LeanNode, node_name='desk')
        on_executor(session, lambda: session.executor.remove_node(node))
        assert all(isinstance(service.callback_group, MutuallyExclusiveCallbackGroup)
                   for service in node.services)
        session.destroy(node)


def test_a_lifecycle_node_answers_its_lifecycle_services_through_the_desk():
    with rh.ros_session(ServiceDeskExecutor) as session:
        session.add(ControllerNode, parameter_overrides=rh.overrides(autostart=False))
        probe = session.probe()
        client = probe.create_client(GetState, '/controller/get_state')
        assert client.wait_for_service(timeout_sec=rh.WAIT_S)
        (reply,) = rh.answered([client.call_async(GetState.Request())])
        assert reply.current_state.label == 'unconfigured'


@pytest.mark.ros
def test_a_vehicle_process_answers_a_burst_from_an_outside_client(tmp_path):
    from mission_helpers import domain_id_for, Probe
    from subdive_ros.mission.processes import log_tail, start_node, stop_node
    from subdive_ros.mission.processes import write_params_file
    params = write_params_file(tmp_path / 'vehicle.yaml', {})
    domain_id = domain_id_for('test_service_desk')
    with Probe(domain_id, topics=()) as probe:
        process = start_node('vehicle', params, domain_id, tmp_path)
        try:
            getter = probe.node.create_client(GetParameters, '/controller/get_parameters')
            state = probe.node.create_client(GetState, '/planner/get_state')
            assert getter.wait_for_service(timeout_sec=60.0), log_tail(process)
            assert state.wait_for_service(timeout_sec=60.0), log_tail(process)
            futures = []
            for _ in range(BURST // 2):
                futures.append(get_parameters(getter, 'rate_hz', 'mode'))
                futures.append(state.call_async(GetState.Request()))
            replies = rh.answered(futures, timeout_s=60.0)
            assert {(r.values[0].double_value, r.values[1].string_value)
                    for r in replies[0::2]} == {(10.0, 'feedforward')}
            assert {r.current_state.label for r in replies[1::2]} == {'active'}
        finally:
            assert stop_node(process) == 0
    assert 'Traceback' not in log_tail(process, lines=200), log_tail(process)
