"""
Security, tried from outside: the nodes run as processes; the test is another participant.

- ``config/security/policy.xml`` (SROS2) grants exactly the endpoints the running nodes
  create, read with rclpy's graph queries: nothing missing, nothing extra.
- Safety limits cannot be loosened over ``set_parameters``, only tightened.
- A stranger process (node ``stranger``) joins while a maneuver runs: it publishes a
  replan that the controller would fly on its content, and holds a ``u_ref`` publisher.
  The plan is refused and reported (ERROR, naming ``/stranger``), both second commanders
  are reported by the controller and the plant, and the vehicle surfaces on its own plan.
"""

import json
from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import mission_helpers as mh
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from subdive_ros.control.control_loop import ControlLoop
from subdive_ros.core.model import DepthModel
from subdive_ros.core.plan import plan_from_fields
from subdive_ros.core.planner import replan
from subdive_ros.mission.processes import dds_environment

pytestmark = pytest.mark.ros
POLICY = Path(__file__).resolve().parents[1] / 'config' / 'security' / 'policy.xml'
DEPTH_M = 100.0
NODES = ('recorder', 'planner', 'controller', 'plant')
OWN_NODES = {'/fault_probe'}
"""The test's own participants, which the policy does not cover."""
ERROR = 2


def _resolve(name, ns, node):
    """Resolve a policy name as sros2 does: absolute, ``~/`` under the node, else in ``ns``."""
    prefix = ns if ns.endswith('/') else ns + '/'
    if name.startswith('/'):
        return name
    if name.startswith('~'):
        return prefix + node + name[1:]
    return prefix + name


def policy_grants(path=POLICY):
    """Return ``{/ns/node: {(kind, name)}}`` allowed by an sros2 policy file."""
    root = ElementTree.parse(path).getroot()
    assert root.tag == 'policy' and root.get('version') == '0.2.0'
    grants = {}
    for profile in root.iterfind('./enclaves/enclave/profiles/profile'):
        ns, node = profile.get('ns'), profile.get('node')
        allowed = grants.setdefault(_resolve(node, ns, ''), set())
        for group in profile:
            entries = [_resolve(entry.text.strip(), ns, node) for entry in group]
            for kind in ('publish', 'subscribe', 'reply', 'request'):
                if group.get(kind) == 'ALLOW':
                    allowed.update((kind, entry) for entry in entries)
                assert group.get(kind) in (None, 'ALLOW'), 'the policy only grants'
    return grants


def live_endpoints(node):
    """Return ``{/ns/node: {(kind, name)}}`` of every other node in the graph."""
    found = {}
    for name, ns in node.get_node_names_and_namespaces():
        fqn = f'{ns.rstrip("/")}/{name}'
        if fqn in OWN_NODES:
            continue
        endpoints = found.setdefault(fqn, set())
        for kind, query in (('publish', node.get_publisher_names_and_types_by_node),
                            ('subscribe', node.get_subscriber_names_and_types_by_node),
                            ('reply', node.get_service_names_and_types_by_node),
                            ('request', node.get_client_names_and_types_by_node)):
            endpoints.update((kind, topic) for topic, _ in query(name, ns))
    return found


def _difference(granted, live):
    """Describe what is live but not granted and granted but not live, per node."""
    lines = []
    for node in sorted(set(granted) | set(live)):
        extra = sorted(live.get(node, set()) - granted.get(node, set()))
        missing = sorted(granted.get(node, set()) - live.get(node, set()))
        if extra or missing:
            lines.append(f'{node}: not granted {extra}; granted but absent {missing}')
    return '\n'.join(lines)


def _call(run, future):
    """Wait for a service future (the probe's executor completes it)."""
    run.wait('a parameter service answer', future.done)
    return future.result()


def test_the_policy_grants_every_live_endpoint_and_nothing_else(tmp_path):
    with mh.Pipeline(tmp_path, 'security_policy', {'recorder': {
            'bag_path': str(tmp_path / 'bag')}}, nodes=NODES) as run:
        run.wait_ready()
        granted = policy_grants()
        assert set(granted) == {'/planner', '/planner_state_reader', '/planner_clock_reader',
                                '/controller', '/plant', '/recorder'}
        seen = {}

        def same():
            seen['live'] = live_endpoints(run.probe.node)
            return seen['live'] == granted
        try:
            run.wait('the graph to show exactly the granted endpoints', same, timeout=30.0)
        except AssertionError:
            pytest.fail(_difference(granted, seen['live']))


def test_safety_limits_cannot_be_loosened_over_set_parameters(tmp_path):
    with mh.Pipeline(tmp_path, 'security_parameters', {'planner': {'margin': 0.3}}) as run:
        run.wait_ready()
        refused = {'planner': [('max_operating_depth_m', 11000.0), ('margin', 0.1),
                               ('max_state_age_s', 60.0)],
                   'controller': [('u_max', 5e-5), ('depth_timeout_s', 10.0),
                                  ('depth_timeout_wall_s', 10.0)],
                   'plant': [('command_timeout_s', 100.0)]}
        for node_name, changes in refused.items():
            client = AsyncParameterClient(run.probe.node, node_name)
            assert client.wait_for_services(timeout_sec=mh.WAIT_S)
            before = _call(run, client.get_parameters([name for name, _ in changes])).values
            for name, value in changes:
                result = _call(run, client.set_parameters([Parameter(name, value=value)]))
                outcome = result.results[0]
                assert not outcome.successful, f'{node_name}: {name} = {value} was accepted'
                assert name in outcome.reason and 'may only be' in outcome.reason
            after = _call(run, client.get_parameters([name for name, _ in changes])).values
            assert after == before, f'{node_name}: a refused change changed a value'
        client = AsyncParameterClient(run.probe.node, 'controller')
        result = _call(run, client.set_parameters([Parameter('u_max', value=2e-5)]))
        assert result.results[0].successful, 'tightening u_max was refused'
        values = _call(run, client.get_parameters(['u_max'])).values
        assert values[0].double_value == 2e-5


STRANGER = r"""
import json, sys, threading
import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros.nodes import interfaces as ifc

rclpy.init()
node = rclpy.create_node('stranger')
counts, changed = [0], threading.Condition()

def on_matched(info):
    with changed:
        counts[0] = info.current_count
        changed.notify_all()

plans = node.create_publisher(JointState, ifc.PLAN_TOPIC, ifc.LATCHED_QOS,
                              event_callbacks=PublisherEventCallbacks(matched=on_matched))
node.create_publisher(Float64, ifc.U_REF_TOPIC, ifc.COMMAND_QOS)  # silent second commander
executor = SingleThreadedExecutor()
executor.add_node(node)

def spin():
    try:
        executor.spin()
    except ExternalShutdownException:
        pass

spinner = threading.Thread(target=spin)
spinner.start()
print('up', flush=True)
order = json.loads(sys.stdin.readline())
with changed:
    assert changed.wait_for(lambda: counts[0] >= order['subscribers'], 60.0), 'not matched'
plans.publish(ifc.plan_to_msg(order['fields'], Time(nanoseconds=order['start_ns'])))
print('published', flush=True)
sys.stdin.read()
rclpy.shutdown()
spinner.join()
node.destroy_node()
"""
"""
The stranger: node ``stranger`` in a process of its own, a silent ``u_ref`` publisher and a
``plan`` publisher that publishes the plan it reads on stdin once matched, then waits.
"""


def _stranger_replan(fields, start_ns, now_ns):
    """Return a replan from the plan in force to 300 m, 60 s from ``now_ns``, as a message."""
    trajectory = plan_from_fields(fields, DepthModel()).trajectory
    switch = replan(trajectory, (now_ns - start_ns) * 1e-9 + 60.0, 300.0)
    switch_ns = start_ns + round(switch.switch_after_start_s * 1e9)
    loop = ControlLoop(DepthModel(), round(0.1 * 1e9))
    assert loop.offer_plan(fields, start_ns) == 'in force'
    assert loop.offer_plan(switch.plan.to_fields(), switch_ns) == 'pending', \
        'a controller would not fly the stranger plan even from its planner'
    return switch.plan.to_fields(), switch_ns


def test_a_stranger_cannot_command_the_vehicle_and_is_reported(tmp_path):
    overrides = {'plant': {'real_time_factor': 50.0, 'initial_depth_m': DEPTH_M}}
    with mh.Pipeline(tmp_path, 'security_stranger', overrides) as run:
        env = mh.ros_environment(run.domain_id)
        env.update(dds_environment())
        stranger = subprocess.Popen([sys.executable, '-c', STRANGER], env=env, text=True,
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        try:
            assert stranger.stdout.readline().strip() == 'up'
            run.wait_ready()
            fields, start_ns = run.fly(DEPTH_M)
            finish_ns = start_ns + round(fields['t_f'] * 1e9)
            run.wait_sim('the maneuver under way', start_ns + 30_000_000_000)
            their_fields, their_start_ns = _stranger_replan(fields, start_ns,
                                                            run.probe.sim_now_ns())
            subscribers = len(run.probe.node.get_subscriptions_info_by_topic('/plan'))
            stranger.stdin.write(json.dumps({'fields': their_fields, 'start_ns': their_start_ns,
                                             'subscribers': subscribers}) + '\n')
            stranger.stdin.flush()
            assert stranger.stdout.readline().strip() == 'published'
            run.wait('the controller to refuse the stranger plan', lambda: run.probe.status(
                'controller', lambda v: v['untrusted_plans'] == '1'
                and v['last_refusal'].startswith('plan from /stranger refused')) is not None)
            refusal = run.probe.status('controller', lambda v: v['untrusted_plans'] == '1')
            assert refusal[3] == ERROR and '/stranger' in refusal[4]
            run.wait('both nodes to report the second commanders', lambda: all(
                run.probe.status(name, lambda v: '/u_ref: ' in v['second_commanders']
                                 and '/stranger' in v['second_commanders']
                                 and 'plan' in v['second_commanders']) is not None
                for name in ('controller', 'plant')) and run.probe.status(
                'plant', lambda v: v['second_commanders'] == '/u_ref: /controller, /stranger; '
                '/plan: /planner, /stranger') is not None)
            for name in ('controller', 'plant'):
                report = run.probe.status(name, lambda v: '/stranger' in v['second_commanders'])
                assert report[3] == ERROR and 'second commander' in report[4]
            run.wait_sim('the end of the maneuver', finish_ns + 1_000_000_000, timeout=120.0)
        finally:
            stranger.stdin.close()
            assert stranger.wait(mh.WAIT_S) == 0
        reports = [item for item in run.probe.statuses if item[2] == 'controller']
        last = reports[-1][5]
        assert last['plan_start_s'] == repr(start_ns * 1e-9), 'the plan in force changed'
        assert int(last['untrusted_plans']) == 1
        assert not any('pending plan' in item[4] for item in reports), 'a stranger plan pended'
        assert abs(run.probe.states[-1][3]) < 1e-3, 'the vehicle did not surface on its plan'
