"""Plain tests of the request coalescing: cheap checks, the latest valid request kept."""

import math
import threading

import pytest
from subdive_ros.control.request_queue import (depth_refusal, DepthRequest, INITIAL_DEPTH,
                                               RequestQueue, StartupGrace, TARGET_DEPTH)


@pytest.mark.parametrize('kind, depth, reason', [
    (INITIAL_DEPTH, math.nan, 'not a finite number'),
    (INITIAL_DEPTH, -math.inf, 'not a finite number'), (INITIAL_DEPTH, 0.0, 'must be > 0'),
    (INITIAL_DEPTH, -1.0, 'must be > 0'), (INITIAL_DEPTH, 1500.5, 'max_operating_depth_m'),
    (TARGET_DEPTH, math.inf, 'not a finite number'), (TARGET_DEPTH, -1e-9, 'must be >= 0'),
    (TARGET_DEPTH, 2000.0, 'max_operating_depth_m'),
    (INITIAL_DEPTH, 100, 'not a finite number'),  # not a float at all
    (INITIAL_DEPTH, None, 'not a finite number'),
    (INITIAL_DEPTH, 100.0, None), (INITIAL_DEPTH, 1500.0, None), (TARGET_DEPTH, 0.0, None),
])
def test_depth_refusal(kind, depth, reason):
    refusal = depth_refusal(kind, depth, 1500.0)
    assert refusal is None if reason is None else reason in refusal


def test_the_latest_valid_request_of_each_kind_is_kept_and_the_counts_add_up():
    queue = RequestQueue()
    assert queue.offer(INITIAL_DEPTH, 100.0, 1500.0) is None
    assert queue.offer(TARGET_DEPTH, 300.0, 1500.0) is None
    assert queue.offer(INITIAL_DEPTH, math.nan, 1500.0).startswith('initial_depth nan refused')
    assert queue.offer(INITIAL_DEPTH, 200.0, 1500.0) is None  # supersedes 100 m
    assert queue.counts() == {'requests_received': 4, 'requests_planned': 0,
                              'requests_refused': 1, 'requests_superseded': 1,
                              'requests_pending': 2}
    # The one that arrived first is taken first: the newest request has the last word.
    assert queue.take() == DepthRequest(TARGET_DEPTH, 300.0)
    assert queue.refuse(DepthRequest(TARGET_DEPTH, 300.0), 'no state') == (
        'target_depth 300.0 refused: no state')
    assert queue.last_was_refused and queue.last_refusal.endswith('no state')
    assert queue.take() == DepthRequest(INITIAL_DEPTH, 200.0)
    assert queue.take() is None
    queue.note_planned()
    assert not queue.last_was_refused and queue.last_refusal.endswith('no state')
    counts = queue.counts()
    assert counts['requests_received'] == 4 == (counts['requests_planned']
                                                + counts['requests_refused']
                                                + counts['requests_superseded']
                                                + counts['requests_pending'])


def test_a_storm_from_several_threads_keeps_one_slot_and_exact_counts():
    queue = RequestQueue()
    taken = []

    def storm(offset):
        for i in range(20000):
            queue.offer(INITIAL_DEPTH, [math.nan, -1.0, 100.0 + offset + i % 1000][i % 3], 1500.0)

    threads = [threading.Thread(target=storm, args=(offset,)) for offset in (0.0, 0.5)]
    for thread in threads:
        thread.start()
    for _ in range(1000):
        request = queue.take()
        if request is not None:
            taken.append(request)
            queue.note_planned()
    for thread in threads:
        thread.join()
    counts = queue.counts()
    assert counts['requests_received'] == 40000
    assert counts['requests_refused'] == 2 * 13334
    assert counts['requests_received'] == (counts['requests_planned'] + counts['requests_refused']
                                           + counts['requests_superseded']
                                           + counts['requests_pending'])
    assert counts['requests_pending'] in (0, 1) and counts['requests_planned'] == len(taken)


def test_startup_grace_ends_at_a_plan_or_at_its_time_once():
    grace = StartupGrace(1.0, now_s=10.0)
    assert not grace.over and not grace.update(10.5)
    assert grace.update(11.0) and grace.over and 'without a plan' in grace.ended_by
    assert not grace.update(12.0, plan_seen=True)  # ends once
    early = StartupGrace(1.0, now_s=10.0)
    assert early.update(10.1, plan_seen=True) and early.ended_by == 'a plan'
    assert StartupGrace(0.0, now_s=0.0).over
    for bad in (-1.0, float('nan'), 1):
        with pytest.raises(ValueError, match='startup_grace_s'):
            StartupGrace(bad, now_s=0.0)
