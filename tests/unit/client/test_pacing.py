"""The pacer keeps absolute deadlines: overshoots do not accumulate (fake clock, no timing)."""

from __future__ import annotations

import math
import random

import pytest

from client.pacing import Pacer, measure_drift


class FakeClock:
    """A monotonic clock whose sleeps overshoot by a random 0..``overshoot`` seconds."""

    def __init__(self, overshoot: float = 0.002, seed: int = 1) -> None:
        self.now = 1000.0
        self.overshoot = overshoot
        self.rng = random.Random(seed)
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    async def sleep(self, seconds: float) -> None:
        assert seconds >= 0
        self.sleeps.append(seconds)
        self.now += seconds + self.rng.uniform(0.0, self.overshoot)

    def work(self, seconds: float) -> None:
        self.now += seconds


async def test_drift_stays_bounded_over_a_long_run() -> None:
    clock = FakeClock(overshoot=0.002)
    stats = await measure_drift(20_000, 300.0, clock=clock, sleep=clock.sleep)
    assert stats.frames == 20_000
    # Each wake-up is late by at most one overshoot, never by the sum of them.
    assert 0.0 <= stats.drift <= 0.002
    assert stats.max_late <= 0.002
    assert stats.achieved_fps == pytest.approx(300.0, rel=1e-4)
    assert stats.resyncs == 0


async def test_naive_sleep_would_have_drifted() -> None:
    """Control: the same clock with relative sleeps drifts by frames × mean overshoot."""
    clock = FakeClock(overshoot=0.002)
    start = clock()
    for _ in range(3000):
        await clock.sleep(1 / 300)
    naive_drift = (clock() - start) - 3000 / 300
    assert naive_drift > 1.0  # ≈ 3000 × 1 ms
    clock2 = FakeClock(overshoot=0.002)
    stats = await measure_drift(3000, 300.0, clock=clock2, sleep=clock2.sleep)
    assert stats.drift < naive_drift / 100


async def test_overshoot_shortens_the_next_wait() -> None:
    clock = FakeClock(overshoot=0.0)
    pacer = Pacer(10.0, clock=clock)
    await pacer.tick(clock.sleep)  # frame 0 at t0, no sleep
    assert clock.sleeps == []
    clock.work(0.03)  # sending took 30 ms
    await pacer.tick(clock.sleep)
    assert clock.sleeps[-1] == pytest.approx(0.07)
    clock.work(0.15)  # a hiccup past the next deadline: no sleep, go at once
    await pacer.tick(clock.sleep)
    assert len(clock.sleeps) == 1
    assert pacer.deadline() == pytest.approx(1000.0 + 0.3)


async def test_far_behind_re_anchors_instead_of_bursting() -> None:
    clock = FakeClock(overshoot=0.0)
    pacer = Pacer(30.0, clock=clock, max_lag=0.5)
    for _ in range(3):
        await pacer.tick(clock.sleep)
    clock.work(5.0)  # e.g. a reconnect
    await pacer.tick(clock.sleep)
    assert pacer.stats().resyncs == 1
    # The next frame is a full period after the late one, not due immediately.
    assert pacer.delay() == pytest.approx(1 / 30)


def test_stats_before_any_tick() -> None:
    stats = Pacer(30.0, clock=lambda: 0.0).stats()
    assert stats.frames == 0
    assert stats.achieved_fps == 0.0
    assert stats.as_dict()["target_fps"] == 30.0


@pytest.mark.parametrize("fps", [0.0, -1.0, math.inf, math.nan])
def test_rejects_bad_fps(fps: float) -> None:
    with pytest.raises(ValueError, match="fps"):
        Pacer(fps)


async def test_measure_drift_is_bounded() -> None:
    with pytest.raises(ValueError, match="frames"):
        await measure_drift(0, 30.0)
