"""``--record DIR``: every accepted source frame appended to a standard ``.fap`` file per source.

Each source connection (one lease of a session) gets ``<DIR>/<session>-<UTC start>.fap``
(readable by :func:`protocol.fapfile.read_fap` and by Xface/Greta) and a sidecar ``.jsonl``
with one line per frame::

    {"i": 0, "n": 17, "t_src": 1734080000.0123, "t_arr": 1734080000.0150}

``i`` is the frame's position in the ``.fap`` file, ``n`` the source's own frame number,
``t_src`` the source's capture time (null when it sent none) and ``t_arr`` the server's arrival
time (Unix seconds). The event loop only enqueues; one writer thread formats, writes and
flushes after every frame, so a crash loses at most the frames still queued and a normal
shutdown (:meth:`Recorder.close`) loses nothing. When its source leaves, a recording is
finished (:meth:`Recorder.finish`: header frame count final, files closed), so a server
that sees many sources over its life holds open only the files of the sources still live,
and a source that comes back starts a new file at its own fps.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from protocol.fapfile import FapWriter
from protocol.frame import FapFrame

from .errors import ConfigError
from .metrics import Metrics

log = logging.getLogger(__name__)

BACKLOG_WARNING = 1000
"""Queued frames above which the writer is falling behind the disk (logged once per episode)."""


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
        self._failed: str | None = None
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
        self._enqueued += 1
        backlog = self._enqueued - self._written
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
        base = self.directory / f"{entry.session}-{stamp}"
        path = base.with_suffix(".fap")
        suffix = 1
        while path.exists():
            suffix += 1
            path = self.directory / f"{base.name}-{suffix}.fap"
        fap = path.open("w", encoding="utf-8", newline="\n")
        sidecar = path.with_suffix(".jsonl").open("w", encoding="utf-8", newline="\n")
        writer = FapWriter(fap, entry.fps, name=entry.session)
        log.info("recording session=%s file=%s", entry.session, path)
        return _Track(fap, sidecar, writer, path)

    def _write(self, entry: _Entry) -> None:
        track = self._tracks.get(entry.key)
        if track is None:
            track = self._tracks[entry.key] = self._open(entry)
        index = track.writer.frames_written
        track.writer.write(entry.frame)  # flushes
        line = {
            "i": index,
            "n": entry.frame.number,
            "t_src": entry.frame.timestamp,
            "t_arr": round(entry.arrival, 6),
        }
        track.sidecar.write(json.dumps(line, separators=(",", ":")) + "\n")
        track.sidecar.flush()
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
            if self._failed is None:
                try:
                    self._write(entry)
                except OSError as exc:
                    self._failed = str(exc)
                    log.error("recording stopped dir=%s error=%s", self.directory, exc)
            self._written += 1
        for track in self._tracks.values():
            _close_track(track)
        self._tracks.clear()

    def close(self) -> None:
        """Write everything still queued, make the headers final, stop the thread (blocking)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()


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
