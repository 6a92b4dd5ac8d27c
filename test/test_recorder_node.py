"""In-process tests of the recorder: counts, types, the latched plan and the bag's metadata."""

import os
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from mission_helpers import domain_id_for, ros_environment
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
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
TIMEOUT_S = 60.0
"""Generous bound on each event awaited (a busy machine); never slept."""
N_MESSAGES = 200


class StatusWatcher:
    """Follow the recorder's ``/diagnostics`` status; wake waiters when a condition holds."""

    def __init__(self, node):
        self._condition = threading.Condition()
        self.values = {}
        self.level = None
        self.message = ''
        self.history = []
        """``(arrival time [s, monotonic], values)`` of every status, in arrival order."""
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_status, 10)

    def _on_status(self, msg):
        for status in msg.status:
            if status.name == STATUS_NAME:
                with self._condition:
                    self.values = {kv.key: kv.value for kv in status.values}
                    self.level, self.message = status.level, status.message
                    self.history.append((time.monotonic(), self.values))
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


def test_the_recorded_topics_are_subscriptions_of_the_recorder_node(ros_context, tmp_path):
    # Taken by the recorder's intake thread, not its executor: the graph still shows them
    # as the recorder's own, as `ros2 node info /recorder` would.
    graph = Node('graph', context=ros_context)
    subscribers = {}

    def publish_and_look(pubs):
        expected = publish_streams(pubs)
        for topic in expected:
            subscribers[topic] = {(info.node_name, info.node_namespace) for info in
                                  graph.get_subscriptions_info_by_topic(f'/{topic}')}
        return expected

    try:
        counts = record(ros_context, tmp_path / 'bag', publish_and_look, before=publish_plan)
    finally:
        graph.destroy_node()
    assert counts == {'/depth': N_MESSAGES, '/state': N_MESSAGES, '/plan': 1}
    assert all(('recorder', '/') in nodes for nodes in subscribers.values()), subscribers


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


def test_reliable_topics_are_recorded_keep_all():
    from subdive_ros.nodes.recorder_node import subscription_qos
    assert subscription_qos([STREAM_QOS], 1000).history == HistoryPolicy.KEEP_ALL
    best_effort = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
    qos = subscription_qos([STREAM_QOS, best_effort], 123)
    assert (qos.history, qos.depth) == (HistoryPolicy.KEEP_LAST, 123)


FLOAT64_RECORD_BYTES = 43
"""A ``Float64`` message's MCAP record: 12 bytes of CDR and 31 of record header."""
PER_CHUNK = 10
KEEP_ALL_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
"""The rig's ``seq``: a keep-last writer would drop what a lagging recorder has not yet
acknowledged; these tests count what a crash loses, nothing else."""


class RecorderRig:
    """
    The recorder as its own process (``python -m subdive_ros.nodes.recorder_node``).

    ``prefix`` goes before the command (``setpriv`` to run it without root's override).

    Beside it, the test's own node in a private context: a publisher of ``seq``
    (``Float64`` counting up), an independent subscriber that keeps ``(value, arrival
    time)`` of every message, and a ``StatusWatcher`` of ``/diagnostics``.
    """

    def __init__(self, request, tmp_path, bag_path, prefix=(), **params):
        from ros_helpers import MatchedPublisher
        domain_id = domain_id_for(request.node.name)
        params = {'topics': '[seq]', 'status_period_s': 0.05, **params}
        command = [*prefix, sys.executable, '-m', 'subdive_ros.nodes.recorder_node',
                   '--ros-args', '-p', f'bag_path:={bag_path}']
        for name, value in params.items():
            command += ['-p', f'{name}:={value}']
        self.log_path = tmp_path / 'recorder.log'
        with open(self.log_path, 'w', encoding='utf-8') as log:
            self.process = subprocess.Popen(command, env=ros_environment(domain_id),
                                            stdout=log, stderr=subprocess.STDOUT)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node('source', context=self.context)
        self.publisher = MatchedPublisher(self.node, Float64, 'seq', KEEP_ALL_QOS)
        self.received = []
        self._received_condition = threading.Condition()
        self.node.create_subscription(Float64, 'seq', self._on_message, KEEP_ALL_QOS)
        self.watcher = StatusWatcher(self.node)
        self.sent = 0
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._executor.spin, daemon=True)
        self._thread.start()

    def _on_message(self, msg):
        with self._received_condition:
            self.received.append((msg.data, time.monotonic()))
            self._received_condition.notify_all()

    def wait_ready(self):
        """Wait until the recorder and the witness are both matched to the publisher."""
        assert self.watcher.wait_for(lambda v: v.get('ready') == 'true'), self.output()
        assert self.publisher.wait_matched(2, TIMEOUT_S)

    def publish(self, count):
        """Publish the next ``count`` values; wait until the witness has them all."""
        for _ in range(count):
            self.publisher.publish(Float64(data=float(self.sent)))
            self.sent += 1
        with self._received_condition:
            assert self._received_condition.wait_for(
                lambda: len(self.received) >= self.sent, TIMEOUT_S)

    def wait_status(self, **values):
        """Wait until the recorder's status has the given key/values (``seq`` for /seq)."""
        expected = {('/' + k if k == 'seq' else k): str(v) for k, v in values.items()}
        assert self.watcher.wait_for(lambda v: all(
            v.get(k) == e for k, e in expected.items())), (expected, self.watcher.values)

    def output(self):
        """Return what the recorder printed."""
        return self.log_path.read_text(encoding='utf-8', errors='replace')

    def close(self):
        """Kill the recorder if still running, tear the test's node down."""
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()
        self._executor.shutdown()
        self._thread.join(TIMEOUT_S)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def rig_factory(request, tmp_path):
    """Yield ``make(bag_path, **params)`` for ``RecorderRig``s, closed in every outcome."""
    rigs = []

    def make(bag_path, prefix=(), **params):
        rigs.append(RecorderRig(request, tmp_path, bag_path, prefix, **params))
        return rigs[-1]

    yield make
    for rig in rigs:
        rig.close()


def recovered_values(bag_path):
    """Reindex ``bag_path``; return its ``seq`` values as rosbags and the mcap reader see them."""
    from bag_helpers import bag_values, mcap_values
    from subdive_ros.bag import reindex
    reindex(bag_path)
    values = bag_values(read_bag(bag_path), '/seq')
    assert [v for f in sorted(bag_path.glob('*.mcap')) for v in mcap_values(f)] == values
    return values


@pytest.mark.parametrize('moment, published, flushed', [
    ('before the first chunk', PER_CHUNK // 2, 0),
    ('mid-chunk', 2 * PER_CHUNK + PER_CHUNK // 2, 2 * PER_CHUNK),
    ('between chunks', 3 * PER_CHUNK, 3 * PER_CHUNK)])
def test_sigkill_loses_exactly_what_was_not_flushed(rig_factory, tmp_path, moment, published,
                                                    flushed):
    bag_path = tmp_path / 'bag'
    rig = rig_factory(bag_path, flush_period_s=3600.0,
                      chunk_size_bytes=PER_CHUNK * FLOAT64_RECORD_BYTES)
    rig.wait_ready()
    rig.publish(published)
    rig.wait_status(seq=published, flushed=flushed)
    rig.process.send_signal(signal.SIGKILL)
    rig.process.wait()
    assert not (bag_path / 'metadata.yaml').exists()
    assert recovered_values(bag_path) == [v for v, _ in rig.received[:flushed]], moment


def test_sigkill_while_streaming_loses_nothing_it_had_flushed(rig_factory, tmp_path):
    # How old the newest lost message may be (the flush period, in wall seconds) is a
    # figure of bench/bench_recording.py; here: the period's flushes reach the disk.
    bag_path = tmp_path / 'bag'
    rig = rig_factory(bag_path, flush_period_s=0.2)  # chunks of 1 MiB: never full here
    rig.wait_ready()
    deadline = time.monotonic() + TIMEOUT_S
    while len({int(v['flushed']) for _, v in list(rig.watcher.history)} - {0}) < 2:
        assert time.monotonic() < deadline, ('no two flushes while streaming',
                                             rig.watcher.values, rig.output())
        rig.publish(20)  # as fast as the witness takes them
    rig.publish(20)  # and more, which the kill may catch unflushed
    flushed = int(rig.watcher.values['flushed'])
    rig.process.send_signal(signal.SIGKILL)
    rig.process.wait()
    values = recovered_values(bag_path)
    assert values == [v for v, _ in rig.received[:len(values)]]  # in order, nothing made up
    assert len(values) >= flushed > 0, (len(values), flushed, len(rig.received))


def test_split_by_size_reads_back_whole(rig_factory, tmp_path):
    bag_path = tmp_path / 'bag'
    rig = rig_factory(bag_path, max_bag_size_bytes=1500)
    rig.wait_ready()
    rig.publish(300)
    rig.wait_status(seq=300)
    rig.process.send_signal(signal.SIGINT)
    assert rig.process.wait(TIMEOUT_S) == 0, rig.output()
    with open(bag_path / 'metadata.yaml', encoding='utf-8') as stream:
        files = yaml.safe_load(stream)['rosbag2_bagfile_information']['relative_file_paths']
    assert len(files) > 3 and all((bag_path / f).stat().st_size < 3000 for f in files)
    assert [m.data for _, _, m in read_bag(bag_path)['/seq']] == [float(i) for i in range(300)]


@pytest.fixture
def small_tmpfs(tmp_path):
    """Yield a 64 KiB tmpfs mounted for the test (root only), unmounted in every outcome."""
    if os.geteuid() != 0:
        pytest.skip('mounting a tmpfs needs root')
    mount_point = tmp_path / 'small_disk'
    mount_point.mkdir()
    subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=64k', 'tmpfs', str(mount_point)],
                   check=True)
    try:
        yield mount_point
    finally:
        if subprocess.run(['umount', str(mount_point)]).returncode != 0:
            subprocess.run(['umount', '-l', str(mount_point)], check=True)


def assert_error_reported_and_survived(rig, reason, fault_at):
    """
    ERROR with ``reason``, stamped after ``fault_at``; the recorder stays up; clean stop.

    ``fault_at`` is when the test caused the fault [s, wall]; publishing goes on until the
    error is reported, and the publisher and the witness are not held up by it.
    """
    def errored(values):
        return reason in values.get('error', '')
    while not rig.watcher.wait_for(errored, 0.0):
        rig.publish(20)
        assert rig.sent < 100_000 and rig.process.poll() is None, rig.output()
    seen = time.time()
    values = dict(rig.watcher.values)
    assert rig.watcher.level == DiagnosticStatus.ERROR, rig.watcher.message
    assert reason in rig.watcher.message
    assert fault_at <= float(values['error_since']) <= seen  # how soon: bench_recording.py
    before = len(rig.received)
    rig.publish(200)  # the publisher is not held up, the witness still gets everything
    assert len(rig.received) == before + 200
    assert rig.process.poll() is None
    rig.process.send_signal(signal.SIGINT)
    assert rig.process.wait(TIMEOUT_S) == 0, rig.output()
    assert 'Traceback' not in rig.output()
    return int(values['flushed'])


def test_disk_full_is_an_error_on_diagnostics_and_what_was_written_survives(
        rig_factory, tmp_path, small_tmpfs):
    import shutil
    bag_path = small_tmpfs / 'bag'
    rig = rig_factory(bag_path, flush_period_s=0.1, status_period_s=60.0,
                      chunk_size_bytes=PER_CHUNK * FLOAT64_RECORD_BYTES)
    assert rig.watcher.wait_for(lambda v: 'flushed' in v), rig.output()
    rig.wait_ready()
    flushed = assert_error_reported_and_survived(rig, 'No space left on device', time.time())
    copy = tmp_path / 'copy'
    shutil.copytree(bag_path, copy)  # off the full disk
    values = recovered_values(copy)
    assert len(values) >= flushed > 0
    assert values == [v for v, _ in rig.received[:len(values)]]


def test_a_removed_directory_is_an_error_on_diagnostics(rig_factory, tmp_path):
    import shutil
    bag_path = tmp_path / 'bag'
    rig = rig_factory(bag_path, flush_period_s=0.2)
    rig.wait_ready()
    rig.publish(50)
    rig.wait_status(seq=50, flushed=50)
    removed_at = time.time()
    shutil.rmtree(bag_path)
    assert_error_reported_and_survived(rig, 'removed', removed_at)


WITHOUT_PERMISSION_OVERRIDE = ('setpriv', '--bounding-set=-dac_override,-dac_read_search', '--')
"""Run as root without the capabilities that ignore file permissions (as a user would)."""


def test_a_lost_write_permission_is_an_error_on_diagnostics(rig_factory, tmp_path):
    import shutil
    if os.geteuid() != 0 or shutil.which('setpriv') is None:
        pytest.skip('taking the permission away needs root and setpriv')
    bag_path = tmp_path / 'bag'
    rig = rig_factory(bag_path, WITHOUT_PERMISSION_OVERRIDE, flush_period_s=0.1,
                      max_bag_size_bytes=1500)
    rig.wait_ready()
    rig.publish(50)
    rig.wait_status(seq=50, flushed=50)
    taken_at = time.time()
    bag_path.chmod(0o500)  # the next split file cannot be created
    try:
        flushed = assert_error_reported_and_survived(rig, 'Permission denied', taken_at)
    finally:
        bag_path.chmod(0o700)
    values = recovered_values(bag_path)
    assert len(values) >= flushed >= 50
    assert values == [v for v, _ in rig.received[:len(values)]]
