"""``facecast view``: a live window on a session, with its fps and latency.

Library choice: **pyglet** for the window. It is pure Python over ctypes (nothing to compile,
one wheel, no Qt/GTK stack), well kept (2.x, regular releases), and owns the event loop only in
the main thread, leaving networking to a background asyncio loop. vispy would bring a GUI
backend (PyQt/glfw) on top of its own GL layer for what is here one textured quad. pyglet is an
optional dependency: it is imported only when a window is opened.

The window shows the image :class:`~client.view.render.SoftwareRenderer` draws (the same as
headless snapshots, see :mod:`client.view.render`) as a texture, with the fps/latency text
drawn by pyglet. A window needs an X display; under CI run it with ``xvfb-run``.
"""

from __future__ import annotations

import asyncio
import importlib
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from client.errors import ClientError, ConnectError
from client.geometry import Geometry
from client.view.meter import RateMeter, ViewResult, face_changed, pose
from client.view.render import check_image_size, draw_overlay, renderer_for, save_png
from client.viewer import ViewerClient, ViewerUpdate

log = logging.getLogger(__name__)

GEOMETRY_WAIT = 30.0
"""Seconds the window waits for the network thread to have the session's geometry."""


def _import_pyglet() -> Any:
    """pyglet, or a ClientError saying how to get a window (it needs X and the package)."""
    try:
        pyglet = importlib.import_module("pyglet")
    except ImportError:
        raise ClientError(
            "the window needs pyglet (pip install 'pyglet>=2.1,<2.2'); "
            "or use --headless --snapshot OUT.png"
        ) from None
    try:
        importlib.import_module("pyglet.window")
    except Exception as exc:  # pyglet raises its own NoSuchDisplayException at import
        raise ClientError(
            f"cannot open a window ({exc}); set DISPLAY, run under xvfb-run, or use --headless"
        ) from None
    return pyglet


class _Shared:
    """What the network thread hands the window thread: the latest frame and the counters."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.geometry: Geometry | None = None
        self.latest: ViewerUpdate | None = None
        self.fresh = False
        self.error: BaseException | None = None
        self.meter = RateMeter()
        self.gaps = 0
        self.reconnects = 0
        self.frames = 0
        self.compact = False
        self.done = threading.Event()

    def take(self, viewer: ViewerClient, geometry: Geometry, update: ViewerUpdate) -> None:
        """A frame arrived (for ``geometry``'s face)."""
        with self.lock:
            self.geometry = geometry
            self.latest = update
            self.fresh = True
            self.meter.add(update)
            self.frames += 1
            self.gaps = viewer.counters.gaps
            self.reconnects = viewer.counters.reconnects

    def result(self, snapshot: Path | None) -> ViewResult:
        with self.lock:
            update = self.latest
            return ViewResult(
                frames=self.frames,
                gaps=self.gaps,
                reconnects=self.reconnects,
                fps=self.meter.fps,
                latency_p50_ms=self.meter.latency_ms(50),
                latency_p95_ms=self.meter.latency_ms(95),
                last_number=None if update is None else update.number,
                snapshot=None if snapshot is None else str(snapshot),
                compact=self.compact,
            )


@dataclass(frozen=True, slots=True)
class _Target:
    """What the network thread connects to."""

    url: str
    session: str
    mesh: str | None
    codec: str
    token: str | None
    compact: bool


async def _pump(shared: _Shared, stop: asyncio.Event, target: _Target) -> None:
    """The network thread: receive frames into ``shared`` until ``stop`` (or an error)."""
    try:
        async with ViewerClient(
            target.url,
            target.session,
            target.mesh,
            target.codec,
            target.token,
            compact=target.compact,
        ) as viewer:
            geometry = await viewer.geometry()
            with shared.lock:
                shared.geometry = geometry
                shared.compact = viewer.compact

            async def receive() -> None:
                current = geometry
                async for update in viewer:
                    if face_changed(current, update):
                        current = await viewer.geometry()  # the window rebuilds its renderer
                    shared.take(viewer, current, update)

            task = asyncio.create_task(receive())
            stopper = asyncio.create_task(stop.wait())
            done, _ = await asyncio.wait({task, stopper}, return_when=asyncio.FIRST_COMPLETED)
            for t in (task, stopper):
                t.cancel()
            if task in done and not task.cancelled() and task.exception() is not None:
                raise task.exception()  # type: ignore[misc]
    except BaseException as exc:
        with shared.lock:
            shared.error = exc
    finally:
        shared.done.set()


def _wait_geometry(shared: _Shared, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with shared.lock:
            if shared.geometry is not None or shared.error is not None:
                return True
        if shared.done.wait(0.05):
            return True
    return False


@dataclass(slots=True)
class _Network:
    """The background asyncio loop receiving frames, and how to stop it."""

    shared: _Shared
    loop: asyncio.AbstractEventLoop
    stop: asyncio.Event
    thread: threading.Thread

    @classmethod
    def start(cls, target: _Target) -> _Network:
        shared = _Shared()
        loop = asyncio.new_event_loop()
        stop = asyncio.Event()
        thread = threading.Thread(
            target=loop.run_until_complete,
            args=(_pump(shared, stop, target),),
            name="facecast-view-net",
            daemon=True,
        )
        thread.start()
        return cls(shared, loop, stop, thread)

    def first_geometry(self, url: str) -> Geometry:
        """The session's face, once the network thread has it (raises its error if it failed)."""
        shared = self.shared
        if not shared.done.wait(0) and not _wait_geometry(shared, GEOMETRY_WAIT):
            self.loop.call_soon_threadsafe(self.stop.set)
            raise ConnectError(f"{url}: no geometry from the server within {GEOMETRY_WAIT:g} s")
        with shared.lock:
            if shared.error is not None:
                error = shared.error
                raise error if isinstance(error, ClientError) else ClientError(str(error))
            geometry = shared.geometry
        assert geometry is not None
        return geometry

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.stop.set)
        self.thread.join(timeout=5.0)


@dataclass(slots=True)
class _Limits:
    """When the window closes by itself: after ``frames`` frames or ``seconds`` (0 = never)."""

    frames: int
    seconds: float
    snapshot: Path | None
    started: float = field(default_factory=time.monotonic)


class _View:
    """The pyglet window: the rendered face as a texture and two lines of figures."""

    def __init__(self, pyglet: Any, net: _Network, face: Geometry, session: str, size: int) -> None:
        self.pyglet = pyglet
        self.net = net
        self.face = face
        self.session = session
        self.size = size
        self.renderer = renderer_for(face, size, size)
        self.window = pyglet.window.Window(size, size, caption=f"facecast — {session}")
        self.image = self.renderer.render(face.vertices)
        self.texture = self._upload(self.image)
        self.grabbed: NDArray[np.uint8] | None = None
        white, grey = (240, 240, 240, 255), (200, 200, 200, 255)
        self.label = pyglet.text.Label("connecting…", x=8, y=size - 18, font_size=10, color=white)
        self.label2 = pyglet.text.Label("", x=8, y=size - 36, font_size=10, color=grey)
        self.window.event(self.on_draw)

    def _upload(self, image: NDArray[np.uint8]) -> Any:
        data = np.ascontiguousarray(image).tobytes()
        return self.pyglet.image.ImageData(self.size, self.size, "RGB", data, pitch=-self.size * 3)

    def on_draw(self) -> None:
        self.window.clear()
        self.texture.blit(0, 0)
        self.label.draw()
        self.label2.draw()

    def refresh(self) -> tuple[int, bool]:
        """Draw the latest frame and figures; (frames so far, whether the network stopped)."""
        shared = self.net.shared
        with shared.lock:
            update, fresh = shared.latest, shared.fresh
            shared.fresh = False
            fps, p50 = shared.meter.fps, shared.meter.latency_ms(50)
            count, gaps, error = shared.frames, shared.gaps, shared.error
            compact = shared.compact
            current = shared.geometry
        if current is not None and current is not self.face:  # a reconnect brought another face
            self.face = current
            self.renderer = renderer_for(current, self.size, self.size)
        if fresh:
            self.image = self.renderer.render(pose(self.face, update))
            self.texture = self._upload(self.image)
        number = "—" if update is None else str(update.number)
        latency = "n/a" if math.isnan(p50) else f"{p50:.1f} ms"
        mode = "  compact" if compact else ""
        self.label.text = f"{self.session}{mode}  frame {number}  {fps:.1f} fps  latency {latency}"
        self.label2.text = f"{count} frames, {gaps} gaps" + (f"  error: {error}" if error else "")
        return count, shared.done.is_set()

    def tick(self, limits: _Limits) -> None:
        """The 60 Hz timer: refresh, and close once a limit is reached."""
        count, stopped = self.refresh()
        elapsed = time.monotonic() - limits.started
        if (
            (limits.frames and count >= limits.frames)
            or (limits.seconds and elapsed >= limits.seconds)
            or stopped
        ):
            if limits.snapshot is not None:
                self.grabbed = self.grab()
            self.window.close()
            self.pyglet.app.exit()

    def grab(self) -> NDArray[np.uint8] | None:
        """The window's own pixels (what GL drew, text included), top row first."""
        try:
            self.window.switch_to()
            self.on_draw()
            manager = self.pyglet.image.get_buffer_manager()
            buffer = manager.get_color_buffer().get_image_data()
            raw = buffer.get_data("RGB", buffer.width * 3)
        except Exception as exc:  # a GL without readback: fall back to the rendered image
            log.warning("cannot read the window back (%s); saving the rendered image", exc)
            return None
        pixels = np.frombuffer(raw, dtype=np.uint8).reshape(buffer.height, buffer.width, 3)
        return np.ascontiguousarray(pixels[::-1])

    def snapshot(self) -> NDArray[np.uint8]:
        """What ``--snapshot`` saves: the window's pixels, else the image with the text."""
        if self.grabbed is not None:
            return self.grabbed
        return draw_overlay(self.image, [self.label.text, self.label2.text])


def run_window(
    url: str,
    session: str,
    *,
    mesh: str | None = None,
    codec: str = "q16z",
    token: str | None = None,
    size: int = 640,
    frames: int = 0,
    snapshot: Path | None = None,
    seconds: float = 0.0,
    compact: bool = False,
) -> ViewResult:
    """Open a pyglet window showing the live face with fps and latency; blocks until closed.

    ``frames`` / ``seconds`` > 0 close the window after that many frames / seconds (scripts and
    tests under Xvfb); ``snapshot`` saves the window's pixels as read back from GL on exit (the
    rendered image with the text drawn over it, if the GL cannot be read back).
    """
    check_image_size(size)
    pyglet = _import_pyglet()
    net = _Network.start(_Target(url, session, mesh, codec, token, compact))
    view = _View(pyglet, net, net.first_geometry(url), session, size)
    limits = _Limits(frames, seconds, snapshot)

    def tick(dt: float) -> None:
        view.tick(limits)

    pyglet.clock.schedule_interval(tick, 1 / 60)
    try:
        pyglet.app.run()
    finally:
        pyglet.clock.unschedule(tick)
        net.close()
    result = net.shared.result(snapshot)
    with net.shared.lock:
        final_error = net.shared.error
    if final_error is not None and not isinstance(final_error, asyncio.CancelledError):
        if isinstance(final_error, ClientError):
            raise final_error
        raise ClientError(str(final_error))
    if snapshot is not None:
        save_png(view.snapshot(), snapshot)
    return result
