"""
Who published a message, from the ROS graph: trusted sources and second commanders.

``TrustedSubscription`` hands its callback only messages whose publisher is an endpoint
of one named node (``/planner`` for the controller's ``plan``) and reports every other
one, with its node, to a refusal callback. rclpy on Jazzy does not give a callback the
``publisher_gid``, so the subscription takes each message serialized with rcl's
``rcl_take_serialized_message`` (ctypes, in the ``librcl`` rclpy loaded), whose message
info carries it, and matches it against the graph (``get_publishers_info_by_topic``).
A message whose publisher the graph cannot name yet waits, with the later ones behind
it, until the graph names it or ``identify_timeout_s`` passes: then it is refused.
Nothing is dropped silently. Without DDS-Security a gid and a node name can be forged:
this stops misconfigured and stray publishers; SROS2 stops attackers.
"""

import collections
import ctypes
import weakref

from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.serialization import deserialize_message
from rclpy.type_support import check_is_valid_msg_type
from rclpy.waitable import NumberOfEntities, Waitable

IDENTIFY_POLL_S = 0.02
"""How often [s, steady] the graph is asked again while a message's publisher is unnamed."""
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
"""The node name the graph gives a writer whose participant has not named it yet."""
MAX_WAITING = 64
"""Messages kept at most while a publisher is identified (the oldest is refused first)."""
RMW_GID_STORAGE_SIZE = 16
"""Bytes of an ``rmw_gid_t`` on Jazzy (24 before Iron)."""


def fully_qualified(namespace, name):
    """Return ``/ns/name`` from a namespace and a node name (``/`` is the root)."""
    return f'{namespace.rstrip("/")}/{name}'


def resolve_node(node, name):
    """Return the fully qualified node ``name``, relative names in ``node``'s namespace."""
    return name if name.startswith('/') else fully_qualified(node.get_namespace(), name)


def publisher_nodes(node, topic):
    """Return the sorted fully qualified names of the nodes publishing ``topic``."""
    return sorted({fully_qualified(info.node_namespace, info.node_name)
                   for info in node.get_publishers_info_by_topic(topic)})


class PublisherWatch:
    """
    The nodes publishing a topic, re-read from the graph when their number changes.

    ``count_publishers`` is a cheap count in the graph cache; the endpoint list behind
    ``publisher_nodes`` builds a Python object per endpoint and was seen to take 2 ms on
    average, 117 ms at worst, on a loaded machine: too much to ask every second of an
    executor that also answers the lockstep. A publisher replaced by another within one
    check goes unseen until the count changes again. The list is also re-read while the
    graph cannot yet name one of them (``UNKNOWN_NODE``): the graph learns a publisher's
    node after the publisher, and a list read in between, kept until the count changed,
    named the planner ``_NODE_NAME_UNKNOWN_`` for the rest of a maneuver (seen once in
    ``test_security.py``, in a fresh-clone pass).
    """

    def __init__(self, node, topic):
        self._node, self.topic = node, topic
        self._count, self._nodes = -1, []

    def others(self, allowed):
        """Return the nodes publishing the topic other than ``allowed`` (fully qualified)."""
        count = self._node.count_publishers(self.topic)
        if count != self._count or any(name.endswith(UNKNOWN_NODE) for name in self._nodes):
            self._count, self._nodes = count, publisher_nodes(self._node, self.topic)
        return [name for name in self._nodes if name not in allowed]


class _Allocator(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p),
                ('reallocate', ctypes.c_void_p), ('zero_allocate', ctypes.c_void_p),
                ('state', ctypes.c_void_p)]


class _SerializedMessage(ctypes.Structure):
    """``rcutils_uint8_array_t`` (``rcl_serialized_message_t``)."""

    _fields_ = [('buffer', ctypes.POINTER(ctypes.c_uint8)), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', _Allocator)]


class _Gid(ctypes.Structure):
    _fields_ = [('implementation_identifier', ctypes.c_char_p),
                ('data', ctypes.c_uint8 * RMW_GID_STORAGE_SIZE)]


class _MessageInfo(ctypes.Structure):
    """``rmw_message_info_t`` (Jazzy)."""

    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('publication_sequence_number', ctypes.c_uint64),
                ('reception_sequence_number', ctypes.c_uint64),
                ('publisher_gid', _Gid), ('from_intra_process', ctypes.c_bool)]


class _Rcl:
    """The two rcl/rcutils calls the take needs, bound once per process."""

    _instance = None

    def __init__(self):
        rcl = ctypes.CDLL('librcl.so')  # by soname: the copy rclpy loaded, not another
        rcutils = ctypes.CDLL('librcutils.so')
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [
            ctypes.POINTER(_SerializedMessage), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_SerializedMessage)]
        rcl.rcl_take_serialized_message.argtypes = [
            ctypes.c_void_p, ctypes.POINTER(_SerializedMessage), ctypes.POINTER(_MessageInfo),
            ctypes.c_void_p]
        self.rcl, self.rcutils = rcl, rcutils

    @classmethod
    def get(cls):
        """Return the process's binding."""
        if cls._instance is None:
            cls._instance = cls()
        return cls._instance


class _Buffer:
    """
    One reusable serialized-message buffer (rcutils-allocated, grown by rmw).

    It is freed when the buffer object is collected, not when the subscription is
    destroyed: an executor thread may still be inside ``take`` then.
    """

    def __init__(self, rcl):
        self._rcl = rcl
        self.message = _SerializedMessage()
        allocator = rcl.rcutils.rcutils_get_default_allocator()
        if rcl.rcutils.rcutils_uint8_array_init(ctypes.byref(self.message), 0,
                                                ctypes.byref(allocator)) != 0:
            raise MemoryError('cannot initialise a serialized-message buffer')
        weakref.finalize(self, rcl.rcutils.rcutils_uint8_array_fini, ctypes.byref(self.message))

    def take(self, subscription):
        """Return ``(serialized bytes, publisher gid bytes)`` of the next message, or ``None``."""
        info = _MessageInfo()
        with subscription:
            status = self._rcl.rcl.rcl_take_serialized_message(
                subscription.pointer, ctypes.byref(self.message), ctypes.byref(info), None)
        if status != 0:  # RCL_RET_SUBSCRIPTION_TAKE_FAILED (401): nothing to take
            return None
        return (ctypes.string_at(self.message.buffer, self.message.buffer_length),
                bytes(info.publisher_gid.data))


class TrustedSubscription(Waitable):
    """
    A subscription that delivers only the messages of one trusted node's publishers.

    ``on_message(msg)`` gets a message whose publisher is an endpoint of ``trusted`` (a
    node name, relative names in ``node``'s namespace); ``on_refused(msg, source, reason)``
    gets every other one, ``source`` the fully qualified node it came from (or the gid if
    the graph never named it). ``destroy()`` before the node is destroyed.
    """

    def __init__(self, node, msg_type, topic, qos, trusted, on_message, on_refused,
                 identify_timeout_s=2.0):
        super().__init__(node.default_callback_group)
        self._node, self._msg_type = node, msg_type
        self.trusted = resolve_node(node, trusted)
        self._on_message, self._on_refused = on_message, on_refused
        self._identify_timeout_ns = round(identify_timeout_s * 1e9)
        self._rcl = _Rcl.get()
        check_is_valid_msg_type(msg_type)  # also imports the type support, as rclpy does
        with node.handle:
            self._handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                               qos.get_c_qos_profile())
        self.topic = self._handle.get_topic_name()
        self._buffer = _Buffer(self._rcl)
        self._verdicts = {}  # publisher gid -> (trusted?, source): a gid names one endpoint
        self._waiting = collections.deque()  # (msg, gid, arrival ns steady), oldest first
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._poll = None
        self._index = None
        self._held = False
        node.add_waitable(self)

    def __enter__(self):
        """
        Keep the subscription alive while the executor waits on it.

        Raises ``InvalidHandle`` once it is destroyed. rclpy's executor (Jazzy) then skips
        the waitable's entity count but still calls ``add_to_wait_set``: ``_held`` says
        whether there is a live handle to add (seen as "subscription argument is null",
        which ended the executor, when a node was destroyed while another thread spun).
        """
        self._handle.__enter__()
        self._held = True

    def __exit__(self, exc_type, exc_value, traceback):
        """Release it after the wait."""
        self._held = False
        self._handle.__exit__(exc_type, exc_value, traceback)

    def get_num_entities(self):
        """One subscription."""
        return NumberOfEntities(num_subs=1)

    def add_to_wait_set(self, wait_set):
        """Wait on the subscription, if it is still alive (held by ``__enter__``)."""
        self._index = wait_set.add_subscription(self._handle) if self._held else None

    def is_ready(self, wait_set):
        """Return whether a message has arrived."""
        return self._index is not None and wait_set.is_ready('subscription', self._index)

    def take_data(self):
        """Take every message that has arrived, with its publisher's gid."""
        taken = []
        try:
            while (item := self._buffer.take(self._handle)) is not None:
                taken.append(item)
        except InvalidHandle:  # destroyed since the wait: what was taken is still handled
            pass
        return taken

    async def execute(self, taken_data):
        """Judge the messages taken, in order, behind any still waiting for a name."""
        now_ns = self._steady.now().nanoseconds
        for data, gid in taken_data:
            try:
                self._waiting.append((deserialize_message(data, self._msg_type), gid, now_ns))
            except Exception as error:  # noqa: B902 -- bytes from the wire: never crash on them
                self._node.get_logger().error(f'{self.topic}: an undecodable message from '
                                              f'publisher {gid.hex()} dropped ({error})')
        while len(self._waiting) > MAX_WAITING:
            msg, gid, _ = self._waiting.popleft()
            self._on_refused(msg, gid.hex(), 'too many messages from unidentified publishers')
        self._drain()

    def _drain(self):
        """Deliver or refuse waiting messages from the oldest on, until one still waits."""
        now_ns = self._steady.now().nanoseconds
        while self._waiting:
            msg, gid, arrival_ns = self._waiting[0]
            verdict = self._judge(gid)
            if verdict is None and now_ns - arrival_ns < self._identify_timeout_ns:
                break
            self._waiting.popleft()
            if verdict is None:
                self._on_refused(msg, gid.hex(), 'its publisher was not named in the graph '
                                 f'within {self._identify_timeout_ns * 1e-9:g} s')
            elif verdict[0]:
                self._on_message(msg)
            else:
                self._on_refused(msg, verdict[1], f'not from {self.trusted}')
        if self._waiting and self._poll is None:
            self._poll = self._node.create_timer(IDENTIFY_POLL_S, self._drain,
                                                 clock=self._steady)
        elif not self._waiting and self._poll is not None:
            self._node.destroy_timer(self._poll)
            self._poll = None

    def _judge(self, gid):
        """Return ``(trusted, source node)`` for a publisher gid, or ``None`` if unnamed yet."""
        if gid in self._verdicts:
            return self._verdicts[gid]
        for info in self._node.get_publishers_info_by_topic(self.topic):
            if bytes(info.endpoint_gid)[:RMW_GID_STORAGE_SIZE] != gid:
                continue
            if info.node_name == UNKNOWN_NODE:
                return None
            source = fully_qualified(info.node_namespace, info.node_name)
            if len(self._verdicts) >= 4 * MAX_WAITING:
                self._verdicts.clear()
            self._verdicts[gid] = (source == self.trusted, source)
            return self._verdicts[gid]
        return None

    def destroy(self):
        """Remove the waitable and destroy the subscription once no wait or take uses it."""
        self._node.remove_waitable(self)
        if self._poll is not None:
            self._node.destroy_timer(self._poll)
        self._handle.destroy_when_not_in_use()
