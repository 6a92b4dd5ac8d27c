"""
The package's ROS interface: topic names, QoS profiles, and message conversions.

Only standard messages (common_interfaces), so any ROS 2 tool reads them; the README's
topic table gives each topic's type, QoS and content. Topic names are relative, so a
namespace (``--ros-args -r __ns:=/sub1``) or a remap moves them; ``/clock`` and
``/diagnostics`` are global by ROS convention.

``plan`` is ``sensor_msgs/JointState`` used as a stamped list of named numbers
(``header.stamp`` the start, ``Plan.to_fields()``), from which a controller rebuilds the
trajectory and evaluates ``u_ref`` exactly, never from samples. ``reference`` and
``state`` are ``trajectory_msgs/JointTrajectory`` with one joint, ``depth``, and one
point (effort = the command). ``/diagnostics`` carries one ``DiagnosticStatus`` per
message, named after the node, its figures as key/value strings.
"""

import math

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

INITIAL_DEPTH_TOPIC = 'initial_depth'
TARGET_DEPTH_TOPIC = 'target_depth'
PLAN_TOPIC = 'plan'
PLAN_IN_FORCE_TOPIC = 'plan_in_force'
U_REF_TOPIC = 'u_ref'
REFERENCE_TOPIC = 'reference'
DEPTH_TOPIC = 'depth'
PRESSURE_TOPIC = 'pressure'
ODOMETRY_TOPIC = 'odometry'
SETPOINT_POSE_TOPIC = 'setpoint_pose'
SETPOINT_TWIST_TOPIC = 'setpoint_twist'
SETPOINT_ACCEL_TOPIC = 'setpoint_accel'
ZERO_DEPTH_SERVICE = '~/zero_depth'
HOLD_SERVICE = '~/hold'
SURFACE_SERVICE = '~/surface'
STATE_TOPIC = 'state'
DIAGNOSTICS_TOPIC = '/diagnostics'
CLOCK_TOPIC = '/clock'
RECORDER_PROGRESS_TOPIC = '/recorder_progress'
DEPTH_JOINT = 'depth'

LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         history=HistoryPolicy.KEEP_LAST)
"""Plans (``plan``, ``plan_in_force``): the last one is kept for nodes that (re)start later."""

COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE,
                         history=HistoryPolicy.KEEP_LAST)
"""Requests and commands: every message matters, none is worth replaying to a late joiner."""

STREAM_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE,
                        history=HistoryPolicy.KEEP_LAST)
"""
Depth, state, reference, and the publisher of ``u_ref``: reliable with room to spare.

A reliable writer with keep-last history drops a sample from its history when the history
is full, acknowledged by every reader or not. At the lockstep's tens of times real time a
stream carries hundreds of messages a second, so the depth covers seconds of a
descheduled recorder. Depth alone makes a loss rarer, not impossible: the simulated
plant therefore keeps within ``RecordingWindow`` samples (far fewer than 5000) of what
the recorder reports (``/recorder_progress``), so a recorded stream loses nothing.
"""

SENSOR_QOS = QoSProfile(depth=STREAM_QOS.depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE,
                        history=HistoryPolicy.KEEP_LAST)
"""
Subscriptions to ``pressure`` and ``odometry``: best effort, which matches a driver's
sensor-data publisher (best effort, as MAVROS's) as well as a reliable one (the simulated
plant publishes them with ``STREAM_QOS``); a reliable subscription would not match the
former at all.
"""

PROGRESS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE,
                          history=HistoryPolicy.KEEP_LAST)
"""The recorder's progress: reliable, so that a waiting plant hears of every step."""

PROGRESS_EVERY = 100
"""The recorder reports a stamped topic's progress every this many of its samples."""

CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE,
                       history=HistoryPolicy.KEEP_LAST)
"""Simulated time: only the newest matters; reliable also serves best-effort subscribers."""

DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE,
                             history=HistoryPolicy.KEEP_LAST)
"""Health reports: the usual ``/diagnostics`` profile (reliable, volatile)."""

LEVEL_OK = DiagnosticStatus.OK
LEVEL_WARN = DiagnosticStatus.WARN
LEVEL_ERROR = DiagnosticStatus.ERROR


def plan_to_msg(fields, start_time):
    """Pack ``Plan.to_fields()`` and its start time (``rclpy.time.Time``) into a message."""
    msg = JointState()
    msg.header.stamp = start_time.to_msg()
    msg.name = list(fields)
    msg.position = [float(v) for v in fields.values()]
    return msg


def msg_to_plan_fields(msg):
    """
    Unpack a plan message into ``(fields, start_time_ns)``.

    Raises ``ValueError`` when names and values do not pair up or a name repeats.
    """
    if len(msg.name) != len(msg.position):
        raise ValueError(f'plan has {len(msg.name)} names for {len(msg.position)} values')
    if len(set(msg.name)) != len(msg.name):
        raise ValueError('plan repeats a field name')
    start_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return dict(zip(msg.name, (float(v) for v in msg.position))), start_ns


def state_to_msg(stamp, state, u, since_start_s=None):
    """Pack a state ``(depth, velocity, acceleration)`` and command into a message."""
    msg = JointTrajectory()
    msg.header.stamp = stamp.to_msg()
    msg.joint_names = [DEPTH_JOINT]
    point = JointTrajectoryPoint()
    point.positions = [float(state[0])]
    point.velocities = [float(state[1])]
    point.accelerations = [float(state[2])]
    point.effort = [float(u)]
    if since_start_s is not None:
        since_ns = round(since_start_s * 1e9)  # rounded: truncation loses a nanosecond
        point.time_from_start = Duration(sec=since_ns // 1_000_000_000,
                                         nanosec=since_ns % 1_000_000_000)
    msg.points = [point]
    return msg


def msg_to_state(msg):
    """Unpack a state message into ``((depth, velocity, acceleration), u)``."""
    point = msg.points[0]
    return (point.positions[0], point.velocities[0], point.accelerations[0]), point.effort[0]


def plan_duration_s(fields):
    """
    Return a plan's duration [s] from its fields, without rebuilding it.

    ``t_f`` for the exponential family, the last knot time for knot-based families.
    Raises ``ValueError`` when the fields give no finite duration > 0.
    """
    if 't_f' in fields:
        duration = fields['t_f']
    else:
        knots = int(fields.get('n_knots', 0)) if math.isfinite(fields.get('n_knots', 0)) else 0
        duration = fields.get(f'knot_t_{knots - 1}', math.nan)
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f'plan has no finite duration > 0 (got {duration!r})')
    return duration


class Setpoints:
    """
    The reference as ``geometry_msgs`` setpoints in ENU (REP-103, z up), for an autopilot.

    ``setpoint_pose`` (``PoseStamped``: position z = -depth, identity orientation),
    ``setpoint_twist`` (``TwistStamped``: linear z = -velocity) and ``setpoint_accel``
    (``AccelStamped``: linear z = -acceleration), stamped with the tick, ``frame_id`` the
    given frame. The messages are made once and refilled: they go out at every tick, each
    only while a subscriber is matched (a vehicle without an autopilot loop of its own
    takes ``u_ref``, and five unheard publications a tick, with the plant's ``pressure``
    and ``odometry``, cost a noticeable share of a mission's CPU).
    """

    def __init__(self, node, frame_id):
        self._pose, self._twist, self._accel = PoseStamped(), TwistStamped(), AccelStamped()
        self._pose.pose.orientation.w = 1.0
        self._publishers = []
        for msg, topic in ((self._pose, SETPOINT_POSE_TOPIC), (self._twist, SETPOINT_TWIST_TOPIC),
                           (self._accel, SETPOINT_ACCEL_TOPIC)):
            msg.header.frame_id = frame_id
            self._publishers.append((node.create_publisher(type(msg), topic, STREAM_QOS), msg))

    def publish(self, stamp, state):
        """Publish the setpoints of ``state`` (depth m, velocity m/s, acceleration m/s^2)."""
        stamp = stamp.to_msg()
        self._pose.pose.position.z = -float(state[0])
        self._twist.twist.linear.z = -float(state[1])
        self._accel.accel.linear.z = -float(state[2])
        for publisher, msg in self._publishers:
            if publisher.get_subscription_count():
                msg.header.stamp = stamp
                publisher.publish(msg)


def stamp_to_ns(stamp):
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def diagnostics_to_msg(stamp, name, level, message, values, hardware_id='subdive_ros'):
    """
    Pack one node's health report into a ``DiagnosticArray``.

    ``stamp`` is an ``rclpy.time.Time``, ``level`` one of ``LEVEL_*``, ``values`` a dict
    whose values are turned into strings (floats with full precision).
    """
    status = DiagnosticStatus(level=level, name=name, message=message,
                              hardware_id=hardware_id,
                              values=[KeyValue(key=str(key), value=_text(value))
                                      for key, value in values.items()])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp.to_msg()
    return msg


def diagnostic_values(status):
    """Return a ``DiagnosticStatus``'s key/value pairs as a dict of strings."""
    return {pair.key: pair.value for pair in status.values}


def _text(value):
    """Format a diagnostic value: floats round-trip exactly, the rest by ``str``."""
    return repr(value) if isinstance(value, float) else str(value)
