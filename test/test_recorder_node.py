"""In-process tests of the recorder: counts, types, the latched plan and the bag's metadata."""

import os
import signal
import subprocess
import sys
import threading

from diagnostic_msgs.msg import DiagnosticArray
from mission_helpers import domain_id_for, ros_environment
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
from rclpy.time import Time
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from subdive_ros.bag import read_bag
from subdive_ros.nodes.interfaces import LATCHED_QOS, plan_to_msg, state_to_msg, STREAM_QOS
from subdive_ros.nodes.recorder_node import RecorderNode, STATUS_NAME
from trajectory_msgs.msg import JointTrajectory
import yaml

pytestmark = pytest.mark.ros
TIMEOUT_S = 30.0
N_MESSAGES = 200


class StatusWatcher:
    """Follow the recorder's ``/diagnostics`` status; wake waiters when a condition holds."""

    def __init__(self, node):
        self._condition = threading.Condition()
        self.values = {}
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_status, 10)

    def _on_status(self, msg):
        for status in msg.status:
            if status.name == STATUS_NAME:
                with self._condition:
                    self.values = {kv.key: kv.value for kv in status.values}
                    self._condition.notify_all()

    def wait_for(self, predicate, timeout_s=TIMEOUT_S):
        """Wait until ``predicate(values)`` holds; return whether it did."""
        with self._condition:
            return self._condition.wait_for(lambda: predicate(self.values), timeout_s)


@pytest.fixture
def ros_context(request, monkeypatch):
    """Yield a private, initialized context on a domain of the test's own (loopback only)."""
    domain_id = domain_id_for(request.node.name)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    yield context
    rclpy.shutdown(context=context)


def record(context, bag_path, publish, storage='mcap', before=None):
    """
    Record while ``publish(pubs)`` runs; return the recorder's counts.

    ``before(pubs)`` runs before the recorder exists (to test a latched topic).
    """
    source = Node('source', context=context)
    pubs = {'depth': source.create_publisher(Float64, 'depth', STREAM_QOS),
            'state': source.create_publisher(JointTrajectory, 'state', STREAM_QOS),
            'plan': source.create_publisher(JointState, 'plan', LATCHED_QOS)}
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(source)
    watcher = StatusWatcher(source)
    if before is not None:
        before(pubs)
    recorder = RecorderNode(context=context, parameter_overrides=[
        Parameter('topics', value=['depth', 'state', 'plan']),
        Parameter('bag_path', value=str(bag_path)),
        Parameter('storage', value=storage)])
    executor.add_node(recorder)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        assert watcher.wait_for(lambda v: v.get('ready') == 'true'), watcher.values
        expected = publish(pubs)
        done = watcher.wait_for(lambda v: all(
            v.get(f'/{topic}') == str(n) for topic, n in expected.items()))
        assert done, (expected, recorder.counts)
    finally:
        executor.shutdown()
        thread.join(TIMEOUT_S)
        recorder.destroy_node()
        source.destroy_node()
    return recorder.counts


def publish_streams(pubs):
    """Publish ``N_MESSAGES`` depths and states as fast as possible."""
    for i in range(N_MESSAGES):
        pubs['depth'].publish(Float64(data=float(i)))
        pubs['state'].publish(state_to_msg(Time(nanoseconds=i * 100_000_000),
                                           (float(i), 0.5, 0.25), -0.1))
    return {'depth': N_MESSAGES, 'state': N_MESSAGES, 'plan': 1}


def publish_plan(pubs):
    """Publish the latched plan before the recorder exists."""
    pubs['plan'].publish(plan_to_msg({'t_f_s': 580.0, 'k_per_s': 0.01},
                                     Time(seconds=12)))


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_records_every_message_and_the_latched_plan(ros_context, tmp_path, storage):
    bag_path = tmp_path / 'bag'
    counts = record(ros_context, bag_path, publish_streams, storage, before=publish_plan)
    assert counts == {'/depth': N_MESSAGES, '/state': N_MESSAGES, '/plan': 1}
    topics = read_bag(bag_path)
    assert topics['/depth'].msgtype == 'std_msgs/msg/Float64'
    assert topics['/state'].msgtype == 'trajectory_msgs/msg/JointTrajectory'
    assert topics['/plan'].msgtype == 'sensor_msgs/msg/JointState'
    assert [m.data for _, _, m in topics['/depth']] == [float(i) for i in range(N_MESSAGES)]
    assert [m.points[0].positions[0] for _, _, m in topics['/state']] == list(
        map(float, range(N_MESSAGES)))
    plan = topics['/plan'][0][2]
    assert list(plan.name) == ['t_f_s', 'k_per_s']
    assert list(plan.position) == [580.0, 0.01]
    assert plan.header.stamp.sec == 12


def test_metadata_is_what_jazzy_ros2_bag_reads(ros_context, tmp_path):
    bag_path = tmp_path / 'bag'
    record(ros_context, bag_path, publish_streams, before=publish_plan)
    with open(bag_path / 'metadata.yaml', encoding='utf-8') as stream:
        info = yaml.safe_load(stream)['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['message_count'] == 2 * N_MESSAGES + 1
    assert all(f.endswith('.mcap') and (bag_path / f).is_file()
               for f in info['relative_file_paths'])
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert set(topics) == {'/depth', '/state', '/plan'}
    typestore = get_typestore(Stores.ROS2_JAZZY)
    for name, entry in topics.items():
        meta = entry['topic_metadata']
        assert meta['serialization_format'] == 'cdr'
        assert meta['type_description_hash'] == typestore.hash_rihs01(meta['type'])
        assert meta['type_description_hash'].startswith('RIHS01_')
    plan_qos = topics['/plan']['topic_metadata']['offered_qos_profiles']
    assert plan_qos[0]['durability'] == 'transient_local'
    assert plan_qos[0]['reliability'] == 'reliable'
    assert topics['/depth']['topic_metadata']['offered_qos_profiles'][0]['durability'] == (
        'volatile')


def test_relative_topics_resolve_against_the_namespace(ros_context, tmp_path):
    recorder = RecorderNode(context=ros_context, namespace='/sub1', parameter_overrides=[
        Parameter('topics', value=['depth', '/diagnostics']),
        Parameter('bag_path', value=str(tmp_path / 'bag'))])
    try:
        assert set(recorder.counts) == {'/sub1/depth', '/diagnostics'}
    finally:
        recorder.destroy_node()
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()


def test_rejects_an_unknown_storage(ros_context, tmp_path):
    with pytest.raises(ValueError, match='storage'):
        RecorderNode(context=ros_context, parameter_overrides=[
            Parameter('storage', value='rosbag1'),
            Parameter('bag_path', value=str(tmp_path / 'bag'))])


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_signal_closes_the_bag(tmp_path, request, signum):
    bag_path = tmp_path / 'bag'
    env = ros_environment(domain_id_for(request.node.name))
    process = subprocess.Popen(
        [sys.executable, '-m', 'subdive_ros.nodes.recorder_node', '--ros-args',
         '-p', f'bag_path:={bag_path}'], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        for line in process.stdout:
            if 'recording' in line:
                break
        process.send_signal(signum)
        output, _ = process.communicate(timeout=TIMEOUT_S)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, output
    assert 'Traceback' not in output
    assert (bag_path / 'metadata.yaml').is_file()
    assert os.listdir(bag_path)
    assert set(read_bag(bag_path)) <= {'/diagnostics'}  # its own status, if any


def test_latched_qos_is_kept_for_late_subscribers():
    from subdive_ros.nodes.recorder_node import subscription_qos
    assert subscription_qos([LATCHED_QOS], 1000).durability == (
        DurabilityPolicy.TRANSIENT_LOCAL)
    assert subscription_qos([LATCHED_QOS, STREAM_QOS], 1000).durability == (
        DurabilityPolicy.VOLATILE)
