"""Real-server fixtures: ``facecast serve`` in a subprocess on 127.0.0.1, port 0 (see
:mod:`tests.support.live_server`)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest

from tests.support.live_server import (
    ServerProcess,
)


@pytest.fixture(scope="session")
def weights_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="session")
def dev_server(weights_cache: Path) -> Iterator[ServerProcess]:
    """Loopback, no tokens (dev mode), demo face and session, short hello timeout."""
    server = ServerProcess(
        ["--cache-dir", str(weights_cache)],
        env={
            "FACECAST_HELLO_TIMEOUT": "1.0",
            "FACECAST_SOURCE_IDLE_TIMEOUT": "10",
            # Uploaded test faces (4,631 vertices) take the worker-thread path.
            "FACECAST_OFFLOAD_VERTICES": "1000",
            "FACECAST_MAX_UPLOAD_BYTES": "1000000",
        },
    ).start()
    yield server
    server.stop()


@pytest.fixture
def spawn(weights_cache: Path) -> Iterator[Any]:
    """Start extra servers inside one test; all are stopped afterwards."""
    started: list[ServerProcess] = []

    def start(*args: str, env: Mapping[str, str] | None = None) -> ServerProcess:
        server = ServerProcess(["--cache-dir", str(weights_cache), *args], env or {}).start()
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()
