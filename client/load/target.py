"""The server a load test measures: started here (``facecast serve --port 0``) or given by URL,
and its CPU and memory, sampled while the viewers run.

A self-hosted server is the child process this module starts, read through ``psutil`` by its
pid; a given URL is probed by the pid listening on its loopback port when this user may see it,
else through the server's Prometheus ``/metrics``.
"""

from __future__ import annotations

import contextlib
import re
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final
from urllib.parse import urlsplit

from client.endpoints import LOOPBACK_OPENER, http_base
from client.errors import ClientError

SERVER_START_TIMEOUT: Final = 60.0
"""Seconds a self-hosted server has to print the URL it listens on."""
_PORT_RE: Final = re.compile(r"https?://(?:127\.0\.0\.1|localhost|\[::1\]):(\d+)")


@dataclass(slots=True)
class ServerHandle:
    """The server being measured: its URL and, when self-hosted, its process."""

    url: str
    process: subprocess.Popen[str] | None = None
    log_lines: list[str] = field(default_factory=list)

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    def stop(self) -> None:
        proc = self.process
        if proc is None or proc.poll() is not None:
            return
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def facecast_command() -> list[str]:
    """The ``facecast`` console script next to this interpreter (a venv), else ``-m``."""
    script = Path(sys.executable).with_name("facecast")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "server.cli.main"]


def start_server(extra: Sequence[str] = (), timeout: float = SERVER_START_TIMEOUT) -> ServerHandle:
    """``facecast serve --host 127.0.0.1 --port 0`` as a child; waits for the URL it prints."""
    cmd = [*facecast_command(), "serve", "--host", "127.0.0.1", "--port", "0", *extra]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        bufsize=1,
    )
    handle = ServerHandle(url="", process=proc)
    port = _read_port(proc, handle.log_lines, timeout)
    if port is None:
        handle.stop()
        tail = "".join(handle.log_lines[-20:])
        raise ClientError(f"the server did not print its URL within {timeout:g} s:\n{tail}")
    handle.url = f"ws://127.0.0.1:{port}"
    return handle


def _read_port(proc: subprocess.Popen[str], lines: list[str], timeout: float) -> int | None:
    """Read the child's output (in a thread, with a deadline) until a loopback URL appears."""
    found: list[int] = []
    ready = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        with proc.stdout:  # closed at the end of the output: the pipe is this thread's
            for line in proc.stdout:
                if len(lines) < 10_000:
                    lines.append(line)
                match = _PORT_RE.search(line)
                if match and not found:
                    found.append(int(match.group(1)))
                    ready.set()
        ready.set()

    threading.Thread(target=pump, name="facecast-serve-log", daemon=True).start()
    ready.wait(timeout)
    return found[0] if found else None


def _listening_pid(url: str) -> int | None:
    """The pid listening on ``url``'s loopback port, when this user may see it (else None)."""
    import psutil

    port = urlsplit(url).port
    if port is None:
        return None
    try:
        for conn in psutil.net_connections(kind="tcp"):
            if conn.status == psutil.CONN_LISTEN and conn.laddr and conn.laddr.port == port:
                return int(conn.pid) if conn.pid is not None else None
    except (psutil.Error, OSError):
        return None
    return None


class ServerProbe:
    """Server CPU % and RSS: psutil on the pid when known, else the Prometheus ``/metrics``."""

    def __init__(self, server: ServerHandle) -> None:
        self._base = http_base(server.url)
        self._proc: Any = None
        pid = server.pid if server.pid is not None else _listening_pid(server.url)
        self.method = "psutil" if pid is not None else "/metrics"
        if pid is not None:
            import psutil

            with contextlib.suppress(psutil.Error):
                self._proc = psutil.Process(pid)
                self._proc.cpu_percent(None)
        self._last: tuple[float, float] | None = None
        self.cpu: list[float] = []
        self.rss: list[float] = []

    def _metrics(self) -> tuple[float | None, float | None]:
        try:
            # no proxy, no redirects: the probe talks to the server under test only
            with LOOPBACK_OPENER.open(f"{self._base}/metrics", timeout=2.0) as response:
                text = response.read(8 * 1024 * 1024).decode("utf-8", "replace")
        except OSError:
            return None, None
        cpu = rss = None
        for line in text.splitlines():
            if line.startswith("process_cpu_seconds_total "):
                cpu = float(line.split()[1])
            elif line.startswith("process_resident_memory_bytes "):
                rss = float(line.split()[1])
        return cpu, rss

    def sample(self) -> tuple[float | None, float | None]:
        """(CPU % since the last sample, RSS MiB); blocking: call from a thread."""
        if self._proc is not None:
            import psutil

            try:
                with self._proc.oneshot():
                    cpu = float(self._proc.cpu_percent(None))
                    rss = self._proc.memory_info().rss / 2**20
                    for child in self._proc.children(recursive=True):
                        with contextlib.suppress(psutil.Error):
                            rss += child.memory_info().rss / 2**20
            except psutil.Error:
                return None, None
        else:
            total, rss_bytes = self._metrics()
            rss = None if rss_bytes is None else rss_bytes / 2**20
            cpu = None
            now = time.monotonic()
            if total is not None:
                if self._last is not None and now > self._last[0]:
                    cpu = 100.0 * (total - self._last[1]) / (now - self._last[0])
                self._last = (now, total)
        if cpu is not None:
            self.cpu.append(cpu)
        if rss is not None:
            self.rss.append(rss)
        return cpu, rss

    def reset(self) -> None:
        self.cpu.clear()
        self.rss.clear()
