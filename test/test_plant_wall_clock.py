"""
The plant on the wall clock, as a vehicle's physics, driven from outside over DDS.

An independent rclpy node (the test's probe, not the package's controller) sends ``u_ref``
commands and reads its own clock just before each one; the plant's published true states
are then compared with an exact integration of those commands from those times.
"""

from mission_helpers import Pipeline
import numpy as np
import pytest
from std_msgs.msg import Float64
from subdive_ros.core.model import DepthModel
from subdive_ros.nodes import interfaces as ifc

pytestmark = pytest.mark.ros
COMMANDS = 40
"""Commands sent, one after each state the plant publishes (a switch in every interval)."""


def _implied_switch_delays_s(states, sent):
    """
    Return, per state interval with one command switch, how late the plant switched [s].

    ``states``: ``(stamp ns, (h, h', h''))``; ``sent``: ``(clock ns, u)`` as sent. Between
    two states the plant's acceleration, against an exact integration that switches at
    the send time, is off by about ``(u_before - u_after) * delay``.
    """
    model = DepthModel()
    delays = []
    for (t_a, x_a), (t_b, x_b) in zip(states, states[1:]):
        inside = [(t, u) for t, u in sent if t_a < t < t_b]
        before = [u for t, u in sent if t <= t_a]
        if len(inside) != 1 or not before:
            continue
        (t_s, u_after), u_before = inside[0], before[-1]
        first = model.zoh_matrices((t_s - t_a) * 1e-9)
        second = model.zoh_matrices((t_b - t_s) * 1e-9)
        x = first[:, :3] @ np.asarray(x_a) + first[:, 3] * u_before
        x = second[:, :3] @ x + second[:, 3] * u_after
        delays.append((x_b[2] - x[2]) / (u_before - u_after))
    return np.array(delays)


def test_a_wall_clock_plant_applies_each_command_from_when_it_was_sent(tmp_path):
    overrides = {'plant': {'drive_clock': False, 'initial_depth_m': 50.0,
                           'command_timeout_s': 5.0, 'u_max': 1e-3}}  # no command clamped
    with Pipeline(tmp_path, 'plant_wall_clock', overrides, nodes=('plant',),
                  topics=('state', '/diagnostics'), use_sim_time=False) as run:
        probe = run.probe
        commands = probe.publisher(Float64, ifc.U_REF_TOPIC, ifc.COMMAND_QOS)
        run.wait('the plant on u_ref', lambda: probe.matched(ifc.U_REF_TOPIC) == 1)
        rng = np.random.default_rng(5)
        sent = [(0, 0.0)]
        for _ in range(COMMANDS):  # each right after a state: the switch lies inside
            seen = len(probe.states)
            run.wait('the next state', lambda: len(probe.states) > seen)
            u = float(rng.uniform(-1e-3, 1e-3))
            sent.append((probe.node.get_clock().now().nanoseconds, u))
            commands.publish(Float64(data=u))
        last = sent[-1][0]
        run.wait('the states after the last command',
                 lambda: sum(stamp > last for _, stamp, _, _ in probe.states) >= 2)
        with probe.condition:
            delays = _implied_switch_delays_s(list(probe.true_states), sent[1:])
        assert len(delays) >= COMMANDS // 2
        # from when it was sent: tens of microseconds (clock read to the DDS stamp); on
        # arrival instead, the transport (0.4-3.5 ms here, more under load) would show; a
        # state published before a command arrived stays as published (the outliers)
        assert np.median(np.abs(delays)) < 2e-4, np.round(delays * 1e3, 3)
        run.wait('the transport delay reported', lambda: probe.status(
            'plant', lambda v: float(v.get('u_ref_delay_max_ms', 0.0)) > 0.0) is not None)
