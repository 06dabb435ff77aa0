"""``facecast track video --camera N``: a camera tracked live (:mod:`client.tracking.live`).

Frames are read, tracked by Face Mesh and fitted one at a time in a worker thread (OpenCV and
MediaPipe block), the first face being the neutral one. With ``--url`` each FAP frame is sent
to the session as soon as it exists; with ``--out`` the frames are written to a ``.fap`` file
when the capture stops (``--seconds``, Ctrl-C, or the end of the stream).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from client.cli.progress import StderrProgress
from client.errors import TrackingError
from protocol.frame import FapFrame


class _Camera:
    """Camera frames -> FAP frames, one :meth:`step` at a time (blocking: run in a thread)."""

    def __init__(self, args: argparse.Namespace) -> None:
        from client.tracking.facemesh import VIDEO_SETTINGS, FaceMesh, open_video, video_frames
        from client.tracking.live import LiveTracker
        from protocol.semantics import resolve_semantics

        if args.fit != "model":
            raise TrackingError("--camera tracks with the model fit only (drop --fit direct)")
        capture, info = open_video(args.camera)
        self.info = info
        self.status = StderrProgress()
        self.frames: Iterator[tuple[float, Any]] = video_frames(capture)
        self.mesh = FaceMesh(VIDEO_SETTINGS)
        self.tracker = LiveTracker(
            resolve_semantics(args.semantics),
            info.width,
            info.height,
            method=args.method,
            smoothing=args.smooth,
        )
        self.started = time.monotonic()
        self.limit = args.seconds

    def step(self) -> tuple[bool, FapFrame | None]:
        """(still running, the next FAP frame or None while no face has been seen)."""
        if self.limit is not None and time.monotonic() - self.started >= self.limit:
            return False, None
        item = next(self.frames, None)
        if item is None:
            return False, None
        stamp, rgb = item
        return True, self.tracker.push(self.mesh.landmarks(rgb), stamp)

    def close(self) -> None:
        self.mesh.close()
        close = getattr(self.frames, "close", None)
        if close is not None:
            close()


def _status(camera: _Camera, sent: int) -> None:
    t = camera.tracker
    neutral = f"neutral frame {t.neutral_frame}"
    if t.neutral_frame is None:
        neutral = "waiting for a face"
    camera.status.update(f"camera: {t.frames} frames, {sent} sent, {neutral}", stage="camera")


async def _live(camera: _Camera, url: str, session: str, token: str | None) -> int:
    from client.source import SourceClient
    from protocol.limits import MAX_FPS

    fps = min(camera.info.fps or 30.0, MAX_FPS)
    sent = 0
    async with SourceClient(url, session, token, fps=fps) as source:
        while True:
            running, frame = await asyncio.to_thread(camera.step)
            if not running:
                break
            if frame is not None and await source.send(
                FapFrame(frame.values, frame.mask, number=frame.number)
            ):
                sent += 1
            if camera.tracker.frames % 30 == 0:
                _status(camera, sent)
    return sent


def camera_command(args: argparse.Namespace) -> int:
    """Track camera ``args.camera`` live (module doc)."""
    camera = _Camera(args)
    frames: list[FapFrame] = []
    try:
        if args.url is not None:
            sent = asyncio.run(_live(camera, args.url, args.session, args.token))
            camera.status.end()
            print(f"sent {sent} frames to {args.url}", file=sys.stderr)
            return 0
        try:
            while True:
                running, frame = camera.step()
                if not running:
                    break
                if frame is not None:
                    frames.append(frame)
                if camera.tracker.frames % 30 == 0:
                    _status(camera, len(frames))
        except KeyboardInterrupt:
            pass
    finally:
        camera.close()
    return _write(args, camera, frames)


def _write(args: argparse.Namespace, camera: _Camera, frames: list[FapFrame]) -> int:
    from client.tracking.pipeline import rounded
    from protocol.fapfile.writer import write_fap

    camera.status.end()
    if not frames:
        raise TrackingError(f"camera {args.camera}: no face was seen; nothing to write")
    fps = float(args.fps or camera.info.fps or 30.0)
    text = write_fap(rounded(frames), fps, args.name or f"camera{args.camera}")
    if args.out == "-":
        sys.stdout.write(text)
    else:
        Path(args.out).write_text(text, encoding="utf-8", newline="\n")
        print(f"wrote {len(frames)} frames to {args.out}", file=sys.stderr)
    return 0
