"""Protocol v1 messages: the ten message types, each validated when built.

Every message is one WebSocket *binary* message holding one msgpack map with string keys and a
``"type"`` key (PROTOCOL.md §2-§3); :mod:`protocol.wire` turns these dataclasses into those
bytes and back. Validation lives in each dataclass's ``__post_init__`` (the checks of
:mod:`protocol.validators` against the bounds of :mod:`protocol.limits`), so a message built
locally with bad values fails the same way as one received from a peer: with a
:class:`~protocol.errors.WireError` carrying close code 1007 and the offending field.

The compact operator, the one message with array fields, has its own module
(:mod:`protocol.compact_operator`); :data:`Message` is the union of all ten.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Final, TypeAlias

import numpy as np

from protocol.compact_operator import CompactOperator
from protocol.frame import FapFrame
from protocol.limits import (
    MAX_FACES,
    MAX_FAP_VALUE,
    MAX_FPS,
    MAX_FRAME_NUMBER,
    MAX_MESH_UNITS,
    MAX_TOKEN_CHARS,
    MAX_VERTICES,
    STEP_RANGE,
    VERSION,
)
from protocol.validators import (
    bad_field,
    check_bool,
    check_bytes,
    check_float,
    check_ident,
    check_int,
    check_optional_text,
    check_text,
    check_version,
    set_field,
)

_NORM2_BOUND: Final = MAX_FAP_VALUE**2 * (1.0 - 2.0**-20)
"""A computed sum of squares below this (rounding included) puts every value within ±2^20."""


class Codec(StrEnum):
    """Vertex-delta payload encodings (byte layouts in :mod:`protocol.codecs`)."""

    F32 = "f32"
    Q16 = "q16"
    Q16Z = "q16z"


class Role(StrEnum):
    """Which end of a session a client is: it sends FAP frames or watches the face."""

    SOURCE = "source"
    VIEWER = "viewer"


def _codec(value: object, fld: str = "codec") -> Codec:
    """A :class:`Codec` from its wire name (1007 naming ``fld`` for anything else)."""
    if isinstance(value, Codec):
        return value
    if isinstance(value, str):
        try:
            return Codec(value)
        except ValueError:
            pass
    names = ", ".join(c.value for c in Codec)
    raise bad_field(f"{value!r} is not a codec ({names})", fld)


@dataclass(frozen=True, slots=True)
class SourceHello:
    """source → server, first message: which session this source animates, at what rate."""

    session: str
    fps: float
    token: str | None = None
    version: int = VERSION

    def __post_init__(self) -> None:
        check_ident(self.session, "session")
        set_field(self, "fps", check_float(self.fps, "fps", 0.0, MAX_FPS, open_lo=True))
        check_optional_text(self.token, "token", MAX_TOKEN_CHARS)
        check_version(self.version)


@dataclass(frozen=True, slots=True)
class ViewerHello:
    """viewer → server, first message: which session/mesh to watch and how to receive it.

    ``compact=True`` asks for the sparse operator once and FAP frames afterwards (the viewer
    deforms); otherwise the server streams vertex deltas in ``codec``.
    """

    session: str
    mesh: str | None = None
    codec: Codec = Codec.Q16Z
    token: str | None = None
    compact: bool = False
    version: int = VERSION

    def __post_init__(self) -> None:
        check_ident(self.session, "session")
        if self.mesh is not None:
            check_ident(self.mesh, "mesh")
        set_field(self, "codec", _codec(self.codec))
        check_optional_text(self.token, "token", MAX_TOKEN_CHARS)
        check_bool(self.compact, "compact")
        check_version(self.version)


@dataclass(frozen=True, slots=True, eq=True)
class FapMessage:
    """One FAP frame: source → server, and server → viewer in compact mode.

    ``wire``: the bytes :func:`protocol.wire.decode` read this message from, when they may be
    relayed as they are — a ``fap`` map of protocol fields only (``type n t f vis exp``),
    integer FAP keys, at most :data:`~protocol.limits.RELAY_MAX_BYTES`; otherwise None. They
    decode to this same frame, up to the float32 rounding every peer applies, on any msgpack
    decoder that keeps the last of repeated map keys (msgpack-python and @msgpack/msgpack do),
    so a server forwards them instead of encoding the frame again.
    Not part of the message's value (ignored by ``==`` and ``repr``).
    """

    frame: FapFrame
    wire: bytes | None = field(default=None, compare=False, repr=False)

    @classmethod
    def from_checked(cls, frame: FapFrame, wire: bytes | None = None) -> FapMessage:
        """The message for a frame that already passed every check of ``__post_init__``."""
        msg = object.__new__(cls)
        object.__setattr__(msg, "frame", frame)
        object.__setattr__(msg, "wire", wire)
        return msg

    def __post_init__(self) -> None:
        if not isinstance(self.frame, FapFrame):
            raise bad_field(f"expected a FapFrame, got {type(self.frame).__name__}", "frame")
        check_int(self.frame.number, "n", 0, MAX_FRAME_NUMBER)
        if self.frame.timestamp is not None:
            check_float(self.frame.timestamp, "t")
        values = self.frame.values
        # The sum of squares bounds every value in one BLAS call (float64: float32 squares
        # cannot overflow). Only a frame of large values, or with a NaN (which the exact test
        # lets through, as it always did), needs the exact test.
        wide = values.astype(np.float64)
        if not np.dot(wide, wide) < _NORM2_BOUND and np.any(np.abs(values) > MAX_FAP_VALUE):
            worst = int(np.argmax(np.abs(values))) + 1
            raise bad_field(f"FAP {worst} exceeds |value| <= 2^20", "f")


@dataclass(frozen=True, slots=True)
class Bye:
    """Either side, last message before a normal close."""

    reason: str | None = None

    def __post_init__(self) -> None:
        check_optional_text(self.reason, "reason")


@dataclass(frozen=True, slots=True)
class Welcome:
    """server → source, reply to ``hello``: the session joined and the highest rate accepted."""

    session: str
    max_fps: float

    def __post_init__(self) -> None:
        check_ident(self.session, "session")
        set_field(self, "max_fps", check_float(self.max_fps, "max_fps", 0.0, MAX_FPS, open_lo=True))


@dataclass(frozen=True, slots=True)
class MeshInfo:
    """server → viewer, reply to ``hello``: what the following ``delta`` (or ``fap``) frames mean.

    Attributes:
        mesh: mesh id (the geometry itself is served over HTTP by the server).
        vertices: V, the vertex count every payload is sized for.
        codec: the payload codec of the ``delta`` frames that follow.
        step: quantisation step of q16/q16z in mesh units (error <= step/2 per component);
            reported for f32 too so that a client can show the precision it would get.
        bbox_diagonal: neutral mesh bounding-box diagonal, mesh units.
        compact: True when the server sends ``operator`` + ``fap`` frames instead of deltas.
        faces: mesh ids the session offers (a viewer may reconnect asking for another).
        semantics: the FAP semantics the face plays (``protocol.semantics``): ``"standard"``,
            ``"calibrated"`` or a calibrated semantics' own name; None when not said (older
            servers, which play the standard semantics).
    """

    mesh: str
    vertices: int
    codec: Codec
    step: float
    bbox_diagonal: float
    compact: bool = False
    faces: tuple[str, ...] | None = None
    semantics: str | None = None

    def __post_init__(self) -> None:
        check_ident(self.mesh, "mesh")
        check_int(self.vertices, "vertices", 1, MAX_VERTICES)
        set_field(self, "codec", _codec(self.codec))
        set_field(self, "step", check_float(self.step, "step", *STEP_RANGE))
        set_field(
            self,
            "bbox_diagonal",
            check_float(self.bbox_diagonal, "bbox_diagonal", 0.0, MAX_MESH_UNITS, open_lo=True),
        )
        check_bool(self.compact, "compact")
        if self.faces is not None:
            if not isinstance(self.faces, tuple | list) or len(self.faces) > MAX_FACES:
                raise bad_field(f"expected a list of at most {MAX_FACES} mesh ids", "faces")
            set_field(self, "faces", tuple(check_ident(f, "faces") for f in self.faces))
        if self.semantics is not None:
            check_ident(self.semantics, "semantics")


@dataclass(frozen=True, slots=True)
class DeltaFrame:
    """server → viewer: per-vertex displacements from the neutral face for one frame.

    Attributes:
        number: the source's frame number.
        source_time: capture time, seconds on the source clock, or None when the source sent none.
        server_time: when the server deformed the frame, seconds since the Unix epoch.
        codec: payload codec (always the one announced in ``mesh_info``).
        payload: encoded (V, 3) displacements, see :func:`protocol.codecs.decode_deltas`.
    """

    number: int
    source_time: float | None
    server_time: float
    codec: Codec
    payload: bytes

    def __post_init__(self) -> None:
        check_int(self.number, "n", 0, MAX_FRAME_NUMBER)
        if self.source_time is not None:
            set_field(self, "source_time", check_float(self.source_time, "t_src"))
        set_field(self, "server_time", check_float(self.server_time, "t_srv"))
        set_field(self, "codec", _codec(self.codec))
        set_field(self, "payload", check_bytes(self.payload, "d"))


@dataclass(frozen=True, slots=True)
class Status:
    """server → source/viewer: whether a source is connected and the measured rates."""

    source_present: bool
    fps: float
    fps_out: float | None = None
    viewers: int | None = None
    message: str | None = None

    def __post_init__(self) -> None:
        check_bool(self.source_present, "source")
        set_field(self, "fps", check_float(self.fps, "fps_in", 0.0, 1e6))
        if self.fps_out is not None:
            set_field(self, "fps_out", check_float(self.fps_out, "fps_out", 0.0, 1e6))
        if self.viewers is not None:
            check_int(self.viewers, "viewers", 0, 1 << 31)
        check_optional_text(self.message, "message")


@dataclass(frozen=True, slots=True)
class ErrorMessage:
    """server → any: what went wrong; ``code`` is the WebSocket close code that follows."""

    code: int
    message: str

    def __post_init__(self) -> None:
        check_int(self.code, "code", 1000, 4999)
        check_text(self.message, "message")


Message: TypeAlias = (
    SourceHello
    | ViewerHello
    | FapMessage
    | Bye
    | Welcome
    | MeshInfo
    | DeltaFrame
    | CompactOperator
    | Status
    | ErrorMessage
)
"""Every protocol v1 message."""

MESSAGE_TYPES: Final[Mapping[type[Any], str]] = {
    SourceHello: "hello",
    ViewerHello: "hello",
    FapMessage: "fap",
    Bye: "bye",
    Welcome: "welcome",
    MeshInfo: "mesh_info",
    DeltaFrame: "delta",
    CompactOperator: "operator",
    Status: "status",
    ErrorMessage: "error",
}
"""Dataclass → wire ``type`` string."""


__all__ = [
    "MESSAGE_TYPES",
    "Bye",
    "Codec",
    "DeltaFrame",
    "ErrorMessage",
    "FapMessage",
    "MeshInfo",
    "Message",
    "Role",
    "SourceHello",
    "Status",
    "ViewerHello",
    "Welcome",
]
