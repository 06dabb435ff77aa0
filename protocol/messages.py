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
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Final, TypeAlias

import msgpack
import numpy as np
from numpy.typing import NDArray

from .errors import CloseCode, ProtocolError, WireError
from .faps import EXPRESSIONS, NUM_FAPS, VISEMES, fap_index
from .frame import Expression, FapFrame, Viseme

SUBPROTOCOL: Final = "facecast.v1"
"""The WebSocket subprotocol (``Sec-WebSocket-Protocol``) both sides must agree on."""

VERSION: Final = 1
"""The ``v`` field of ``hello``."""

MAX_FAP_VALUE: Final = float(2**20)
"""Largest |value| accepted for a low-level FAP (FAP units); real streams stay below ~2^11."""

MAX_FPS: Final = 240.0
MAX_TOKEN_CHARS: Final = 256
MAX_TEXT_CHARS: Final = 1024
"""Bound on free text fields (``bye.reason``, ``status.message``, ``error.message``)."""

MAX_VERTICES: Final = 1 << 24
MAX_FRAME_NUMBER: Final = (1 << 53) - 1
"""Frame numbers are integers that survive a round trip through a JavaScript number."""

MAX_FACES: Final = 256
"""Most entries in ``mesh_info.faces``."""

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
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise _bad(f"expected an integer, got {type(value).__name__}", fld)
    if not lo <= value <= hi:
        raise _bad(f"{value} is out of range {lo}..{hi}", fld)
    return int(value)


def _float(
    value: object, fld: str, lo: float = -math.inf, hi: float = math.inf, *, open_lo: bool = False
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _bad(f"expected a number, got {type(value).__name__}", fld)
    number = float(value)
    if not math.isfinite(number):
        raise _bad(f"{number} is not a finite number", fld)
    if number < lo or number > hi or (open_lo and number == lo):
        left = "(" if open_lo else "["
        raise _bad(f"{number} is out of range {left}{lo}, {hi}]", fld)
    return number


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
    """One FAP frame: source → server, and server → viewer in compact mode."""

    frame: FapFrame

    def __post_init__(self) -> None:
        if not isinstance(self.frame, FapFrame):
            raise _bad(f"expected a FapFrame, got {type(self.frame).__name__}", "frame")
        _int(self.frame.number, "n", 0, MAX_FRAME_NUMBER)
        if self.frame.timestamp is not None:
            _float(self.frame.timestamp, "t")
        if np.any(np.abs(self.frame.values) > MAX_FAP_VALUE):
            worst = int(np.argmax(np.abs(self.frame.values))) + 1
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
        _set(self, "step", _float(self.step, "step", 0.0, 1e12, open_lo=True))
        _set(
            self,
            "bbox_diagonal",
            _float(self.bbox_diagonal, "bbox_diagonal", 0.0, 1e12, open_lo=True),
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


@dataclass(frozen=True, slots=True, eq=False)
class RigidPivot:
    """A rigid part (eyeball, teeth, tongue, or the whole head) rotated about a pivot.

    For each ``(fap, axis, sign)`` in ``rotations``, in order, the part's vertices turn by
    ``sign × value(fap) × 1e-5`` rad about ``axis`` (0 = x, 1 = y, 2 = z) through ``pivot``,
    right-hand rule. The rotation applies after the ELL operator displacement.

    Attributes:
        name: "left_eye", "right_eye", "upper_teeth", "lower_teeth", "tongue", "head", ...
        vertices: (N,) uint32 vertex indices.
        pivot: (3,) float32, mesh units.
        rotations: ((fap number, axis, sign), ...).
    """

    name: str
    vertices: U32
    pivot: F32
    rotations: tuple[tuple[int, int, int], ...]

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
            pivot = np.asarray([_float(p, "rigid.pivot") for p in pivot], dtype=np.float32)
        _set(self, "pivot", _array(pivot, "rigid.pivot", np.float32, (3,)))
        rotations = []
        if not isinstance(self.rotations, list | tuple) or len(self.rotations) > 8:
            raise _bad("expected at most 8 [fap, axis, sign] triples", "rigid.rot")
        for rot in self.rotations:
            if not isinstance(rot, list | tuple) or len(rot) != 3:
                raise _bad("expected [fap, axis, sign]", "rigid.rot")
            fap_n = _int(rot[0], "rigid.rot", 3, NUM_FAPS)
            axis = _int(rot[1], "rigid.rot", 0, 2)
            sign = _int(rot[2], "rigid.rot", -1, 1)
            if sign == 0:
                raise _bad("sign must be -1 or +1", "rigid.rot")
            rotations.append((fap_n, axis, sign))
        _set(self, "rotations", tuple(rotations))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RigidPivot):
            return NotImplemented
        return (
            self.name == other.name
            and bool(np.array_equal(self.vertices, other.vertices))
            and bool(np.array_equal(self.pivot, other.pivot))
            and self.rotations == other.rotations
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


def to_wire(msg: Message) -> dict[str, Any]:
    """The msgpack-ready map for ``msg`` (``None`` optionals are left out)."""
    out: dict[str, Any]
    match msg:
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
        case FapMessage(frame):
            out = {"type": "fap", "n": frame.number, "f": _fap_map(frame)}
            if frame.timestamp is not None:
                out["t"] = float(frame.timestamp)
            if frame.viseme is not None:
                out["vis"] = list(frame.viseme.fields())
            if frame.expression is not None:
                out["exp"] = list(frame.expression.fields())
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
        case DeltaFrame(number, t_src, t_srv, codec, payload):
            out = {"type": "delta", "n": number, "t_srv": t_srv, "codec": codec.value}
            if t_src is not None:
                out["t_src"] = t_src
            out["d"] = payload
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
                "rigid": [
                    {
                        "name": part.name,
                        "v": part.vertices.astype("<u4").tobytes(),
                        "pivot": [float(p) for p in part.pivot],
                        "rot": [list(r) for r in part.rotations],
                    }
                    for part in msg.rigid
                ],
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
    return msgpack.packb(to_wire(msg), use_bin_type=True)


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
    raw_rigid = obj.get("rigid", [])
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
                    obj.get("compact", False),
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
                obj.get("compact", False),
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


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Decode one WebSocket binary message; raises WireError carrying the close code."""
    return from_wire(unpack(data))


__all__ = [
    "CLOSE_CODES",
    "MAX_FAP_VALUE",
    "MAX_FPS",
    "MAX_TOKEN_CHARS",
    "MAX_VERTICES",
    "MESSAGE_TYPES",
    "SESSION_RE",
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
    "from_wire",
    "to_wire",
    "unpack",
]
