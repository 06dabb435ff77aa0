"""Rates on the hot path: a per-second meter for reports and a token bucket for sources.

Both are O(1) per event and allocate nothing: they run once per frame and viewer.
"""

from __future__ import annotations

import time


class RateMeter:
    """Events per second over the last completed one-second bucket (cheap enough per send)."""

    __slots__ = ("_bucket", "_count", "_last")

    def __init__(self) -> None:
        self._bucket = 0
        self._count = 0
        self._last = 0

    def tick(self, now: float, n: int = 1) -> None:
        bucket = int(now)
        if bucket != self._bucket:
            self._last = self._count if bucket == self._bucket + 1 else 0
            self._bucket = bucket
            self._count = 0
        self._count += n

    def rate(self, now: float) -> float:
        bucket = int(now)
        if bucket == self._bucket:
            return float(self._last)
        if bucket == self._bucket + 1:
            return float(self._count)
        return 0.0


class RateLimiter:
    """Token bucket for one source: ``rate`` frames/s sustained, ``burst`` at once.

    Frames over the budget are dropped. ``abusive`` turns True when drops persist: each drop
    adds one to a score that drains at ``rate`` per second, and the source is closed once the
    score passes ``2 × rate + 10`` (a short burst over budget is only trimmed, a sustained flood
    well above the declared rate is cut off within a fraction of a second).
    """

    __slots__ = ("_last", "_score", "_tokens", "burst", "rate")

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = rate
        self.burst = burst
        self._tokens = burst
        self._score = 0.0
        self._last = time.monotonic()

    def allow(self, now: float) -> bool:
        elapsed = max(0.0, now - self._last)
        self._last = now
        self._tokens = min(self.burst, self._tokens + elapsed * self.rate)
        self._score = max(0.0, self._score - elapsed * self.rate)
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self._score += 1.0
        return False

    @property
    def abusive(self) -> bool:
        return self._score > 2.0 * self.rate + 10.0
