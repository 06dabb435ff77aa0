"""The built-in demo source publishes each frame number once, whatever the timer granularity."""

from __future__ import annotations

import asyncio
import logging
from typing import Any

import pytest

from server.hub import demo_source as demo_animation
from server.hub.demo_source import DemoAnimation, drive
from server.hub.hub import HubFullError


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


class _FullHub(_Hub):
    """Full for the first ``full_ticks`` attaches (every slot busy), then room again."""

    def __init__(self, limit: int, full_ticks: int) -> None:
        super().__init__(limit)
        self.full_ticks = full_ticks
        self.attaches = 0

    def attach_source(self, *args: Any, **kwargs: Any) -> _Lease:
        self.attaches += 1
        if self.attaches <= self.full_ticks:
            raise HubFullError("the server already runs 2 sessions")
        return _Lease()


async def test_a_full_hub_pauses_the_demo_and_it_resumes(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger=demo_animation.__name__)
    clock = [0.0]

    async def sleep(seconds: float) -> None:
        clock[0] += seconds

    monkeypatch.setattr(f"{demo_animation.__name__}.time.monotonic", lambda: clock[0])
    monkeypatch.setattr(f"{demo_animation.__name__}.asyncio.sleep", sleep)
    hub = _FullHub(limit=10, full_ticks=5)
    with pytest.raises(asyncio.CancelledError):
        await drive(hub, "demo", DemoAnimation(30.0))  # type: ignore[arg-type]
    assert hub.attaches == 6  # tried on every tick, then kept its lease
    assert hub.numbers == list(range(5, 15))  # it went on with the clock's frames
    assert caplog.text.count("demo paused in session demo") == 1
    assert "demo resumed in session demo" in caplog.text
