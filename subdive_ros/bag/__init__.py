"""
Bags without rclpy: crash-safe MCAP recording, reindexing, reading back, ``info``.

``BagWriter`` writes a rosbag2 MCAP bag whose chunks are on disk at every flush and that
splits by size or duration; ``RecordingThread`` runs a writer beside an executor;
``reindex`` rebuilds what a crash cut off; ``read_bag`` / ``bag_info`` read a bag back.
Imports ``core`` at most (rosbags and the ``mcap`` library below).
"""

from .errors import BagError, NotABagError
from .metadata import METADATA_NAME
from .reader import bag_info, format_info, read_bag, TopicMessages
from .recording import open_bag, RecordingThread, STORAGES
from .reindex import bag_files, reindex, ReindexedFile
from .writer import BagWriter, DEFAULT_CHUNK_SIZE_BYTES

__all__ = [
    'BagError', 'BagWriter', 'DEFAULT_CHUNK_SIZE_BYTES', 'METADATA_NAME', 'NotABagError',
    'RecordingThread', 'ReindexedFile', 'STORAGES', 'TopicMessages', 'bag_files', 'bag_info',
    'format_info', 'open_bag', 'read_bag', 'reindex']
