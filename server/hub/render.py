"""What one accepted frame becomes for viewers: delta messages per face and codec, or the
relayed ``fap`` message for compact viewers.

A face is deformed once per frame and encoded once per codec in use; the resulting bytes go to
every viewer of that output unchanged.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from protocol.codecs import DeltaEncoder, step_for
from protocol.fap_wire import encode_fap_f32
from protocol.frame import FapFrame
from protocol.messages import Codec, DeltaFrame
from protocol.wire import encode
from server.hub.metrics import Metrics

FAP_KEY = "fap"
"""Output key of compact viewers: they receive FAP frames, not deltas."""

OutputKey = tuple[str, str]
"""(face id, codec value), or (face id, ``FAP_KEY``) for compact viewers."""


class DeformableFace(Protocol):
    """What the hub needs of a face (``server.core.face.Face`` provides it)."""

    @property
    def vertex_count(self) -> int: ...

    @property
    def bbox_diagonal(self) -> float: ...

    def deform_into(self, frame: FapFrame, out: NDArray[np.float32]) -> object: ...


class FaceLookup(Protocol):
    """The faces the hub serves (:class:`server.loading.registry.FaceRegistry`)."""

    def ready_face(self, face_id: str) -> DeformableFace | None: ...

    def face_failed(self, face_id: str, error: str) -> None:
        """``face_id`` failed while serving (its deformation raised): take it out of service."""

    def failure(self, face_id: str) -> str | None:
        """Why ``face_id`` failed, or None (ready, loading, or unknown)."""


class SessionHost(Protocol):
    """What a session needs of the hub that owns it (:class:`server.hub.hub.Hub`)."""

    @property
    def metrics(self) -> Metrics: ...
    @property
    def faces(self) -> FaceLookup: ...
    @property
    def offload_vertices(self) -> int:
        """Faces with more vertices are deformed in ``executor``, off the event loop."""

    @property
    def executor(self) -> Executor: ...
    @property
    def prepare_frame(self) -> Callable[[bytes], bytes] | None: ...
    @property
    def node_id(self) -> str: ...


def compact_relay(frame: FapFrame, wire: bytes | None = None) -> bytes:
    """The ``fap`` message compact viewers get for ``frame``: the frame itself, unfolded.

    A compact viewer folds FAP 1/2 in and clamps unidirectional FAPs with the profiles and
    flags of its operator (PROTOCOL.md §7), so the server forwards the source's own validated
    bytes when :attr:`FapMessage.wire` kept them, and otherwise encodes the frame with float32
    values (exact for a frame's float32 values, and built vectorised).
    """
    return encode_fap_f32(frame) if wire is None else wire


@dataclass(slots=True)
class Accepted:
    frame: FapFrame
    seq: int
    arrival: float
    wire: bytes | None = None


class Renderer:
    """Per-session, per-face buffers and encoders; used by one processor task at a time."""

    __slots__ = ("buffer", "encoders", "face", "step")

    def __init__(self, face: DeformableFace) -> None:
        self.face = face
        self.buffer = np.zeros((face.vertex_count, 3), dtype=np.float32)
        self.step = step_for(face.bbox_diagonal)
        self.encoders: dict[str, DeltaEncoder] = {}

    def render(
        self, face_id: str, item: Accepted, codecs: Iterable[str], metrics: Metrics
    ) -> dict[OutputKey, bytes]:
        """Deform once, encode once per codec; returns the message bytes per output key."""
        t0 = time.perf_counter()
        self.face.deform_into(item.frame, self.buffer)
        t1 = time.perf_counter()
        metrics.deform_seconds.labels(face_id).observe(t1 - t0)
        out: dict[OutputKey, bytes] = {}
        server_time = time.time()
        for codec in codecs:
            encoder = self.encoders.get(codec)
            if encoder is None:
                encoder = self.encoders[codec] = DeltaEncoder(
                    codec, self.face.vertex_count, self.step
                )
            t2 = time.perf_counter()
            payload = encoder.encode(self.buffer)
            msg = DeltaFrame(
                item.frame.number, item.frame.timestamp, server_time, Codec(codec), payload
            )
            out[(face_id, codec)] = encode(msg)
            metrics.encode_seconds.labels(codec).observe(time.perf_counter() - t2)
        return out
