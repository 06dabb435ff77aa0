"""Browser-test helpers: a real ``facecast serve`` subprocess and Debian's headless Chromium.

Chromium is never downloaded: tests skip (with the reason) when ``/usr/bin/chromium`` is absent.
WebGL runs on SwiftShader, so screenshots and timings are CPU-rendered. Every page a test
opens records console errors and uncaught exceptions; :meth:`Page.assert_clean` fails the
test on any of them.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tests.support.paths import ROOT

CHROMIUM = Path(os.environ.get("FACECAST_CHROMIUM", "/usr/bin/chromium"))


START_TIMEOUT = 60.0


CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    # a hidden page must keep animating and receiving: the tests watch several pages at once
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
    "--disable-backgrounding-occluded-windows",
]


# Console lines that are the environment talking, not the page: SwiftShader's performance
# notes and DevTools' form hints.
BENIGN_CONSOLE = ("GPU stall due to ReadPixels", "GL Driver Message", "[DOM]")


@dataclass
class Server:
    """One ``facecast serve`` subprocess on 127.0.0.1 with a free port."""

    proc: subprocess.Popen[str]
    base: str = ""
    ws: str = ""
    log: list[str] = field(default_factory=list)

    def tail(self, n: int = 40) -> str:
        return "\n".join(self.log[-n:])


def start_server(cache_dir: Path, *extra: str, env: Mapping[str, str] | None = None) -> Server:
    """``facecast serve`` on 127.0.0.1 with ``extra`` arguments and ``env`` added to the
    environment; returns once it printed its URL (``https`` when it speaks TLS)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    env.pop("FACECAST_CONFIG", None)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "server.cli.serve",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--cache-dir",
            str(cache_dir),
            *extra,
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    server = Server(proc)
    ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        with proc.stdout:  # closed at the end of the output: the pipe is this thread's
            for line in proc.stdout:
                server.log.append(line.rstrip("\n"))
                if line.startswith("facecast serving: "):
                    url = line.split(": ", 1)[1].strip()
                    server.base = url.split("?", 1)[0].rstrip("/")
                    server.ws = "ws" + server.base.removeprefix("http")  # https: wss
                    ready.set()

    threading.Thread(target=read, daemon=True).start()
    deadline = time.monotonic() + START_TIMEOUT
    while not ready.wait(0.1):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"facecast serve did not start:\n{server.tail()}")
    return server


def stop_server(server: Server) -> None:
    if server.proc.poll() is None:
        server.proc.send_signal(signal.SIGINT)
        try:
            server.proc.wait(15)
        except subprocess.TimeoutExpired:
            server.proc.kill()
            server.proc.wait(5)


class Page:
    """A Playwright page that remembers console errors and page exceptions."""

    def __init__(self, page: Any) -> None:
        self.page = page
        self.errors: list[str] = []
        page.on("console", self._console)
        page.on("pageerror", lambda exc: self.errors.append(f"uncaught: {exc}"))

    def _console(self, msg: Any) -> None:
        if msg.type == "error" and not any(b in msg.text for b in BENIGN_CONSOLE):
            self.errors.append(f"console.error: {msg.text}")

    def state(self) -> dict[str, Any]:
        state: dict[str, Any] = self.page.evaluate("window.__facecast.state()")
        return state

    def wait_for(self, js: str, timeout: float = 20.0) -> None:
        """Wait until the expression ``js`` (evaluated with ``s = __facecast.state()``) is true."""
        state = "window.__facecast && window.__facecast.state()"
        self.page.wait_for_function(
            f"() => {{ const s = {state}; return !!(s && ({js})); }}", timeout=timeout * 1000
        )

    def assert_clean(self, allow: tuple[str, ...] = ()) -> None:
        """No console errors (except those containing one of ``allow``) and none reported."""
        errors = [e for e in self.errors if not any(a in e for a in allow)]
        assert not errors, "the page logged errors:\n" + "\n".join(errors)
        fc_errors = self.state()["errors"]
        assert not fc_errors, f"the page reported errors: {fc_errors}"


@dataclass
class Browser:
    """A launched Chromium; :meth:`open` gives a fresh context (no shared state) per page."""

    playwright: Any
    browser: Any
    contexts: list[Any] = field(default_factory=list)

    def open(
        self,
        url: str,
        *,
        viewport: tuple[int, int] = (960, 640),
        permissions: list[str] | None = None,
        ignore_https_errors: bool = False,
    ) -> Page:
        """``ignore_https_errors``: accept a self-signed certificate (as a user who clicked
        through the browser's warning)."""
        context = self.browser.new_context(
            viewport={"width": viewport[0], "height": viewport[1]},
            permissions=permissions or [],
            ignore_https_errors=ignore_https_errors,
        )
        self.contexts.append(context)
        page = Page(context.new_page())
        page.page.goto(url)
        return page

    def close_pages(self) -> None:
        for context in self.contexts:
            context.close()
        self.contexts.clear()


def launch(playwright: Any, chromium: Path, extra_args: list[str] | None = None) -> Browser:
    """Start Debian's Chromium headless with the shared flags plus ``extra_args``."""
    browser = playwright.chromium.launch(
        executable_path=str(chromium), args=[*CHROMIUM_ARGS, *(extra_args or [])]
    )
    return Browser(playwright, browser)


class FapSource:
    """A Python source on one session that repeats its current FAP frame at ``fps``.

    Repeating (rather than sending once) keeps the session's source present and gives a page
    that joins late a frame to show.
    """

    def __init__(self, ws_base: str, session: str, fps: float = 20.0) -> None:
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        from protocol.limits import SUBPROTOCOL
        from protocol.messages import SourceHello, Welcome
        from protocol.wire import decode, encode

        self.fps = fps
        self.faps: dict[int, float] = {}
        self.number = 0
        self.lock = threading.Lock()
        self.stopped = threading.Event()
        self.exits = contextlib.ExitStack()
        self.conn = self.exits.enter_context(
            connect(f"{ws_base}/ws/source", subprotocols=[Subprotocol(SUBPROTOCOL)])
        )
        self.conn.send(encode(SourceHello(session, fps)))
        raw = self.conn.recv(timeout=10)
        reply = decode(raw.encode() if isinstance(raw, str) else raw)
        if not isinstance(reply, Welcome):
            raise RuntimeError(f"source hello refused: {reply}")
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def set(self, faps: dict[int, float]) -> None:
        with self.lock:
            self.faps = dict(faps)

    def _run(self) -> None:
        from protocol.frame import FapFrame
        from protocol.messages import FapMessage
        from protocol.wire import encode

        period = 1.0 / self.fps
        deadline = time.monotonic()
        while not self.stopped.is_set():
            with self.lock:
                faps = dict(self.faps)
            # every low-level FAP the test ever set is sent, zeros included
            frame = FapFrame.from_mapping(faps, number=self.number, timestamp=time.time())
            self.number += 1
            try:
                self.conn.send(encode(FapMessage(frame)))
            except Exception:
                return
            deadline += period
            self.stopped.wait(max(0.0, deadline - time.monotonic()))

    def close(self) -> None:
        self.stopped.set()
        self.thread.join(5)
        self.exits.close()


# --- what the page shows against what the server computes ----------------------------------
JAW = {3: 800.0}


@cache
def demo_face() -> Any:
    from server.core.face import Face

    return Face.demo()


def expected_positions(faps: dict[int, float]) -> NDArray[np.float32]:
    """Neutral + the server's deformation of ``faps``: (V, 3) float32, mesh units."""
    face = demo_face()
    return np.asarray(face.neutral + face.deform(faps), dtype=np.float32)


def page_positions(page: Page) -> NDArray[np.float32]:
    values = page.page.evaluate("window.__facecast.positions()")
    return np.asarray(values, dtype=np.float32).reshape(-1, 3)


def wait_positions(
    page: Page, expected: NDArray[np.float32], tolerance: float, timeout: float = 15.0
) -> float:
    """Poll until the page's positions match ``expected``; returns the max error."""
    import time

    deadline = time.monotonic() + timeout
    error = float("inf")
    while time.monotonic() < deadline:
        got = page_positions(page)
        if got.shape == expected.shape:
            error = float(np.abs(got - expected).max())
            if error <= tolerance:
                return error
        page.page.wait_for_timeout(100)
    raise AssertionError(f"page positions never matched the server's: max error {error}")
