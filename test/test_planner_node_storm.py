"""
A storm of requests: the planner coalesces, still plans a request after it, counts add up.

How fast it answers after a storm is a figure of ``bench/bench_planning.py`` (its request
storms), not a margin here: this test waits on events only.
"""

import math

from diagnostic_msgs.msg import DiagnosticArray
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_helpers as rh
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros.nodes import interfaces as ifc
from subdive_ros.nodes.planner_node import PlannerNode
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros
STORM = 5000
STORM_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL,
                       reliability=ReliabilityPolicy.RELIABLE)
"""The storm's publisher keeps every message until acknowledged, so many reach the planner."""
WAIT_S = 60.0
"""Generous bound on each event awaited (a busy machine); never slept."""


def _adds_up(values):
    counts = {key: int(values[key]) for key in (
        'requests_received', 'requests_planned', 'requests_refused', 'requests_superseded',
        'requests_pending')}
    return counts['requests_pending'] == 0 and counts['requests_received'] == (
        counts['requests_planned'] + counts['requests_refused'] + counts['requests_superseded'])


def test_a_storm_of_mixed_requests_leaves_the_planner_responsive():
    with rh.ros_session() as session:
        planner = session.add(PlannerNode)
        probe = session.probe()
        diagnostics = rh.subscribe(probe, DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                   ifc.DIAGNOSTICS_QOS)
        plans = rh.subscribe(probe, JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        initial = rh.MatchedPublisher(probe, Float64, ifc.INITIAL_DEPTH_TOPIC, STORM_QOS)
        target = rh.MatchedPublisher(probe, Float64, ifc.TARGET_DEPTH_TOPIC, ifc.COMMAND_QOS)
        state = rh.MatchedPublisher(probe, JointTrajectory, ifc.STATE_TOPIC, ifc.STREAM_QOS)
        assert initial.wait_matched() and target.wait_matched() and state.wait_matched()
        state.publish(ifc.state_to_msg(planner.get_clock().now(), (100.0, 0.0, 0.0), 0.0))
        values = [math.nan, -1.0, 0.0, math.inf, 1e6, 100.0, 200.0, 300.0]
        for i in range(STORM):
            initial.publish(Float64(data=values[i % len(values)] + (i % 7) * (i % 8 > 4)))
        # A fresh request after the storm is planned (a replan, or a dive if every valid
        # request of the storm was superseded by it): only the newest request of each kind
        # waits (the others are superseded), so it is not queued behind the storm.
        target.publish(Float64(data=50.0))
        assert plans.wait_for(lambda messages: any(
            ifc.msg_to_plan_fields(m)[0]['target_depth'] == 50.0 for m in messages), WAIT_S)
        assert len(plans.snapshot()) <= 2  # coalesced: at most the storm's plan and this one
        assert rh.wait_status(diagnostics, 'planner', lambda v: _adds_up(v)
                              and int(v['requests_refused']) >= 1
                              and int(v['requests_superseded']) >= 1
                              and 1 < int(v['requests_received']) <= STORM + 1, WAIT_S)
