"""The built-in demo source publishes each frame number once, whatever the timer granularity."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from server import demo_animation
from server.demo_animation import DemoAnimation, drive


class _Lease:
    active = True


class _Hub:
    def __init__(self, limit: int) -> None:
        self.numbers: list[int] = []
        self.limit = limit

    def attach_source(self, *args: Any, **kwargs: Any) -> _Lease:
        return _Lease()

    def publish(self, lease: _Lease, frame: Any, now: float) -> bool:
        self.numbers.append(frame.number)
        if len(self.numbers) >= self.limit:
            raise asyncio.CancelledError
        return True


@pytest.mark.parametrize("early", [0.0, 0.0005, 0.001])
async def test_a_timer_that_fires_early_never_repeats_a_frame(
    monkeypatch: pytest.MonkeyPatch, early: float
) -> None:
    clock = [100.0]

    async def sleep(seconds: float) -> None:
        # wakes ``early`` seconds before the deadline, as a millisecond-resolution timer can
        clock[0] += max(0.0, seconds - early)

    monkeypatch.setattr(f"{demo_animation.__name__}.time.monotonic", lambda: clock[0])
    monkeypatch.setattr(f"{demo_animation.__name__}.asyncio.sleep", sleep)
    hub = _Hub(limit=90)
    with pytest.raises(asyncio.CancelledError):
        await drive(hub, "demo", DemoAnimation(30.0))  # type: ignore[arg-type]
    assert hub.numbers == list(range(90))
    assert clock[0] - 100.0 == pytest.approx(89 / 30.0, abs=0.002)
