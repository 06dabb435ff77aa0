"""Exponential reconnect back-off with jitter.

Attempt ``k`` (0-based) waits ``min(maximum, initial * factor**k)`` scaled by a random factor in
``[1 - jitter, 1]``. The jitter matters when a server restarts under load: without it every client
reconnects on the same beat and the server sees synchronised stampedes. Keeping the lower bound at
``1 - jitter`` (rather than "full jitter" down to 0) keeps a minimum spacing between attempts so
a down server is not hammered.

After a connection has stayed up, the caller calls :meth:`Backoff.reset` so the next loss starts
again from ``initial``.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field


@dataclass(frozen=True, slots=True)
class BackoffPolicy:
    """Parameters of the back-off (seconds).

    Attributes:
        initial: delay before the first retry.
        maximum: cap on any one delay.
        factor: growth per attempt, >= 1.
        jitter: fraction in [0, 1] by which a delay may be shortened at random.
        max_attempts: give up after this many consecutive failed attempts (None = never).
    """

    initial: float = 0.1
    maximum: float = 10.0
    factor: float = 2.0
    jitter: float = 0.5
    max_attempts: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.initial) and self.initial > 0):
            raise ValueError(f"initial must be a positive number of seconds, got {self.initial!r}")
        if not (math.isfinite(self.maximum) and self.maximum >= self.initial):
            raise ValueError(f"maximum must be >= initial, got {self.maximum!r}")
        if not (math.isfinite(self.factor) and self.factor >= 1):
            raise ValueError(f"factor must be >= 1, got {self.factor!r}")
        if not 0 <= self.jitter <= 1:
            raise ValueError(f"jitter must be in [0, 1], got {self.jitter!r}")
        if self.max_attempts is not None and self.max_attempts < 0:
            raise ValueError(f"max_attempts must be >= 0, got {self.max_attempts!r}")

    def base_delay(self, attempt: int) -> float:
        """The un-jittered delay of attempt ``attempt`` (0-based)."""
        if attempt < 0:
            raise ValueError(f"attempt must be >= 0, got {attempt}")
        # Compare exponents rather than computing factor**attempt, which overflows for long outages.
        if self.factor > 1 and attempt * math.log(self.factor) >= math.log(
            self.maximum / self.initial
        ):
            return self.maximum
        return min(self.maximum, self.initial * self.factor**attempt)


@dataclass(slots=True)
class Backoff:
    """A back-off sequence: ``next_delay()`` per failed attempt, ``reset()`` once connected.

    ``rng`` is injectable so tests are deterministic.
    """

    policy: BackoffPolicy = field(default_factory=BackoffPolicy)
    rng: random.Random = field(default_factory=random.Random)
    attempt: int = 0

    @property
    def exhausted(self) -> bool:
        """True once ``max_attempts`` consecutive attempts have failed."""
        limit = self.policy.max_attempts
        return limit is not None and self.attempt >= limit

    def next_delay(self) -> float:
        """Seconds to wait before the next attempt; advances the attempt counter."""
        base = self.policy.base_delay(self.attempt)
        self.attempt += 1
        return base * (1.0 - self.policy.jitter * self.rng.random())

    def reset(self) -> None:
        """Start over from ``initial`` (call after a successful connection)."""
        self.attempt = 0
