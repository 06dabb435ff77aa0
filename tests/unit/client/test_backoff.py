"""Reconnect back-off: exponential growth, a cap, bounded jitter, reset."""

from __future__ import annotations

import random

import pytest

from client.backoff import Backoff, BackoffPolicy


def test_grows_exponentially_to_the_cap_without_jitter() -> None:
    backoff = Backoff(BackoffPolicy(initial=0.1, maximum=1.0, factor=2.0, jitter=0.0))
    delays = [backoff.next_delay() for _ in range(6)]
    assert delays == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.0, 1.0])


def test_jitter_stays_within_bounds_and_varies() -> None:
    policy = BackoffPolicy(initial=1.0, maximum=1.0, jitter=0.5)
    backoff = Backoff(policy, rng=random.Random(7))
    delays = [backoff.next_delay() for _ in range(200)]
    assert all(0.5 <= d <= 1.0 for d in delays)
    assert len({round(d, 6) for d in delays}) > 100  # clients do not reconnect in lockstep


def test_reset_starts_over() -> None:
    backoff = Backoff(BackoffPolicy(initial=0.1, jitter=0.0))
    for _ in range(5):
        backoff.next_delay()
    backoff.reset()
    assert backoff.next_delay() == pytest.approx(0.1)


def test_max_attempts_exhausts() -> None:
    backoff = Backoff(BackoffPolicy(max_attempts=2, jitter=0.0))
    assert not backoff.exhausted
    backoff.next_delay()
    backoff.next_delay()
    assert backoff.exhausted


def test_huge_attempt_does_not_overflow() -> None:
    policy = BackoffPolicy(initial=0.1, maximum=30.0)
    assert policy.base_delay(10_000) == 30.0


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"initial": 0.0}, "initial"),
        ({"maximum": 0.01}, "maximum"),
        ({"factor": 0.5}, "factor"),
        ({"jitter": 1.5}, "jitter"),
        ({"max_attempts": -1}, "max_attempts"),
    ],
)
def test_rejects_bad_policy(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        BackoffPolicy(**kwargs)  # type: ignore[arg-type]
