"""
A bag written by a thread of its own: writes are queued, flushes come on a period.

The recorder's executor only queues (it never waits on the disk), one thread opens,
writes, flushes and closes the bag (sqlite3 connections may not change threads). The
first ``OSError`` (disk full, the directory removed) ends the writing: ``error`` holds
it, ``on_error(error)`` is called from the writer thread (the recorder wakes its
executor with it and reports on ``/diagnostics``), later messages are counted in
``dropped_count`` and the file is left as it was for ``subdive bag reindex``.
"""

from concurrent.futures import Future
import queue
import threading
import time

from rosbags.rosbag2 import StoragePlugin, Writer

from .writer import BagWriter

STORAGES = ('mcap', 'sqlite3')


class Sqlite3BagWriter:
    """rosbags' sqlite3 bag behind ``BagWriter``'s interface: one file, on disk at close."""

    def __init__(self, path, typestore=None):
        from rosbags.typesys import get_typestore, Stores
        self._typestore = typestore or get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
        self._writer.open()
        self._connections = {}
        self.written_count = self.flushed_count = 0
        self.files = []

    def add_connection(self, topic, msgtype, offered_qos_profiles=()):
        """Add a topic (see ``BagWriter.add_connection``)."""
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self._typestore,
            offered_qos_profiles=list(offered_qos_profiles))
        return topic

    def write(self, topic, timestamp_ns, data):
        """Write one serialized message."""
        self._writer.write(self._connections[topic], timestamp_ns, data)
        self.written_count += 1

    def flush(self):
        """Do nothing: rosbags commits a sqlite3 bag when it closes it."""

    def close(self):
        """Close the bag (writes ``metadata.yaml``)."""
        self._writer.close()
        self.flushed_count = self.written_count

    def abort(self):
        """Close without the index and metadata."""
        self._writer.abort()


def open_bag(path, storage='mcap', **options):
    """Open a bag writer: ``BagWriter`` for MCAP (``options`` its own), sqlite3 without."""
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {', '.join(STORAGES)}, not {storage!r}")
    if storage == 'sqlite3':
        return Sqlite3BagWriter(path)
    return BagWriter(path, **options)


class RecordingThread:
    """
    Own a bag writer in a thread; take writes through a queue; flush every ``flush_period_s``.

    ``open_writer()`` runs in the thread and returns the writer; its errors reach the
    constructor's caller. ``flush_period_s`` is wall time.
    """

    def __init__(self, open_writer, flush_period_s, on_error=None):
        self._queue = queue.SimpleQueue()
        self._flush_period_s = float(flush_period_s)
        self._on_error = on_error
        self.error = None
        self.error_wall_time = None
        """When ``error`` happened [s since the epoch, wall]."""
        self.dropped_count = 0
        self._writer = None
        opened = Future()
        self._thread = threading.Thread(target=self._run, args=(open_writer, opened),
                                        name='bag-writer', daemon=True)
        self._thread.start()
        opened.result()

    @property
    def flushed_count(self):
        """Return how many messages are on disk (read from any thread)."""
        return self._writer.flushed_count

    @property
    def file_count(self):
        """Return how many files the bag has (split files included)."""
        return len(self._writer.files)

    def _run(self, open_writer, opened):
        try:
            self._writer = open_writer()
        except Exception as error:  # noqa: B902 -- handed to the constructor's caller
            opened.set_exception(error)
            return
        opened.set_result(None)
        deadline = time.monotonic() + self._flush_period_s
        while True:
            try:
                item = self._queue.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                item = ()
            if item is None:
                break
            self._handle(item)
            if time.monotonic() >= deadline:
                self._guarded(self._writer.flush)
                deadline = time.monotonic() + self._flush_period_s
        self._guarded(self._writer.close)

    def _handle(self, item):
        if len(item) == 3:
            if self.error is not None:
                self.dropped_count += 1
            else:
                self._guarded(self._writer.write, *item)
        elif item:
            call, result = item
            try:
                result.set_result(call(self._writer))
            except Exception as error:  # noqa: B902 -- handed to the caller
                result.set_exception(error)

    def _guarded(self, call, *args):
        """Run a writer call unless writing has failed; on the first ``OSError``, stop."""
        if self.error is not None:
            return
        try:
            call(*args)
        except OSError as error:
            self.error_wall_time = time.time()
            self.error = error
            self._writer.abort()
            if self._on_error is not None:
                self._on_error(error)

    def add_connection(self, *args, **kwargs):
        """Add a connection (the writer's ``add_connection``) and return its key."""
        result = Future()
        self._queue.put((lambda writer: writer.add_connection(*args, **kwargs), result))
        return result.result()

    def write(self, topic, timestamp_ns, data):
        """Queue one serialized message."""
        self._queue.put((topic, timestamp_ns, data))

    def close(self):
        """Write what is queued, close the bag and wait for it."""
        self._queue.put(None)
        self._thread.join()
