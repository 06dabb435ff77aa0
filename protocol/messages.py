"""Protocol v1 messages: typed, validated, and their msgpack wire form.

Every message is one WebSocket *binary* message holding one msgpack map with string keys and a
``"type"`` key (see PROTOCOL.md). :func:`encode` turns a message dataclass into bytes,
:func:`decode` turns bytes into a message or raises :class:`~protocol.errors.WireError` with the
close code to use. Validation lives in each dataclass's ``__post_init__``, so a message built
locally with bad values fails the same way as one received from a peer.

Forward compatibility: unknown *keys* in a known message are ignored (a v1.x peer may add
optional fields); an unknown *type* is a protocol error (1002). A missing required key or a
value of the wrong type/range is invalid payload (1007).

Close codes are mapped in one place: :data:`CLOSE_CODES` (mirrored as the table in PROTOCOL.md).
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Final, TypeAlias

import msgpack
import numpy as np
from numpy.typing import NDArray

from .errors import CloseCode, ProtocolError, WireError
from .faps import EXPRESSIONS, NUM_FAPS, VISEMES, fap_index
from .frame import (
    Expression,
    FapFrame,
    Viseme,
    expression_fields_valid,
    viseme_fields_valid,
)

SUBPROTOCOL: Final = "facecast.v1"
"""The WebSocket subprotocol (``Sec-WebSocket-Protocol``) both sides must agree on."""

VERSION: Final = 1
"""The ``v`` field of ``hello``."""

MAX_FAP_VALUE: Final = float(2**20)
"""Largest |value| accepted for a low-level FAP (FAP units); real streams stay below ~2^11."""

MAX_FPS: Final = 240.0
MAX_MESH_UNITS: Final = 1e12
"""Bound on every mesh-unit number on the wire (step, bbox diagonal, pivots)."""
STEP_RANGE: Final = (1e-30, MAX_MESH_UNITS)
"""Quantisation steps (mesh units) ``mesh_info`` and the codecs take: outside it ``1 / step``
or ``32767 · step`` leaves float32, so a decoded delta could be infinite."""
MAX_TOKEN_CHARS: Final = 256
MAX_TEXT_CHARS: Final = 1024
"""Bound on free text fields (``bye.reason``, ``status.message``, ``error.message``)."""

MAX_VERTICES: Final = 1 << 24
MAX_FRAME_NUMBER: Final = (1 << 53) - 1
"""Frame numbers are integers that survive a round trip through a JavaScript number."""

MAX_FACES: Final = 256
"""Most entries in ``mesh_info.faces``."""

_NORM2_BOUND: Final = MAX_FAP_VALUE**2 * (1.0 - 2.0**-20)
"""A computed sum of squares below this (rounding included) puts every value within ±2^20."""

SESSION_RE: Final = re.compile(r"[A-Za-z0-9_.-]{1,64}")
"""Session and mesh ids: safe in URLs, file names and log lines."""


class Codec(StrEnum):
    """Vertex-delta payload encodings (byte layouts in :mod:`protocol.codecs`)."""

    F32 = "f32"
    Q16 = "q16"
    Q16Z = "q16z"


class Role(StrEnum):
    SOURCE = "source"
    VIEWER = "viewer"


# --- the one place that maps protocol faults to WebSocket close codes ------------------------
CLOSE_CODES: Final[Mapping[str, CloseCode]] = {
    "normal": CloseCode.NORMAL,  # bye, or server shutdown of a finished session
    "going_away": CloseCode.GOING_AWAY,  # server shutting down / page closed
    "wrong_state": CloseCode.PROTOCOL_ERROR,  # message not allowed in this state or role
    "unknown_type": CloseCode.PROTOCOL_ERROR,  # "type" is not a v1 message type
    "bad_version": CloseCode.PROTOCOL_ERROR,  # hello.v is not 1
    "text_frame": CloseCode.UNSUPPORTED_DATA,  # v1 is binary-only
    "bad_msgpack": CloseCode.INVALID_PAYLOAD,  # not msgpack, trailing bytes, not a map
    "bad_field": CloseCode.INVALID_PAYLOAD,  # missing key, wrong type, out of range, bad size
    "bad_payload": CloseCode.INVALID_PAYLOAD,  # delta payload does not decode (CodecError)
    "auth": CloseCode.POLICY_VIOLATION,  # bad or missing token
    "rate": CloseCode.POLICY_VIOLATION,  # source sends faster than max_fps allows
    "too_big": CloseCode.MESSAGE_TOO_BIG,  # message larger than the receiver's limit
    "internal": CloseCode.INTERNAL_ERROR,  # server bug
    "try_again": CloseCode.TRY_AGAIN_LATER,  # server full
}


def close_code(fault: str) -> CloseCode:
    """The close code for a fault name in :data:`CLOSE_CODES`."""
    return CLOSE_CODES[fault]


def _bad(message: str, fld: str | None) -> WireError:
    return WireError(message, CLOSE_CODES["bad_field"], field=fld)


# --- field validators ------------------------------------------------------------------------
def _int(value: object, fld: str, lo: int, hi: int) -> int:
    if type(value) is int:  # what msgpack gives: skip the union isinstance tests
        if lo <= value <= hi:
            return value
    elif isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise _bad(f"expected an integer, got {type(value).__name__}", fld)
    if not lo <= value <= hi:
        raise _bad(f"{value} is out of range {lo}..{hi}", fld)
    return int(value)


def _float(
    value: object, fld: str, lo: float = -math.inf, hi: float = math.inf, *, open_lo: bool = False
) -> float:
    if type(value) is float:  # what msgpack gives: skip the union isinstance tests
        number = value
    elif isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _bad(f"expected a number, got {type(value).__name__}", fld)
    else:
        number = float(value)
    if not math.isfinite(number):
        raise _bad(f"{number} is not a finite number", fld)
    if number < lo or number > hi or (open_lo and number == lo):
        left = "(" if open_lo else "["
        raise _bad(f"{number} is out of range {left}{lo}, {hi}]", fld)
    return number


def _optional_bool(obj: Mapping[str, Any], key: str) -> Any:
    """An optional flag as sent: False when absent or nil (§2: both mean "not given")."""
    value = obj.get(key)
    return False if value is None else value


def _bool(value: object, fld: str) -> bool:
    if not isinstance(value, bool):
        raise _bad(f"expected true/false, got {type(value).__name__}", fld)
    return value


def _text(value: object, fld: str, limit: int = MAX_TEXT_CHARS) -> str:
    if not isinstance(value, str):
        raise _bad(f"expected a string, got {type(value).__name__}", fld)
    if len(value) > limit:
        raise _bad(f"{len(value)} characters, at most {limit} allowed", fld)
    return value


def _ident(value: object, fld: str) -> str:
    text = _text(value, fld, 64)
    if not SESSION_RE.fullmatch(text):
        raise _bad(f"{text!r} is not 1..64 characters of [A-Za-z0-9_.-]", fld)
    return text


def _opt_text(value: object, fld: str, limit: int = MAX_TEXT_CHARS) -> str | None:
    return None if value is None else _text(value, fld, limit)


def _codec(value: object, fld: str = "codec") -> Codec:
    if isinstance(value, Codec):
        return value
    if isinstance(value, str):
        try:
            return Codec(value)
        except ValueError:
            pass
    names = ", ".join(c.value for c in Codec)
    raise _bad(f"{value!r} is not a codec ({names})", fld)


def _bytes(value: object, fld: str) -> bytes:
    if isinstance(value, bytes):
        return value
    if isinstance(value, bytearray | memoryview):
        return bytes(value)
    raise _bad(f"expected binary data, got {type(value).__name__}", fld)


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)  # frozen dataclasses normalise their own fields


# --- messages --------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SourceHello:
    """source → server, first message: which session this source animates, at what rate."""

    session: str
    fps: float
    token: str | None = None
    version: int = VERSION

    def __post_init__(self) -> None:
        _ident(self.session, "session")
        _set(self, "fps", _float(self.fps, "fps", 0.0, MAX_FPS, open_lo=True))
        _opt_text(self.token, "token", MAX_TOKEN_CHARS)
        _check_version(self.version)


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
        _ident(self.session, "session")
        if self.mesh is not None:
            _ident(self.mesh, "mesh")
        _set(self, "codec", _codec(self.codec))
        _opt_text(self.token, "token", MAX_TOKEN_CHARS)
        _bool(self.compact, "compact")
        _check_version(self.version)


def _check_version(version: object) -> None:
    if isinstance(version, bool) or not isinstance(version, int):
        raise _bad(f"expected an integer, got {type(version).__name__}", "v")
    if version != VERSION:
        raise WireError(
            f"protocol version {version} is not supported; this peer speaks v{VERSION}",
            CLOSE_CODES["bad_version"],
            field="v",
        )


@dataclass(frozen=True, slots=True, eq=True)
class FapMessage:
    """One FAP frame: source → server, and server → viewer in compact mode.

    ``wire``: the bytes :func:`decode` read this message from, when they may be relayed as
    they are — a ``fap`` map of protocol fields only (``type n t f vis exp``), integer FAP
    keys, at most :data:`RELAY_MAX_BYTES`; otherwise None. They decode to this same frame, up
    to the float32 rounding every peer applies, on any msgpack decoder that keeps the last of
    repeated map keys (msgpack-python and @msgpack/msgpack do), so a server forwards them
    instead of encoding the frame again.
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
            raise _bad(f"expected a FapFrame, got {type(self.frame).__name__}", "frame")
        _int(self.frame.number, "n", 0, MAX_FRAME_NUMBER)
        if self.frame.timestamp is not None:
            _float(self.frame.timestamp, "t")
        values = self.frame.values
        # The sum of squares bounds every value in one BLAS call (float64: float32 squares
        # cannot overflow). Only a frame of large values, or with a NaN (which the exact test
        # lets through, as it always did), needs the exact test.
        wide = values.astype(np.float64)
        if not np.dot(wide, wide) < _NORM2_BOUND and np.any(np.abs(values) > MAX_FAP_VALUE):
            worst = int(np.argmax(np.abs(values))) + 1
            raise _bad(f"FAP {worst} exceeds |value| <= 2^20", "f")


@dataclass(frozen=True, slots=True)
class Bye:
    """Either side, last message before a normal close."""

    reason: str | None = None

    def __post_init__(self) -> None:
        _opt_text(self.reason, "reason")


@dataclass(frozen=True, slots=True)
class Welcome:
    """server → source, reply to ``hello``: the session joined and the highest rate accepted."""

    session: str
    max_fps: float

    def __post_init__(self) -> None:
        _ident(self.session, "session")
        _set(self, "max_fps", _float(self.max_fps, "max_fps", 0.0, MAX_FPS, open_lo=True))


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
    """

    mesh: str
    vertices: int
    codec: Codec
    step: float
    bbox_diagonal: float
    compact: bool = False
    faces: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        _ident(self.mesh, "mesh")
        _int(self.vertices, "vertices", 1, MAX_VERTICES)
        _set(self, "codec", _codec(self.codec))
        _set(self, "step", _float(self.step, "step", *STEP_RANGE))
        _set(
            self,
            "bbox_diagonal",
            _float(self.bbox_diagonal, "bbox_diagonal", 0.0, MAX_MESH_UNITS, open_lo=True),
        )
        _bool(self.compact, "compact")
        if self.faces is not None:
            if not isinstance(self.faces, tuple | list) or len(self.faces) > MAX_FACES:
                raise _bad(f"expected a list of at most {MAX_FACES} mesh ids", "faces")
            _set(self, "faces", tuple(_ident(f, "faces") for f in self.faces))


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
        _int(self.number, "n", 0, MAX_FRAME_NUMBER)
        if self.source_time is not None:
            _set(self, "source_time", _float(self.source_time, "t_src"))
        _set(self, "server_time", _float(self.server_time, "t_srv"))
        _set(self, "codec", _codec(self.codec))
        _set(self, "payload", _bytes(self.payload, "d"))


@dataclass(frozen=True, slots=True)
class Status:
    """server → source/viewer: whether a source is connected and the measured rates."""

    source_present: bool
    fps: float
    fps_out: float | None = None
    viewers: int | None = None
    message: str | None = None

    def __post_init__(self) -> None:
        _bool(self.source_present, "source")
        _set(self, "fps", _float(self.fps, "fps_in", 0.0, 1e6))
        if self.fps_out is not None:
            _set(self, "fps_out", _float(self.fps_out, "fps_out", 0.0, 1e6))
        if self.viewers is not None:
            _int(self.viewers, "viewers", 0, 1 << 31)
        _opt_text(self.message, "message")


@dataclass(frozen=True, slots=True)
class ErrorMessage:
    """server → any: what went wrong; ``code`` is the WebSocket close code that follows."""

    code: int
    message: str

    def __post_init__(self) -> None:
        _int(self.code, "code", 1000, 4999)
        _text(self.message, "message")


U8: TypeAlias = NDArray[np.uint8]
F32: TypeAlias = NDArray[np.float32]
U32: TypeAlias = NDArray[np.uint32]

NUM_VISEMES: Final = len(VISEMES)
NUM_EXPRESSIONS: Final = len(EXPRESSIONS)
MAX_ELL_WIDTH: Final = 64
MAX_FEATURE_POINTS: Final = 255
"""ELL indices are uint8, so at most 255 feature points (MPEG-4 defines 84)."""


def _array(value: object, fld: str, dtype: type[np.generic], shape: tuple[int, ...]) -> Any:
    if isinstance(value, bytes | bytearray | memoryview):
        expected = int(np.prod(shape)) * np.dtype(dtype).itemsize
        if len(value) != expected:
            raise _bad(f"{len(value)} bytes, expected {expected} for shape {shape}", fld)
        array = np.frombuffer(value, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape)
        array = array.astype(dtype)
    elif isinstance(value, np.ndarray):
        if value.shape != shape:
            raise _bad(f"shape {value.shape}, expected {shape}", fld)
        # a private read-only copy: freezing the caller's array would break its owner
        array = np.array(value, dtype=dtype, order="C", copy=True)
    else:
        raise _bad(f"expected an array or binary data, got {type(value).__name__}", fld)
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise _bad("contains NaN or infinity", fld)
    array.flags.writeable = False
    return array


def _rigid_steps(
    steps: object, fld: str, form: str, most: int
) -> list[tuple[int, int, int, float]]:
    """Checked ``[fap, axis, sign]`` (rotations) or ``[fap, axis, sign, unit]`` (shifts)
    entries of a rigid part; a rotation's unit slot is 0.0 and dropped by the caller."""
    width = form.count(",") + 1
    if not isinstance(steps, list | tuple) or len(steps) > most:
        raise _bad(f"expected at most {most} {form} entries", fld)
    out = []
    for step in steps:
        if not isinstance(step, list | tuple) or len(step) != width:
            raise _bad(f"expected {form}", fld)
        fap_n = _int(step[0], fld, 3, NUM_FAPS)
        axis = _int(step[1], fld, 0, 2)
        sign = _int(step[2], fld, -1, 1)
        if sign == 0:
            raise _bad("sign must be -1 or +1", fld)
        # float32 like every other mesh-unit quantity, so the wire form round-trips
        unit = float(np.float32(_float(step[3], fld, -1e6, 1e6))) if width == 4 else 0.0
        out.append((fap_n, axis, sign, unit))
    return out


@dataclass(frozen=True, slots=True, eq=False)
class RigidPivot:
    """A rigid part (eyeball, teeth, tongue, or the whole head) rotated about a pivot.

    First, for each ``(fap, axis, sign)`` in ``rotations``, in order, the part's vertices turn
    by ``sign × value(fap) × 1e-5`` rad about ``axis`` (0 = x, 1 = y, 2 = z) through ``pivot``,
    right-hand rule. Then, for each ``(fap, axis, sign, unit)`` in ``shifts``, they move by
    ``sign × value(fap) × unit`` mesh units along ``axis`` (an eyeball's thrust, FAPs 27/28:
    unit = ES / 1024): so a thrust eyeball turns about its own, moved centre. Both apply after
    the ELL operator displacement.

    Attributes:
        name: "left_eye", "right_eye", "upper_teeth", "lower_teeth", "tongue", "head", ...
        vertices: (N,) uint32 vertex indices.
        pivot: (3,) float32, mesh units.
        rotations: ((fap number, axis, sign), ...).
        shifts: ((fap number, axis, sign, unit mesh units per FAP unit), ...), at most 3.
    """

    name: str
    vertices: U32
    pivot: F32
    rotations: tuple[tuple[int, int, int], ...]
    shifts: tuple[tuple[int, int, int, float], ...] = ()

    def __post_init__(self) -> None:
        _ident(self.name, "rigid.name")
        vertices = self.vertices
        if isinstance(vertices, bytes | bytearray | memoryview):
            count = len(vertices) // 4
            _set(self, "vertices", _array(vertices, "rigid.v", np.uint32, (count,)))
        elif isinstance(vertices, np.ndarray) and vertices.ndim == 1:
            _set(self, "vertices", _array(vertices, "rigid.v", np.uint32, vertices.shape))
        else:
            raise _bad("expected (N,) vertex indices", "rigid.v")
        pivot = self.pivot
        if isinstance(pivot, list | tuple):
            # mesh units, bounded like every other mesh-unit field (a float32 must hold it)
            pivot = np.asarray(
                [_float(p, "rigid.pivot", -MAX_MESH_UNITS, MAX_MESH_UNITS) for p in pivot],
                dtype=np.float32,
            )
        elif not isinstance(pivot, np.ndarray):  # the wire form is [x, y, z], never bin
            raise _bad(f"expected [x, y, z], got {type(pivot).__name__}", "rigid.pivot")
        _set(self, "pivot", _array(pivot, "rigid.pivot", np.float32, (3,)))
        rotations = _rigid_steps(self.rotations, "rigid.rot", "[fap, axis, sign]", 8)
        _set(self, "rotations", tuple(r[:3] for r in rotations))
        shifts = _rigid_steps(self.shifts, "rigid.shift", "[fap, axis, sign, unit]", 3)
        _set(self, "shifts", tuple(shifts))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RigidPivot):
            return NotImplemented
        return (
            self.name == other.name
            and bool(np.array_equal(self.vertices, other.vertices))
            and bool(np.array_equal(self.pivot, other.pivot))
            and self.rotations == other.rotations
            and self.shifts == other.shifts
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, slots=True, eq=False)
class CompactOperator:
    """server → viewer (compact mode), once after ``mesh_info``: the viewer deforms itself.

    A viewer computes, for each ``fap`` frame with values ``f`` ((68,) FAP units, 0 where
    unmasked, index n-1 = FAP n)::

        fp = (A @ f).reshape(K, 3)                        # feature-point displacements, mesh units
        d[v] = sum_j weights[v, j] * fp[indices[v, j]]    # (V, 3) vertex displacements
        then each rigid part turns about its pivot (see RigidPivot)

    ``weights`` is (V, W) (one weight for all three axes) or (V, W, 3) (per axis). Padding
    slots have weight 0 (their index is arbitrary but < K).

    Optional extras (additive, absent in minimal operators): ``unidirectional`` marks FAPs a
    viewer clamps to >= 0 before ``A``; ``viseme_profiles`` / ``expression_profiles`` are the
    low-level FAP vectors a viewer adds for FAP 1 / FAP 2 (``f += blend/63·P[select1] + …``,
    see PROTOCOL.md).

    Attributes:
        vertices: V.
        feature_points: K (<= 255).
        indices: (V, W) uint8 feature-point index per ELL slot.
        weights: (V, W) or (V, W, 3) float32.
        fap_matrix: (3K, 68) float32, FAP units → feature-point displacement (mesh units).
        rigid: rigid parts, applied in order.
        unidirectional: (68,) bool, or None.
        viseme_profiles: (15, 68) float32 FAP vectors of visemes 0..14, or None.
        expression_profiles: (7, 68) float32 FAP vectors of expressions 0..6, or None.
    """

    vertices: int
    feature_points: int
    indices: U8
    weights: F32
    fap_matrix: F32
    rigid: tuple[RigidPivot, ...] = ()
    unidirectional: NDArray[np.bool_] | None = None
    viseme_profiles: F32 | None = None
    expression_profiles: F32 | None = None

    def __post_init__(self) -> None:
        v = _int(self.vertices, "vertices", 1, MAX_VERTICES)
        k = _int(self.feature_points, "feature_points", 1, MAX_FEATURE_POINTS)
        shape = _shape_of(self.indices, "ell_shape")
        if len(shape) != 2 or shape[0] != v or not 1 <= shape[1] <= MAX_ELL_WIDTH:
            raise _bad(f"indices shape {shape}, expected ({v}, 1..{MAX_ELL_WIDTH})", "indices")
        width = shape[1]
        indices = _array(self.indices, "indices", np.uint8, (v, width))
        if indices.size and int(indices.max()) >= k:
            raise _bad(f"feature-point index {int(indices.max())} >= K = {k}", "indices")
        _set(self, "indices", indices)
        wshape = _shape_of(self.weights, "weights_shape")
        if wshape not in ((v, width), (v, width, 3)):
            raise _bad(f"weights shape {wshape}, expected ({v}, {width}[, 3])", "weights")
        _set(self, "weights", _array(self.weights, "weights", np.float32, wshape))
        _set(self, "fap_matrix", _array(self.fap_matrix, "A", np.float32, (3 * k, NUM_FAPS)))
        if not isinstance(self.rigid, tuple | list) or len(self.rigid) > 64:
            raise _bad("expected at most 64 rigid parts", "rigid")
        for part in self.rigid:
            if not isinstance(part, RigidPivot):
                raise _bad("expected RigidPivot entries", "rigid")
            if part.vertices.size and int(part.vertices.max()) >= v:
                raise _bad(f"part {part.name} has a vertex index >= V = {v}", "rigid.v")
        _set(self, "rigid", tuple(self.rigid))
        if self.unidirectional is not None:
            uni = _array(self.unidirectional, "unidirectional", np.uint8, (NUM_FAPS,))
            if uni.size and int(uni.max()) > 1:
                raise _bad("expected 0/1 flags", "unidirectional")
            flags = uni.astype(np.bool_)
            flags.flags.writeable = False
            _set(self, "unidirectional", flags)
        for name, rows, key in (
            ("viseme_profiles", NUM_VISEMES, "visemes"),
            ("expression_profiles", NUM_EXPRESSIONS, "expressions"),
        ):
            value = getattr(self, name)
            if value is not None:
                _set(self, name, _array(value, key, np.float32, (rows, NUM_FAPS)))

    @property
    def width(self) -> int:
        """W, the ELL row width."""
        return int(self.indices.shape[1])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CompactOperator):
            return NotImplemented
        return (
            self.vertices == other.vertices
            and self.feature_points == other.feature_points
            and bool(np.array_equal(self.indices, other.indices))
            and bool(np.array_equal(self.weights, other.weights))
            and bool(np.array_equal(self.fap_matrix, other.fap_matrix))
            and self.rigid == other.rigid
            and _same(self.unidirectional, other.unidirectional)
            and _same(self.viseme_profiles, other.viseme_profiles)
            and _same(self.expression_profiles, other.expression_profiles)
        )

    __hash__ = None  # type: ignore[assignment]


def _same(a: NDArray[Any] | None, b: NDArray[Any] | None) -> bool:
    if a is None or b is None:
        return a is b
    return bool(np.array_equal(a, b))


def _shape_of(value: object, fld: str) -> tuple[int, ...]:
    if isinstance(value, np.ndarray):
        return tuple(int(s) for s in value.shape)
    raise _bad("expected a numpy array", fld)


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


# --- encoding --------------------------------------------------------------------------------
def _fap_map(frame: FapFrame) -> dict[int, float | int]:
    idx = np.flatnonzero(frame.mask[2:]) + 2
    values: list[float] = frame.values[idx].tolist()
    # .fap values are mostly integers: a msgpack int is 1-3 bytes where a float64 is 9
    return {
        n: int(v) if v.is_integer() else v for n, v in zip((idx + 1).tolist(), values, strict=True)
    }


def _rigid_wire(part: RigidPivot) -> dict[str, Any]:
    out: dict[str, Any] = {
        "name": part.name,
        "v": part.vertices.astype("<u4").tobytes(),
        "pivot": [float(p) for p in part.pivot],
        "rot": [list(r) for r in part.rotations],
    }
    if part.shifts:  # optional: viewers from before shifts existed see the same parts
        out["shift"] = [list(s) for s in part.shifts]
    return out


def to_wire(msg: Message) -> dict[str, Any]:
    """The msgpack-ready map for ``msg`` (``None`` optionals are left out)."""
    out: dict[str, Any]
    match msg:
        # the per-frame messages first: cases are tried in order
        case FapMessage(frame):
            out = {"type": "fap", "n": frame.number, "f": _fap_map(frame)}
            if frame.timestamp is not None:
                out["t"] = float(frame.timestamp)
            if frame.viseme is not None:
                out["vis"] = list(frame.viseme.fields())
            if frame.expression is not None:
                out["exp"] = list(frame.expression.fields())
        case DeltaFrame(number, t_src, t_srv, codec, payload):
            out = {"type": "delta", "n": number, "t_srv": t_srv, "codec": codec.value}
            if t_src is not None:
                out["t_src"] = t_src
            out["d"] = payload
        case SourceHello(session, fps, token, version):
            out = {"type": "hello", "role": "source", "v": version, "session": session, "fps": fps}
            if token is not None:
                out["token"] = token
        case ViewerHello(session, mesh, codec, token, compact, version):
            out = {
                "type": "hello",
                "role": "viewer",
                "v": version,
                "session": session,
                "codec": codec.value,
                "compact": compact,
            }
            if mesh is not None:
                out["mesh"] = mesh
            if token is not None:
                out["token"] = token
        case Bye(reason):
            out = {"type": "bye"}
            if reason is not None:
                out["reason"] = reason
        case Welcome(session, max_fps):
            out = {"type": "welcome", "session": session, "max_fps": max_fps}
        case MeshInfo(mesh, vertices, codec, step, diag, compact, faces):
            out = {
                "type": "mesh_info",
                "mesh": mesh,
                "vertices": vertices,
                "codec": codec.value,
                "step": step,
                "bbox_diagonal": diag,
                "compact": compact,
            }
            if faces is not None:
                out["faces"] = list(faces)
        case CompactOperator():
            out = {
                "type": "operator",
                "vertices": msg.vertices,
                "feature_points": msg.feature_points,
                "ell_shape": list(msg.indices.shape),
                "indices": msg.indices.tobytes(),
                "weights_shape": list(msg.weights.shape),
                "weights": msg.weights.astype("<f4").tobytes(),
                "A": msg.fap_matrix.astype("<f4").tobytes(),
                "rigid": [_rigid_wire(part) for part in msg.rigid],
            }
            if msg.unidirectional is not None:
                out["unidirectional"] = msg.unidirectional.astype(np.uint8).tobytes()
            if msg.viseme_profiles is not None:
                out["visemes"] = msg.viseme_profiles.astype("<f4").tobytes()
            if msg.expression_profiles is not None:
                out["expressions"] = msg.expression_profiles.astype("<f4").tobytes()
        case Status(source, fps, fps_out, viewers, message):
            out = {"type": "status", "source": source, "fps_in": fps}
            if fps_out is not None:
                out["fps_out"] = fps_out
            if viewers is not None:
                out["viewers"] = viewers
            if message is not None:
                out["message"] = message
        case ErrorMessage(code, message):
            out = {"type": "error", "code": code, "message": message}
        case _:
            raise TypeError(f"not a protocol v1 message: {type(msg).__name__}")
    return out


def encode(msg: Message) -> bytes:
    """The bytes of one WebSocket binary message carrying ``msg``."""
    if type(msg) is FapMessage:
        data = _fap_bytes(msg.frame)
        if data is not None:
            return data
    return msgpack.packb(to_wire(msg), use_bin_type=True)


# The hub encodes a ``fap`` message per frame for every compact-viewer face. _fap_bytes() writes
# the same bytes as packb(to_wire(msg)) without building the ``f`` dict: msgpack serialises a
# map as its header followed by key, value, key, value..., which is exactly the body of an array
# of those items, so it packs one flat list and splices the two map headers into the array's
# body; numpy sorts the values into ints and floats without a Python step per FAP. Frames it is
# not sure about (values beyond ±2^50, fields of unexpected types: only a frame mutated after
# validation can have them) go to the general encoder.

_LOW_LEVEL_MASK: Final = b"\x01" * (NUM_FAPS - 2)
"""``mask[2:].tobytes()`` of a frame that carries every low-level FAP."""

_FAP_KEY_ARRAY: Final = np.arange(3, NUM_FAPS + 1)
_FAP_KEY_ARRAY.flags.writeable = False

_VECTOR_MIN: Final = 16
"""From this many FAPs on, numpy's whole-array steps beat a Python loop over the values."""

_FULL_FAP_ITEMS: Final[tuple[Any, ...]] = (
    *("type", "fap", "n", None, "f"),
    *(item for n in range(3, NUM_FAPS + 1) for item in (n, None)),
)
"""What _fap_bytes() packs for a frame of every low-level FAP, n and the values left blank."""

_MAP_HEADERS: Final = tuple(
    bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big") for n in range(NUM_FAPS + 1)
)
"""msgpack map header of n entries (fixmap, then map 16)."""

_ENCODE_NORM2_LIMIT: Final = 2.0**100
"""Below this sum of squares every value is < 2^51, so an integral one converts to int64."""

_FAP_PREFIX_BYTES: Final = 13
"""Bytes of "type", "fap", "n" and "f" in msgpack: the body offset of ``f``, plus n's size."""


def _uint_size(number: int) -> int:
    """Bytes msgpack uses for a non-negative int."""
    if number < 0x80:
        return 1
    if number < 0x100:
        return 2
    if number < 0x10000:
        return 3
    return 5 if number < 0x100000000 else 9


def _fap_bytes(frame: FapFrame) -> bytes | None:
    """``encode(FapMessage(frame))`` for a frame as validation left it, else None."""
    number, values, mask = frame.number, frame.values, frame.mask
    if (
        type(number) is not int
        or not 0 <= number <= MAX_FRAME_NUMBER
        or type(values) is not np.ndarray
        or type(mask) is not np.ndarray
        or values.dtype is not _F32
        or mask.dtype is not _BOOL
        or values.shape != (NUM_FAPS,)
        or mask.shape != (NUM_FAPS,)
    ):
        return None
    low = mask[2:]
    full = low.tobytes() == _LOW_LEVEL_MASK
    chosen = values[2:] if full else values[2:][low]
    count = len(chosen)
    numbers: list[Any]
    if count < _VECTOR_MIN:  # numpy's fixed costs exceed a few Python steps
        numbers = [int(v) if v.is_integer() else v for v in chosen.tolist()]
    else:
        wide = chosen.astype(np.float64)  # exact, and its squares cannot overflow
        if not np.dot(wide, wide) < _ENCODE_NORM2_LIMIT:  # NaN and inf fail too
            return None
        integral = np.trunc(wide) == wide
        whole = np.count_nonzero(integral)
        if whole == count:  # .fap replays: integers only
            numbers = wide.astype(np.int64).tolist()
        elif whole == 0:  # trackers: float32 values only
            numbers = wide.tolist()
        else:  # integral values travel as ints (1-3 bytes instead of 9)
            mixed = wide.astype(object)
            np.copyto(mixed, wide.astype(np.int64), casting="unsafe", where=integral)
            numbers = mixed.tolist()
    if full:
        items = list(_FULL_FAP_ITEMS)  # the keys are in place already
        items[3] = number
    else:
        items = [None] * (5 + 2 * count)
        items[:5] = ("type", "fap", "n", number, "f")
        items[5::2] = _FAP_KEY_ARRAY[low].tolist()
    items[6::2] = numbers
    fields = 3
    if frame.timestamp is not None:
        items += ("t", float(frame.timestamp))
        fields += 1
    if frame.viseme is not None:
        items += ("vis", list(frame.viseme.fields()))
        fields += 1
    if frame.expression is not None:
        items += ("exp", list(frame.expression.fields()))
        fields += 1
    packed = memoryview(msgpack.packb(items))  # no bytes inside: use_bin_type is moot
    start = 1 if len(items) < 16 else 3  # the array header: fixarray or array 16
    split = start + _FAP_PREFIX_BYTES + _uint_size(number)
    return b"".join(
        (_MAP_HEADERS[fields], packed[start:split], _MAP_HEADERS[count], packed[split:])
    )


_F32_ENTRY: Final = np.dtype([("key", "u1"), ("tag", "u1"), ("value", ">f4")])
"""One ``f`` entry as msgpack writes a positive fixint key (3..68) and a float32 value."""
_MSGPACK_FLOAT32: Final = 0xCA
_F32_PREFIX: Final = msgpack.packb("type") + msgpack.packb("fap") + msgpack.packb("n")
_F32_KEY_T: Final = msgpack.packb("t")
_F32_KEY_F: Final = msgpack.packb("f")
_F32_KEY_VIS: Final = msgpack.packb("vis")
_F32_KEY_EXP: Final = msgpack.packb("exp")


def encode_fap_f32(frame: FapFrame) -> bytes:
    """The ``fap`` message of a valid ``frame`` with every FAP value as a msgpack float32.

    A frame's values are float32, so float32 on the wire is exact: it decodes (with any msgpack
    decoder) to the same frame as :func:`encode`, in 6 bytes per FAP instead of up to 10, and is
    built in a few whole-array steps — the server relays one per frame per compact face.
    ``frame`` must satisfy FapFrame's invariants (it is not checked again).
    """
    low = frame.mask[2:]
    index = np.flatnonzero(low)
    entries = np.empty(index.size, dtype=_F32_ENTRY)
    entries["key"] = index + 3
    entries["tag"] = _MSGPACK_FLOAT32
    entries["value"] = frame.values[2:][index]
    fields = 3
    parts = [b"", _F32_PREFIX, msgpack.packb(frame.number)]
    if frame.timestamp is not None:
        parts += (_F32_KEY_T, msgpack.packb(float(frame.timestamp)))
        fields += 1
    parts += (_F32_KEY_F, _MAP_HEADERS[index.size], entries.tobytes())
    if frame.viseme is not None:
        parts += (_F32_KEY_VIS, msgpack.packb(list(frame.viseme.fields())))
        fields += 1
    if frame.expression is not None:
        parts += (_F32_KEY_EXP, msgpack.packb(list(frame.expression.fields())))
        fields += 1
    parts[0] = _MAP_HEADERS[fields]
    return b"".join(parts)


# --- decoding --------------------------------------------------------------------------------
def _no_ext(code: int, data: bytes) -> Any:
    raise WireError(
        f"msgpack extension type {code} is not used by protocol v1", CLOSE_CODES["bad_msgpack"]
    )


def unpack(data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """Parse one message's msgpack map; raises WireError(1007) on anything else."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(
            f"a message is bytes, not {type(data).__name__}", CLOSE_CODES["bad_msgpack"]
        )
    size = len(data)
    try:
        obj = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=False,  # FAP maps use integer keys
            use_list=True,
            ext_hook=_no_ext,
            timestamp=0,
            max_bin_len=size,
            max_str_len=size,
            max_array_len=size,
            max_map_len=size,
            max_ext_len=0,
        )
    except WireError:
        raise
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError) as exc:
        raise WireError(
            f"not a msgpack document ({type(exc).__name__}: {exc})", CLOSE_CODES["bad_msgpack"]
        ) from exc
    if not isinstance(obj, dict):
        raise WireError(
            f"a message is a msgpack map, got {type(obj).__name__}", CLOSE_CODES["bad_msgpack"]
        )
    return obj


def _need(obj: Mapping[str, Any], key: str) -> Any:
    if key not in obj:
        raise _bad("required key is missing", key)
    return obj[key]


def _fap_frame(obj: Mapping[str, Any]) -> FapFrame:
    number = _int(_need(obj, "n"), "n", 0, MAX_FRAME_NUMBER)
    t = obj.get("t")
    timestamp = None if t is None else _float(t, "t")
    faps = _need(obj, "f")
    if not isinstance(faps, dict):
        raise _bad(f"expected a map of FAP number → value, got {type(faps).__name__}", "f")
    if len(faps) > NUM_FAPS:
        raise _bad(f"{len(faps)} entries, at most 66 low-level FAPs", "f")
    values = np.zeros(NUM_FAPS, dtype=np.float32)
    mask = np.zeros(NUM_FAPS, dtype=np.bool_)
    for key, value in faps.items():
        n = _int(key, "f", 3, NUM_FAPS)
        i = fap_index(n)
        values[i] = _float(value, f"f.{n}", -MAX_FAP_VALUE, MAX_FAP_VALUE)
        mask[i] = True
    viseme = _fields(obj.get("vis"), "vis", 4, Viseme)
    expression = _fields(obj.get("exp"), "exp", 6, Expression)
    return FapFrame(values, mask, viseme, expression, number, timestamp)


# --- the fast path for ``fap`` frames ------------------------------------------------------
# Every source sends one ``fap`` per frame, so decoding it dominates the relay's per-frame cost.
# _fap_fast() enforces the rules of _fap_frame() + FapMessage/FapFrame.__post_init__ on what
# unpack() returns, with a few whole-map passes in C (bytes(), a type-set test, math.hypot, a
# struct packer) instead of two helper calls per FAP, and builds the frame without re-checking
# it. It only ever says "valid, here is the message" or "not mine" (None): decode() then hands
# the map to the general path, which accepts it or raises its usual error. So the accepted set,
# the decoded frames and every error (message, close code, field) are the general path's;
# tests/property/test_messages_fastpath.py compares the two on generated valid and hostile maps.

RELAY_MAX_BYTES: Final = 1024
"""Largest ``fap`` message kept as :attr:`FapMessage.wire` (66 float64 FAPs take ~700)."""

_FAP_WIRE_FIELDS: Final = frozenset(("type", "n", "t", "f", "vis", "exp"))

_FAP_KEY_BYTES: Final = bytes(range(3, NUM_FAPS + 1))
"""The low-level FAP numbers 3..68 as bytes, ascending: what ``bytes(f)`` is for a full frame."""

_KEY_TO_INDEX: Final = bytes.maketrans(bytes(range(1, 256)), bytes(range(255)))
"""``bytes.translate`` table: FAP number n → its index n - 1."""

_NUMBER_TYPES: Final = frozenset((int, float))
"""The exact msgpack number types (bool, a subclass of int, is not one)."""

_INT_ONLY: Final = frozenset((int,))

_PACK_F32: Final = tuple(struct.Struct(f"<{n}f") for n in range(NUM_FAPS + 1))
"""Packers of n float32s, rounding each number as numpy's float64 → float32 cast does."""

_PACK_I32: Final = tuple(struct.Struct(f"<{n}i") for n in range(NUM_FAPS + 1))
"""Packers of n int32s: ints within ±2^20 convert to float32 exactly from there, and faster."""

_FAP_NORM_LIMIT: Final = MAX_FAP_VALUE * (1.0 - 2.0**-40)
"""Below this Euclidean norm, every value is within ±2^20 despite the rounding of hypot()."""

_FULL_MASK: Final = np.array([False, False] + [True] * (NUM_FAPS - 2), dtype=np.bool_)
_FULL_MASK.flags.writeable = False

# dtypes passed positionally: numpy parses keyword arguments slowly, by its own standards
_F32: Final = np.dtype(np.float32)
_LE_F32: Final = np.dtype("<f4")  # what the struct packers write, on any host
_LE_I32: Final = np.dtype("<i4")
_U8: Final = np.dtype(np.uint8)
_INTP: Final = np.dtype(np.intp)
_BOOL: Final = np.dtype(np.bool_)


def _fap_values_fast(
    faps: dict[Any, Any],
) -> tuple[NDArray[np.float32], NDArray[np.bool_]] | None:
    """(68,) values and mask of a valid ``fap.f`` map as msgpack decodes it, else None.

    Each check is one C-level pass over the map; the comments say why it is enough.
    """
    try:
        # ints 0..255 only: a float, str, bytes or None key raises, bool passes as 0/1
        keys = bytes(faps)
    except (TypeError, ValueError):
        return None
    if keys.translate(None, _FAP_KEY_BYTES):  # some key (True/False included) outside 3..68
        return None
    numbers = tuple(faps.values())  # built once: the C calls below take it as their args
    kinds = set(map(type, numbers))
    if not kinds <= _NUMBER_TYPES:
        return None
    # Every |value| <= their norm, so one cheap pass bounds them all (inf and NaN fail the
    # comparison). Only a frame of many large values needs the exact test of each.
    if not math.hypot(*numbers) < _FAP_NORM_LIMIT and not (
        np.abs(np.array(numbers, dtype=np.float64)).max(initial=0.0) <= MAX_FAP_VALUE
    ):
        return None
    count = len(keys)
    if kinds == _INT_ONLY:  # .fap replays
        packed = np.frombuffer(_PACK_I32[count].pack(*numbers), _LE_I32)
    else:
        packed = np.frombuffer(_PACK_F32[count].pack(*numbers), _LE_F32)
    values = np.zeros(NUM_FAPS, _F32)
    if keys == _FAP_KEY_BYTES:  # every low-level FAP, in order: what encoders write
        values[2:] = packed
        return values, _FULL_MASK.copy()
    # intp: numpy converts any other index dtype first, which costs more than this cast
    index = np.frombuffer(keys.translate(_KEY_TO_INDEX), _U8).astype(_INTP)
    values[index] = packed
    mask = np.zeros(NUM_FAPS, _BOOL)
    mask[index] = True
    return values, mask


def _fap_fast(obj: dict[str, Any]) -> FapMessage | None:
    """The message for a valid ``fap`` map as :func:`unpack` returns it, else None.

    None (anything invalid or unusual) means: ask the general path, :func:`from_wire`.
    """
    number = obj.get("n")
    if type(number) is not int or not 0 <= number <= MAX_FRAME_NUMBER:
        return None
    timestamp = obj.get("t")
    if timestamp is not None:
        kind = type(timestamp)
        if kind is float:
            if timestamp - timestamp != 0.0:  # inf or NaN
                return None
        elif kind is int:
            timestamp = float(timestamp)
        else:
            return None
    faps = obj.get("f")
    if type(faps) is not dict:
        return None
    arrays = _fap_values_fast(faps)
    if arrays is None:
        return None
    values, mask = arrays
    viseme = None
    vis = obj.get("vis")
    if vis is not None:
        if type(vis) is not list or len(vis) != 4:
            return None
        s1, s2, blend, define = vis
        if not viseme_fields_valid(s1, s2, blend, define):
            return None
        viseme = Viseme.from_checked(s1, s2, blend, define)
        mask[0] = True
    expression = None
    exp = obj.get("exp")
    if exp is not None:
        if type(exp) is not list or len(exp) != 6:
            return None
        e1, i1, e2, i2, init, define = exp
        if not expression_fields_valid(e1, i1, e2, i2, init, define):
            return None
        expression = Expression.from_checked(e1, i1, e2, i2, init, define)
        mask[1] = True
    frame = FapFrame.from_checked(values, mask, viseme, expression, number, timestamp)
    return FapMessage.from_checked(frame)


def _fields(value: object, fld: str, count: int, cls: Any) -> Any:
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != count:
        raise _bad(f"expected a list of {count} integers", fld)
    ints = [_int(v, fld, 0, 255) for v in value]
    try:
        return cls(*ints)
    except ProtocolError as exc:
        raise _bad(str(exc), fld) from exc


def _shape(obj: Mapping[str, Any], shape_key: str) -> tuple[int, ...]:
    raw_shape = _need(obj, shape_key)
    if not isinstance(raw_shape, list) or not 1 <= len(raw_shape) <= 3:
        raise _bad("expected a list of 1..3 dimensions", shape_key)
    return tuple(_int(s, shape_key, 0, MAX_VERTICES) for s in raw_shape)


def _operator(obj: Mapping[str, Any]) -> CompactOperator:
    v = _int(_need(obj, "vertices"), "vertices", 1, MAX_VERTICES)
    k = _int(_need(obj, "feature_points"), "feature_points", 1, MAX_FEATURE_POINTS)
    ell = _shape(obj, "ell_shape")
    if len(ell) != 2 or ell[0] != v or not 1 <= ell[1] <= MAX_ELL_WIDTH:
        raise _bad(f"expected [{v}, 1..{MAX_ELL_WIDTH}]", "ell_shape")
    wshape = _shape(obj, "weights_shape")
    if wshape not in ((v, ell[1]), (v, ell[1], 3)):
        raise _bad(f"expected [{v}, {ell[1]}] or [{v}, {ell[1]}, 3]", "weights_shape")
    index_array = _array(_bytes(_need(obj, "indices"), "indices"), "indices", np.uint8, ell)
    weight_array = _array(_bytes(_need(obj, "weights"), "weights"), "weights", np.float32, wshape)
    fap_matrix = _array(_bytes(_need(obj, "A"), "A"), "A", np.float32, (3 * k, NUM_FAPS))
    raw_rigid = obj.get("rigid")
    if raw_rigid is None:  # absent and nil both mean "not given" (§2)
        raw_rigid = []
    if not isinstance(raw_rigid, list):
        raise _bad("expected a list of rigid parts", "rigid")
    rigid = []
    for part in raw_rigid:
        if not isinstance(part, dict):
            raise _bad("expected a map per rigid part", "rigid")
        rigid.append(
            RigidPivot(
                _need(part, "name"),
                _bytes(_need(part, "v"), "rigid.v"),  # type: ignore[arg-type]
                _need(part, "pivot"),
                _need(part, "rot"),
                () if part.get("shift") is None else part["shift"],  # nil = absent, as elsewhere
            )
        )
    extras: list[Any] = []
    for key in ("unidirectional", "visemes", "expressions"):
        value = obj.get(key)
        extras.append(None if value is None else _bytes(value, key))
    return CompactOperator(v, k, index_array, weight_array, fap_matrix, tuple(rigid), *extras)


def from_wire(obj: Mapping[str, Any], *, ignore_unknown: bool = True) -> Message:
    """The message for one decoded msgpack map; raises WireError.

    Unknown keys are ignored (forward compatibility) unless ``ignore_unknown`` is False.
    """
    kind = obj.get("type")
    if not isinstance(kind, str):
        raise _bad("required string key is missing", "type")
    try:
        msg = _from_wire(kind, obj)
    except WireError:
        raise
    except ProtocolError as exc:  # a FapFrame/Viseme check that our field checks did not catch
        raise _bad(str(exc), None) from exc
    if not ignore_unknown:
        extra = set(obj) - _KNOWN_KEYS[kind]
        if extra:
            raise _bad(f"unknown keys {sorted(map(str, extra))}", None)
    return msg


def _from_wire(kind: str, obj: Mapping[str, Any]) -> Message:
    match kind:
        case "hello":
            role = _need(obj, "role")
            version = _need(obj, "v")
            _check_version(version)
            if role == "source":
                return SourceHello(
                    _need(obj, "session"), _need(obj, "fps"), obj.get("token"), version
                )
            if role == "viewer":
                return ViewerHello(
                    _need(obj, "session"),
                    obj.get("mesh"),
                    _need(obj, "codec"),
                    obj.get("token"),
                    _optional_bool(obj, "compact"),
                    version,
                )
            raise _bad(f"{role!r} is not a role (source, viewer)", "role")
        case "fap":
            return FapMessage(_fap_frame(obj))
        case "bye":
            return Bye(obj.get("reason"))
        case "welcome":
            return Welcome(_need(obj, "session"), _need(obj, "max_fps"))
        case "mesh_info":
            return MeshInfo(
                _need(obj, "mesh"),
                _need(obj, "vertices"),
                _need(obj, "codec"),
                _need(obj, "step"),
                _need(obj, "bbox_diagonal"),
                _optional_bool(obj, "compact"),
                _faces(obj.get("faces")),
            )
        case "delta":
            return DeltaFrame(
                _need(obj, "n"),
                obj.get("t_src"),
                _need(obj, "t_srv"),
                _need(obj, "codec"),
                _bytes(_need(obj, "d"), "d"),
            )
        case "operator":
            return _operator(obj)
        case "status":
            return Status(
                _need(obj, "source"),
                _need(obj, "fps_in"),
                obj.get("fps_out"),
                obj.get("viewers"),
                obj.get("message"),
            )
        case "error":
            return ErrorMessage(_need(obj, "code"), _need(obj, "message"))
        case _:
            raise WireError(
                f"{kind[:40]!r} is not a protocol v1 message type",
                CLOSE_CODES["unknown_type"],
                field="type",
            )


def _faces(value: object) -> tuple[str, ...] | None:
    if value is None:
        return None
    if not isinstance(value, list):
        raise _bad("expected a list of mesh ids", "faces")
    return tuple(value)


_KNOWN_KEYS: Final[Mapping[str, frozenset[str]]] = {
    "hello": frozenset(
        {"type", "role", "v", "session", "fps", "token", "mesh", "codec", "compact"}
    ),
    "fap": frozenset({"type", "n", "t", "f", "vis", "exp"}),
    "bye": frozenset({"type", "reason"}),
    "welcome": frozenset({"type", "session", "max_fps"}),
    "mesh_info": frozenset(
        {"type", "mesh", "vertices", "codec", "step", "bbox_diagonal", "compact", "faces"}
    ),
    "delta": frozenset({"type", "n", "t_src", "t_srv", "codec", "d"}),
    "operator": frozenset(
        {
            "type",
            "vertices",
            "feature_points",
            "ell_shape",
            "indices",
            "weights_shape",
            "weights",
            "A",
            "rigid",
            "unidirectional",
            "visemes",
            "expressions",
        }
    ),
    "status": frozenset({"type", "source", "fps_in", "fps_out", "viewers", "message"}),
    "error": frozenset({"type", "code", "message"}),
}


def _keys_unique(data: bytes | bytearray | memoryview, obj: Mapping[str, Any]) -> bool:
    """True when neither the message map nor its ``f`` map repeats a key.

    msgpack leaves repeated keys undefined: this library keeps the last, other decoders may
    keep the first or refuse the document. Bytes relayed to viewers must mean one frame to
    every decoder, so a message with a repeated key is decoded (last wins, like every other
    message) but never relayed as it came. Repeats only shrink the parsed maps, so comparing
    the entry counts in the map headers with the parsed sizes finds them (≈ 1.7 µs).
    """
    reader = msgpack.Unpacker(raw=False, strict_map_key=False)
    reader.feed(data)
    entries = reader.read_map_header()
    if entries != len(obj):
        return False
    for _ in range(entries):
        if reader.unpack() == "f":
            return bool(reader.read_map_header() == len(obj["f"]))
        reader.skip()
    return False


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Decode one WebSocket binary message; raises WireError carrying the close code."""
    obj = unpack(data)
    if obj.get("type") == "fap":
        msg = _fap_fast(obj)
        if msg is not None:
            # Only what the fast path accepted (int keys, plain numbers), with no field a
            # viewer would have to skip, and small: relaying can never amplify a source's junk.
            if (
                len(data) <= RELAY_MAX_BYTES
                and obj.keys() <= _FAP_WIRE_FIELDS
                and _keys_unique(data, obj)
            ):
                object.__setattr__(msg, "wire", bytes(data))
            return msg
    return from_wire(obj)


__all__ = [
    "CLOSE_CODES",
    "MAX_FAP_VALUE",
    "MAX_FPS",
    "MAX_MESH_UNITS",
    "MAX_TOKEN_CHARS",
    "MAX_VERTICES",
    "MESSAGE_TYPES",
    "RELAY_MAX_BYTES",
    "SESSION_RE",
    "STEP_RANGE",
    "SUBPROTOCOL",
    "VERSION",
    "Bye",
    "Codec",
    "CompactOperator",
    "DeltaFrame",
    "ErrorMessage",
    "FapMessage",
    "MeshInfo",
    "Message",
    "RigidPivot",
    "Role",
    "SourceHello",
    "Status",
    "ViewerHello",
    "Welcome",
    "close_code",
    "decode",
    "encode",
    "encode_fap_f32",
    "from_wire",
    "to_wire",
    "unpack",
]
