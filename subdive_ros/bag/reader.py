"""
Reading a bag back: every message with its topic's type, and the ``ros2 bag info`` content.

Both go through rosbags' ``Reader`` (metadata first, every split file in order). A bag
that a crash left without a summary is refused with the advice to reindex it.
"""

from pathlib import Path

from rosbags.rosbag2 import Reader, ReaderError
import yaml

from .errors import BagError
from .metadata import METADATA_NAME


class TopicMessages(list):
    """A topic's messages as ``(bag timestamp ns, raw CDR bytes, message or None)``."""

    def __init__(self, msgtype):
        super().__init__()
        self.msgtype = msgtype
        """The topic's type name (``std_msgs/msg/Float64``)."""


def _open(bag_path):
    if not Path(bag_path).is_dir():
        raise BagError(f'{bag_path}: not a bag directory')
    try:
        reader = Reader(bag_path)
        reader.open()
    except (ReaderError, FileNotFoundError) as error:
        raise BagError(f'{bag_path}: cannot read the bag ({error}); if a recording was cut '
                       f'off, run: subdive bag reindex {bag_path}') from None
    return reader


def read_bag(bag_path, decode=None, namespace=''):
    """
    Return ``{topic: TopicMessages}`` read with rosbags (Jazzy types).

    ``decode``: the topics whose messages are deserialized (default all; the others get
    ``None``, which halves the read of a mission's bag). ``namespace`` (``/sub1``): only
    that vehicle's topics of a fleet's bag, named without it (``/sub1/state`` as ``/state``).
    """
    from rosbags.typesys import get_typestore, Stores
    typestore = get_typestore(Stores.ROS2_JAZZY)
    topics = {}
    reader = _open(bag_path)
    try:
        connections = [connection for connection in reader.connections
                       if not namespace or connection.topic.startswith(namespace + '/')]
        for connection in connections:
            topics.setdefault(connection.topic[len(namespace):],
                              TopicMessages(connection.msgtype))
        for connection, timestamp, raw in reader.messages(connections=connections):
            topic = connection.topic[len(namespace):]
            message = (typestore.deserialize_cdr(raw, connection.msgtype)
                       if decode is None or topic in decode else None)
            topics[topic].append((timestamp, bytes(raw), message))
    finally:
        reader.close()
    return {topic: messages for topic, messages in topics.items() if messages}


def bag_info(bag_path):
    """
    Return what ``ros2 bag info`` shows, as a dict.

    Files, message count, start and end [ns since the epoch of the bag's clock] and
    duration [s], and per topic its type, count and offered QoS profiles.
    """
    reader = _open(bag_path)
    try:
        count = reader.message_count
        topics = {}
        for connection in reader.connections:
            entry = topics.setdefault(connection.topic, {
                'topic': connection.topic, 'type': connection.msgtype, 'count': 0,
                'serialization_format': connection.ext.serialization_format,
                'offered_qos_profiles': [_qos(q) for q in
                                         connection.ext.offered_qos_profiles]})
            entry['count'] += connection.msgcount
        with open(Path(bag_path) / METADATA_NAME, encoding='utf-8') as stream:
            metadata = yaml.safe_load(stream)['rosbag2_bagfile_information']
        return {'bag': str(bag_path), 'storage': metadata['storage_identifier'],
                'files': list(metadata['relative_file_paths']), 'message_count': count,
                'start_ns': reader.start_time if count else None,
                'end_ns': reader.end_time if count else None,
                'duration_s': reader.duration * 1e-9 if count else 0.0,
                'topics': list(topics.values())}
    finally:
        reader.close()


def _qos(qos):
    """Return a rosbags ``Qos`` as the short dict ``ros2 bag info`` prints."""
    return {'history': qos.history.name.lower(), 'depth': qos.depth,
            'reliability': qos.reliability.name.lower(),
            'durability': qos.durability.name.lower()}


def format_info(info):
    """Return ``bag_info``'s dict as ``ros2 bag info`` lines."""
    def stamp(ns):
        return 'none' if ns is None else f'{ns * 1e-9:.9f} s'

    lines = [f'Files:             {", ".join(info["files"])}',
             f'Storage id:        {info["storage"]}',
             f'Duration:          {info["duration_s"]:.9f} s',
             f'Start:             {stamp(info["start_ns"])}',
             f'End:               {stamp(info["end_ns"])}',
             f'Messages:          {info["message_count"]}',
             f'Topic information: {len(info["topics"])} topics']
    for topic in info['topics']:
        qos = '; '.join(f'{q["reliability"]}, {q["durability"]}' + (
            '' if q['history'] == 'unknown' else f', {q["history"]} {q["depth"]}')
            for q in topic['offered_qos_profiles']) or 'none recorded'
        lines.append(f'  Topic: {topic["topic"]} | Type: {topic["type"]} | Count: '
                     f'{topic["count"]} | Serialization Format: '
                     f'{topic["serialization_format"]} | QoS: {qos}')
    return lines
