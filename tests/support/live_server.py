"""A real ``facecast serve`` in a subprocess on 127.0.0.1, port 0, and the client-side helpers
the tests use to talk to it.

The server is the real thing (uvicorn, websockets-sansio, the demo face); tests talk to it with
the ``websockets`` client library and ``httpx``. :class:`ServerProcess` reads the URL the server
prints and stops it with SIGINT (a normal shutdown).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Mapping
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from protocol.frame import FapFrame
from protocol.limits import SUBPROTOCOL
from protocol.messages import (
    Codec,
    DeltaFrame,
    FapMessage,
    MeshInfo,
    Message,
    SourceHello,
    Status,
    ViewerHello,
    Welcome,
)
from protocol.wire import decode, encode
from tests.support.paths import ROOT

START_TIMEOUT = 60.0


@dataclass
class ServerProcess:
    """One ``facecast serve`` subprocess."""

    args: list[str]
    env: Mapping[str, str] = field(default_factory=dict)
    proc: subprocess.Popen[str] | None = None
    url: str = ""
    base: str = ""
    ws: str = ""
    port: int = 0
    log: list[str] = field(default_factory=list)
    command: list[str] | None = None
    """What starts the server (default: this interpreter's ``-m server.cli.serve``)."""
    cwd: Path = ROOT
    _reader: threading.Thread | None = None

    def start(self) -> ServerProcess:
        # /metrics rendered on every scrape: tests read counters before and after an action
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "FACECAST_METRICS_CACHE": "0", **self.env}
        env.pop("FACECAST_CONFIG", None)
        command = self.command or [sys.executable, "-m", "server.cli.serve", "--port", "0"]
        self.proc = subprocess.Popen(
            [*command, "--host", "127.0.0.1", *self.args],
            cwd=self.cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        ready = threading.Event()

        def read() -> None:
            assert self.proc is not None
            assert self.proc.stdout is not None
            with self.proc.stdout:  # closed at the end of the output: the pipe is this thread's
                for line in self.proc.stdout:
                    self.log.append(line.rstrip("\n"))
                    if line.startswith("facecast serving: "):
                        self.url = line.split(": ", 1)[1].strip()
                        ready.set()
            ready.set()

        self._reader = threading.Thread(target=read, daemon=True)
        self._reader.start()
        if not ready.wait(START_TIMEOUT) or not self.url:
            self.stop()
            raise RuntimeError("server did not start:\n" + "\n".join(self.log[-40:]))
        self.base = self.url.split("?")[0].rstrip("/")  # "/" alone with --no-demo
        self.port = int(self.base.rsplit(":", 1)[1])
        self.ws = "ws" + self.base.removeprefix("http")  # https: wss
        return self

    def rss(self) -> int:
        assert self.proc is not None
        return int(psutil.Process(self.proc.pid).memory_info().rss)

    def stop(self, timeout: float = 20.0) -> int:
        """SIGINT (uvicorn's graceful shutdown), then wait; returns the exit code."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self._reader is not None:
            self._reader.join(5)
        return int(self.proc.returncode or 0)

    def logged(self, text: str) -> bool:
        return any(text in line for line in self.log)


def http_client(server: ServerProcess, token: str | None = None) -> httpx.Client:
    """An HTTP client of ``server``'s API, sending ``token`` as a bearer token when given
    (no proxy from the environment; a minute per request: uploads compute weights)."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=server.base, trust_env=False, timeout=60, headers=headers)


# --- protocol helpers ------------------------------------------------------------------------
def ws_connect(url: str, **kwargs: Any) -> Any:
    kwargs.setdefault("subprotocols", [SUBPROTOCOL])
    kwargs.setdefault("compression", None)
    kwargs.setdefault("proxy", None)
    kwargs.setdefault("max_size", 64 * 1024 * 1024)
    kwargs.setdefault("open_timeout", 10)
    return connect(url, **kwargs)


async def recv_message(ws: ClientConnection, seconds: float = 5.0) -> Message:
    data = await asyncio.wait_for(ws.recv(), seconds)
    assert isinstance(data, bytes), "protocol v1 messages are binary"
    return decode(data)


async def recv_until(ws: ClientConnection, kind: type[Any], seconds: float = 5.0) -> Any:
    """The next message of type ``kind``, skipping others (status, ...)."""
    deadline = time.monotonic() + seconds
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"no {kind.__name__} within {seconds} s")
        msg = await recv_message(ws, remaining)
        if isinstance(msg, kind):
            return msg


async def close_code(ws: ClientConnection, seconds: float = 5.0) -> int | None:
    """Read until the server closes; the close code it sent."""
    try:
        async with asyncio.timeout(seconds):
            while True:
                await ws.recv()
    except ConnectionClosed as exc:
        return exc.rcvd.code if exc.rcvd is not None else None


def frame(number: int, jaw: float = 0.0, t: float | None = None) -> FapFrame:
    """A frame whose values identify it: open_jaw and head yaw follow ``number``."""
    return FapFrame.from_mapping(
        {3: jaw or float(10 + number % 400), 49: float(100 * (number % 50)), 31: 50.0},
        number=number,
        timestamp=t if t is not None else time.time(),
    )


@asynccontextmanager
async def source(
    server: ServerProcess,
    session: str,
    fps: float = 30.0,
    token: str | None = None,
    **kwargs: Any,
) -> AsyncIterator[ClientConnection]:
    async with ws_connect(f"{server.ws}/ws/source", **kwargs) as ws:
        await ws.send(encode(SourceHello(session, fps, token)))
        welcome = await recv_until(ws, Welcome)
        assert welcome.session == session
        yield ws


@asynccontextmanager
async def viewer(
    server: ServerProcess,
    session: str,
    codec: Codec = Codec.F32,
    mesh: str | None = None,
    compact: bool = False,
    token: str | None = None,
    **kwargs: Any,
) -> AsyncIterator[tuple[ClientConnection, MeshInfo]]:
    async with ws_connect(f"{server.ws}/ws/viewer", **kwargs) as ws:
        await ws.send(encode(ViewerHello(session, mesh, codec, token, compact)))
        info = await recv_until(ws, MeshInfo)
        yield ws, info
        # Read what is still queued: a client that stopped reading cannot see the server's
        # close frame, and would wait out its close timeout.
        # A live session never goes quiet, so the loop ends on its own deadline. (Not an
        # asyncio.timeout() around wait_for(): on Python 3.11 wait_for can swallow the outer
        # cancellation when its message arrives at the same moment, and the loop never ends.)
        deadline = time.monotonic() + 0.5
        with contextlib.suppress(Exception):
            while time.monotonic() < deadline:
                await asyncio.wait_for(ws.recv(), 0.05)


async def send_frames(ws: ClientConnection, numbers: range, fps: float, jaw: float = 0.0) -> None:
    """Send frames paced on a monotonic deadline."""
    start = time.monotonic()
    for i, n in enumerate(numbers):
        await ws.send(encode(FapMessage(frame(n, jaw))))
        delay = start + (i + 1) / fps - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)


async def collect_deltas(
    ws: ClientConnection, last: int, seconds: float = 10.0
) -> tuple[list[DeltaFrame], list[Status]]:
    """Delta frames until frame number ``last`` arrives (statuses on the side)."""
    deltas: list[DeltaFrame] = []
    statuses: list[Status] = []
    deadline = time.monotonic() + seconds
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"frame {last} did not arrive within {seconds} s")
        msg = await recv_message(ws, remaining)
        if isinstance(msg, DeltaFrame):
            deltas.append(msg)
            if msg.number >= last:
                return deltas, statuses
        elif isinstance(msg, Status):
            statuses.append(msg)


def demo_face() -> Any:
    from server.core.face import Face

    return Face.demo()


def f32(payload: bytes, vertices: int) -> np.ndarray[Any, np.dtype[np.float32]]:
    return np.frombuffer(payload, dtype="<f4").reshape(vertices, 3)
