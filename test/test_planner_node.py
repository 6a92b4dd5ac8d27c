"""In-process tests of the planner node: the latched plan, refused inputs, parameters."""

import math

from diagnostic_msgs.msg import DiagnosticArray
import pytest
from rclpy.parameter import Parameter
import ros_helpers as rh
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros import interfaces as ifc
from subdive_ros.fitted_laws import load_laws
from subdive_ros.model import DepthModel
from subdive_ros.plan import plan_from_fields
from subdive_ros.planner import plan_maneuver
from subdive_ros.planner_node import PlannerNode
from subdive_ros.search import ManeuverRequest

pytestmark = pytest.mark.ros


def _start(session, **params):
    """Start a planner and a probe with an ``initial_depth`` publisher and diagnostics."""
    planner = session.add(PlannerNode, parameter_overrides=rh.overrides(**params))
    probe = session.probe()
    diagnostics = rh.subscribe(probe, DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                               ifc.DIAGNOSTICS_QOS)
    request = rh.MatchedPublisher(probe, Float64, ifc.INITIAL_DEPTH_TOPIC, ifc.COMMAND_QOS)
    assert request.wait_matched()
    return planner, probe, request, diagnostics


def test_latched_plan_reaches_a_late_subscriber_with_the_planned_t_f():
    with rh.ros_session() as session:
        planner, probe, request, diagnostics = _start(session)
        requested_ns = planner.get_clock().now().nanoseconds
        request.publish(Float64(data=100.0))
        assert rh.wait_status(diagnostics, 'planner', lambda v: 'plan_t_f_s' in v)
        late = rh.subscribe(session.probe('late'), JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        assert late.wait_for(lambda messages: len(messages) == 1)
        fields, start_ns = ifc.msg_to_plan_fields(late.snapshot()[0])
        expected = plan_maneuver(ManeuverRequest(100.0), 'fitted', load_laws())
        assert fields['t_f'] == pytest.approx(expected.trajectory.t_f_s, rel=1e-12)
        assert fields['k'] == pytest.approx(expected.trajectory.k_per_s, rel=1e-12)
        assert fields['method'] == 0.0 and fields['start_depth'] == 100.0
        # Stamped with its start: the request time plus start_delay_s (0.5 s).
        assert 0.5e9 <= start_ns - requested_ns < 0.5e9 + 5e9
        # One maneuver at a time: a second request while the plan is in force is refused.
        request.publish(Float64(data=200.0))
        assert rh.wait_status(diagnostics, 'planner',
                              lambda v: 'in force' in v['last_rejection'])
        assert len(late.snapshot()) == 1


@pytest.mark.parametrize('depth, reason', [
    (math.nan, 'not a finite number'), (math.inf, 'not a finite number'),
    (-5.0, 'must be > 0'), (0.0, 'must be > 0'), (1600.0, 'max_operating_depth_m'),
])
def test_bad_initial_depth_is_refused_and_nothing_is_published(depth, reason):
    with rh.ros_session() as session:
        planner, probe, request, diagnostics = _start(session)
        plans = rh.subscribe(probe, JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        request.publish(Float64(data=depth))
        assert rh.wait_status(diagnostics, 'planner',
                              lambda v: v['rejected_inputs'] == '1' and reason in v[
                                  'last_rejection'])
        # A valid request afterwards gives the first and only plan: none came before it.
        request.publish(Float64(data=300.0))
        assert plans.wait_for(lambda messages: len(messages) >= 1)
        assert [ifc.msg_to_plan_fields(m)[0]['start_depth'] for m in plans.snapshot()] == [
            300.0]


def test_deep_request_falls_back_to_the_search_and_says_so():
    with rh.ros_session() as session:
        planner, probe, request, diagnostics = _start(session)
        request.publish(Float64(data=1400.0))
        assert rh.wait_status(diagnostics, 'planner', lambda v: v.get('plan_method') == 'search'
                              and 'outside the fitted range' in v['plan_note'])


def test_parameter_changes_are_checked_and_bad_ones_refused():
    with rh.ros_session() as session:
        planner = session.add(PlannerNode)
        refused = [Parameter('max_operating_depth_m', value=-1.0),
                   Parameter('max_operating_depth_m', value=math.nan),
                   Parameter('max_operating_depth_m', value='deep'),
                   Parameter('method', value='bogus'),
                   Parameter('laws_file', value='/nonexistent/laws.yaml'),
                   Parameter('u_max', value=1e-5), Parameter('start_delay_s', value=-0.1)]
        for parameter in refused:
            result = planner.set_parameters([parameter])[0]
            assert not result.successful and result.reason, parameter.name
        assert planner.get_parameter('max_operating_depth_m').value == 1500.0
        assert planner.get_parameter('method').value == 'fitted'
        assert planner.get_parameter('u_max').value == 2.5e-5
        accepted = planner.set_parameters([Parameter('method', value='search'),
                                           Parameter('max_operating_depth_m', value=900.0)])
        assert all(result.successful for result in accepted)
        assert planner.get_parameter('method').value == 'search'


@pytest.mark.parametrize('method', ['search', 'min-time'])
def test_each_method_publishes_a_plan_a_controller_accepts(method):
    with rh.ros_session() as session:
        planner, probe, request, diagnostics = _start(session, method=method)
        plans = rh.subscribe(probe, JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        request.publish(Float64(data=250.0))
        assert plans.wait_for(lambda messages: len(messages) == 1)
        fields, _ = ifc.msg_to_plan_fields(plans.snapshot()[0])
        plan = plan_from_fields(fields, DepthModel())
        assert plan.method == method and plan.trajectory.max_abs_u <= 2.5e-5
        assert ifc.plan_duration_s(fields) == plan.trajectory.duration_s
