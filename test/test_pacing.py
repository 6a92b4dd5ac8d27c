"""The tick loops' pacing: deadlines at a real-time factor, unpaced, and no catch-up burst."""

import pytest
from subdive_ros.control.pacing import WallPacer


class FakeClock:
    """A monotonic clock the test moves by hand [s]."""

    def __init__(self):
        self.now_s = 100.0

    def __call__(self):
        return self.now_s


def test_ticks_are_paced_at_the_real_time_factor():
    clock = FakeClock()
    pacer = WallPacer(clock)
    assert pacer.delay_s(100_000_000, 20.0) == pytest.approx(0.005)  # 0.1 s at 20x
    clock.now_s += 0.002
    assert pacer.delay_s(100_000_000, 20.0) == pytest.approx(0.008)  # the deadline holds


def test_unpaced_never_waits():
    pacer = WallPacer(FakeClock())
    assert [pacer.delay_s(100_000_000, 0.0) for _ in range(3)] == [0.0, 0.0, 0.0]


def test_a_loop_behind_starts_again_from_now_without_a_burst():
    clock = FakeClock()
    pacer = WallPacer(clock)
    clock.now_s += 1.0  # descheduled for a second: 20 ticks late at 20x
    assert pacer.delay_s(100_000_000, 20.0) == 0.0
    assert pacer.delay_s(100_000_000, 20.0) == pytest.approx(0.005)
