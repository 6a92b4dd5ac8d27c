"""
The plant's reset and the plan it brings, in either order, over DDS with the nodes as processes.

The planner and the plant hear the same ``initial_depth``, and nothing orders the
planner's plan after it at the plant. Seen under load: the plan came first, the plant took
the ``initial_depth`` late and applied its reset after the plan's start, and the vehicle
ended 1.04 m off. Here the test is the planner (the controller's ``trusted_planner``, the
probe ``fault_probe``) and orders the two itself: the plan first (the plant holds its
clock for the reset, then applies it before the start; a second ``initial_depth``, after
the start, is refused) must fly the maneuver of the usual order to the bit.
"""

from mission_helpers import Pipeline
import numpy as np
import pytest
from rclpy.time import Time
from std_msgs.msg import Float64
from subdive_ros.control.tracking_controller import planning_limit
from subdive_ros.core.model import DepthModel
from subdive_ros.core.planner import plan_maneuver
from subdive_ros.core.search import ManeuverRequest
from subdive_ros.nodes import interfaces as ifc

pytestmark = pytest.mark.ros
STEP_NS = 100_000_000
DEPTH_M = 10.0
"""Where ``initial_depth`` puts the plant; it starts at rest at 100 m."""
LEAD_NS = 2_000_000_000
"""The usual order: the plan starts this long after the tick the clock is held at."""
PLAN_FIRST_LEAD_NS = 60_000_000_000
"""The plan first: it starts this long after the newest state (3 s of wall at 20x), so
that it reaches the plant before its start even on a loaded machine."""


def _held_at(run, what, mark):
    """Wait for the plant's report that it holds the clock for ``what``; return its tick."""
    key = f'clock_held_for_{what}'
    run.wait(f'the clock held for the {what}', lambda: run.probe.status(
        'plant', lambda v: v.get(key) == 'true', mark) is not None)
    return run.probe.status('plant', lambda v: v.get(key) == 'true', mark)[1]


def _fly(tmp_path, name, plan, plan_first, real_time_factor):
    """
    Fly ``plan`` after a reset to ``DEPTH_M``, the plan sent first or second.

    Return the reset tick, the plan's start and the true states ``(stamp - start, depth,
    velocity, acceleration)`` from the reset to 1 s past the plan's end, every tick.
    """
    overrides = {'plant': {'real_time_factor': real_time_factor, 'plan_wait_s': 60.0,
                           'initial_depth_m': 100.0, 'command_wait_s': 10.0},
                 'controller': {'trusted_planner': 'fault_probe'}}
    end_after_start_ns = round(plan.trajectory.duration_s * 1e9) + 10 * STEP_NS
    with Pipeline(tmp_path / name, name, overrides, nodes=('plant', 'controller'),
                  topics=('state', '/diagnostics')) as run:
        probe = run.probe
        plans = run.plan_publisher()
        mark = probe.mark()
        if plan_first:
            start_ns = probe.sim_now_ns() + PLAN_FIRST_LEAD_NS
            plans.publish(ifc.plan_to_msg(plan.to_fields(), Time(nanoseconds=start_ns)))
            reset_ns = _held_at(run, 'reset', mark)
            run.initial_depth.publish(Float64(data=DEPTH_M))
        else:
            run.initial_depth.publish(Float64(data=DEPTH_M))
            reset_ns = _held_at(run, 'plan', mark)
            start_ns = reset_ns + LEAD_NS
            plans.publish(ifc.plan_to_msg(plan.to_fields(), Time(nanoseconds=start_ns)))
        run.wait_sim('the maneuver under way', start_ns + 10 * STEP_NS)
        mark = probe.mark()
        run.initial_depth.publish(Float64(data=DEPTH_M))  # after the start: refused
        run.wait('the late initial_depth refused', lambda: probe.status(
            'plant', lambda v: 'a plan is in force' in v['last_rejection'], mark) is not None)
        run.wait_sim('the end of the flight', start_ns + end_after_start_ns, timeout=180.0)
        with probe.condition:
            states = [(stamp - start_ns, *state) for stamp, state in probe.true_states
                      if reset_ns <= stamp <= start_ns + end_after_start_ns]
            plant = probe.last_values('plant')
    assert plant['missed_answers'] == '0' and plant['rejected_inputs'] == '1', plant
    stamps = np.array([state[0] for state in states])
    assert np.array_equal(stamps, stamps[0] + np.arange(len(states)) * STEP_NS), 'state lost'
    return reset_ns, start_ns, np.array(states, dtype=float)


def test_a_plan_that_comes_before_its_initial_depth_flies_as_in_the_usual_order(tmp_path):
    plan = plan_maneuver(ManeuverRequest(DEPTH_M, u_limit=planning_limit(DepthModel())),
                         'fitted')
    usual = _fly(tmp_path, 'reset_then_plan', plan, False, 0.0)
    first = _fly(tmp_path, 'plan_then_reset', plan, True, 20.0)
    for reset_ns, start_ns, states in (usual, first):
        assert reset_ns < start_ns
        at_rest = states[states[:, 0] <= 0]
        assert at_rest[0, 0] == reset_ns - start_ns, 'the reset is not at the held tick'
        assert np.all(at_rest[:, 1:] == (DEPTH_M, 0.0, 0.0)), 'not at rest until the start'
        assert abs(states[-1, 1]) < 1e-3, 'the maneuver did not surface within 1 mm'
    flown = [states[states[:, 0] >= 0] for _, _, states in (usual, first)]
    assert np.array_equal(*flown), 'the plan first flew a different maneuver'
