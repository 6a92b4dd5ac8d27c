"""Plain tests of ``control.clock_watch`` (no rclpy): backward jumps, extra clock publishers."""

import pytest
from subdive_ros.control.clock_watch import ClockWatch


def test_a_backward_jump_is_reported_once_per_run_and_distrusted_for_the_settle_time():
    watch = ClockWatch(settle_s=2.0)
    assert watch.on_jump(100_000_000, 5_000_000_000, 10.0) == []  # forward: nothing
    assert watch.fault(10.0) is None
    events = watch.on_jump(-4_500_000_000, 1_000_000_000, 10.0)
    assert events == [('error', 'clock jumped back 4.500 s to t=1.000 s (backward jump 1)')]
    assert watch.on_jump(-1_000_000, 999_000_000, 11.0) == []  # within the run: counted
    assert watch.backward_jumps == 2 and 'jumped back' in watch.fault(12.9)
    assert watch.fault(13.1) is None
    assert watch.on_jump(-1, 0, 20.0)[0][0] == 'error'  # a new run is reported again


def test_more_than_one_clock_publisher_is_ambiguous_until_one_is_left():
    watch = ClockWatch()
    assert watch.on_publishers(['/plant']) == [] and watch.fault(0.0) is None
    events = watch.on_publishers(['/sub2/plant', '/sub1/plant'])
    assert events == [('error', '2 publishers on /clock: /sub1/plant, /sub2/plant: '
                                'simulated time is ambiguous')]
    assert watch.on_publishers(['/sub1/plant', '/sub2/plant']) == []
    assert watch.fault(0.0) == '2 publishers on /clock (/sub1/plant, /sub2/plant)'
    assert watch.status(0.0)['clock_publishers'] == '/sub1/plant, /sub2/plant'
    assert watch.on_publishers(['/sub1/plant'])[0][0] == 'info'
    assert watch.fault(0.0) is None


@pytest.mark.parametrize('settle_s', [-1.0, float('nan'), 1])
def test_a_bad_settle_time_is_refused(settle_s):
    with pytest.raises(ValueError, match='settle_s'):
        ClockWatch(settle_s)
