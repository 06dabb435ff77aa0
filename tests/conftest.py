"""Shared fixtures: where the read-only reference data lives, and skips when it is absent."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = Path(os.environ.get("FACECAST_SHARED", ROOT.parent / "shared"))
REALDATA = SHARED / "realdata"
SPEC = SHARED / "spec"


@pytest.fixture(scope="session", autouse=True)
def no_standby_weights_process() -> Iterator[None]:
    """Servers the tests start keep no standby upload child (``weights_standby``) unless a
    test asks for one: each costs ~0.8 s of a core and ~190 MB while it idles, and the suite
    starts about a hundred servers. Its own tests set FACECAST_WEIGHTS_STANDBY=1."""
    before = os.environ.get("FACECAST_WEIGHTS_STANDBY")
    os.environ.setdefault("FACECAST_WEIGHTS_STANDBY", "0")
    yield
    if before is None:
        os.environ.pop("FACECAST_WEIGHTS_STANDBY", None)


@pytest.fixture(scope="session")
def realdata() -> Path:
    """The read-only reference data folder (``REALDATA``; ``FACECAST_SHARED`` moves it); the test
    is skipped (with the reason) when it is absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"reference data folder {REALDATA} is absent (set FACECAST_SHARED)")
    return REALDATA


@pytest.fixture(scope="session")
def spec_dir() -> Path:
    """The read-only reference spec tables (``SPEC``); skipped when absent."""
    if not SPEC.is_dir():
        pytest.skip(f"spec folder {SPEC} is absent (set FACECAST_SHARED)")
    return SPEC


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Run the browser tests last.

    Playwright's sync API keeps an asyncio event loop running in the main thread for as long as
    its session-scoped fixture lives; any pytest-asyncio test collected after it would then fail
    with "Runner.run() cannot be called from a running event loop".
    """
    browser_dir = ROOT / "tests" / "browser"
    items.sort(key=lambda item: Path(str(item.fspath)).is_relative_to(browser_dir))
