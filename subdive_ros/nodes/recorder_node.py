"""
Record chosen topics to a rosbag2 bag (MCAP, or sqlite3 with the ``rosbags`` library).

Writing is the ``bag`` layer's (``RecordingThread`` around ``BagWriter``): an MCAP chunk
is written and fsynced at least every ``flush_period_s`` and every ``chunk_size_bytes``,
so a SIGKILL loses at most the last period (``subdive bag reindex`` restores the rest).

The node subscribes with ``raw=True`` and stores the serialized CDR bytes unchanged, so
``ros2 bag info`` / ``ros2 bag play`` on a full Jazzy install read the bag: each
connection carries the type name, the message definition and the RIHS01 type hash of
the rosbags Jazzy typestore, and the QoS the publishers offered (``ros2 bag play``
republishes with it, so a latched plan stays latched). Its health on ``/diagnostics`` is
itself recorded, so the bag says it too; its ``/recorder_progress`` lets a simulated
plant wait for it rather than lose samples (``control/recording_window.py``).
"""

from datetime import datetime
import importlib
from pathlib import Path
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidTopicNameException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import WriterError
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState

from .interfaces import (DEPTH_TOPIC, DIAGNOSTICS_QOS, DIAGNOSTICS_TOPIC, PLAN_IN_FORCE_TOPIC,
                         PLAN_TOPIC, PROGRESS_EVERY, PROGRESS_QOS, RECORDER_PROGRESS_TOPIC,
                         REFERENCE_TOPIC, STATE_TOPIC, U_REF_TOPIC)
from .parameters import declare
from ..bag import DEFAULT_CHUNK_SIZE_BYTES, open_bag, RecordingThread, STORAGES
from ..control.stream_gaps import StreamGaps
from ..runtime.inbox import Inbox
from ..runtime.node_runtime import LeanNode, run_node

DEFAULT_TOPICS = [DEPTH_TOPIC, STATE_TOPIC, U_REF_TOPIC, REFERENCE_TOPIC, PLAN_TOPIC,
                  PLAN_IN_FORCE_TOPIC, DIAGNOSTICS_TOPIC]
STATUS_NAME = 'recorder'


def message_class(type_name):
    """Import the Python class of ``pkg/msg/Name`` (what ``rosidl_runtime_py`` would do)."""
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def bag_qos(profile):
    """Convert an rclpy ``QoSProfile`` (as a publisher offers it) to a rosbags ``Qos``."""
    def duration(value):
        sec, nsec = divmod(int(value.nanoseconds), 1_000_000_000)
        return QosTime(sec, nsec)

    return Qos(QosHistory(int(profile.history)), int(profile.depth),
               QosReliability(int(profile.reliability)),
               QosDurability(int(profile.durability)), duration(profile.deadline),
               duration(profile.lifespan), QosLiveliness(int(profile.liveliness)),
               duration(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def subscription_qos(offered, queue_depth):
    """
    Return the QoS that matches every offered profile: keep-all if reliable.

    Reliable if every publisher is, transient local if every publisher is (so a ``plan``
    published before the recorder subscribed is still recorded).

    A reliable keep-all reader never overwrites a sample it has not taken: when the
    recorder falls behind, its DDS queue (5000 samples, Fast DDS's default limit) fills,
    then it stops acknowledging and the publishers' own history holds the rest. A
    keep-last reader of ``queue_depth`` (best-effort publishers) drops the oldest instead.
    """
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        depth=queue_depth,
        history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(LeanNode):
    """
    Subscribe to the chosen topics as they appear and write every message to a bag.

    Topic names are resolved against the node namespace (``depth`` under ``/sub1`` is
    ``/sub1/depth``). A topic is subscribed once a publisher of it appears in the graph,
    polled on a steady-clock timer so that discovery does not wait for ``/clock``; its type
    comes from that publisher, its QoS from all of them (``subscription_qos``), as
    ``ros2 bag record`` does. A message is stamped with the node clock at reception:
    simulated time under ``use_sim_time`` (as ``ros2 bag record --use-sim-time``), wall
    time otherwise.

    A write error (disk full, the bag's directory removed) stops the writing: the status
    turns ERROR with the reason at once, the progress stops, and the node stays up,
    reporting it, until it is stopped; no other node waits on it. A stream silent for
    ``gap_timeout_s`` wall seconds (a cut link) is reported, and once it resumes, ``gaps``
    says where the gap is in the bag. SIGINT / SIGTERM close the bag (``metadata.yaml``
    written), so it is always readable.
    """

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        topics = declare(self, 'topics', DEFAULT_TOPICS, 'topics to record; relative names '
                         'resolve against the namespace', read_only=True)
        bag_path = declare(self, 'bag_path', '', 'bag directory to create (must not exist); '
                           "'' = subdive_<YYYYmmdd_HHMMSS> in the working directory",
                           read_only=True)
        storage = declare(self, 'storage', 'mcap', "storage plugin: 'mcap' or 'sqlite3'",
                          read_only=True)
        self._queue_depth = declare(self, 'queue_depth', 1000,
                                    'subscription queue per best-effort topic (reliable '
                                    'ones are keep-all) [messages]', 1, 100000,
                                    read_only=True)
        period_s = declare(self, 'discovery_period_s', 0.1,
                           'graph polling period until every topic is found [s, wall]',
                           0.01, 10.0, read_only=True)
        status_period_s = declare(self, 'status_period_s', 1.0,
                                  'period of the /diagnostics status [s, wall]', 0.05, 60.0,
                                  read_only=True)
        flush_period_s = declare(self, 'flush_period_s', 1.0,
                                 'MCAP: write and fsync a chunk at least this often: a crash '
                                 'loses at most this much [s, wall]', 0.01, 3600.0,
                                 read_only=True)
        chunk_size_bytes = declare(self, 'chunk_size_bytes', DEFAULT_CHUNK_SIZE_BYTES,
                                   'MCAP: write and fsync a chunk once its messages reach '
                                   'this size [bytes]', 1, 2**31, read_only=True)
        max_bag_size_bytes = declare(self, 'max_bag_size_bytes', 0,
                                     'MCAP: start a new file before one would exceed this '
                                     'size [bytes]; 0 = never', 0, 2**62, read_only=True)
        max_bag_duration_s = declare(self, 'max_bag_duration_s', 0.0,
                                     'MCAP: start a new file when one spans this long [s, '
                                     'bag timestamps]; 0 = never', 0.0, 1e9, read_only=True)
        self._gaps = StreamGaps(declare(
            self, 'gap_timeout_s', 2.0, 'wall s without a message before a stream is '
            'reported silent (a gap, e.g. a cut link)', 0.01, 3600.0, read_only=True))
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {', '.join(STORAGES)}, not {storage!r}")
        if not topics or any(not t for t in topics):
            raise ValueError('topics must be a non-empty list of topic names')
        self.bag_path = Path(bag_path or datetime.now().strftime('subdive_%Y%m%d_%H%M%S'))
        names = [self.resolve_topic_name(t) for t in topics]
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._waiting = list(dict.fromkeys(names))
        self._unsupported = set()
        self.counts = dict.fromkeys(self._waiting, 0)
        self._recorded = {}
        options = {} if storage == 'sqlite3' else {
            'chunk_size_bytes': chunk_size_bytes, 'max_bag_size_bytes': max_bag_size_bytes,
            'max_bag_duration_s': max_bag_duration_s}
        self._error_guard = self.create_guard_condition(self._on_write_error)
        self._intake, self._closing = Inbox(self), threading.Event()
        self._gaps_lock = threading.Lock()  # the intake adds, the status reads
        self._intake_thread = threading.Thread(target=self._take_in, name='recorder_intake',
                                               daemon=True)
        self._recording = RecordingThread(lambda: open_bag(self.bag_path, storage, **options),
                                          flush_period_s, lambda _: self._error_guard.trigger())
        self._writer = self._recording
        try:
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            self._discovery_timer = self.create_timer(period_s, self._discover, clock=steady)
            self._diagnostics = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                                      DIAGNOSTICS_QOS)
            self._progress = self.create_publisher(JointState, RECORDER_PROGRESS_TOPIC,
                                                   PROGRESS_QOS)
            self.create_timer(status_period_s, self._publish_status, clock=steady)
            self._intake_thread.start()
            self._discover()
            self.get_logger().info(f'recording {", ".join(self.counts)} to '
                                   f'{self.bag_path} ({storage})')
        except BaseException:  # Ctrl-C while starting included: leave a readable bag
            self.close()
            raise

    def _discover(self):
        """Subscribe to every pending topic that now has a publisher."""
        for topic in list(self._waiting):
            offered = self.get_publishers_info_by_topic(topic)
            if not offered:
                continue
            type_name = offered[0].topic_type
            if type_name not in self._typestore.types:
                if topic not in self._unsupported:
                    self._unsupported.add(topic)
                    self.get_logger().error(f'{topic}: type {type_name} unknown to the '
                                            'rosbags Jazzy typestore, not recorded')
                continue
            offered = [info for info in offered if info.topic_type == type_name]
            connection = self._writer.add_connection(
                topic, type_name, [bag_qos(info.qos_profile) for info in offered])
            cls = message_class(type_name)
            stamped = 'header' in cls.get_fields_and_field_types()
            self._recorded[topic] = self._intake.subscribe(
                cls, topic, subscription_qos([info.qos_profile for info in offered],
                                             self._queue_depth),
                self._writer_callback(topic, connection, cls if stamped else None), raw=True)
            self._waiting.remove(topic)
            self.get_logger().info(f'{topic}: subscribed ({type_name})')
            self._publish_status()
        if not self._waiting:
            self._discovery_timer.cancel()

    def _writer_callback(self, topic, connection, stamped_class):
        """Return the callback that writes ``topic``'s samples (and reports the stamped)."""
        def record(data):
            if self._writer is not None:
                stamp_ns = self.get_clock().now().nanoseconds
                self._writer.write(connection, stamp_ns, data)
                self.counts[topic] += 1
                with self._gaps_lock:
                    self._gaps.on_message(topic, stamp_ns, time.monotonic())
                if (stamped_class is not None and self.counts[topic] % PROGRESS_EVERY == 0
                        and self._recording.error is None):
                    self._report_progress(topic, deserialize_message(data, stamped_class))
        return record

    def _take_in(self):
        """
        Hand every recorded message to the writer as it comes (the intake thread).

        The recorded topics are taken here (``inbox.py``), not by the executor, which
        would walk every entity of the node for each message that comes alone; the
        executor keeps the clock, the timers and the services.
        """
        try:
            while not self._closing.is_set() and self._intake.wait():
                pass
        except Exception:  # the context shut down (a signal) under the wait
            if self.context.ok() and not self._closing.is_set():
                raise

    def _report_progress(self, topic, msg):
        """Publish that every sample of ``topic`` up to ``msg``'s stamp is received."""
        progress = JointState(name=[topic])
        progress.header.stamp = msg.header.stamp
        self._progress.publish(progress)

    @property
    def ready(self):
        """Tell whether every topic is subscribed and matched to at least one publisher."""
        return not self._waiting and all(
            s.get_publisher_count() > 0 for s in self._recorded.values())

    def _on_write_error(self):
        """Report a write error at once (woken by the writer thread's guard condition)."""
        self.get_logger().error(f'{self.bag_path}: {self._recording.error}; recording '
                                'stopped (run subdive bag reindex on a copy)')
        self._publish_status()

    def _publish_status(self):
        status = DiagnosticStatus(name=STATUS_NAME, hardware_id=self.get_fully_qualified_name())
        error = self._recording.error
        if error is not None:
            status.level = DiagnosticStatus.ERROR
            status.message = f'write failed, recording stopped: {error}'
        else:
            status.level = DiagnosticStatus.OK if self.ready else DiagnosticStatus.WARN
            status.message = (f'recording {len(self._recorded)}/{len(self.counts)} topics'
                              + (f', waiting for {", ".join(self._waiting)}'
                                 if self._waiting else ''))
        status.values = [KeyValue(key='bag', value=str(self.bag_path)),
                         KeyValue(key='ready', value=str(self.ready).lower()),
                         KeyValue(key='flushed', value=str(self._recording.flushed_count)),
                         KeyValue(key='files', value=str(self._recording.file_count)),
                         KeyValue(key='error', value='' if error is None else str(error)),
                         KeyValue(key='error_since', value=repr(
                             self._recording.error_wall_time or 0.0))]
        status.values += [KeyValue(key=topic, value=str(count))
                          for topic, count in self.counts.items()]
        self._report_gaps(status)
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(msg)

    def _report_gaps(self, status):
        """Add the silent streams and the closed gaps to ``status`` (WARN while silent)."""
        with self._gaps_lock:
            gaps = self._gaps.report(time.monotonic())
        status.values += [KeyValue(key=key, value=value) for key, value in gaps.items()]
        if gaps['silent_topics']:
            status.level = max(status.level, DiagnosticStatus.WARN)
            status.message += f'; silent: {gaps["silent_topics"]}'

    def close(self):
        """Stop the intake, then close the bag (writes ``metadata.yaml``); idempotent."""
        self._closing.set()
        self._intake.wake()
        if self._intake_thread.is_alive():
            self._intake_thread.join(timeout=5.0)
        self._intake.destroy()
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()
            text = f'closed {self.bag_path}: ' + ', '.join(
                f'{t} {c}' for t, c in self.counts.items())
            if writer.error is not None:
                text += (f'; writing failed ({writer.error}), {writer.flushed_count} messages '
                         'on disk: run subdive bag reindex on a copy')
            if self.context.ok():
                self.get_logger().info(text)
            else:  # after a signal: rosout is gone, the console is not
                print(f'[recorder] {text}', file=sys.stderr)

    def destroy_node(self):
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()


def main(args=None):
    """Run the recorder until Ctrl-C or SIGTERM, then close the bag; return the exit status."""
    return run_node(RecorderNode, args, startup_errors=(InvalidTopicNameException, WriterError))


if __name__ == '__main__':
    sys.exit(main())
