"""``facecast view --headless``: receive frames from a session and render the last one to PNG.

No display is needed: the frames are drawn by :class:`~client.view.render.SoftwareRenderer`
(in a worker thread, off the event loop), so two snapshots of the same pose are byte-identical
on any machine.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from client.errors import ClientError
from client.geometry import Geometry
from client.view.meter import RateMeter, ViewResult, face_changed, pose
from client.view.render import check_image_size, draw_overlay, renderer_for, save_png
from client.viewer import ViewerClient, ViewerUpdate

MAX_HEADLESS_FRAMES: Final = 100_000
MAX_WAIT_SECONDS: Final = 600.0

PROGRESS_SECONDS: Final = 2.0
"""How often a headless view waiting for frames reports its progress (``progress``)."""


@dataclass(slots=True)
class _Received:
    """What a headless view has so far: the face to draw on, the last frame, their count."""

    geometry: Geometry
    last: ViewerUpdate | None = None
    count: int = 0


async def _receive(
    viewer: ViewerClient,
    seen: _Received,
    frames: int,
    meter: RateMeter,
    progress: Callable[[str], None] | None,
) -> None:
    """Take ``frames`` frames into ``seen`` (a reconnect to another face fetches its mesh)."""
    started = time.monotonic()
    next_note = started + PROGRESS_SECONDS
    async for update in viewer:
        if face_changed(seen.geometry, update):
            seen.geometry = await viewer.geometry()  # the new face's neutral mesh
        meter.add(update)
        seen.last = update
        seen.count += 1
        if seen.count >= frames:
            return
        now = time.monotonic()
        if progress is not None and now >= next_note:
            next_note = now + PROGRESS_SECONDS
            progress(
                f"received {seen.count}/{frames} frames in {now - started:.0f} s, "
                f"{meter.fps:.1f} fps, {viewer.counters.reconnects} reconnects"
            )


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
        seen = _Received(await viewer.geometry())
        if frames:
            try:
                async with asyncio.timeout(wait):
                    await _receive(viewer, seen, frames, meter, progress)
            except TimeoutError:
                raise ClientError(
                    f"received {seen.count} of {frames} frames from session {session!r} within "
                    f"{wait:g} s (is a source streaming to it?)"
                ) from None
        counters = viewer.counters
        agreed = viewer.compact
    result = ViewResult(
        frames=seen.count,
        gaps=counters.gaps,
        reconnects=counters.reconnects,
        fps=meter.fps,
        latency_p50_ms=meter.latency_ms(50),
        latency_p95_ms=meter.latency_ms(95),
        last_number=None if seen.last is None else seen.last.number,
        snapshot=None if snapshot is None else str(snapshot),
        compact=agreed,
    )
    if snapshot is not None:
        caption = f"{session}  {result.summary()}" if overlay else None
        await asyncio.to_thread(_render_and_save, seen, size, caption, snapshot)
    return result


def _render_and_save(seen: _Received, size: int, caption: str | None, path: Path) -> None:
    """Draw the last frame (the neutral face when none came), optionally captioned, as PNG."""
    geometry = seen.geometry
    renderer = renderer_for(geometry, size, size)
    image = renderer.render(pose(geometry, seen.last))
    if caption is not None:
        image = draw_overlay(image, [caption])
    save_png(image, path)
