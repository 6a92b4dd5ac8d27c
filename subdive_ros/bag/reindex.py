"""
``reindex``: make a bag cut off anywhere readable again, as ``ros2 bag reindex`` does.

For each MCAP file without a valid summary (a recorder killed, a full disk), every complete
record is read in order with the ``mcap`` library's ``StreamReader`` (chunk CRCs checked;
reading stops at the first truncated or corrupt record) and copied into a new file with
a full summary. The new file is read back with the official reader; only if it holds
every recovered message is it renamed over the original (atomically: the original stays
until then). Complete files are left as they are. Then ``metadata.yaml`` is rebuilt from
all the files. A directory with no ``.mcap`` file, or a ``.mcap`` file without the MCAP
magic, raises ``NotABagError`` before anything is touched.
"""

import contextlib
from dataclasses import dataclass
import os
from pathlib import Path
import re
import struct

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
import yaml

from .errors import BagError, NotABagError
from .metadata import FileInfo, TopicInfo, write_metadata
from .writer import LIBRARY

MCAP_MAGIC = b'\x89MCAP0\r\n'
TRUNCATED = (McapError, ValueError, struct.error)
"""What the ``mcap`` readers raise at a truncated or corrupt record (CRC errors included)."""


@dataclass
class ReindexedFile:
    """What ``reindex`` did to one file: ``rewritten`` or kept, and its message count."""

    name: str
    rewritten: bool
    message_count: int


def bag_files(bag_dir):
    """
    Return a bag's MCAP files in recording order (``<name>_<n>.mcap`` by ``n``).

    Raises ``NotABagError`` if ``bag_dir`` is not a directory, holds no ``.mcap`` file, or
    one of them does not start with the MCAP magic.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise NotABagError(f'{bag_dir}: not a bag directory')
    files = sorted(bag_dir.glob('*.mcap'), key=_file_order)
    if not files:
        raise NotABagError(f'{bag_dir}: not a bag (no .mcap file)')
    for path in files:
        with open(path, 'rb') as stream:
            if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise NotABagError(f'{path}: not an MCAP file')
    return files


def _file_order(path):
    match = re.search(r'_(\d+)$', path.stem)
    return (int(match.group(1)) if match else -1, path.name)


def reindex(bag_dir, typestore=None):
    """Repair every file of ``bag_dir`` and rebuild ``metadata.yaml``; return what was done."""
    if typestore is None:
        from rosbags.typesys import get_typestore, Stores
        typestore = get_typestore(Stores.ROS2_JAZZY)
    files = bag_files(bag_dir)
    topics, infos, report = {}, [], []
    for path in files:
        info, rewritten = _summarized(path, topics, typestore)
        if info is None:
            info = _rewrite(path, topics, typestore)
        infos.append(info)
        report.append(ReindexedFile(path.name, rewritten, info.message_count))
    write_metadata(bag_dir, topics.values(), infos)
    return report


def _topic(channel, schema, typestore):
    """Return the ``TopicInfo`` of an MCAP channel (QoS and hash from its metadata)."""
    msgtype = schema.name if schema is not None else ''
    qos = yaml.safe_load(channel.metadata.get('offered_qos_profiles', '') or '[]') or []
    rihs01 = channel.metadata.get('topic_type_hash', '')
    if not rihs01 and msgtype in typestore.types:
        rihs01 = typestore.hash_rihs01(msgtype)
    return TopicInfo(channel.topic, msgtype, rihs01, qos,
                     schema.data.decode() if schema is not None else '',
                     channel.message_encoding)


def _summarized(path, topics, typestore):
    """Return ``(FileInfo, False)`` from a complete file's summary, or ``(None, True)``."""
    try:
        with open(path, 'rb') as stream:
            summary = make_reader(stream).get_summary()
    except (OSError, *TRUNCATED):
        return None, True
    if summary is None or summary.statistics is None:
        return None, True
    info = FileInfo(path.name)
    statistics = summary.statistics
    for channel in summary.channels.values():
        topics.setdefault(channel.topic, _topic(channel, summary.schemas.get(channel.schema_id),
                                                typestore))
        count = statistics.channel_message_counts.get(channel.id, 0)
        if count:
            info.counts[channel.topic] = info.counts.get(channel.topic, 0) + count
    if statistics.message_count:
        info.start_ns, info.end_ns = (statistics.message_start_time,
                                      statistics.message_end_time)
    return info, False


def _rewrite(path, topics, typestore):
    """Copy the complete records of ``path`` into a new file; rename it over the original."""
    temporary = path.with_name(path.name + '.reindex')
    info = FileInfo(path.name)
    try:
        with open(path, 'rb') as source, open(temporary, 'wb') as target:  # a stale one: ours
            writer = Writer(target, compression=CompressionType.NONE)
            writer.start(profile=_profile(source), library=LIBRARY)
            source.seek(0)
            schemas, channels = {}, {}
            with contextlib.suppress(*TRUNCATED):
                for record in StreamReader(source, validate_crcs=True).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = (record, writer.register_schema(
                            record.name, record.encoding, record.data))
                    elif isinstance(record, Channel):
                        schema, schema_id = schemas.get(record.schema_id, (None, 0))
                        channels[record.id] = (record.topic, writer.register_channel(
                            record.topic, record.message_encoding, schema_id, record.metadata))
                        topics.setdefault(record.topic, _topic(record, schema, typestore))
                    elif isinstance(record, Message) and record.channel_id in channels:
                        topic, channel_id = channels[record.channel_id]
                        writer.add_message(channel_id, record.log_time, record.data,
                                           record.publish_time, record.sequence)
                        info.add(topic, record.log_time)
            writer.finish()
            target.flush()
            os.fsync(target.fileno())
        _check_reads_whole(temporary, info.message_count)
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    return info


def _profile(source):
    """Return the profile of the file's header record (``ros2`` for rosbag2)."""
    with contextlib.suppress(StopIteration, *TRUNCATED):
        header = next(StreamReader(source).records)
        return header.profile
    return 'ros2'


def _check_reads_whole(path, message_count):
    """Raise ``BagError`` unless the official reader gets ``message_count`` messages."""
    with open(path, 'rb') as stream:
        read = sum(1 for _ in make_reader(stream).iter_messages())
    if read != message_count:
        raise BagError(f'{path}: the rewritten file reads back {read} of {message_count} '
                       'messages; the original is kept')
