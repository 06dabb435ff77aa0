"""Fixtures of the fault tests: real ``facecast serve`` subprocesses on 127.0.0.1:0."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.faults import Spawn, start_server
from tests.support.live_server import ServerProcess


@pytest.fixture(scope="session")
def hard_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One weights cache for every server of the suite (the demo face is computed once)."""
    return tmp_path_factory.mktemp("faults-cache")


@pytest.fixture(scope="session")
def hard_server(hard_cache: Path) -> Iterator[ServerProcess]:
    """A dev-mode server (loopback, no tokens) shared by the tests that only talk to it."""
    server = start_server(hard_cache, env={"FACECAST_SOURCE_IDLE_TIMEOUT": "30"})
    yield server
    server.stop()


@pytest.fixture
def spawn(hard_cache: Path) -> Iterator[Spawn]:
    """Start dedicated servers inside one test (own config, own memory figures); all stopped."""
    started: list[ServerProcess] = []

    def start(*args: str, env: dict[str, str] | None = None) -> ServerProcess:
        server = start_server(hard_cache, *args, env=env)
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()
