"""Benchmark recording: missions beside a CPU hog, crash loss and write-error latency."""

import argparse
import os
from pathlib import Path
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402 -- after the environment above
from domains import bench_domain_id  # noqa: E402
import numpy as np  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from subdive_ros.bag import reindex  # noqa: E402
from subdive_ros.mission import (read_bag, run_mission, SpunNode, start_node,  # noqa: E402
                                 state_series, stop_node, write_params_file)
from subdive_ros.mission.runner import DEFAULT_REAL_TIME_FACTOR  # noqa: E402
from subdive_ros.nodes.interfaces import diagnostic_values  # noqa: E402
from subdive_ros.nodes.recorder_node import STATUS_NAME  # noqa: E402

PERIOD_S = 0.1
HOGS = 2
FLUSH_PERIOD_S = 0.2
STREAM_RATE_PER_S = 1000.0
STREAM_S = 2.0
"""Wall seconds of ``seq`` before the recorder is killed (or its directory removed)."""
KEEP_ALL_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
WAIT_S = 60.0


def grid_gaps(bag):
    """Return how many 0.1 s ticks are missing or repeated among the bag's ``/state``."""
    times, _ = state_series(bag)
    ticks = np.round(times / PERIOD_S).astype(int)
    steps = np.diff(ticks)
    return int(np.sum(np.abs(steps - 1))), int(ticks.size)


def recorder_waits(bag):
    """Return the plant's last reported ``recorder_waits`` in the bag (0 if none)."""
    waits = [int(pair.value) for _, _, msg in bag.get('/diagnostics', [])
             for status in msg.status if status.name == 'plant'
             for pair in status.values if pair.key == 'recorder_waits']
    return waits[-1] if waits else 0


def fly(missions, depth_m, domain_id, scratch, real_time_factor):
    """Fly the missions; return ``[(lost, gaps, states, wall s)]`` and print each."""
    results = []
    for index in range(missions):
        bag_dir = scratch / f'bag_{index}'
        started = time.monotonic()
        summary = run_mission(depth_m, bag_dir=bag_dir, domain_id=domain_id,
                              real_time_factor=real_time_factor)
        wall_s = time.monotonic() - started
        bag = read_bag(bag_dir, decode=('/state', '/diagnostics'))
        gaps, states = grid_gaps(bag)
        lost = sum(summary.lost_messages.values())
        results.append((lost, gaps, states, wall_s))
        where = {t: n for t, n in summary.lost_messages.items() if n}
        print(f'mission {index + 1:2d}: lost {lost}{f" {where}" if where else ""}, '
              f'/state grid gaps {gaps} ({states} states), plant waited for the recorder '
              f'{recorder_waits(bag)} times, final depth {summary.final_depth_m:+.2e} m, '
              f'wall {wall_s:.1f} s', flush=True)
        shutil.rmtree(bag_dir)
    return results


def missions_beside_hogs(args, domain_id, scratch):
    """Fly the missions beside the hog (unless ``--no-hog``); print; return whether clean."""
    hogs = []
    try:
        if not args.no_hog:
            hogs = [subprocess.Popen(['yes'], stdout=subprocess.DEVNULL) for _ in range(HOGS)]
        results = fly(args.missions, args.depth, domain_id, scratch, args.rtf)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    walls = [wall for *_, wall in results]
    bad = [i + 1 for i, (lost, gaps, _, _) in enumerate(results) if lost or gaps]
    print(f'{len(results)} missions of {args.depth:g} m at rtf {args.rtf:g} '
          f'{"without" if args.no_hog else "beside"} {HOGS} x yes: '
          f'lost {sum(r[0] for r in results)} messages in all, grid gaps '
          f'{sum(r[1] for r in results)}; wall time mean {statistics.mean(walls):.1f} s, '
          f'min {min(walls):.1f} s, max {max(walls):.1f} s'
          + (f'; FAILED missions {bad}' if bad else ''))
    return not bad


class Stream(SpunNode):
    """The bench's node: publishes ``seq``, keeps a witness's copy and the recorder's status."""

    def __init__(self, domain_id):
        super().__init__('recording_bench', domain_id)
        self.condition = threading.Condition()
        self.received, self.statuses, self.sent = [], {}, 0

    def _create_endpoints(self):
        self.publisher = self.node.create_publisher(Float64, 'seq', KEEP_ALL_QOS)
        self.node.create_subscription(Float64, 'seq', self._on_seq, KEEP_ALL_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_status, 10)

    def _on_seq(self, msg):
        with self.condition:
            self.received.append((msg.data, time.monotonic()))

    def _on_status(self, msg):
        for status in msg.status:
            if status.name == STATUS_NAME:
                values = diagnostic_values(status)
                with self.condition:
                    self.statuses[values['bag']] = values
                    self.condition.notify_all()

    def status(self, bag_path):
        """Return the last status of the recorder writing ``bag_path`` (``{}`` before one)."""
        with self.condition:
            return self.statuses.get(str(bag_path), {})

    def wait(self, predicate, what, process=None):
        """Wait (bounded, under the lock) until ``predicate()``; fail if ``process`` exits."""
        deadline = time.monotonic() + WAIT_S
        with self.condition:
            while not predicate():
                if process is not None and process.poll() is not None:
                    raise RuntimeError(f'waiting for {what}: the recorder exited')
                if time.monotonic() > deadline:
                    raise RuntimeError(f'waiting for {what}: timed out')
                self.condition.wait(0.1)

    def stream_until(self, done, rate_per_s=STREAM_RATE_PER_S):
        """Publish ``seq`` at ``rate_per_s`` until ``done()`` (checked between messages)."""
        started, first = time.monotonic(), self.sent
        while not done():
            due = first + int((time.monotonic() - started) * rate_per_s)
            while self.sent < due:
                self.publisher.publish(Float64(data=float(self.sent)))
                self.sent += 1
            time.sleep(0.001)  # pacing the stream; nothing is waited for here


def start_recorder(scratch, name, domain_id):
    """Start a recorder of ``seq`` (flushing every ``FLUSH_PERIOD_S``); return it and its bag."""
    bag_path = scratch / f'{name}_bag'
    params = write_params_file(scratch / f'{name}.yaml', {'recorder': {
        'topics': ['seq'], 'bag_path': str(bag_path), 'status_period_s': 0.05,
        'flush_period_s': FLUSH_PERIOD_S}}, use_sim_time=False)
    return start_node('recorder', params, domain_id, scratch, log_name=f'{name}.log'), bag_path


def ready(stream, recorder, bag_path):
    """Wait until the recorder is ready and both readers have matched the publisher."""
    stream.wait(lambda: stream.statuses.get(str(bag_path), {}).get('ready') == 'true',
                'the recorder', recorder)
    stream.wait(lambda: stream.publisher.get_subscription_count() >= 2, 'the matches', recorder)


def crash_loss(stream, scratch, domain_id, index):
    """Stream, SIGKILL the recorder, reindex; print how far back the loss reaches."""
    recorder, bag_path = start_recorder(scratch, f'kill_{index}', domain_id)
    try:
        ready(stream, recorder, bag_path)
        with stream.condition:
            stream.received.clear()
        first, end = stream.sent, time.monotonic() + STREAM_S
        stream.stream_until(lambda: time.monotonic() >= end)
        flushed = int(stream.status(bag_path)['flushed'])
        recorder.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        recorder.wait()
    finally:
        stop_node(recorder)
    stream.wait(lambda: len(stream.received) >= stream.sent - first, 'the witness')
    reindex(bag_path)
    values = [msg.data for _, _, msg in read_bag(bag_path).get('/seq', [])]
    with stream.condition:
        received = list(stream.received)
    in_order = values == [value for value, _ in received[:len(values)]]
    lost = received[len(values):]
    oldest_s = killed - lost[0][1] if lost else 0.0
    print(f'SIGKILL {index + 1}: {len(received)} streamed at {STREAM_RATE_PER_S:g}/s, '
          f'{len(values)} in the bag after reindex (reported flushed before the kill: '
          f'{flushed}), lost {len(lost)}, the oldest lost received {oldest_s * 1e3:.0f} ms '
          f'before the kill (flush period {FLUSH_PERIOD_S * 1e3:.0f} ms); in order: '
          f'{"yes" if in_order else "NO"}', flush=True)
    return in_order and len(values) >= flushed, oldest_s


def error_latency(stream, scratch, domain_id, index):
    """Stream, remove the bag directory; print how soon ``/diagnostics`` says ERROR."""
    recorder, bag_path = start_recorder(scratch, f'removed_{index}', domain_id)
    try:
        ready(stream, recorder, bag_path)
        end = time.monotonic() + STREAM_S / 2
        stream.stream_until(lambda: time.monotonic() >= end)
        removed_wall, removed = time.time(), time.monotonic()
        shutil.rmtree(bag_path)
        stream.stream_until(lambda: 'removed' in stream.status(bag_path).get('error', '')
                            or time.monotonic() > removed + WAIT_S)
        seen = time.monotonic()
        status = stream.status(bag_path)
    finally:
        stop_node(recorder)
    reported = 'removed' in status.get('error', '')
    error_since = float(status.get('error_since', 'nan'))
    print(f'bag directory removed {index + 1}: ERROR on /diagnostics '
          + (f'{(seen - removed) * 1e3:.0f} ms after the removal (the recorder noticed it '
             f'after {(error_since - removed_wall) * 1e3:.0f} ms; flush period '
             f'{FLUSH_PERIOD_S * 1e3:.0f} ms, status period 50 ms)' if reported
             else f'NOT within {WAIT_S:g} s'), flush=True)
    return reported, seen - removed


def recorder_figures(repeats, domain_id, scratch):
    """Print the crash-loss and write-error figures of a recorder process; return ok."""
    ok, ages, latencies = True, [], []
    with Stream(domain_id) as stream:
        for index in range(repeats):
            clean, age_s = crash_loss(stream, scratch, domain_id, index)
            ok &= clean
            ages.append(age_s)
        for index in range(repeats):
            reported, latency_s = error_latency(stream, scratch, domain_id, index)
            ok &= reported
            latencies.append(latency_s)
    print(f'over {repeats} kills the loss reached back at most {max(ages) * 1e3:.0f} ms '
          f'(flush period {FLUSH_PERIOD_S * 1e3:.0f} ms); a removed directory was an ERROR on '
          f'/diagnostics after at most {max(latencies) * 1e3:.0f} ms')
    return ok


def main(argv=None):
    """Parse the arguments, print the figures; exit 1 if a message was lost or misplaced."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true',
                        help='one mission of 10 m, one kill and one removal')
    parser.add_argument('--missions', type=int, help='missions to fly (3; 1 with --quick)')
    parser.add_argument('--depth', type=float, help='start depth [m] (100; 10 with --quick)')
    parser.add_argument('--no-hog', action='store_true', help='fly without the CPU hog')
    parser.add_argument('--rtf', type=float, default=DEFAULT_REAL_TIME_FACTOR,
                        help='real-time factor of the plant (0: unpaced)')
    parser.add_argument('--repeats', type=int,
                        help='recorder kills and directory removals (3; 1 with --quick)')
    args = parser.parse_args(argv)
    args.missions = args.missions or (1 if args.quick else 3)
    args.depth = args.depth or (10.0 if args.quick else 100.0)
    repeats = args.repeats or (1 if args.quick else 3)
    if args.missions < 0 or repeats < 0 or not 0.0 < args.depth <= 1500.0:
        parser.error('need --missions >= 0, --repeats >= 0 and a depth in (0, 1500] m')
    domain_id = bench_domain_id()
    scratch = Path(tempfile.mkdtemp(prefix='subdive_bench_recording_'))
    try:
        ok = missions_beside_hogs(args, domain_id, scratch) if args.missions else True
        ok = recorder_figures(repeats, domain_id, scratch) and ok if repeats else ok
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
