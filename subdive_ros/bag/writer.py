"""
A crash-safe rosbag2 MCAP writer: chunks flushed on demand, files split by size or time.

``BagWriter`` writes a bag directory as ``ros2 bag record`` does (``<name>_0.mcap``,
``<name>_1.mcap``, ..., ``metadata.yaml``) with the official ``mcap`` library. Messages
gather in an in-memory chunk; ``flush()`` (the caller's period) and every
``chunk_size_bytes`` of messages write the chunk and its message indexes, flush them to
the kernel and ``fsync``, so a SIGKILL (or a power cut) loses only what came after the
last flush, and ``subdive bag reindex`` restores the rest. ``close()`` writes each file's
summary and ``metadata.yaml``; a split (``max_bag_size_bytes``, ``max_bag_duration_s``)
closes the current file completely and rewrites ``metadata.yaml`` before the next file
opens. The first write error (disk full, a removed directory) is raised and the writer
stops touching the disk: ``abort()`` closes the file as it is.
"""

import contextlib
import errno
import os
from pathlib import Path

from mcap.writer import CompressionType, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import get_typestore, Stores
import yaml

from .metadata import FileInfo, TopicInfo, write_metadata

DEFAULT_CHUNK_SIZE_BYTES = 1024 * 1024
LIBRARY = 'subdive_ros'
MESSAGE_RECORD_OVERHEAD_BYTES = 31
"""Opcode, length, channel id, sequence and two timestamps of an MCAP message record."""
INDEX_ENTRY_BYTES = 16
"""A message's entry in its chunk's message index (time, offset)."""
CHUNK_OVERHEAD_BYTES = 64
"""A chunk record's header, and a channel's message-index header, with room to spare."""


def channel_metadata(topic_info):
    """Return an MCAP channel's metadata as rosbag2 writes it (QoS as a YAML string)."""
    return {'offered_qos_profiles': yaml.safe_dump(topic_info.offered_qos,
                                                   default_flow_style=False).strip(),
            'topic_type_hash': topic_info.rihs01}


class McapFile:
    """One MCAP file of a bag being written; tracks its size, span and counts."""

    def __init__(self, path, topics):
        self.path = Path(path)
        self.info = FileInfo(self.path.name)
        self._stream = open(self.path, 'xb')
        self._writer = Writer(self._stream, chunk_size=2**62, compression=CompressionType.NONE)
        self._writer.start(profile='ros2', library=LIBRARY)
        self._schemas, self._channels = {}, {}
        self.pending_bytes = 0
        self._pending_overhead_bytes = 0
        for topic_info in topics:
            self.add(topic_info)
        self.flush()

    def add(self, topic_info):
        """Register a topic's schema (once per type) and channel."""
        if topic_info.msgtype not in self._schemas:
            self._schemas[topic_info.msgtype] = self._writer.register_schema(
                topic_info.msgtype, 'ros2msg', topic_info.msgdef.encode())
            self._pending_overhead_bytes += len(topic_info.msgdef) + CHUNK_OVERHEAD_BYTES
        metadata = channel_metadata(topic_info)
        self._channels[topic_info.topic] = self._writer.register_channel(
            topic_info.topic, topic_info.serialization_format,
            self._schemas[topic_info.msgtype], metadata)
        self._pending_overhead_bytes += CHUNK_OVERHEAD_BYTES + sum(
            len(key) + len(value) + 8 for key, value in metadata.items())

    def write(self, topic, timestamp_ns, data):
        """Add one message to the chunk in memory."""
        self._writer.add_message(self._channels[topic], timestamp_ns, data, timestamp_ns)
        self.info.add(topic, timestamp_ns)
        self.pending_bytes += len(data) + MESSAGE_RECORD_OVERHEAD_BYTES
        self._pending_overhead_bytes += INDEX_ENTRY_BYTES

    def size_bytes(self, data=b''):
        """Return the file's size once the pending chunk (and ``data``) is written [bytes]."""
        extra = len(data) + MESSAGE_RECORD_OVERHEAD_BYTES + INDEX_ENTRY_BYTES if data else 0
        return (self._stream.tell() + self.pending_bytes + self._pending_overhead_bytes
                + extra + CHUNK_OVERHEAD_BYTES * (1 + len(self._channels)))

    def flush(self):
        """Write the pending chunk, hand it to the disk, and check the file is still there."""
        self._writer.flush()
        os.fsync(self._stream.fileno())
        self.pending_bytes = self._pending_overhead_bytes = 0
        try:
            same = os.stat(self.path).st_ino == os.fstat(self._stream.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if not same:
            raise FileNotFoundError(errno.ENOENT, 'bag file removed while recording',
                                    str(self.path))

    def finish(self):
        """Write the summary and the footer, and close the file."""
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()

    def abort(self):
        """Close the file as it is (after a write error): ``reindex`` recovers it."""
        with contextlib.suppress(OSError):
            self._stream.close()


class BagWriter:
    """
    A rosbag2 MCAP bag directory being recorded (see the module docstring).

    ``max_bag_size_bytes`` / ``max_bag_duration_s`` (0 = off) start a new file before a
    message that would take the current one past the size, or a duration (between bag
    timestamps) past the limit. ``flushed_count`` is how many messages are on disk.
    """

    def __init__(self, path, chunk_size_bytes=DEFAULT_CHUNK_SIZE_BYTES, max_bag_size_bytes=0,
                 max_bag_duration_s=0.0, typestore=None):
        if chunk_size_bytes < 1 or max_bag_size_bytes < 0 or max_bag_duration_s < 0.0:
            raise ValueError('chunk_size_bytes must be > 0, max_bag_size_bytes and '
                             'max_bag_duration_s >= 0')
        self.path = Path(path)
        self._chunk_size_bytes = int(chunk_size_bytes)
        self._max_size_bytes = int(max_bag_size_bytes)
        self._max_duration_ns = round(max_bag_duration_s * 1e9)
        self._typestore = typestore or get_typestore(Stores.ROS2_JAZZY)
        self.topics = {}
        self.files = []
        self.written_count = self.flushed_count = 0
        self.path.mkdir(parents=True)
        self._file = self._open_next()

    def _open_next(self):
        mcap = McapFile(self.path / f'{self.path.name}_{len(self.files)}.mcap',
                        self.topics.values())
        self.files.append(mcap.info)
        return mcap

    def add_connection(self, topic, msgtype, offered_qos_profiles=()):
        """Add a topic of type ``msgtype`` with the QoS (rosbags ``Qos``) its publishers offer."""
        if topic in self.topics:
            raise ValueError(f'topic {topic} added twice')
        msgdef, _ = self._typestore.generate_msgdef(msgtype, ros_version=2)
        info = TopicInfo(topic, msgtype, self._typestore.hash_rihs01(msgtype),
                         dump_qos_v9(list(offered_qos_profiles)), msgdef)
        self.topics[topic] = info
        self._file.add(info)
        return topic

    def write(self, topic, timestamp_ns, data):
        """Write one serialized message of ``topic`` (split, then flush by size, as due)."""
        current = self._file.info
        if current.message_count and (
                (self._max_size_bytes and self._file.size_bytes(data) > self._max_size_bytes)
                or (self._max_duration_ns
                    and timestamp_ns - current.start_ns >= self._max_duration_ns)):
            self._split()
        self._file.write(topic, timestamp_ns, data)
        self.written_count += 1
        if self._file.pending_bytes >= self._chunk_size_bytes:
            self.flush()

    def flush(self):
        """Put every message written so far on disk (one chunk)."""
        self._file.flush()
        self.flushed_count = self.written_count

    def _split(self):
        self._file.finish()
        self.flushed_count = self.written_count
        write_metadata(self.path, self.topics.values(), self.files)
        self._file = self._open_next()

    def close(self):
        """Finish the last file and write ``metadata.yaml``."""
        self._file.finish()
        self.flushed_count = self.written_count
        write_metadata(self.path, self.topics.values(), self.files)

    def abort(self):
        """Stop touching the disk after a write error (the bag then needs ``reindex``)."""
        self._file.abort()
