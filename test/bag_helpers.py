"""Helpers of the bag tests: serialized test messages and the official reader's view."""

from mcap.reader import make_reader
from rosbags.typesys import get_typestore, Stores

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
FLOAT64 = 'std_msgs/msg/Float64'


def float64_cdr(value):
    """Return a ``std_msgs/Float64`` as CDR bytes."""
    msg = TYPESTORE.types[FLOAT64](data=float(value))
    return bytes(TYPESTORE.serialize_cdr(msg, FLOAT64))


def mcap_values(path):
    """Return the ``Float64`` values of one MCAP file, read with the official reader."""
    with open(path, 'rb') as stream:
        return [TYPESTORE.deserialize_cdr(message.data, FLOAT64).data
                for _, _, message in make_reader(stream).iter_messages(log_time_order=False)]


def bag_values(bag, topic='/x'):
    """Return the values of a ``read_bag`` topic (``[]`` if it has none)."""
    return [m.data for _, _, m in bag.get(topic, [])]
