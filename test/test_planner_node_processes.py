"""
The planner node as a process in the pipeline: replans, holds and surfacing in flight.

The plant, controller and planner run as separate processes
(``subdive_ros.mission.start_nodes``); the plant waits up to ``command_wait_s`` = 10 s
wall for each answer, so that a controller descheduled on a loaded machine does not make
the plant free-run and coast (seen with the default 0.5 s, 12 m off). The min-time
replan flies unpaced (real-time factor 0: the plant steps in lockstep with the
controller); the hold is asked at the default 20x, and the rest of its flight is
unpaced (``real_time_factor`` set at run time, as ``ros2 param set`` would). The test is
an outsider: its own node publishes ``initial_depth`` and, mid-maneuver, ``target_depth``
or calls ``~/hold`` and ``~/surface``, and checks what comes over DDS. Its publisher and
its services' clients are matched before the maneuver, as a user's tool would be. No
fixed sleeps, no retries; DDS on loopback, in a domain of the test's own.
"""

from mission_helpers import Pipeline
import numpy as np
import pytest
from std_msgs.msg import Float64
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import plan_from_fields
from subdive_ros.nodes import interfaces as ifc

pytestmark = pytest.mark.ros
START_M = 30.0
NEW_TARGET_M = 45.0
"""Deeper than the start: the replan turns a rising vehicle around."""
INTO_MANEUVER_S = 60.0
START_DELAY_S = 30.0
"""Simulated time from the request to the switch: unpaced, planning takes several seconds
of it, and a replan that arrives after its own start is flown late (centimetres off)."""
HOLD_AFTER_S = 10.0
"""When the hold is asked, into the 378 s maneuver from 30 m [s, simulated].

A stop from up to some 145 s into it is planned at once (under 0.1 s); from later, the
exponential family has no stop until up to 80 s further on, and the search for one takes
2-3 s. The switch is the request's arrival plus ``START_DELAY_S``, 40 s in: at the default
20x the request may take 5 s of wall time to arrive and still be planned at once. Unpaced
(some 55x on a loaded machine), a hold asked 60 s in came late enough to need the search,
and the clock ran past the maneuver's end during it: refused (a CI run)."""


def test_a_mid_maneuver_target_depth_gives_a_continuous_min_time_replan_flown_to_rest(
        tmp_path):
    overrides = {'plant': {'initial_depth_m': START_M, 'real_time_factor': 0.0,
                           'command_wait_s': 10.0},
                 'planner': {'method': 'min-time', 'start_delay_s': START_DELAY_S}}
    with Pipeline(tmp_path, 'planner_process_min_time_replan', overrides) as run:
        run.wait_ready()
        target = run.probe.publisher(Float64, ifc.TARGET_DEPTH_TOPIC, ifc.COMMAND_QOS)
        run.wait('the planner subscribed to target_depth',
                 lambda: run.probe.matched(ifc.TARGET_DEPTH_TOPIC) >= 1)
        first_fields, first_start_ns = run.fly(START_M)
        first = plan_from_fields(first_fields, DepthModel())
        assert first.method == 'min-time'
        run.wait_sim('the maneuver under way',
                     first_start_ns + round(INTO_MANEUVER_S * 1e9))
        target.publish(Float64(data=NEW_TARGET_M))
        run.wait('the replan', lambda: len(run.probe.plans) >= 2)
        _, fields, start_ns = run.probe.plans[-1]
        second = plan_from_fields(fields, DepthModel())
        switch_s = (start_ns - first_start_ns) * 1e-9
        assert INTO_MANEUVER_S + START_DELAY_S <= switch_s < first.trajectory.duration_s
        assert second.method == 'min-time' and second.trajectory.family == 'min-time'
        assert second.trajectory.u(0.0) == pytest.approx(float(first.trajectory.u(switch_s)),
                                                         rel=0.0, abs=1e-15)
        np.testing.assert_allclose(second.trajectory.states(0.0),
                                   first.trajectory.states(switch_s), rtol=1e-9, atol=1e-9)
        end_ns = start_ns + round(second.trajectory.duration_s * 1e9)
        run.wait_sim('the end of the replanned maneuver', end_ns + 2_000_000_000,
                     timeout=600.0)
        with run.probe.condition:
            u_refs = np.array([u for _, u in run.probe.u_refs])
            final_depth_m = run.probe.states[-1][3]
            diagnostics = run.probe.status('planner', lambda v: v.get('plan_method')
                                           == 'min-time' and 'continuous' in v['plan_note'])
    assert abs(final_depth_m - NEW_TARGET_M) < 1e-3
    assert np.all(np.abs(u_refs) <= DepthModel().u_max)
    assert diagnostics is not None and float(diagnostics[5]['plan_command_jump']) == 0.0


def _trigger(run, service):
    """Call a ``std_srvs/Trigger`` service from the probe's own client; return the answer."""
    from std_srvs.srv import Trigger
    return run.call(Trigger, service, timeout=60.0)


def _flown_to_rest(run, fields, start_ns):
    """Wait past the end of a plan; return the depths of the states after its end [m]."""
    end_ns = start_ns + round(ifc.plan_duration_s(fields) * 1e9)
    run.wait_sim('the end of the maneuver', end_ns + 2_000_000_000, timeout=600.0)
    with run.probe.condition:
        return np.array([depth for _, stamp, _, depth in run.probe.states if stamp >= end_ns])


def test_hold_mid_maneuver_comes_to_rest_and_surface_then_surfaces(tmp_path):
    overrides = {'plant': {'initial_depth_m': START_M, 'command_wait_s': 10.0},
                 'planner': {'start_delay_s': START_DELAY_S}}
    with Pipeline(tmp_path, 'planner_process_hold_surface', overrides) as run:
        run.wait_ready()
        refused = _trigger(run, '/planner/hold')  # also matches the client for the next
        assert not refused.success and 'no plan known' in refused.message
        first_fields, first_start_ns = run.fly(START_M)
        first = plan_from_fields(first_fields, DepthModel()).trajectory
        run.wait_sim('the maneuver under way', first_start_ns + round(HOLD_AFTER_S * 1e9))
        answer = _trigger(run, '/planner/hold')
        run.wait('the hold plan', lambda: len(run.probe.plans) >= 2)
        run.set_parameter('plant', 'real_time_factor', 0.0)  # the rest unpaced
        _, hold, hold_start_ns = run.probe.plans[-1]
        assert answer.success and f't_f={ifc.plan_duration_s(hold):.3f} s' in answer.message
        switch_s = (hold_start_ns - first_start_ns) * 1e-9
        assert HOLD_AFTER_S + START_DELAY_S <= switch_s < first.duration_s
        np.testing.assert_allclose(plan_from_fields(hold, DepthModel()).trajectory.states(0.0),
                                   first.states(switch_s), rtol=1e-9, atol=1e-9)
        depths = _flown_to_rest(run, hold, hold_start_ns)
        assert depths.size >= 10 and np.ptp(depths) < 1e-5  # at rest
        assert abs(depths[-1] - hold['target_depth']) < 1e-3 and 1.0 < depths[-1] < START_M
        answer = _trigger(run, '/planner/surface')
        run.wait('the surfacing plan', lambda: len(run.probe.plans) >= 3)
        _, surface, surface_start_ns = run.probe.plans[-1]
        assert answer.success and f't_f={ifc.plan_duration_s(surface):.3f} s' in answer.message
        assert surface['start_depth'] == pytest.approx(hold['target_depth'], abs=1e-9)
        depths = _flown_to_rest(run, surface, surface_start_ns)
        assert depths.size >= 10 and np.max(np.abs(depths)) < 1e-3
        refused = _trigger(run, '/planner/hold')
        assert not refused.success and 'at rest at 0 m already' in refused.message
