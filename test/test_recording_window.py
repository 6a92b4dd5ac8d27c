"""
The plant keeps within a window of the recorder: a stopped recorder holds the simulation.

Unit tests of ``RecordingWindow`` (threads, no ROS), then the built node processes the
way a user runs them: unpaced (real-time factor 0), the recorder frozen with SIGSTOP
mid-maneuver, thawed, later killed with SIGKILL. The bag, reindexed, must hold every
``state`` and ``reference`` sample up to the kill as an unbroken grid of ticks, and the
vehicle must fly on to the surface once the dead recorder is declared stalled.
"""

import os
import signal
import threading

from mission_helpers import Pipeline
import numpy as np
import pytest
from subdive_ros.bag import reindex
from subdive_ros.control.recording_window import RecordingWindow
from subdive_ros.mission import read_bag

STEP_NS = 100_000_000


def test_no_wait_before_a_recorder_reports():
    window = RecordingWindow(window=2, stall_s=0.01)
    for stamp in range(10):
        window.published(stamp)
        assert window.await_room() is False
    assert not window.following and window.waits == 0


def test_a_recorder_behind_by_the_window_holds_the_ticks_until_it_progresses():
    window = RecordingWindow(window=3, stall_s=60.0)
    window.on_progress(-1)
    for stamp in range(3):
        window.published(stamp)
    released = threading.Event()

    def tick():
        assert window.await_room() is False
        released.set()

    thread = threading.Thread(target=tick)
    thread.start()
    assert not released.wait(0.2), 'a tick ran 3 samples ahead of a window of 3'
    window.on_progress(0)
    assert released.wait(10.0), 'progress did not release the tick'
    thread.join()
    assert window.waits == 1 and not window.stalled


def test_no_progress_for_stall_s_is_a_stall_reported_once_then_no_more_waiting():
    window = RecordingWindow(window=2, stall_s=0.05)
    window.on_progress(-1)
    window.published(0)
    window.published(1)
    assert window.await_room() is True
    assert window.stalled
    for stamp in range(2, 100):
        window.published(stamp)
        assert window.await_room() is False
    window.on_progress(98)
    assert not window.stalled and window.await_room() is False
    window.published(100)
    window.published(101)
    assert window.await_room() is True, 'a resumed recorder is not waited for again'


def test_stop_ends_a_wait():
    window = RecordingWindow(window=1, stall_s=60.0)
    window.on_progress(-1)
    window.published(0)
    threading.Timer(0.1, window.stop).start()
    assert window.await_room() is False


def test_bad_window_is_refused():
    with pytest.raises(ValueError):
        RecordingWindow(window=0)
    with pytest.raises(ValueError):
        RecordingWindow(stall_s=0.0)


def breaks(stamps):
    """Return where ``stamps`` [ns] are not consecutive ticks, each once: (before, after)."""
    stamps = np.asarray(stamps, dtype=np.int64)
    where = np.flatnonzero(np.diff(stamps) != STEP_NS)
    return [(int(stamps[i]), int(stamps[i + 1])) for i in where]


def held_reports(probe, after):
    """
    Return two plant reports after ``after`` that show a wait for the recorder, or None.

    A report is stamped with the tick the plant is at: two in a row at the same tick,
    the second counting a wait for the recorder, are a hold.
    """
    with probe.condition:
        reports = [item for item in probe.statuses if item[0] > after and item[2] == 'plant']
    for first, second in zip(reports, reports[1:]):
        if first[1] == second[1] and int(second[5]['recorder_waits']) > 0:
            return first, second
    return None


@pytest.mark.ros
def test_a_frozen_recorder_holds_the_unpaced_plant_and_a_killed_one_is_left_behind(
        tmp_path):
    bag = tmp_path / 'bag'
    window, stall_s = 300, 10.0
    # The lockstep waits 10 s wall for the controller (0.5 s by default): the thawed
    # recorder's backlog competes for the 2 cores, and one answer given up on lets the plant
    # free-run, which the controller's skipped ticks would then show as lost references.
    overrides = {'plant': {'real_time_factor': 0.0, 'initial_depth_m': 10.0,
                           'recorder_window': window, 'recorder_stall_s': stall_s,
                           'command_wait_s': 10.0},
                 'recorder': {'bag_path': str(bag), 'status_period_s': 0.2}}
    with Pipeline(tmp_path, 'recording_window', overrides,
                  ('plant', 'controller', 'planner', 'recorder')) as run:
        run.wait_ready()
        recorder = run.live['recorder']
        fields, start_ns = run.fly(10.0)  # t_f 260 s: the hold, the thaw and the kill all in it
        end_ns = start_ns + round(fields['t_f'] * 1e9)
        run.wait_sim('the maneuver under way', start_ns + 20 * 10 * STEP_NS)
        os.kill(recorder.pid, signal.SIGSTOP)
        frozen_at = run.probe.mark()
        try:
            run.wait('the plant held by the frozen recorder',
                     lambda: held_reports(run.probe, frozen_at) is not None)
            first, second = held_reports(run.probe, frozen_at)
        finally:
            os.kill(recorder.pid, signal.SIGCONT)
        held_ns = first[1]
        assert first[5]['recorder'] == second[5]['recorder'] == 'following'
        assert held_ns < end_ns, 'the maneuver ended before the window filled'
        run.wait_sim('the simulation to go on', held_ns + 2 * window * STEP_NS)
        run.kill('recorder')
        killed_at = run.probe.mark()
        run.wait('the plant to report the recorder stalled', lambda: run.probe.status(
            'plant', lambda v: v['recorder'].startswith('stalled'),
            after=killed_at) is not None, timeout=stall_s + 60.0)
        stalled = run.probe.status('plant', lambda v: v['recorder'].startswith('stalled'),
                                   after=killed_at)
        assert stalled[3] == 1 and 'recorder stalled' in stalled[4]
        run.wait_sim('the end of the maneuver', end_ns + STEP_NS, timeout=300.0)
        with run.probe.condition:
            final_depth_m = run.probe.states[-1][3]
            plant = run.probe.last_values('plant')
    assert plant['missed_answers'] == '0', 'the lockstep gave up on the controller'
    assert abs(final_depth_m) < 1e-3
    reindex(bag)
    topics = read_bag(bag)
    states = [msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
              for _, _, msg in topics['/state']]
    references = [msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                  for _, _, msg in topics['/reference']]
    # The plant published nothing past ``held_ns`` until the thawed recorder caught up, so
    # a state stamped after it was recorded after the thaw. (Not ``held_ns + window``: the
    # recorder's progress counts what it received, and what it had not flushed when it was
    # killed, up to ``flush_period_s`` = 1 s of wall time, tens of simulated seconds
    # unpaced, is lost with it.)
    assert states[-1] > held_ns, 'the bag ends before the thaw'
    assert breaks(states) == [], 'the bag lost state samples'
    assert breaks([s for s in references if s >= start_ns]) == [], 'the bag lost references'
