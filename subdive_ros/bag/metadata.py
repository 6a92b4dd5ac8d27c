"""
A bag's ``metadata.yaml`` (rosbag2 version 9), written whole or not at all.

What ``ros2 bag info`` / ``ros2 bag play`` (Jazzy) and rosbags read first: the files in
order, each file's time span and count, and per topic its type, type hash, serialization
and the QoS its publishers offered. Written to a temporary file and renamed over the old
one, so a crash leaves the previous ``metadata.yaml`` or the new one, never half of one.
"""

import contextlib
from dataclasses import dataclass, field
import os

import yaml

METADATA_NAME = 'metadata.yaml'
VERSION = 9


@dataclass
class TopicInfo:
    """One recorded topic: type, RIHS01 hash, offered QoS (``dump_qos_v9`` dicts), definition."""

    topic: str
    msgtype: str
    rihs01: str
    offered_qos: list
    msgdef: str = ''
    serialization_format: str = 'cdr'


@dataclass
class FileInfo:
    """One MCAP file of a bag: its name, span [ns] and message count per topic."""

    name: str
    start_ns: int = 0
    end_ns: int = 0
    counts: dict = field(default_factory=dict)

    @property
    def message_count(self):
        """Return the number of messages in the file."""
        return sum(self.counts.values())

    def add(self, topic, timestamp_ns):
        """Count one message of ``topic`` at ``timestamp_ns``."""
        if not self.message_count:
            self.start_ns = self.end_ns = timestamp_ns
        self.start_ns = min(self.start_ns, timestamp_ns)
        self.end_ns = max(self.end_ns, timestamp_ns)
        self.counts[topic] = self.counts.get(topic, 0) + 1


def write_metadata(bag_dir, topics, files):
    """Write ``bag_dir/metadata.yaml`` for ``topics`` (``TopicInfo``) and ``files``."""
    counted = [f for f in files if f.message_count]
    start = min((f.start_ns for f in counted), default=0)
    end = max((f.end_ns for f in counted), default=0)
    info = {
        'version': VERSION,
        'storage_identifier': 'mcap',
        'relative_file_paths': [f.name for f in files],
        'duration': {'nanoseconds': end - start},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f.message_count for f in files),
        'topics_with_message_count': [{
            'topic_metadata': {'name': t.topic, 'type': t.msgtype,
                               'serialization_format': t.serialization_format,
                               'offered_qos_profiles': t.offered_qos,
                               'type_description_hash': t.rihs01},
            'message_count': sum(f.counts.get(t.topic, 0) for f in files)} for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': f.name,
                   'starting_time': {'nanoseconds_since_epoch': f.start_ns},
                   'duration': {'nanoseconds': f.end_ns - f.start_ns},
                   'message_count': f.message_count} for f in files],
        'custom_data': None,
        'ros_distro': 'jazzy',
    }
    path = os.path.join(bag_dir, METADATA_NAME)
    temporary = path + '.tmp'
    try:
        with open(temporary, 'w', encoding='utf-8') as stream:
            yaml.safe_dump({'rosbag2_bagfile_information': info}, stream, sort_keys=False)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
