"""Protocol v1 on the wire: the one encoder and decoder of every message.

:func:`encode` turns a message (:mod:`protocol.messages`) into the bytes of one WebSocket
binary message; :func:`decode` turns such bytes into a message or raises
:class:`~protocol.errors.WireError` with the close code to use
(:data:`~protocol.errors.CLOSE_CODES`). In between sit :func:`to_wire` / :func:`from_wire`
(message ↔ the msgpack-ready map) and :func:`unpack` (bytes → map; nothing but a map of plain
msgpack types is accepted).

The ``fap`` message, one per frame, takes the fast paths of :mod:`protocol.fap_wire` both ways;
anything they do not accept goes the general way, so both give the same result.

Forward compatibility: unknown *keys* in a known message are ignored (a v1.x peer may add
optional fields); an unknown *type* is a protocol error (1002). A missing required key or a
value of the wrong type/range is invalid payload (1007).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

import msgpack
import numpy as np

from protocol.compact_operator import CompactOperator, RigidPivot
from protocol.errors import CLOSE_CODES, ProtocolError, WireError
from protocol.fap_wire import (
    FAP_KEYS,
    FAP_WIRE,
    fap_from_wire,
    fap_to_wire,
    fast_fap_bytes,
    fast_fap_message,
    relayable,
)
from protocol.faps import NUM_FAPS
from protocol.limits import MAX_ELL_WIDTH, MAX_FEATURE_POINTS, MAX_VERTICES
from protocol.messages import (
    Bye,
    DeltaFrame,
    ErrorMessage,
    FapMessage,
    MeshInfo,
    Message,
    SourceHello,
    Status,
    ViewerHello,
    Welcome,
)
from protocol.validators import (
    bad_field,
    check_array,
    check_bytes,
    check_int,
    check_version,
    optional_flag,
    required,
)


# --- encoding --------------------------------------------------------------------------------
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
            out = fap_to_wire(frame)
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
        case MeshInfo(mesh, vertices, codec, step, diag, compact, faces, semantics):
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
            if semantics is not None:
                out["semantics"] = semantics
        case CompactOperator():
            out = _operator_wire(msg)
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


def _operator_wire(msg: CompactOperator) -> dict[str, Any]:
    out: dict[str, Any] = {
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
    return out


def encode(msg: Message) -> bytes:
    """The bytes of one WebSocket binary message carrying ``msg``."""
    if type(msg) is FapMessage:
        data = fast_fap_bytes(msg.frame)
        if data is not None:
            return data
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


def _shape(obj: Mapping[str, Any], shape_key: str) -> tuple[int, ...]:
    raw_shape = required(obj, shape_key)
    if not isinstance(raw_shape, list) or not 1 <= len(raw_shape) <= 3:
        raise bad_field("expected a list of 1..3 dimensions", shape_key)
    return tuple(check_int(s, shape_key, 0, MAX_VERTICES) for s in raw_shape)


def _operator(obj: Mapping[str, Any]) -> CompactOperator:
    v = check_int(required(obj, "vertices"), "vertices", 1, MAX_VERTICES)
    k = check_int(required(obj, "feature_points"), "feature_points", 1, MAX_FEATURE_POINTS)
    ell = _shape(obj, "ell_shape")
    if len(ell) != 2 or ell[0] != v or not 1 <= ell[1] <= MAX_ELL_WIDTH:
        raise bad_field(f"expected [{v}, 1..{MAX_ELL_WIDTH}]", "ell_shape")
    wshape = _shape(obj, "weights_shape")
    if wshape not in ((v, ell[1]), (v, ell[1], 3)):
        raise bad_field(f"expected [{v}, {ell[1]}] or [{v}, {ell[1]}, 3]", "weights_shape")
    index_array = check_array(
        check_bytes(required(obj, "indices"), "indices"), "indices", np.uint8, ell
    )
    weight_array = check_array(
        check_bytes(required(obj, "weights"), "weights"), "weights", np.float32, wshape
    )
    fap_matrix = check_array(
        check_bytes(required(obj, "A"), "A"), "A", np.float32, (3 * k, NUM_FAPS)
    )
    raw_rigid = obj.get("rigid")
    if raw_rigid is None:  # absent and nil both mean "not given" (§2)
        raw_rigid = []
    if not isinstance(raw_rigid, list):
        raise bad_field("expected a list of rigid parts", "rigid")
    rigid = []
    for part in raw_rigid:
        if not isinstance(part, dict):
            raise bad_field("expected a map per rigid part", "rigid")
        rigid.append(
            RigidPivot(
                required(part, "name"),
                check_bytes(required(part, "v"), "rigid.v"),  # type: ignore[arg-type]
                required(part, "pivot"),
                required(part, "rot"),
                () if part.get("shift") is None else part["shift"],  # nil = absent, as elsewhere
            )
        )
    extras: list[Any] = []
    for key in ("unidirectional", "visemes", "expressions"):
        value = obj.get(key)
        extras.append(None if value is None else check_bytes(value, key))
    return CompactOperator(v, k, index_array, weight_array, fap_matrix, tuple(rigid), *extras)


def from_wire(obj: Mapping[str, Any], *, ignore_unknown: bool = True) -> Message:
    """The message for one decoded msgpack map; raises WireError.

    Unknown keys are ignored (forward compatibility) unless ``ignore_unknown`` is False.
    """
    kind = obj.get("type")
    if not isinstance(kind, str):
        raise bad_field("required string key is missing", "type")
    try:
        msg = _from_wire(kind, obj)
    except WireError:
        raise
    except ProtocolError as exc:  # a FapFrame/Viseme check that our field checks did not catch
        raise bad_field(str(exc), None) from exc
    if not ignore_unknown:
        extra = set(obj) - _KNOWN_KEYS[kind]
        if extra:
            raise bad_field(f"unknown keys {sorted(map(str, extra))}", None)
    return msg


def _from_wire(kind: str, obj: Mapping[str, Any]) -> Message:
    match kind:
        case "hello":
            role = required(obj, "role")
            version = required(obj, "v")
            check_version(version)
            if role == "source":
                return SourceHello(
                    required(obj, "session"), required(obj, "fps"), obj.get("token"), version
                )
            if role == "viewer":
                return ViewerHello(
                    required(obj, "session"),
                    obj.get("mesh"),
                    required(obj, "codec"),
                    obj.get("token"),
                    optional_flag(obj, "compact"),
                    version,
                )
            raise bad_field(f"{role!r} is not a role (source, viewer)", "role")
        case "fap":
            return FapMessage(fap_from_wire(obj))
        case "bye":
            return Bye(obj.get("reason"))
        case "welcome":
            return Welcome(required(obj, "session"), required(obj, "max_fps"))
        case "mesh_info":
            return MeshInfo(
                required(obj, "mesh"),
                required(obj, "vertices"),
                required(obj, "codec"),
                required(obj, "step"),
                required(obj, "bbox_diagonal"),
                optional_flag(obj, "compact"),
                _faces(obj.get("faces")),
                obj.get("semantics"),
            )
        case "delta":
            return DeltaFrame(
                required(obj, "n"),
                obj.get("t_src"),
                required(obj, "t_srv"),
                required(obj, "codec"),
                check_bytes(required(obj, "d"), "d"),
            )
        case "operator":
            return _operator(obj)
        case "status":
            return Status(
                required(obj, "source"),
                required(obj, "fps_in"),
                obj.get("fps_out"),
                obj.get("viewers"),
                obj.get("message"),
            )
        case "error":
            return ErrorMessage(required(obj, "code"), required(obj, "message"))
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
        raise bad_field("expected a list of mesh ids", "faces")
    return tuple(value)


_KNOWN_KEYS: Final[Mapping[str, frozenset[str]]] = {
    "hello": frozenset(
        {"type", "role", "v", "session", "fps", "token", "mesh", "codec", "compact"}
    ),
    "fap": FAP_KEYS,
    "bye": frozenset({"type", "reason"}),
    "welcome": frozenset({"type", "session", "max_fps"}),
    "mesh_info": frozenset(
        {
            "type",
            "mesh",
            "vertices",
            "codec",
            "step",
            "bbox_diagonal",
            "compact",
            "faces",
            "semantics",
        }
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
    obj = unpack(data)
    if obj.get("type") == FAP_WIRE.type_name:
        msg = fast_fap_message(obj)
        if msg is not None:
            if relayable(data, obj):
                object.__setattr__(msg, "wire", bytes(data))
            return msg
    return from_wire(obj)


__all__ = ["decode", "encode", "from_wire", "to_wire", "unpack"]
