"""Replay a ``.fap`` file to a session at the file's own frame rate (times ``speed``).

Frames go out on absolute monotonic deadlines ``t0 + i / (fps × speed)`` (:class:`Pacer`), so
the stream does not drift however long it runs; the file's own timestamps are replaced by the
send time (``time.time()``, which viewers compare against) and frame numbers count up across
loops so a viewer's gap counter stays meaningful when the file restarts.

:func:`replay` with ``client=None`` paces the frames without sending them (``--dry-run``): the
pacing figures alone, which is how the drift benchmark runs without a server.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from client.errors import ClientError
from client.pacing import Pacer, PacerStats
from client.source import SourceClient
from protocol.errors import FapFileError
from protocol.fapfile.model import FapFile
from protocol.fapfile.reader import read_fap
from protocol.files import os_error_reason
from protocol.frame import FapFrame

MAX_FAP_BYTES = 256 * 1024 * 1024
MIN_SPEED = 0.01
"""Slowest playback: 100× slower than the file. Below it a frame may wait for days (the pacer
would sleep until its deadline), which looks exactly like a hang."""
MAX_SPEED = 100.0


@dataclass(frozen=True, slots=True)
class ReplayProgress:
    """A progress report: frames sent so far and the rate over the run."""

    frames: int
    achieved_fps: float
    target_fps: float
    loops: int
    dropped: int
    reconnects: int


@dataclass(frozen=True, slots=True)
class ReplayResult:
    """The end of a replay.

    Attributes:
        frames: frames paced (sent, or for a dry run, scheduled).
        sent / dropped / reconnects: the source client's counters (0 in a dry run).
        loops: completed passes over the file.
        pacing: the pacer's figures (achieved fps, drift = lateness of the last frame).
    """

    frames: int
    sent: int
    dropped: int
    reconnects: int
    loops: int
    pacing: PacerStats

    def as_dict(self) -> dict[str, object]:
        return {
            "frames": self.frames,
            "sent": self.sent,
            "dropped": self.dropped,
            "reconnects": self.reconnects,
            "loops": self.loops,
            "pacing": self.pacing.as_dict(),
        }


def load_fap(path: Path, *, strict: bool = False, vreng_v20: bool = False) -> FapFile:
    """Read a ``.fap`` file into memory (quirks repaired unless ``strict``; ``vreng_v20`` as
    :func:`protocol.fapfile.reader.read_fap`); errors name the file."""
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise ClientError(f"{path}: {os_error_reason(exc)}") from exc
    if size > MAX_FAP_BYTES:
        raise ClientError(f"{path}: {size} bytes is larger than the {MAX_FAP_BYTES}-byte limit")
    fap = read_fap(path.read_bytes(), source=str(path), strict=strict, vreng_v20=vreng_v20)
    if not fap.frames:
        raise FapFileError("the file holds no frames", source=str(path))
    return fap


async def replay(
    frames: Sequence[FapFrame],
    fps: float,
    client: SourceClient | None,
    *,
    speed: float = 1.0,
    loop: bool = False,
    max_frames: int | None = None,
    progress: Callable[[ReplayProgress], None] | None = None,
    progress_interval: float = 1.0,
) -> ReplayResult:
    """Send ``frames`` at ``fps × speed``; ``loop`` restarts at the end until ``max_frames``.

    Args:
        frames: the frames to send, in order (non-empty).
        fps: the file's frame rate.
        client: a connected source, or None to pace without sending (dry run).
        speed: playback speed factor in [MIN_SPEED, MAX_SPEED] (0.01..100).
        loop: start over after the last frame (needs ``max_frames`` or runs until cancelled).
        max_frames: stop after this many frames (None: one pass, or forever with ``loop``).
        progress: called about every ``progress_interval`` seconds.
    """
    if not frames:
        raise ClientError("nothing to replay: no frames")
    if not MIN_SPEED <= speed <= MAX_SPEED:
        raise ClientError(f"--speed must be in {MIN_SPEED:g}..{MAX_SPEED:g}, got {speed:g}")
    if max_frames is not None and max_frames < 1:
        raise ClientError(f"--frames must be >= 1, got {max_frames}")
    total = max_frames if max_frames is not None else (None if loop else len(frames))
    pacer = Pacer(fps * speed)
    next_report = time.monotonic() + progress_interval
    index = 0
    loops = 0
    while total is None or index < total:
        position = index % len(frames)
        if position == 0 and index:
            loops += 1
            if not loop:
                break
        source = frames[position]
        await pacer.tick()
        if client is not None:
            frame = source.copy()
            frame.number = index
            frame.timestamp = time.time()
            await client.send(frame)
        index += 1
        if progress is not None and time.monotonic() >= next_report:
            next_report += progress_interval
            progress(_progress(pacer, loops, client))
    if index and index % len(frames) == 0:
        loops = index // len(frames)
    stats = pacer.stats()
    counters = client.counters if client is not None else None
    return ReplayResult(
        frames=index,
        sent=counters.sent if counters else 0,
        dropped=counters.dropped if counters else 0,
        reconnects=counters.reconnects if counters else 0,
        loops=loops,
        pacing=stats,
    )


def _progress(pacer: Pacer, loops: int, client: SourceClient | None) -> ReplayProgress:
    stats = pacer.stats()
    return ReplayProgress(
        frames=stats.frames,
        achieved_fps=stats.achieved_fps,
        target_fps=stats.target_fps,
        loops=loops,
        dropped=client.counters.dropped if client else 0,
        reconnects=client.counters.reconnects if client else 0,
    )
