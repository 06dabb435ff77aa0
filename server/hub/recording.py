"""``--record DIR``: every accepted source frame appended to a standard ``.fap`` file per source.

Each source connection (one lease of a session) gets ``<DIR>/<session>-<UTC start>.fap``
(readable by :func:`protocol.fapfile.reader.read_fap` and by Xface/Greta) and a sidecar ``.jsonl``
with one line per frame::

    {"i": 0, "n": 17, "t_src": 1734080000.0123, "t_arr": 1734080000.0150}

``i`` is the frame's position in the ``.fap`` file, ``n`` the source's own frame number,
``t_src`` the source's capture time (null when it sent none) and ``t_arr`` the server's arrival
time (Unix seconds). The event loop only enqueues; one writer thread formats, writes and
flushes after every frame, so a crash loses at most the frames still queued and a normal
shutdown (:meth:`Recorder.close`) loses nothing. The header's frame count is brought up to date
every :data:`HEADER_SYNC_SECONDS`, so a file a crash cut off still declares (nearly) the frames
it holds. A write that fails (disk full) ends only that recording: the file is cut back to its
last complete frame and its header made to match, so it stays readable; other sources go on
recording. Past :data:`MAX_BACKLOG` queued frames (a stalled disk) frames are dropped and
counted instead of growing the server's memory without bound. When its source leaves, a recording is
finished (:meth:`Recorder.finish`: header frame count final, files closed), so a server
that sees many sources over its life holds open only the files of the sources still live,
and a source that comes back starts a new file at its own fps.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from protocol.fapfile.writer import FapWriter
from protocol.frame import FapFrame
from server.errors import ConfigError
from server.hub.metrics import Metrics

log = logging.getLogger(__name__)

BACKLOG_WARNING = 1000
"""Queued frames above which the writer is falling behind the disk (logged once per episode)."""

MAX_BACKLOG = 200_000
"""Queued frames beyond which new frames are dropped (≈ 160 MB; 26 s of 256 sessions at
30 fps): a stalled disk must not take the server down with it."""

HEADER_SYNC_SECONDS = 0.5
"""How often an open recording's header frame count is rewritten (crash safety)."""


@dataclass(slots=True)
class _Entry:
    key: int
    session: str
    fps: float
    frame: FapFrame
    arrival: float


@dataclass(slots=True)
class _Finish:
    key: int


@dataclass(slots=True)
class _Track:
    fap: TextIO
    sidecar: TextIO
    writer: FapWriter
    path: Path
    good_offset: int = 0
    """End of the last complete frame in the .fap (bytes)."""
    good_frames: int = 0
    synced_at: float = 0.0


class Recorder:
    """Owns the writer thread; :meth:`record` is safe to call from the event loop."""

    def __init__(self, directory: Path, metrics: Metrics | None = None) -> None:
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(
                f"record_dir {directory}: cannot create it ({exc.strerror})"
            ) from None
        self.directory = directory
        self._metrics = metrics
        self._queue: queue.SimpleQueue[_Entry | _Finish | None] = queue.SimpleQueue()
        self._tracks: dict[int, _Track] = {}
        """Open recordings by their source's key (writer thread only)."""
        self._written = 0
        self._enqueued = 0
        self._stopped: set[int] = set()
        """Sources whose recording failed (writer thread only): their frames are skipped."""
        self.failures = 0
        """Recordings ended by a write or open error."""
        self.dropped = 0
        """Frames not queued because the backlog was full."""
        self._warned = False
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    @property
    def written(self) -> int:
        return self._written

    @property
    def open_recordings(self) -> int:
        """Recordings whose source has not finished yet (and that got a frame)."""
        return len(self._tracks)

    def record(self, key: int, session: str, fps: float, frame: FapFrame, arrival: float) -> None:
        """Queue one accepted frame of the source ``key`` (its lease id) in ``session``
        (``arrival``: Unix seconds). Never blocks."""
        backlog = self._enqueued - self._written
        if backlog >= MAX_BACKLOG:
            if self.dropped == 0 or self.dropped % 10_000 == 0:
                log.error(
                    "recording backlog full, frames dropped=%d dir=%s",
                    self.dropped + 1,
                    self.directory,
                )
            self.dropped += 1
            return
        self._enqueued += 1
        if backlog > BACKLOG_WARNING and not self._warned:
            self._warned = True
            log.warning("recording falls behind backlog=%d dir=%s", backlog, self.directory)
        elif backlog < BACKLOG_WARNING // 2:
            self._warned = False
        self._queue.put(_Entry(key, session, fps, frame, arrival))

    def finish(self, key: int) -> None:
        """The source ``key`` has left: once its queued frames are written, make its
        recording's header final and close its files. Never blocks."""
        self._queue.put(_Finish(key))

    def _open(self, entry: _Entry) -> _Track:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(entry.arrival))
        # Names are built, never derived with with_suffix: a session id may hold dots
        # ("talk.v2"), which with_suffix would take for the extension.
        name = f"{entry.session}-{stamp}"
        suffix = 1
        while True:
            path = self.directory / f"{name}.fap"
            try:
                fap = path.open("x", encoding="utf-8", newline="\n")  # "x": no race, no reuse
                break
            except FileExistsError:
                suffix += 1
                name = f"{entry.session}-{stamp}-{suffix}"
        try:
            sidecar = (self.directory / f"{name}.jsonl").open("w", encoding="utf-8", newline="\n")
            writer = FapWriter(fap, entry.fps, name=entry.session)
        except BaseException:
            fap.close()
            raise
        log.info("recording session=%s file=%s", entry.session, path)
        return _Track(fap, sidecar, writer, path, good_offset=fap.tell())

    def _write(self, entry: _Entry) -> None:
        track = self._tracks.get(entry.key)
        if track is None:
            track = self._tracks[entry.key] = self._open(entry)
        index = track.writer.frames_written
        track.writer.write(entry.frame)  # flushes
        track.good_offset, track.good_frames = track.fap.tell(), track.writer.frames_written
        line = {
            "i": index,
            "n": entry.frame.number,
            "t_src": entry.frame.timestamp,
            "t_arr": round(entry.arrival, 6),
        }
        track.sidecar.write(json.dumps(line, separators=(",", ":")) + "\n")
        track.sidecar.flush()
        now = time.monotonic()
        if now - track.synced_at >= HEADER_SYNC_SECONDS:
            track.synced_at = now
            track.writer.sync_header()
        if self._metrics is not None:
            self._metrics.recorded.labels(entry.session).inc()

    def _run(self) -> None:
        while True:
            entry = self._queue.get()
            if entry is None:
                break
            if isinstance(entry, _Finish):
                track = self._tracks.pop(entry.key, None)
                if track is not None:
                    _close_track(track)
                continue
            if entry.key not in self._stopped:
                try:
                    self._write(entry)
                except OSError as exc:
                    self._stop(entry, exc)
            self._written += 1
        for track in self._tracks.values():
            _close_track(track)
        self._tracks.clear()

    def _stop(self, entry: _Entry, exc: OSError) -> None:
        """End the recording of ``entry``'s source after a write or open error, leaving what
        it wrote readable; the server's other recordings go on."""
        self._stopped.add(entry.key)
        self.failures += 1
        track = self._tracks.pop(entry.key, None)
        log.error(
            "recording stopped session=%s file=%s error=%s",
            entry.session,
            None if track is None else track.path,
            exc,
        )
        if track is not None:
            _salvage(track)

    def close(self) -> None:
        """Write everything still queued, make the headers final, stop the thread (blocking)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()


def _salvage(track: _Track) -> None:
    """Cut a failed recording back to its last complete frame and make the header say so.

    The text layer's buffer may hold half a frame that the disk refused: the file is fixed
    with plain descriptor calls, then its raw file object is closed first, so the buffer's
    last flush fails on it and is discarded (closing the raw object, not the descriptor
    number, cannot close a descriptor another thread has opened since).
    """
    for stream, keep in ((track.fap, track.good_offset), (track.sidecar, None)):
        raw = getattr(getattr(stream, "buffer", None), "raw", None)
        try:
            if keep is not None:
                fd = stream.fileno()
                os.ftruncate(fd, keep)
                offset = track.writer.header_offset
                if offset is not None:
                    os.pwrite(fd, track.writer.header_text(track.good_frames).encode(), offset)
        except OSError as exc:
            log.error("salvaging recording failed file=%s error=%s", track.path, exc)
        with contextlib.suppress(OSError, ValueError):
            if raw is not None:
                raw.close()
        with contextlib.suppress(OSError, ValueError):
            stream.close()  # the pending buffer's flush fails on the closed raw file
    log.info("recording kept file=%s frames=%d", track.path, track.good_frames)


def _close_track(track: _Track) -> None:
    """Make the header's frame count final and close both files (each step on its own: a
    full disk failing the header rewrite must not keep the files open)."""
    failed = False
    for step in (track.writer.close, track.fap.close, track.sidecar.close):
        try:
            step()
        except OSError as exc:
            failed = True
            log.error("closing recording failed file=%s error=%s", track.path, exc)
    if not failed:
        log.info("recording finished file=%s frames=%d", track.path, track.writer.frames_written)
