"""
The controller and the planner as managed nodes, driven through the standard services.

Plant, controller (``autostart: false``) and planner run as separate processes; the test
is an outsider: its own rclpy client calls ``lifecycle_msgs`` ``ChangeState`` and
``GetState`` on them (what ``ros2 lifecycle set /controller activate`` does), and judges
from what comes over DDS: ``u_ref``, ``reference``, ``setpoint_pose``, the plant's states,
``/diagnostics``. Unpaced (real-time factor 0), the plant waiting ``command_wait_s`` =
0.5 s wall for each answer (the default): an inactive controller does not answer.
"""

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from mission_helpers import Pipeline
import pytest
from std_msgs.msg import Float64
from std_srvs.srv import Trigger
from subdive_ros.nodes import interfaces as ifc

pytestmark = pytest.mark.ros
START_M = 30.0
INTO_MANEUVER_S = 40.0
"""Simulated seconds into the maneuver at which the controller is deactivated."""
QUIET_S = 3.0
"""Simulated seconds of plant ticks under its failsafe in which nothing may come."""


def change(run, node, transition_id):
    """Ask ``node`` for a transition through ``/<node>/change_state``; return ``success``."""
    request = ChangeState.Request(transition=Transition(id=transition_id))
    return run.call(ChangeState, f'/{node}/change_state', request).success


def state_of(run, node):
    """Return ``node``'s lifecycle state label from ``/<node>/get_state``."""
    return run.call(GetState, f'/{node}/get_state').current_state.label


def reported_state(run, node, label, after=0):
    """Wait for a report of ``node`` in lifecycle state ``label`` after ``after``; return it."""
    found = {}

    def seen():
        found['item'] = run.probe.status(node, lambda v: v.get('lifecycle_state') == label,
                                         after)
        return found['item'] is not None
    run.wait(f'{node} reporting {label}', seen)
    return found['item'][5]


def test_lifecycle_transitions_through_the_services_and_inactive_commands_nothing(tmp_path):
    overrides = {'plant': {'initial_depth_m': START_M, 'real_time_factor': 0.0},
                 'controller': {'autostart': False}}
    with Pipeline(tmp_path, 'lifecycle_services', overrides,
                  topics=('plan', 'u_ref', 'reference', 'state', 'setpoint_pose',
                          '/diagnostics')) as run:
        probe = run.probe
        assert state_of(run, 'controller') == 'unconfigured'
        assert state_of(run, 'planner') == 'active'  # autostart (the default)
        reported_state(run, 'controller', 'unconfigured')
        assert not change(run, 'controller', Transition.TRANSITION_ACTIVATE)  # not configured
        assert change(run, 'controller', Transition.TRANSITION_CONFIGURE)
        assert state_of(run, 'controller') == 'inactive'
        assert change(run, 'controller', Transition.TRANSITION_ACTIVATE)
        assert state_of(run, 'controller') == 'active'
        reported_state(run, 'controller', 'active')
        run.wait_ready()
        _, start_ns = run.fly(START_M)
        run.wait_sim('the maneuver under way', start_ns + round(INTO_MANEUVER_S * 1e9))
        with probe.condition:
            reference_ns = probe.references[-1][1]
            assert probe.u_refs and any(u != 0.0 for _, u in probe.u_refs)
        # Sent with the reference, but on a topic of its own: DDS may deliver it later.
        run.wait('the setpoint sent with the last reference', lambda: any(
            item[1] == reference_ns for item in probe.setpoints))
        with probe.condition:
            setpoint = [item for item in probe.setpoints if item[1] == reference_ns]
        assert setpoint[0][2] < -1.0  # ENU: z = -depth, below the surface

        mark = probe.mark()
        assert change(run, 'controller', Transition.TRANSITION_DEACTIVATE)
        assert state_of(run, 'controller') == 'inactive'
        values = reported_state(run, 'controller', 'inactive', mark)
        assert 'plan dropped' in values['last_event'] and values['state'] == 'inactive'
        run.wait('the plant failsafe stopping the vehicle', lambda: probe.status(
            'plant', lambda v: v['failsafe'] == 'stopping', mark) is not None)
        with probe.condition:
            counts = len(probe.u_refs), len(probe.references), len(probe.setpoints)
            quiet_from_ns = probe.sim_now_ns()
        run.wait_sim('plant ticks with the controller inactive',
                     quiet_from_ns + round(QUIET_S * 1e9))
        with probe.condition:
            assert (len(probe.u_refs), len(probe.references), len(probe.setpoints)) == counts
            depths = [depth for _, stamp, _, depth in probe.states if stamp >= quiet_from_ns]
        assert len(depths) >= 10 and 0.0 < depths[-1] < START_M  # stopped by the plant's failsafe

        target = probe.publisher(Float64, ifc.TARGET_DEPTH_TOPIC, ifc.COMMAND_QOS)
        assert change(run, 'planner', Transition.TRANSITION_DEACTIVATE)
        assert state_of(run, 'planner') == 'inactive'
        refused = run.call(Trigger, '/planner/surface')
        assert not refused.success and 'the planner is inactive' in refused.message
        plans = len(probe.plans)
        run.wait('the planner on target_depth', lambda: probe.matched(
            ifc.TARGET_DEPTH_TOPIC) >= 1)
        mark = probe.mark()
        target.publish(Float64(data=10.0))
        run.wait('the target_depth refused', lambda: probe.status(
            'planner', lambda v: 'the planner is inactive' in v['last_rejection'],
            mark) is not None)
        assert len(probe.plans) == plans

        assert change(run, 'controller', Transition.TRANSITION_CLEANUP)
        assert state_of(run, 'controller') == 'unconfigured'
        assert change(run, 'controller', Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert state_of(run, 'controller') == 'finalized'
        assert change(run, 'planner', Transition.TRANSITION_INACTIVE_SHUTDOWN)
        assert state_of(run, 'planner') == 'finalized'
