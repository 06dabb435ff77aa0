"""The loop watch logs every stall, not only a new worst one (at most a line a second)."""

from __future__ import annotations

import asyncio
import logging
import time
from types import SimpleNamespace
from typing import Any

import pytest

from server.hub.metrics import Metrics
from server.web.lifecycle import watch_loop


def _block(seconds: float) -> None:
    """Hold the event loop, as CPU work on it would."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


async def test_a_smaller_stall_after_a_bigger_one_is_still_logged(
    caplog: pytest.LogCaptureFixture,
) -> None:
    state: Any = SimpleNamespace(metrics=Metrics(), loop_lag_max=0.0)
    watcher = asyncio.create_task(watch_loop(state))
    try:
        with caplog.at_level(logging.WARNING, logger="server.web.lifecycle"):
            await asyncio.sleep(0.25)
            _block(0.4)
            await asyncio.sleep(1.3)  # past the one-line-a-second limit
            _block(0.2)  # smaller than the worst so far
            await asyncio.sleep(0.3)
    finally:
        watcher.cancel()
    stalls = [r.getMessage() for r in caplog.records if "event loop stalled" in r.getMessage()]
    assert len(stalls) == 2, stalls
    assert state.loop_lag_max >= 0.3
