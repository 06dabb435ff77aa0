"""A session's fan-out: each accepted frame becomes the messages its viewers need, and reaches
them without anyone waiting.

Per frame, in the source's read callback (nothing is queued for a task):

* compact viewers' ``fap`` message (the source's own validated bytes when kept) and the deltas
  of every face small enough for the loop (at most ``offload_vertices``) are built and fanned
  out at once;
* every larger face gets the frame in its own one-frame slot: its worker deforms it in the
  hub's threads and fans that face's deltas out when done; a newer frame arriving meanwhile
  replaces the pending one (counted as skipped). Faces are independent: a slow face drops its
  own frames, never the others' (``docs/ALGORITHM.md`` has the cost per vertex);
* a face whose deformation fails is failed alone: its viewers are closed with 1011 and an
  ``error``, the registry marks it failed, every other face of the session goes on.

Fanning out is broadcast-style: the SAME bytes object goes to every viewer of an output,
written at once to each viewer whose sender is idle, else put into that viewer's one-frame
mailbox. The latest output per viewer kind is kept, so a viewer that joins gets the held
pose at once (or it is rendered for it).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Iterable, Mapping
from typing import Protocol

from protocol.errors import CloseCode
from server.errors import ServerError
from server.hub.mailbox import Mailbox, Packet
from server.hub.render import (
    FAP_KEY,
    Accepted,
    DeformableFace,
    OutputKey,
    Renderer,
    SessionHost,
    compact_relay,
)

log = logging.getLogger(__name__)


class Receiver(Protocol):
    """A viewer as the fan-out sees it (:class:`server.hub.session.Viewer`)."""

    last_seq: int
    sent: int

    @property
    def key(self) -> OutputKey: ...

    @property
    def mailbox(self) -> Mailbox: ...


class Owner(Protocol):
    """The session a fan-out belongs to (:class:`server.hub.session.Session`)."""

    @property
    def name(self) -> str: ...

    @property
    def groups(self) -> Mapping[OutputKey, Mapping[int, Receiver]]: ...

    @property
    def latest(self) -> Accepted | None: ...

    def count_fan_out(
        self, seq: int, reached: bool, written: int, direct: int, drops: int, arrival: float
    ) -> None: ...

    def count_skipped(self) -> None: ...


class _Closed:
    """The owner of a closed fan-out: no viewers, nothing to count."""

    name = "(closed)"
    groups: Mapping[OutputKey, Mapping[int, Receiver]] = {}
    latest: Accepted | None = None

    def count_fan_out(
        self, seq: int, reached: bool, written: int, direct: int, drops: int, arrival: float
    ) -> None:
        pass

    def count_skipped(self) -> None:
        pass


_CLOSED: Owner = _Closed()


class OffloadedFace:
    """One large face of a session: renders in the hub's threads, one frame at a time, always
    the newest (a one-frame slot), and fans its own output out when it is done."""

    __slots__ = ("_fanout", "_inflight", "_pending", "_task", "face", "face_id", "renderer")

    def __init__(self, fanout: Fanout, face_id: str, face: DeformableFace) -> None:
        self._fanout = fanout
        self.face_id = face_id
        self.face = face
        self.renderer = Renderer(face)
        self._pending: tuple[Accepted, set[str]] | None = None
        self._inflight: tuple[int, frozenset[str]] | None = None
        self._task: asyncio.Task[None] | None = None

    def request(self, item: Accepted, codecs: Iterable[str]) -> None:
        """Render ``item`` for ``codecs`` as soon as the face is free; replaces a pending one."""
        wanted = set(codecs)
        inflight = self._inflight
        if inflight is not None and inflight[0] == item.seq and wanted <= inflight[1]:
            return  # being rendered already: its fan-out serves whoever asks now
        if self._pending is not None:
            pending, pending_codecs = self._pending
            if pending.seq == item.seq:
                wanted |= pending_codecs
            else:
                self._fanout.session.count_skipped()
        self._pending = (item, wanted)
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(
                self._run(), name=f"render-{self._fanout.session.name}-{self.face_id}"
            )

    async def _run(self) -> None:
        fanout = self._fanout
        hub = fanout.hub
        loop = asyncio.get_running_loop()
        try:
            while self._pending is not None:
                item, codecs = self._pending
                self._pending = None
                self._inflight = (item.seq, frozenset(codecs))
                try:
                    outputs = await loop.run_in_executor(
                        hub.executor,
                        self.renderer.render,
                        self.face_id,
                        item,
                        sorted(codecs),
                        hub.metrics,
                    )
                except Exception as exc:
                    fanout.fail_face(self.face_id, exc)
                    return
                finally:
                    self._inflight = None
                fanout.deliver(item, outputs)
                await asyncio.sleep(0)  # the viewers' senders take it before the next one
        finally:
            self._task = None

    def cancel(self) -> None:
        if self._task is not None:
            self._task.cancel()


class Fanout:
    """Outputs and delivery of one session (owned by :class:`~server.hub.session.Session`)."""

    def __init__(self, session: Owner, hub: SessionHost) -> None:
        self.session: Owner = session
        self.hub = hub
        self._renderers: dict[str, Renderer] = {}
        self._offloaded: dict[str, OffloadedFace] = {}
        self._latest: dict[OutputKey, Packet] = {}
        """The newest output per viewer kind (for joiners: they share its framed bytes)."""
        self._failed: set[str] = set()
        self._fanned_seq = -1

    # -- building ---------------------------------------------------------------------------
    def frame(self, item: Accepted) -> None:
        """Everything ``item`` becomes, for every viewer kind of the session; never raises."""
        try:
            self._build(item, list(self.session.groups))
        except Exception:  # a bug here must not reach the source's read
            log.exception("frame failed session=%s seq=%d", self.session.name, item.seq)

    def _build(self, item: Accepted, keys: Iterable[OutputKey]) -> None:
        outputs: dict[OutputKey, bytes] = {}
        wanted: dict[str, list[str]] = {}
        for key in keys:
            face_id, codec = key
            if codec == FAP_KEY:
                outputs[key] = compact_relay(item.frame, item.wire)
            elif face_id not in self._failed:
                wanted.setdefault(face_id, []).append(codec)
        hub = self.hub
        for face_id, codecs in wanted.items():
            face = hub.faces.ready_face(face_id)
            if face is None:
                failure = hub.faces.failure(face_id)
                if failure is not None:  # it failed in another session: its viewers here too
                    self.fail_face(face_id, ServerError(failure))
                continue
            if face.vertex_count > hub.offload_vertices:
                self._offloaded_face(face_id, face).request(item, codecs)
                continue
            try:
                outputs.update(
                    self._renderer(face_id, face).render(face_id, item, codecs, hub.metrics)
                )
            except Exception as exc:
                self.fail_face(face_id, exc)
        if outputs:
            self.deliver(item, outputs)

    def _renderer(self, face_id: str, face: DeformableFace) -> Renderer:
        renderer = self._renderers.get(face_id)
        if renderer is None or renderer.face is not face:
            renderer = self._renderers[face_id] = Renderer(face)
        return renderer

    def _offloaded_face(self, face_id: str, face: DeformableFace) -> OffloadedFace:
        worker = self._offloaded.get(face_id)
        if worker is None or worker.face is not face:
            if worker is not None:
                worker.cancel()
            worker = self._offloaded[face_id] = OffloadedFace(self, face_id, face)
        return worker

    def joined(self, viewer: Receiver) -> None:
        """Give a viewer that just joined the held pose: the kept output, or a render of it."""
        latest = self.session.latest
        if latest is None:
            return
        kept = self._latest.get(viewer.key)
        if kept is not None and kept.seq == latest.seq:
            viewer.last_seq = latest.seq
            viewer.mailbox.put_frame(kept)
            return
        self._build(latest, [viewer.key])

    # -- delivering -------------------------------------------------------------------------
    def deliver(self, item: Accepted, outputs: dict[OutputKey, bytes]) -> None:
        """Fan ``outputs`` of ``item`` out to the viewers that have not had ``item`` yet.

        Like a broadcast: a viewer whose sender is idle is written to right here, in one tight
        loop; only a busy (slow) one gets the frame in its mailbox, replacing any unsent one.
        Neither path waits, so no viewer can slow the others or the source.
        """
        session = self.session
        seq = item.seq
        prepare = self.hub.prepare_frame
        drops = written = direct = 0
        reached = False
        for key, data in outputs.items():
            # Framed once per output: every viewer gets the same transport bytes, and so does
            # a viewer joining later (the kept packet): viewers stuck on one frame share it.
            framed = prepare(data) if prepare is not None else None
            packet = Packet(data, seq, item.arrival, framed)
            kept = self._latest.get(key)
            if kept is None or kept.seq <= seq:
                self._latest[key] = packet
            group = session.groups.get(key)
            if not group:
                continue
            for viewer in group.values():
                if viewer.last_seq >= seq:
                    continue
                viewer.last_seq = seq
                reached = True
                box = viewer.mailbox
                if framed is not None and box.direct is not None:
                    # Pre-framed, shared bytes only: a transport that cannot take them now gets
                    # them from the mailbox once it drains, still shared (an ASGI send would
                    # frame a copy for this viewer alone: 12 slow viewers of a 3.6 MB frame
                    # held 48 MB that way).
                    if box.write_framed(framed):
                        viewer.sent += 1
                        direct += 1
                        continue
                elif box.write_now(data):
                    viewer.sent += 1
                    written += 1
                    continue
                drops += box.put_frame(packet)
        session.count_fan_out(seq, reached, written, direct, drops, item.arrival)

    def unwatched(self, key: OutputKey) -> None:
        """No viewer wants ``key`` any more: drop its kept output, and the face's render state
        (buffer, encoders, worker) once no viewer of the session watches that face."""
        self._latest.pop(key, None)
        face_id = key[0]
        if any(k[0] == face_id for k in self.session.groups):
            renderer = self._renderers.get(face_id)
            if renderer is not None:
                renderer.encoders.pop(key[1], None)
            return
        self._renderers.pop(face_id, None)
        worker = self._offloaded.pop(face_id, None)
        if worker is not None:
            worker.cancel()

    # -- failures and life ------------------------------------------------------------------
    def fail_face(self, face_id: str, exc: BaseException) -> None:
        """``face_id`` cannot be deformed: close its viewers (1011 + ``error``), mark it failed
        in the registry, and leave the session's other faces alone."""
        reason = f"face {face_id!r} cannot be deformed: {exc}"[:200]
        if face_id not in self._failed:
            self._failed.add(face_id)
            log.error("face failed session=%s face=%s", self.session.name, face_id, exc_info=exc)
            with contextlib.suppress(Exception):
                self.hub.faces.face_failed(face_id, str(exc) or type(exc).__name__)
        for key, group in list(self.session.groups.items()):
            if key[0] == face_id:
                for viewer in list(group.values()):
                    viewer.mailbox.close(CloseCode.INTERNAL_ERROR, reason)
        worker = self._offloaded.pop(face_id, None)
        if worker is not None:
            worker.cancel()

    def close(self) -> None:
        """Stop the workers and let go of the session: an evicted session is then freed by
        reference counting alone (the server's raised GC thresholds make full collections
        rare), not kept by the fan-out's references back to it."""
        for worker in self._offloaded.values():
            worker.cancel()
        self._offloaded.clear()
        self._latest.clear()
        self.session = _CLOSED

    def fanned(self, seq: int) -> bool:
        """True the first time ``seq`` reaches a viewer (a re-render for joiners is the same
        frame, not another)."""
        if seq > self._fanned_seq:
            self._fanned_seq = seq
            return True
        return False
