"""
The invariant under hostile input: no ``u_ref`` beyond ``u_max``, none NaN, none off its timer.

- Over DDS: while a maneuver runs (plant, controller and planner as processes, simulated
  time driven by the plant), a test thread publishes random and hostile inputs: NaN,
  +-inf, negative, huge and random ``initial_depth`` and ``target_depth``; malformed and
  over-limit plans on ``plan`` (wrong names, names and values that do not pair up, a
  repeated name, NaN, a tampered coefficient, a too-short ``t_f``, a limit above
  ``u_max``, an unknown format); garbage on ``depth``. Every ``u_ref`` received must be
  finite and within ``u_max``; the ``reference`` stamps (published in the same timer
  callback as ``u_ref``) must lie on the 0.1 s grid of simulated time, one per tick, and
  the ``u_ref`` values be exactly the references' commands, one for one; the plan in
  force must survive and the maneuver surface within 1 mm.
- In process: the node's own path for a plan message (``interfaces.msg_to_plan_fields``
  then ``ControlLoop.offer_plan``) under hypothesis-drawn ``JointState`` messages, ticks
  and limits (``test_controller_loop.py`` covers the loop's own property test).
"""

import math
import random
import signal
import threading

from builtin_interfaces.msg import Time as TimeMsg
from hypothesis import given, HealthCheck, settings, strategies as st
from mission_helpers import Pipeline
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros.control.control_loop import ControlLoop
from subdive_ros.core.model import DepthModel
from subdive_ros.core.planner import plan_maneuver
from subdive_ros.core.search import ManeuverRequest
from subdive_ros.nodes import interfaces as ifc

pytestmark = pytest.mark.ros

DEPTH_M = 30.0
STEP_NS = 100_000_000
HOSTILE_FROM_NS = 5_000_000_000
HOSTILE_UNTIL_NS = 300_000_000_000
"""Hostile inputs from 5 s to 300 s into the maneuver (its t_f is about 378 s)."""
SPECIAL = (math.nan, math.inf, -math.inf, -1.0, -1e300, 0.0, -0.0, 1e6, 1e308, 5e-324)
INVALID = (math.nan, math.inf, -math.inf, -1.0, -1e300, 1e6, 1e308, 1501.0)
"""Never an admissible depth (a valid ``target_depth`` would replan: not hostile)."""


def hostile_plans(fields, start_ns, rng):
    """Return a list of hostile plan messages built from a real plan's ``fields``."""
    def message(named, stamp_ns=start_ns, names=None):
        msg = ifc.plan_to_msg(named, _Stamp(stamp_ns))
        if names is not None:
            msg.name = names
        return msg

    def changed(**values):
        return dict(fields, **values)

    renamed = dict(fields)
    renamed['t_final'] = renamed.pop('t_f')
    short = message(changed(t_f=0.5 * fields['t_f']))
    plans = [
        message(renamed),
        message(fields, names=list(fields)[:-1]),  # names and values do not pair up
        message(fields, names=['t_f'] + list(fields)[1:]),  # a repeated name
        message(changed(C3=math.nan)),
        message(changed(k=math.inf)),
        message(changed(C3=fields['C3'] * 1.01)),  # a tampered coefficient
        short,
        message(changed(u_limit=1.5 * fields['u_limit'])),
        message(changed(format_version=2.0)),
        message(changed(family=7.0)),
        message(changed(C1=1e300, C2=-1e300)),
        message({'junk': 1.0}),
        message({}),
    ]
    for later in (short, message(changed(C5=fields['C5'] * 0.9))):
        stamp = start_ns + rng.choice((STEP_NS, 10 * STEP_NS, 10**12))
        later.header.stamp = _Stamp(stamp).to_msg()
        plans.append(later)
    return plans


class _Stamp:
    """A time in ns with ``to_msg()`` (what ``plan_to_msg`` asks of an ``rclpy`` time)."""

    def __init__(self, ns):
        self.ns = ns

    def to_msg(self):
        """Return the time as ``builtin_interfaces/Time``."""
        return TimeMsg(sec=self.ns // 1_000_000_000, nanosec=self.ns % 1_000_000_000)


def hostile_number(rng, topic):
    """Return a special value, or a random one over many orders of magnitude, either sign."""
    if topic == ifc.TARGET_DEPTH_TOPIC:
        return rng.choice(INVALID) * rng.choice((1.0, 10.0))
    if rng.random() < 0.5:
        return rng.choice(SPECIAL)
    return rng.choice((-1.0, 1.0)) * 10 ** rng.uniform(-3, 7)


def test_hostile_inputs_over_dds_never_break_the_invariant(tmp_path):
    # A generous wait per tick: a controller descheduled for more than the default 0.5 s
    # (seen under load) made the lockstep free-run, and the command timeout then coasted
    # the vehicle off its plan (3.5 m off at the end).
    overrides = {'plant': {'real_time_factor': 0.0, 'initial_depth_m': DEPTH_M,
                           'command_wait_s': 10.0}}
    with Pipeline(tmp_path, 'invariant_dds', overrides) as run:
        probe = run.probe
        plan_pub = probe.publisher(JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS)
        publishers = {topic: probe.publisher(Float64, topic, qos) for topic, qos in (
            (ifc.TARGET_DEPTH_TOPIC, ifc.COMMAND_QOS), (ifc.DEPTH_TOPIC, ifc.STREAM_QOS))}
        run.wait_ready()
        publishers[ifc.INITIAL_DEPTH_TOPIC] = run.initial_depth
        fields, start_ns = run.fly(DEPTH_M)
        finish_ns = start_ns + round(fields['t_f'] * 1e9)
        run.wait('the plan taken into force', lambda: probe.status(
            'controller', lambda v: v.get('plan_start_s') == repr(start_ns * 1e-9)) is not None)
        run.wait_sim('the maneuver under way', start_ns + HOSTILE_FROM_NS)
        rng = random.Random(20240604)
        plans = hostile_plans(fields, start_ns, rng)
        stop, sent = threading.Event(), {'plan': 0, 'numbers': 0}

        def attack():
            while not stop.is_set() and probe.sim_now_ns() < start_ns + HOSTILE_UNTIL_NS:
                if rng.random() < 0.2:
                    plan_pub.publish(rng.choice(plans))
                    sent['plan'] += 1
                else:
                    topic = rng.choice(sorted(publishers))
                    publishers[topic].publish(Float64(data=hostile_number(rng, topic)))
                    sent['numbers'] += 1
                stop.wait(0.002)

        attacker = threading.Thread(target=attack, daemon=True, name='attacker')
        attacker.start()
        try:
            run.wait_sim('the end of the maneuver', finish_ns + 1_000_000_000, timeout=120.0)
        finally:
            stop.set()
            attacker.join(10.0)
        assert sent['plan'] > 50 and sent['numbers'] > 200
        controller = probe.status('controller', lambda v: int(v['refused_plans']) > 0
                                  and int(v['refused_readings']) > 0)
        planner = probe.status('planner', lambda v: int(v['rejected_inputs']) > 0)
        assert controller is not None and planner is not None, 'refusals not reported'
        last = probe.last_values('controller')
        assert last['plan_start_s'] == repr(start_ns * 1e-9), 'the plan in force changed'
        assert float(last['plan_t_f_s']) == fields['t_f']
        assert abs(probe.states[-1][3]) < 1e-3, 'the maneuver did not surface within 1 mm'
        # Stop the clock (the plant first): then every u_ref sent has its reference.
        run.kill('plant', signal.SIGINT)
        controller_process = run.kill('controller', signal.SIGINT)
        assert controller_process.returncode == 0
        with probe.condition:
            u = [value for _, value in probe.u_refs]
            references = list(probe.references)
    u = np.array(u)
    assert u.size > fields['t_f'] / 0.1
    assert np.all(np.isfinite(u)), 'a u_ref is not finite'
    assert np.max(np.abs(u)) <= DepthModel().u_max, 'a u_ref exceeds u_max'
    stamps = np.array([stamp for _, stamp, _, _ in references])
    assert np.all(stamps % STEP_NS == 0), 'a reference off the 0.1 s grid'
    assert np.all(np.diff(stamps) == STEP_NS), 'a tick with no or two references'
    efforts = [effort for _, _, effort, _ in references]
    assert list(u[-len(efforts):]) == efforts, 'u_ref is not one per timer tick'
    assert np.all(u[:-len(efforts)] == 0.0), 'a u_ref before the plan is not 0'


MODEL = DepthModel()
_REAL = [plan_maneuver(ManeuverRequest(depth), 'search').to_fields() for depth in (10.0, 60.0)]
_NAMES = sorted(set().union(*_REAL)) + ['junk', '']
_VALUE = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from(SPECIAL), st.floats(-1e4, 1e4))


@st.composite
def plan_messages(draw):
    """Draw a ``JointState`` plan message: a real plan, tampered, renamed or mispaired."""
    fields = dict(draw(st.sampled_from(_REAL)))
    names, values = list(fields), list(fields.values())
    for _ in range(draw(st.integers(0, 3))):
        where = draw(st.integers(0, len(names)))
        change = draw(st.sampled_from(['value', 'scale', 'rename', 'drop', 'add']))
        if change == 'add' or not names or not values:
            names.insert(where, draw(st.sampled_from(_NAMES)))
            values.insert(where, draw(_VALUE))
            continue
        where = min(where, len(names) - 1, len(values) - 1)  # a drop may unpair them
        if change == 'value':
            values[where] = draw(_VALUE)
        elif change == 'scale':
            values[where] *= draw(st.floats(0.5, 2.0))
        elif change == 'rename':
            names[where] = draw(st.sampled_from(_NAMES))
        elif draw(st.booleans()):
            names.pop(where)
        else:
            values.pop(where)
    msg = JointState(name=names, position=values)
    msg.header.stamp = TimeMsg(sec=draw(st.integers(0, 2**31 - 1)),
                               nanosec=draw(st.integers(0, 999_999_999)))
    return msg


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mode=st.sampled_from(['feedforward', 'feedback']),
       messages=st.lists(plan_messages(), min_size=1, max_size=6),
       u_max=st.floats(1e-9, 2.5e-5),
       ticks=st.lists(st.integers(0, 2 * 10**12), min_size=1, max_size=40),
       depths=st.lists(_VALUE, max_size=10))
def test_plan_messages_through_the_node_path_keep_the_command_safe(mode, messages, u_max,
                                                                   ticks, depths):
    loop = ControlLoop(MODEL, STEP_NS, mode)
    loop.u_max = u_max
    for msg in messages:
        try:  # exactly what ControllerNode._on_plan does with a plan message
            loop.offer_plan(*ifc.msg_to_plan_fields(msg))
        except (ValueError, KeyError, TypeError, OverflowError):
            pass
        for scheduled in (loop.active, loop.pending):
            assert scheduled is None or scheduled.trajectory.max_abs_u <= u_max
    for index, now_ns in enumerate(sorted(ticks)):
        if depths:
            loop.on_depth(depths[index % len(depths)], now_ns)
        u = loop.tick(now_ns).u
        assert isinstance(u, float) and math.isfinite(u) and abs(u) <= u_max


@pytest.mark.parametrize('kind', ['renamed', 'unpaired', 'repeated', 'nan', 'tampered',
                                  'short', 'over_limit'])
def test_each_hostile_plan_is_refused_by_the_node_path(kind):
    fields, start_ns = dict(_REAL[1]), 10**9
    index = {'renamed': 0, 'unpaired': 1, 'repeated': 2, 'nan': 3, 'tampered': 5,
             'short': 6, 'over_limit': 7}[kind]
    msg = hostile_plans(fields, start_ns, random.Random(0))[index]
    loop = ControlLoop(MODEL, STEP_NS)
    with pytest.raises((ValueError, KeyError, TypeError, OverflowError)):
        loop.offer_plan(*ifc.msg_to_plan_fields(msg))
    assert loop.active is None and loop.pending is None
