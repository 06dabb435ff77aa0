"""Browser fixtures: Debian Chromium through Playwright, a real server (see
:mod:`tests.support.browser`)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support import camera
from tests.support.browser import (
    CHROMIUM,
    Browser,
    FapSource,
    Server,
    launch,
    start_server,
    stop_server,
)


@pytest.fixture(scope="session")
def chromium() -> Path:
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is absent: apt-get install chromium (make system-packages)")
    return CHROMIUM


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """``facecast serve`` with the demo face and the looping demo session."""
    srv = start_server(tmp_path_factory.mktemp("facecast-cache"))
    try:
        yield srv
    finally:
        stop_server(srv)


@pytest.fixture(scope="session")
def face_y4m(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The face video Chromium's fake camera plays (see :mod:`tests.support.camera`)."""
    return camera.face_y4m(tmp_path_factory.mktemp("camera"))


@pytest.fixture(scope="session")
def playwright(chromium: Path) -> Iterator[Any]:
    """One Playwright driver per test session (the sync API allows one per thread)."""
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    try:
        yield pw
    finally:
        pw.stop()


@pytest.fixture(scope="session")
def browser(playwright: Any, chromium: Path) -> Iterator[Browser]:
    b = launch(playwright, chromium)
    try:
        yield b
    finally:
        b.close_pages()
        b.browser.close()


@pytest.fixture
def pages(browser: Browser) -> Iterator[Browser]:
    """The session's browser; the pages a test opens are closed after it."""
    try:
        yield browser
    finally:
        browser.close_pages()


@pytest.fixture
def fap_source(server: Server) -> Iterator[Any]:
    """``fap_source(session)`` opens a :class:`FapSource`; all are closed after the test."""
    opened: list[FapSource] = []

    def make(session: str, fps: float = 20.0) -> FapSource:
        src = FapSource(server.ws, session, fps)
        opened.append(src)
        return src

    try:
        yield make
    finally:
        for src in opened:
            src.close()
