"""``--record DIR``: every accepted source frame appended to a standard ``.fap`` file per session.

Each session gets ``<DIR>/<session>-<UTC start>.fap`` (readable by :func:`protocol.fapfile.read_fap`
and by Xface/Greta) and a sidecar ``.jsonl`` with one line per frame::

    {"i": 0, "n": 17, "t_src": 1734080000.0123, "t_arr": 1734080000.0150}

``i`` is the frame's position in the ``.fap`` file, ``n`` the source's own frame number,
``t_src`` the source's capture time (null when it sent none) and ``t_arr`` the server's arrival
time (Unix seconds). The event loop only enqueues; one writer thread formats, writes and
flushes after every frame, so a crash loses at most the frames still queued and a normal
shutdown (:meth:`Recorder.close`) loses nothing.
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
    session: str
    fps: float
    frame: FapFrame
    arrival: float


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
        self._queue: queue.SimpleQueue[_Entry | None] = queue.SimpleQueue()
        self._tracks: dict[str, _Track] = {}
        self._written = 0
        self._enqueued = 0
        self._failed: str | None = None
        self._warned = False
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    @property
    def written(self) -> int:
        return self._written

    def record(self, session: str, fps: float, frame: FapFrame, arrival: float) -> None:
        """Queue one accepted frame (``arrival``: Unix seconds). Never blocks."""
        self._enqueued += 1
        backlog = self._enqueued - self._written
        if backlog > BACKLOG_WARNING and not self._warned:
            self._warned = True
            log.warning("recording falls behind backlog=%d dir=%s", backlog, self.directory)
        elif backlog < BACKLOG_WARNING // 2:
            self._warned = False
        self._queue.put(_Entry(session, fps, frame, arrival))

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
        track = self._tracks.get(entry.session)
        if track is None:
            track = self._tracks[entry.session] = self._open(entry)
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
            if self._failed is None:
                try:
                    self._write(entry)
                except OSError as exc:
                    self._failed = str(exc)
                    log.error("recording stopped dir=%s error=%s", self.directory, exc)
            self._written += 1
        for name, track in self._tracks.items():
            try:
                track.writer.close()
                track.fap.close()
                track.sidecar.close()
            except OSError as exc:
                log.error("closing recording failed session=%s error=%s", name, exc)

    def close(self) -> None:
        """Write everything still queued, make the headers final, stop the thread (blocking)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
