"""Frame pacing against absolute monotonic deadlines, so long streams do not drift.

``sleep(1 / fps)`` after each frame accumulates every overshoot of the sleep, the time spent
sending and any scheduler hiccup: after 3,000 frames the stream is seconds late. :class:`Pacer`
instead computes frame ``i``'s deadline as ``t0 + i / fps`` on ``time.monotonic`` and sleeps until
that instant, so an overshoot on one frame shortens the next wait instead of pushing every later
frame back. The error of frame ``i`` is just the lateness of that one wake-up (bounded by the
sleep granularity), independent of ``i``.

When the caller falls far behind (a reconnect, a suspended laptop) the pacer does not burst the
backlog out at full speed: once a frame is more than ``max_lag`` seconds late it re-anchors ``t0``
on the present frame and counts a *resync*; the drift figure is measured within one anchor.

The clock and the sleep are injectable, so tests drive the pacer with a fake clock and assert on
the schedule without timing anything.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

Clock = Callable[[], float]
"""A monotonic clock in seconds."""

AsyncSleep = Callable[[float], Awaitable[object]]
"""An ``asyncio.sleep``-like coroutine function taking seconds."""


@dataclass(frozen=True, slots=True)
class PacerStats:
    """What a pacer measured, all times in seconds.

    Attributes:
        frames: ticks taken.
        elapsed: from ``t0`` of the first anchor to the last tick.
        achieved_fps: ``(frames - 1) / elapsed`` (0 with fewer than two ticks).
        target_fps: the rate the pacer was asked for.
        drift: lateness of the last tick against its deadline (positive = late); with absolute
            deadlines this stays at the sleep granularity however long the run.
        mean_late: mean lateness over all ticks.
        max_late: worst lateness of one tick.
        resyncs: times the schedule was re-anchored after falling more than ``max_lag`` behind.
    """

    frames: int
    elapsed: float
    achieved_fps: float
    target_fps: float
    drift: float
    mean_late: float
    max_late: float
    resyncs: int

    def as_dict(self) -> dict[str, float | int]:
        return {
            "frames": self.frames,
            "elapsed_s": self.elapsed,
            "achieved_fps": self.achieved_fps,
            "target_fps": self.target_fps,
            "drift_s": self.drift,
            "mean_late_s": self.mean_late,
            "max_late_s": self.max_late,
            "resyncs": self.resyncs,
        }


class Pacer:
    """Hands out frame slots at ``fps`` per second on absolute deadlines ``t0 + i / fps``.

    Use :meth:`tick` in async code (it sleeps until the next deadline and returns the frame
    index), or :meth:`delay` + :meth:`mark` when the caller sleeps itself.

    Args:
        fps: frames per second, > 0 and finite.
        clock: monotonic clock in seconds (default ``time.monotonic``).
        max_lag: seconds of lateness after which the schedule is re-anchored rather than caught
            up by sending the backlog back to back; ``math.inf`` never re-anchors.
    """

    def __init__(self, fps: float, *, clock: Clock = time.monotonic, max_lag: float = 1.0) -> None:
        if not math.isfinite(fps) or fps <= 0:
            raise ValueError(f"fps must be a positive finite number, got {fps!r}")
        if not max_lag > 0:
            raise ValueError(f"max_lag must be positive, got {max_lag!r}")
        self.fps = float(fps)
        self.period = 1.0 / self.fps
        self._clock = clock
        self._max_lag = max_lag
        self._t0: float | None = None
        self._first_t0: float | None = None
        self._index = 0  # frames since the current anchor
        self._frames = 0
        self._late_sum = 0.0
        self._max_late = 0.0
        self._last_late = 0.0
        self._last_tick: float | None = None
        self._resyncs = 0

    def start(self, now: float | None = None) -> None:
        """Anchor frame 0 at ``now`` (default: the clock). Called implicitly by the first tick."""
        t = self._clock() if now is None else now
        self._t0 = t
        self._first_t0 = t
        self._index = 0

    @property
    def frames(self) -> int:
        """Ticks taken so far."""
        return self._frames

    def deadline(self, index: int | None = None) -> float:
        """Monotonic time at which frame ``index`` (default: the next one) is due."""
        if self._t0 is None:
            self.start()
        assert self._t0 is not None
        i = self._index if index is None else index
        return self._t0 + i * self.period

    def delay(self) -> float:
        """Seconds until the next frame is due (<= 0 when it is already due)."""
        return self.deadline() - self._clock()

    def mark(self) -> int:
        """Record that the next frame goes out now; return its overall index (0-based)."""
        if self._t0 is None:
            self.start()
        assert self._t0 is not None
        now = self._clock()
        late = now - (self._t0 + self._index * self.period)
        if late > self._max_lag:
            # Re-anchor on this frame: sending the backlog back to back would be a burst the
            # server and the viewers see as one frame anyway.
            self._t0 = now - self._index * self.period
            self._resyncs += 1
            late = 0.0
        self._late_sum += late
        self._max_late = max(self._max_late, late)
        self._last_late = late
        self._last_tick = now
        self._index += 1
        self._frames += 1
        return self._frames - 1

    async def tick(self, sleep: AsyncSleep = asyncio.sleep) -> int:
        """Sleep until the next deadline, then :meth:`mark` it; returns the frame index."""
        wait = self.delay()
        if wait > 0:
            await sleep(wait)
        return self.mark()

    def stats(self) -> PacerStats:
        """Figures so far (see :class:`PacerStats`)."""
        frames = self._frames
        elapsed = 0.0
        if self._last_tick is not None and self._first_t0 is not None:
            elapsed = self._last_tick - self._first_t0
        achieved = (frames - 1) / elapsed if frames > 1 and elapsed > 0 else 0.0
        return PacerStats(
            frames=frames,
            elapsed=elapsed,
            achieved_fps=achieved,
            target_fps=self.fps,
            drift=self._last_late,
            mean_late=self._late_sum / frames if frames else 0.0,
            max_late=self._max_late,
            resyncs=self._resyncs,
        )


async def measure_drift(
    frames: int, fps: float, *, clock: Clock = time.monotonic, sleep: AsyncSleep = asyncio.sleep
) -> PacerStats:
    """Pace ``frames`` empty ticks at ``fps`` and return the stats (the replay drift benchmark).

    Bounded: ``frames`` must be in 1..1,000,000.
    """
    if not 1 <= frames <= 1_000_000:
        raise ValueError(f"frames must be in 1..1000000, got {frames}")
    pacer = Pacer(fps, clock=clock, max_lag=math.inf)
    for _ in range(frames):
        await pacer.tick(sleep)
    return pacer.stats()
