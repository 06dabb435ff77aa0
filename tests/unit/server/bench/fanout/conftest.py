"""The fake clock of the load worker's tests (:mod:`tests.support.fanout`)."""

from __future__ import annotations

import pytest

import server.bench.fanout.worker as worker
from tests.support.fanout import FakeClock


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> FakeClock:
    """The worker module's ``time``, replaced by a clock the test sets."""
    fake = FakeClock()
    monkeypatch.setattr(worker, "time", fake)
    return fake
