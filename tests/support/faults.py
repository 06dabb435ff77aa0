"""Helpers shared by the fault tests: CI/long-form scale, servers, probes, raw sockets.

Servers are real ``facecast serve`` subprocesses on 127.0.0.1, port 0
(:class:`tests.support.live_server.ServerProcess`). Everything that
loops is bounded in count and time.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import httpx
import psutil
import pytest

from protocol.limits import SUBPROTOCOL
from tests.support.live_server import ServerProcess

ROOT = Path(__file__).resolve().parents[2]

SLOW = os.environ.get("FACECAST_SLOW", "") == "1"
"""Long forms run only with FACECAST_SLOW=1 (hours of CPU otherwise wasted in CI)."""

long_form = pytest.mark.skipif(not SLOW, reason="long form: set FACECAST_SLOW=1")
"""Mark a test as the long form of a fault test (skipped by default)."""

Spawn = Callable[..., ServerProcess]
"""The ``spawn`` fixture: start another server for one test (stopped at its end)."""

T = TypeVar("T")


def scale(ci: T, long: T) -> T:
    """``long`` when FACECAST_SLOW=1, else ``ci``."""
    return long if SLOW else ci


MIN_FPS = 29.5
MAX_GAP_MS = 100.0
"""Longest wait between two frames a well-behaved viewer may see while an attack runs."""
"""Frame rate every well-behaved viewer keeps while the source sends 30 fps."""


# --- servers -----------------------------------------------------------------------------------
def start_server(cache: Path, *args: str, env: dict[str, str] | None = None) -> ServerProcess:
    """A started ``facecast serve`` on 127.0.0.1:0 (short hello timeout unless overridden)."""
    merged = {"FACECAST_HELLO_TIMEOUT": "2.0", **(env or {})}
    return ServerProcess(["--cache-dir", str(cache), *args], merged).start()


def http(server: ServerProcess) -> httpx.Client:
    return httpx.Client(base_url=server.base, timeout=10.0, trust_env=False)


def sessions(server: ServerProcess) -> dict[str, dict[str, Any]]:
    """``/api/sessions`` keyed by session id."""
    with http(server) as client:
        response = client.get("/api/sessions")
    response.raise_for_status()
    return {s["id"]: s for s in response.json()}


def session_detail(server: ServerProcess, session: str) -> dict[str, Any]:
    """``/api/sessions/{id}``: the snapshot with the per-viewer list (sent, drops)."""
    with http(server) as client:
        response = client.get(f"/api/sessions/{session}")
    response.raise_for_status()
    data: dict[str, Any] = response.json()
    return data


def healthz(server: ServerProcess) -> dict[str, Any]:
    with http(server) as client:
        response = client.get("/healthz")
    response.raise_for_status()
    data: dict[str, Any] = response.json()
    return data


_SAMPLE = re.compile(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{[^}]*\})?\s+(\S+)$")


def metric(server: ServerProcess, name: str, **labels: str) -> float:
    """Sum of the samples of ``name`` whose labels include ``labels`` (0 when absent)."""
    with http(server) as client:
        text = client.get("/metrics").text
    total = 0.0
    for line in text.splitlines():
        match = _SAMPLE.match(line)
        if match is None or match.group(1) != name:
            continue
        got = dict(re.findall(r'(\w+)="([^"]*)"', match.group(2) or ""))
        if all(got.get(k) == v for k, v in labels.items()):
            total += float(match.group(3))
    return total


def process(server: ServerProcess) -> psutil.Process:
    assert server.proc is not None
    return psutil.Process(server.proc.pid)


def alive(server: ServerProcess) -> bool:
    return server.proc is not None and server.proc.poll() is None


def settle(predicate: Any, timeout: float = 10.0, interval: float = 0.1) -> bool:
    """Poll ``predicate()`` until true or ``timeout`` (blocking; used outside event loops)."""
    deadline = time.monotonic() + timeout
    event = threading.Event()
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return False
        event.wait(interval)


# --- the out-of-process probe ------------------------------------------------------------------
@dataclass
class Probe:
    """``tests.support.probe`` in a subprocess: a 30 fps source and N counting viewers."""

    server: ServerProcess
    session: str
    viewers: int
    seconds: float
    fps: float = 30.0
    warmup: float = 1.0
    proc: subprocess.Popen[str] | None = None
    lines: list[str] = field(default_factory=list)
    _reader: threading.Thread | None = None
    _ready: threading.Event = field(default_factory=threading.Event)

    def start(self, timeout: float = 60.0) -> Probe:
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tests.support.probe",
                "--ws",
                self.server.ws,
                "--session",
                self.session,
                "--viewers",
                str(self.viewers),
                "--seconds",
                str(self.seconds),
                "--fps",
                str(self.fps),
                "--warmup",
                str(self.warmup),
            ],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

        def read() -> None:
            assert self.proc is not None
            assert self.proc.stdout is not None
            with self.proc.stdout:  # closed at the end of the output: the pipe is this thread's
                for line in self.proc.stdout:
                    self.lines.append(line.rstrip("\n"))
                    if line.strip() == "ready":
                        self._ready.set()
            self._ready.set()

        self._reader = threading.Thread(target=read, daemon=True)
        self._reader.start()
        if not self._ready.wait(timeout) or "ready" not in self.lines:
            self.kill()
            raise RuntimeError("probe did not get ready:\n" + "\n".join(self.lines[-30:]))
        return self

    def stop(self) -> None:
        """End the run now (the figures cover what ran so far)."""
        assert self.proc is not None
        assert self.proc.stdin is not None
        with contextlib.suppress(OSError):
            self.proc.stdin.write("stop\n")
            self.proc.stdin.flush()

    def result(self, timeout: float | None = None) -> dict[str, Any]:
        assert self.proc is not None
        self.proc.wait(timeout if timeout is not None else self.seconds + 60)
        if self._reader is not None:
            self._reader.join(10)
        self._close_stdin()
        for line in reversed(self.lines):
            if line.startswith("{"):
                data: dict[str, Any] = json.loads(line)
                return data
        raise RuntimeError("probe printed no result:\n" + "\n".join(self.lines[-30:]))

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self._close_stdin()

    def _close_stdin(self) -> None:
        if self.proc is not None and self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()


def assert_fps(
    result: dict[str, Any], minimum: float = MIN_FPS, max_gap_ms: float | None = None
) -> None:
    """Every probe viewer kept ``minimum`` fps (and the source really sent ~30 fps)."""
    assert result["source_fps"] >= minimum, f"the probe's source itself fell behind: {result}"
    first, last = result["window"]
    assert result["source_late"] <= 0.1 * (last - first + 1), (
        f"the test machine starved the probe's source ({result['source_late']} late frames): "
        "the figure would say nothing about the server"
    )
    slow = [v for v in result["viewers"] if v["fps"] < minimum]
    assert not slow, (
        f"{len(slow)} of {len(result['viewers'])} well-behaved viewers fell below {minimum} fps "
        f"(min {result['min_fps']}, median {result['median_fps']}): {slow[:5]}"
    )
    if max_gap_ms is not None:
        gappy = [v for v in result["viewers"] if v["max_gap_ms"] > max_gap_ms]
        assert not gappy, (
            f"{len(gappy)} well-behaved viewers waited more than {max_gap_ms:g} ms for a frame "
            f"(worst {result['max_gap_ms']} ms): {gappy[:5]}"
        )


# --- raw WebSocket over a plain socket -----------------------------------------------------------
def ws_frame(payload: bytes, opcode: int = 0x2, *, mask: bool = True, fin: bool = True) -> bytes:
    """One client WebSocket frame (RFC 6455 §5.2), masked as clients must."""
    head = bytes([(0x80 if fin else 0) | opcode])
    length = len(payload)
    bit = 0x80 if mask else 0
    if length < 126:
        head += bytes([bit | length])
    elif length < 1 << 16:
        head += bytes([bit | 126]) + struct.pack("!H", length)
    else:
        head += bytes([bit | 127]) + struct.pack("!Q", length)
    if not mask:
        return head + payload
    key = os.urandom(4)
    masked = bytes(b ^ key[i % 4] for i, b in enumerate(payload))
    return head + key + masked


@contextmanager
def raw_ws(
    port: int,
    path: str,
    *,
    subprotocol: str | None = SUBPROTOCOL,
    rcvbuf: int | None = None,
    timeout: float = 10.0,
) -> Iterator[tuple[socket.socket, bytes]]:
    """A WebSocket handshake done by hand; yields the socket and the HTTP response head."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf is not None:
        # before connect, so the advertised window starts small
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.settimeout(timeout)
    try:
        sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        lines = [
            f"GET {path} HTTP/1.1",
            f"Host: 127.0.0.1:{port}",
            "Upgrade: websocket",
            "Connection: Upgrade",
            f"Sec-WebSocket-Key: {key}",
            "Sec-WebSocket-Version: 13",
        ]
        if subprotocol is not None:
            lines.append(f"Sec-WebSocket-Protocol: {subprotocol}")
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = sock.recv(4096)
            if not chunk:
                break
            head += chunk
        yield sock, head
    finally:
        sock.close()


def read_close_code(
    sock: socket.socket, head_rest: bytes = b"", timeout: float = 10.0
) -> int | None:
    """Read server frames until a close frame (its code) or EOF (None)."""
    sock.settimeout(timeout)
    buf = bytearray(head_rest)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        while len(buf) >= 2:
            opcode = buf[0] & 0x0F
            length = buf[1] & 0x7F
            offset = 2
            if length == 126:
                if len(buf) < 4:
                    break
                length = struct.unpack("!H", bytes(buf[2:4]))[0]
                offset = 4
            elif length == 127:
                if len(buf) < 10:
                    break
                length = struct.unpack("!Q", bytes(buf[2:10]))[0]
                offset = 10
            if len(buf) < offset + length:
                break
            payload = bytes(buf[offset : offset + length])
            del buf[: offset + length]
            if opcode == 0x8:
                return struct.unpack("!H", payload[:2])[0] if len(payload) >= 2 else 1005
        try:
            chunk = sock.recv(65536)
        except (TimeoutError, ConnectionResetError):
            return None
        if not chunk:
            return None
        buf += chunk
    return None


def rss_mb(server: ServerProcess) -> float:
    return float(process(server).memory_info().rss) / 2**20
