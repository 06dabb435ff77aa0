"""The Python viewer: a live window on a session, or headless PNG snapshots.

Library choice: **pyglet** for the window. It is pure Python over ctypes (nothing to compile,
one wheel, no Qt/GTK stack), well kept (2.x, regular releases), and owns the event loop only in
the main thread, leaving networking to a background asyncio loop. vispy would bring a GUI
backend (PyQt/glfw) on top of its own GL layer for what is here one textured quad. pyglet is an
optional dependency: it is imported only when a window is opened.

Rendering is the same in both modes: :class:`SoftwareRenderer`, a flat-shaded z-buffer
rasteriser in NumPy. This machine class has no GPU (Mesa llvmpipe at best) and CI has no display,
so a CPU renderer gives pixel-identical, testable snapshots everywhere (``--headless``, saved with
Pillow), and the window just shows the rendered image as a texture with the fps/latency text
drawn by pyglet. A window needs an X display; under CI run it with ``xvfb-run``.
"""

from __future__ import annotations

import asyncio
import importlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from client.errors import ClientError, ConnectError
from client.viewer import Geometry, ViewerClient, ViewerUpdate

log = logging.getLogger(__name__)

MAX_HEADLESS_FRAMES = 100_000
MAX_WAIT_SECONDS = 600.0
MIN_IMAGE_SIZE = 16
MAX_IMAGE_SIZE = 4096


class SoftwareRenderer:
    """A flat-shaded z-buffer rasteriser in NumPy: deterministic pixels with no GPU or display.

    Orthographic camera looking down −z at the face (+z comes out of the face), framed once on
    the neutral mesh so that frames of one stream are comparable pixel for pixel. Lighting is
    two-sided Lambert from a fixed direction plus ambient, so inconsistent triangle winding in
    imported meshes does not blank half the face.

    The work is vectorised over candidate pixels: every triangle's screen bounding box is
    expanded into pixel samples, tested with barycentric coordinates, and the nearest sample per
    pixel wins. Cost grows with the summed bounding-box area (≈ image area × depth complexity),
    a few tens of ms for a 1–10 k-triangle face at 512².

    Args:
        triangles: (F, 3) integer vertex indices.
        neutral: (V, 3) float, mesh units; fixes the framing.
        width, height: image size in pixels.
    """

    def __init__(
        self,
        triangles: NDArray[np.integer[Any]],
        neutral: NDArray[np.floating[Any]],
        width: int = 512,
        height: int = 512,
        *,
        margin: float = 0.08,
    ) -> None:
        tri = np.ascontiguousarray(triangles, dtype=np.int64)
        base = np.asarray(neutral, dtype=np.float64)
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise ValueError(f"triangles must be (F, 3), got {tri.shape}")
        if base.ndim != 2 or base.shape[1] != 3 or len(base) == 0:
            raise ValueError(f"neutral vertices must be (V, 3), got {base.shape}")
        if len(tri) and (tri.min() < 0 or tri.max() >= len(base)):
            raise ValueError(f"triangle indices must be in 0..{len(base) - 1}")
        if not (
            MIN_IMAGE_SIZE <= width <= MAX_IMAGE_SIZE and MIN_IMAGE_SIZE <= height <= MAX_IMAGE_SIZE
        ):
            raise ValueError(
                f"image size must be {MIN_IMAGE_SIZE}..{MAX_IMAGE_SIZE} pixels, "
                f"got {width}×{height}"
            )
        self.triangles = tri
        self.vertex_count = len(base)
        self.width = width
        self.height = height
        lo = base.min(axis=0)
        hi = base.max(axis=0)
        self._center = (lo + hi) / 2.0
        extent = max(float(hi[0] - lo[0]), float(hi[1] - lo[1]), 1e-9)
        self._scale = (1.0 - 2 * margin) * min(width, height) / extent
        light = np.array([0.35, 0.45, 1.0])
        self._light = light / np.linalg.norm(light)

    def project(self, vertices: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
        """(V, 3) mesh units -> (V, 3) screen (x px right, y px down, z mesh units toward us)."""
        v = np.asarray(vertices, dtype=np.float64) - self._center
        out = np.empty_like(v)
        out[:, 0] = v[:, 0] * self._scale + self.width / 2.0
        out[:, 1] = self.height / 2.0 - v[:, 1] * self._scale
        out[:, 2] = v[:, 2]
        return np.asarray(out, dtype=np.float64)

    def render(
        self,
        vertices: NDArray[np.floating[Any]],
        *,
        color: tuple[float, float, float] = (0.86, 0.72, 0.62),
        background: tuple[int, int, int] = (24, 26, 32),
    ) -> NDArray[np.uint8]:
        """Rasterise the mesh posed at ``vertices`` (V, 3) -> (height, width, 3) uint8 RGB."""
        if vertices.shape != (self.vertex_count, 3):
            raise ValueError(f"vertices must be ({self.vertex_count}, 3), got {vertices.shape}")
        image = np.empty((self.height, self.width, 3), dtype=np.uint8)
        image[:] = background
        if len(self.triangles) == 0:
            return image
        world = np.asarray(vertices, dtype=np.float64)
        p = self.project(world)[self.triangles]  # (F, 3 corners, 3)
        w = world[self.triangles]
        normals = np.cross(w[:, 1] - w[:, 0], w[:, 2] - w[:, 0])
        length = np.linalg.norm(normals, axis=1)
        keep = length > 0
        shade = np.zeros(len(p))
        shade[keep] = np.abs(normals[keep] @ self._light) / length[keep]
        intensity = 0.25 + 0.75 * shade

        # Per triangle, the barycentric coordinates and the depth are affine in the pixel
        # position: precompute those planes once so each candidate pixel costs 3 dot products.
        ax, ay, az = p[:, 0, 0], p[:, 0, 1], p[:, 0, 2]
        bx, by, bz = p[:, 1, 0], p[:, 1, 1], p[:, 1, 2]
        qx, qy, qz = p[:, 2, 0], p[:, 2, 1], p[:, 2, 2]
        denom = (by - qy) * (ax - qx) + (qx - bx) * (ay - qy)
        keep &= np.abs(denom) > 1e-12
        inv = np.zeros_like(denom)
        inv[keep] = 1.0 / denom[keep]
        # l0 = a0·x + b0·y + c0, l1 likewise, l2 = 1 − l0 − l1, z = l0·az + l1·bz + l2·qz
        a0, b0 = (by - qy) * inv, (qx - bx) * inv
        c0 = -(a0 * qx + b0 * qy)
        a1, b1 = (qy - ay) * inv, (ax - qx) * inv
        c1 = -(a1 * qx + b1 * qy)
        planes = np.stack(
            [
                a0,
                b0,
                c0,
                a1,
                b1,
                c1,
                a0 * (az - qz) + a1 * (bz - qz),
                b0 * (az - qz) + b1 * (bz - qz),
                c0 * (az - qz) + c1 * (bz - qz) + qz,
            ],
            axis=1,
        ).astype(np.float32)

        x0 = np.clip(np.floor(p[:, :, 0].min(axis=1)), 0, self.width - 1).astype(np.int64)
        x1 = np.clip(np.ceil(p[:, :, 0].max(axis=1)), 0, self.width - 1).astype(np.int64)
        y0 = np.clip(np.floor(p[:, :, 1].min(axis=1)), 0, self.height - 1).astype(np.int64)
        y1 = np.clip(np.ceil(p[:, :, 1].max(axis=1)), 0, self.height - 1).astype(np.int64)
        bw = x1 - x0 + 1
        bh = y1 - y0 + 1
        on_screen = keep & (p[:, :, 0].max(axis=1) >= 0) & (p[:, :, 0].min(axis=1) < self.width)
        on_screen &= (p[:, :, 1].max(axis=1) >= 0) & (p[:, :, 1].min(axis=1) < self.height)
        ids = np.flatnonzero(on_screen)
        if len(ids) == 0:
            return image
        area = bw[ids] * bh[ids]
        total = int(area.sum())
        if total > 64 * self.width * self.height:
            raise ValueError("the mesh is degenerate on screen (too many candidate pixels)")
        tri_of = np.repeat(ids, area)
        # Position of each sample inside its triangle's bounding box.
        local = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(area) - area, area)
        width_of = bw[tri_of]
        px = x0[tri_of] + local % width_of
        py = y0[tri_of] + local // width_of
        cx = px.astype(np.float32) + np.float32(0.5)
        cy = py.astype(np.float32) + np.float32(0.5)
        pl = planes[tri_of]  # (N, 9)
        l0 = pl[:, 0] * cx + pl[:, 1] * cy + pl[:, 2]
        l1 = pl[:, 3] * cx + pl[:, 4] * cy + pl[:, 5]
        eps = np.float32(-1e-6)
        inside = (l0 >= eps) & (l1 >= eps) & (l0 + l1 <= 1 - eps)
        if not inside.any():
            return image
        depth = (pl[:, 6] * cx + pl[:, 7] * cy + pl[:, 8])[inside]
        pixel = (py * self.width + px)[inside]
        owner = tri_of[inside]
        # Nearest (largest z) sample per pixel: one sort on pixel-major, depth-minor keys.
        zmin, zmax = float(depth.min()), float(depth.max())
        span = zmax - zmin if zmax > zmin else 1.0
        rank = ((zmax - depth) * (float(2**20 - 1) / span)).astype(np.int64)
        order = np.argsort((pixel << 20) | rank, kind="stable")
        pixel = pixel[order]
        first = np.ones(len(pixel), dtype=bool)
        first[1:] = pixel[1:] != pixel[:-1]
        winners = owner[order[first]]
        rgb = np.clip(np.outer(intensity[winners], color) * 255.0, 0, 255).astype(np.uint8)
        image.reshape(-1, 3)[pixel[first]] = rgb
        return image


def draw_overlay(image: NDArray[np.uint8], lines: list[str]) -> NDArray[np.uint8]:
    """``image`` with ``lines`` of text drawn top-left (Pillow's built-in font)."""
    from PIL import Image, ImageDraw

    pil = Image.fromarray(image)
    draw = ImageDraw.Draw(pil)
    for row, text in enumerate(lines):
        draw.text((8, 6 + 14 * row), text, fill=(240, 240, 240))
    return np.asarray(pil, dtype=np.uint8)


def save_png(image: NDArray[np.uint8], path: Path) -> None:
    """Write an (H, W, 3) uint8 image as PNG."""
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path, format="PNG")


@dataclass(slots=True)
class RateMeter:
    """Frames per second and latency over a sliding window of recent receipts.

    Latency is source → viewer when the frame carries a Unix source stamp, else server →
    viewer; a compact frame from a source without a Unix stamp has neither and counts for the
    rate only.
    """

    window: float = 2.0
    _times: deque[float] = field(default_factory=lambda: deque(maxlen=4096))
    _latency: deque[float] = field(default_factory=lambda: deque(maxlen=4096))

    def add(self, update: ViewerUpdate) -> None:
        # the monotonic receipt time: a wall-clock step must not empty or double the window
        at = update.received_mono or update.received_at
        self._times.append(at)
        latency = update.latency if update.latency is not None else update.server_latency
        self._latency.append(math.nan if latency is None else latency)
        cutoff = at - self.window
        while self._times and self._times[0] < cutoff:
            self._times.popleft()
            self._latency.popleft()

    @property
    def fps(self) -> float:
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0

    def latency_ms(self, q: float = 50.0) -> float:
        """Latency percentile ``q`` over the window, milliseconds (NaN without a measured one)."""
        samples = np.fromiter(self._latency, dtype=np.float64)
        samples = samples[np.isfinite(samples)]
        if not samples.size:
            return math.nan
        return float(np.percentile(samples, q)) * 1e3


@dataclass(frozen=True, slots=True)
class ViewResult:
    """What a viewing run saw."""

    frames: int
    gaps: int
    reconnects: int
    fps: float
    latency_p50_ms: float
    latency_p95_ms: float
    last_number: int | None
    snapshot: str | None

    compact: bool = False

    def summary(self) -> str:
        if math.isnan(self.latency_p50_ms):
            latency = "latency n/a"
        else:
            latency = f"latency p50 {self.latency_p50_ms:.1f} ms p95 {self.latency_p95_ms:.1f} ms"
        mode = " (compact)" if self.compact else ""
        return (
            f"{self.frames} frames{mode}, {self.fps:.1f} fps, {latency}, {self.gaps} gaps, "
            f"{self.reconnects} reconnects"
        )


def _pose(geometry: Geometry, update: ViewerUpdate | None) -> NDArray[np.float32]:
    """(V, 3) float32 posed vertices, mesh units; ``update`` must be for ``geometry``'s face."""
    if update is None or update.deltas is None:
        return geometry.vertices
    if update.deltas.shape != geometry.vertices.shape:
        raise ClientError(
            f"frame {update.number} is for {len(update.deltas)} vertices (face {update.mesh!r}) "
            f"but the geometry is face {geometry.mesh!r} with {len(geometry.vertices)}"
        )
    return geometry.vertices + update.deltas


def _face_changed(geometry: Geometry, update: ViewerUpdate) -> bool:
    """A reconnect brought another face (its mesh id or vertex count differs)."""
    return bool(update.mesh and update.mesh != geometry.mesh) or (
        update.deltas is not None and len(update.deltas) != len(geometry.vertices)
    )


PROGRESS_SECONDS = 2.0
"""How often a headless view waiting for frames reports its progress (``progress``)."""


def check_image_size(size: int) -> None:
    """Refuse an image size the renderer cannot take, before any connection is made."""
    if not MIN_IMAGE_SIZE <= size <= MAX_IMAGE_SIZE:
        raise ClientError(f"--size must be {MIN_IMAGE_SIZE}..{MAX_IMAGE_SIZE} pixels, got {size}")


async def run_headless(
    url: str,
    session: str,
    *,
    mesh: str | None = None,
    codec: str = "q16z",
    token: str | None = None,
    frames: int = 1,
    snapshot: Path | None = None,
    size: int = 512,
    wait: float = 30.0,
    overlay: bool = False,
    compact: bool = False,
    progress: Callable[[str], None] | None = None,
) -> ViewResult:
    """Receive ``frames`` frames (0 = none: the neutral face), then render the last one.

    ``progress`` gets a line every :data:`PROGRESS_SECONDS` while frames are still awaited.
    A reconnect that brings another face (another mesh id or vertex count) fetches its
    geometry, so the snapshot is the new face's.

    The snapshot (if asked) is rendered without text unless ``overlay``, so two snapshots of the
    same pose are byte-identical. ``compact`` receives FAP frames and deforms them here
    (PROTOCOL.md §7) instead of receiving vertex deltas.

    Raises:
        ClientError: fewer than ``frames`` frames arrived within ``wait`` seconds.
    """
    if not 0 <= frames <= MAX_HEADLESS_FRAMES:
        raise ClientError(f"--frames must be in 0..{MAX_HEADLESS_FRAMES}, got {frames}")
    check_image_size(size)
    wait = min(max(wait, 0.1), MAX_WAIT_SECONDS)
    meter = RateMeter(window=MAX_WAIT_SECONDS)
    async with ViewerClient(url, session, mesh, codec, token, compact=compact) as viewer:
        geometry = await viewer.geometry()
        last: ViewerUpdate | None = None
        count = 0
        started = time.monotonic()
        next_note = started + PROGRESS_SECONDS
        if frames:
            try:
                async with asyncio.timeout(wait):
                    async for update in viewer:
                        if _face_changed(geometry, update):
                            geometry = await viewer.geometry()  # the new face's neutral mesh
                        meter.add(update)
                        last = update
                        count += 1
                        if count >= frames:
                            break
                        now = time.monotonic()
                        if progress is not None and now >= next_note:
                            next_note = now + PROGRESS_SECONDS
                            progress(
                                f"received {count}/{frames} frames in {now - started:.0f} s, "
                                f"{meter.fps:.1f} fps, {viewer.counters.reconnects} reconnects"
                            )
            except TimeoutError:
                raise ClientError(
                    f"received {count} of {frames} frames from session {session!r} within "
                    f"{wait:g} s (is a source streaming to it?)"
                ) from None
        counters = viewer.counters
        agreed = viewer.compact
    result = ViewResult(
        frames=count,
        gaps=counters.gaps,
        reconnects=counters.reconnects,
        fps=meter.fps,
        latency_p50_ms=meter.latency_ms(50),
        latency_p95_ms=meter.latency_ms(95),
        last_number=None if last is None else last.number,
        snapshot=None if snapshot is None else str(snapshot),
        compact=agreed,
    )
    if snapshot is not None:
        pose = _pose(geometry, last)

        def render_and_save() -> None:
            renderer = SoftwareRenderer(geometry.triangles, geometry.vertices, size, size)
            image = renderer.render(pose)
            if overlay:
                image = draw_overlay(image, [f"{session}  {result.summary()}"])
            save_png(image, snapshot)

        await asyncio.to_thread(render_and_save)
    return result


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


async def _pump(
    shared: _Shared,
    stop: asyncio.Event,
    url: str,
    session: str,
    mesh: str | None,
    codec: str,
    token: str | None,
    compact: bool,
) -> None:
    try:
        async with ViewerClient(url, session, mesh, codec, token, compact=compact) as viewer:
            geometry = await viewer.geometry()
            with shared.lock:
                shared.geometry = geometry
                shared.compact = viewer.compact

            async def receive() -> None:
                current = geometry
                async for update in viewer:
                    if _face_changed(current, update):
                        current = await viewer.geometry()  # the window rebuilds its renderer
                    with shared.lock:
                        shared.geometry = current
                        shared.latest = update
                        shared.fresh = True
                        shared.meter.add(update)
                        shared.frames += 1
                        shared.gaps = viewer.counters.gaps
                        shared.reconnects = viewer.counters.reconnects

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
    shared = _Shared()
    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    thread = threading.Thread(
        target=loop.run_until_complete,
        args=(_pump(shared, stop, url, session, mesh, codec, token, compact),),
        name="facecast-view-net",
        daemon=True,
    )
    thread.start()
    if not shared.done.wait(0) and not _wait_geometry(shared, 30.0):
        loop.call_soon_threadsafe(stop.set)
        raise ConnectError(f"{url}: no geometry from the server within 30 s")
    with shared.lock:
        if shared.error is not None:
            error = shared.error
            raise error if isinstance(error, ClientError) else ClientError(str(error))
        geometry = shared.geometry
    assert geometry is not None
    renderer = SoftwareRenderer(geometry.triangles, geometry.vertices, size, size)
    window = pyglet.window.Window(size, size, caption=f"facecast — {session}")
    state: dict[str, Any] = {
        "image": renderer.render(geometry.vertices),
        "texture": None,
        "started": time.monotonic(),
    }
    label = pyglet.text.Label(
        "connecting…", x=8, y=size - 18, font_size=10, color=(240, 240, 240, 255)
    )
    label2 = pyglet.text.Label("", x=8, y=size - 36, font_size=10, color=(200, 200, 200, 255))

    def upload(image: NDArray[np.uint8]) -> Any:
        data = np.ascontiguousarray(image).tobytes()
        return pyglet.image.ImageData(size, size, "RGB", data, pitch=-size * 3)

    state["texture"] = upload(state["image"])

    @window.event  # type: ignore[untyped-decorator]
    def on_draw() -> None:
        window.clear()
        state["texture"].blit(0, 0)
        label.draw()
        label2.draw()

    face: Geometry = geometry

    def tick(dt: float) -> None:
        nonlocal face, renderer
        with shared.lock:
            update, fresh = shared.latest, shared.fresh
            shared.fresh = False
            fps, p50 = shared.meter.fps, shared.meter.latency_ms(50)
            count, gaps, error = shared.frames, shared.gaps, shared.error
            compact = shared.compact
            current = shared.geometry
        if current is not None and current is not face:  # a reconnect brought another face
            face = current
            renderer = SoftwareRenderer(face.triangles, face.vertices, size, size)
        if fresh:
            state["image"] = renderer.render(_pose(face, update))
            state["texture"] = upload(state["image"])
        number = "—" if update is None else str(update.number)
        latency = "n/a" if math.isnan(p50) else f"{p50:.1f} ms"
        mode = "  compact" if compact else ""
        label.text = f"{session}{mode}  frame {number}  {fps:.1f} fps  latency {latency}"
        label2.text = f"{count} frames, {gaps} gaps" + (f"  error: {error}" if error else "")
        elapsed = time.monotonic() - state["started"]
        if (frames and count >= frames) or (seconds and elapsed >= seconds) or shared.done.is_set():
            if snapshot is not None:
                state["grab"] = grab()
            window.close()
            pyglet.app.exit()

    def grab() -> NDArray[np.uint8] | None:
        """The window's own pixels (what GL drew, text included), top row first."""
        try:
            window.switch_to()
            on_draw()
            buffer = pyglet.image.get_buffer_manager().get_color_buffer().get_image_data()
            raw = buffer.get_data("RGB", buffer.width * 3)
        except Exception as exc:  # a GL without readback: fall back to the rendered image
            log.warning("cannot read the window back (%s); saving the rendered image", exc)
            return None
        pixels = np.frombuffer(raw, dtype=np.uint8).reshape(buffer.height, buffer.width, 3)
        return np.ascontiguousarray(pixels[::-1])

    pyglet.clock.schedule_interval(tick, 1 / 60)
    try:
        pyglet.app.run()
    finally:
        pyglet.clock.unschedule(tick)
        loop.call_soon_threadsafe(stop.set)
        thread.join(timeout=5.0)
    with shared.lock:
        update = shared.latest
        result = ViewResult(
            frames=shared.frames,
            gaps=shared.gaps,
            reconnects=shared.reconnects,
            fps=shared.meter.fps,
            latency_p50_ms=shared.meter.latency_ms(50),
            latency_p95_ms=shared.meter.latency_ms(95),
            last_number=None if update is None else update.number,
            snapshot=None if snapshot is None else str(snapshot),
            compact=shared.compact,
        )
        final_error = shared.error
    if final_error is not None and not isinstance(final_error, asyncio.CancelledError):
        if isinstance(final_error, ClientError):
            raise final_error
        raise ClientError(str(final_error))
    if snapshot is not None:
        grabbed = state.get("grab")
        if grabbed is None:
            grabbed = draw_overlay(state["image"], [label.text, label2.text])
        save_png(grabbed, snapshot)
    return result


def _wait_geometry(shared: _Shared, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with shared.lock:
            if shared.geometry is not None or shared.error is not None:
                return True
        if shared.done.wait(0.05):
            return True
    return False
