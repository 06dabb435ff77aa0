"""The held rule both load generators judge a step by, and the held prefix of a ramp."""

from __future__ import annotations

import pytest

from client.load.held import (
    FRAMES_FRACTION,
    HELD_FPS,
    HELD_FRACTION,
    HeldRule,
    StepFigures,
    held_prefix,
)

RAMP = HeldRule(max_p99_ms=100.0)
"""``facecast loadtest``'s rule at its default ``--max-p99-ms``."""
BENCH = HeldRule(count_frames=True)
SESSIONS = HeldRule(every_viewer=True, count_frames=True)


def test_a_step_at_the_bars_is_held_and_one_just_below_each_is_not() -> None:
    at_bars = StepFigures(100, 99, fps_median=HELD_FPS, latency_p99_ms=100.0)
    assert RAMP.holds(at_bars)
    assert not RAMP.holds(StepFigures(100, 99, fps_median=29.49, latency_p99_ms=100.0))
    assert not RAMP.holds(StepFigures(100, 98, fps_median=30.0, latency_p99_ms=100.0))
    assert not RAMP.holds(StepFigures(100, 100, fps_median=30.0, latency_p99_ms=100.1))


def test_a_ramp_step_without_a_latency_sample_is_not_held() -> None:
    assert not RAMP.holds(StepFigures(10, 10, fps_median=30.0, latency_p99_ms=None))


def test_latency_is_judged_only_when_a_bound_is_given() -> None:
    figures = StepFigures(10, 10, fps_median=30.0, frames=300.0, frames_due=300.0)
    assert BENCH.holds(figures)
    assert not HeldRule(max_p99_ms=1.0).holds(figures)


def test_the_bench_also_counts_gaps_and_frames_due() -> None:
    due = 10 * 30.0 * 10.0
    base = StepFigures(10, 10, fps_median=30.0, frames=due, frames_due=due)
    assert BENCH.holds(base)
    gappy = StepFigures(10, 10, fps_median=30.0, without_gap=0.98, frames=due, frames_due=due)
    assert not BENCH.holds(gappy)
    short = StepFigures(10, 10, fps_median=30.0, frames=0.97 * due, frames_due=due)
    assert not BENCH.holds(short)
    assert FRAMES_FRACTION == 0.98
    assert HELD_FRACTION == 0.99


def test_when_every_viewer_must_hold_one_slow_or_missing_viewer_fails_the_step() -> None:
    due = 4 * 30.0 * 10.0
    assert SESSIONS.holds(StepFigures(4, 4, frames=due, frames_due=due))
    assert not SESSIONS.holds(StepFigures(4, 4, below_held=1, frames=due, frames_due=due))
    assert not SESSIONS.holds(StepFigures(4, 3, frames=due, frames_due=due))
    # the median plays no part: the slowest session is what counts
    assert not SESSIONS.holds(
        StepFigures(4, 4, fps_median=30.0, below_held=1, frames=due, frames_due=due)
    )


@pytest.mark.parametrize(
    ("verdicts", "prefix"),
    [
        ([True, True, True], 3),
        ([False, True, True], None),
        ([True, True, False], 2),
        ([False, False], None),
    ],
)
def test_the_held_prefix_ends_at_the_first_step_not_held(
    verdicts: list[bool], prefix: int | None
) -> None:
    steps = [{"viewers": n, "held": h} for n, h in enumerate(verdicts, start=1)]
    assert held_prefix(steps) == prefix


def test_max_held_needs_every_smaller_step_held() -> None:
    steps = [{"viewers": v, "held": h} for v, h in [(500, False), (100, True), (300, True)]]
    assert held_prefix(steps, "viewers") == 300
    steps.append({"viewers": 1000, "held": True})  # a pass after a failure is noise
    assert held_prefix(steps, "viewers") == 300
    assert held_prefix([{"viewers": 100, "held": False}], "viewers") is None
