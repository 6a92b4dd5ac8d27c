"""``StreamGaps``: a silent stream opens a gap, its next message closes it, one-offs never."""

from subdive_ros.control.stream_gaps import MIN_MESSAGES, StreamGaps


def feed(gaps, topic, first, count, wall_s=0.0):
    for index in range(first, first + count):
        gaps.on_message(topic, index * 100_000_000, wall_s + index * 0.01)


def test_a_silent_stream_opens_a_gap_and_its_next_message_closes_it_in_bag_time():
    gaps = StreamGaps(timeout_s=2.0)
    feed(gaps, '/state', 0, 50)
    gaps.on_message('/plan', 0, 0.0)  # a one-off: its silence is no gap
    assert gaps.check(0.49 + 1.9) == {}
    assert set(gaps.check(0.49 + 2.1)) == {'/state'}
    assert gaps.report(0.49 + 3.0)['silent_topics'] == '/state for 3.0 s'
    gaps.on_message('/state', 123_400_000_000, 10.0)
    assert gaps.check(10.0) == {}
    assert gaps.closed == [('/state', 4_900_000_000, 123_400_000_000, 10.0 - 0.49)]
    assert gaps.report(10.0) == {'silent_topics': '',
                                 'gaps': '/state bag 4.900..123.400 s (9.5 s wall)'}


def test_a_topic_with_fewer_than_min_messages_never_opens_a_gap():
    gaps = StreamGaps(timeout_s=0.5)
    feed(gaps, '/diagnostics', 0, MIN_MESSAGES - 1)
    assert gaps.check(1000.0) == {}
