"""Golden protocol v1 vectors: ``*.msgpack`` files plus ``vectors.json`` (the decoded expectation).

Run ``python -m tests.vectors.generate`` from the repository root to rewrite them (only when the
protocol changes on purpose: they are the contract a third-party client is tested against), or
``python -m tests.vectors.generate --markdown`` to print the hex examples of PROTOCOL.md.

JSON form of a wire map (``vectors.json`` → ``expect``): msgpack ``bin`` values are written as
``{"$bin": "<hex>"}``; the integer keys of ``fap.f`` become JSON strings; everything else maps
one to one. Delta vectors add ``deltas``: the (V, 3) values a decoder must produce, exactly
(they are float32 values, written as JSON numbers).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from protocol.codecs import DeltaEncoder, decode_deltas
from protocol.compact_operator import CompactOperator, RigidPivot
from protocol.fap_wire import encode_fap_f32
from protocol.frame import Expression, FapFrame, Viseme
from protocol.messages import (
    Bye,
    Codec,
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
from protocol.wire import encode, to_wire

HERE = Path(__file__).resolve().parent
INDEX = "vectors.json"

# A 5-vertex "mesh": deltas with both signs, a zero row, and one value off the q16 grid.
DELTA_V = 5
DELTA_STEP = 0.001
DELTA_VALUES = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.001, -0.002, 0.0035],
        [-0.25, 0.125, 0.0],
        [0.0104, 0.0, -0.0007],
        [1.5, -1.5, 0.03125],
    ],
    dtype=np.float32,
)


def _jsonable(value: Any) -> Any:
    if isinstance(value, bytes):
        return {"$bin": value.hex()}
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def wire_json(msg: Message) -> dict[str, Any]:
    """The JSON expectation of ``msg``: its wire map with bin values as hex."""
    return _jsonable(to_wire(msg))  # type: ignore[no-any-return]


def _operator() -> CompactOperator:
    indices = np.array([[0, 1], [1, 0], [0, 0], [1, 1]], dtype=np.uint8)
    weights = np.array([[1.0, 0.0], [0.5, 0.25], [0.0, 0.0], [0.75, 0.0]], dtype=np.float32)
    fap_matrix = np.zeros((6, 68), dtype=np.float32)
    fap_matrix[1, 2] = -0.001  # FAP 3 (open_jaw, index 2) moves feature point 0 down in y
    fap_matrix[3, 5] = 0.0005  # FAP 6 (stretch_l_cornerlip, index 5) moves FP 1 along +x
    eye = RigidPivot(
        "left_eye",
        np.array([2, 3], dtype=np.uint32),
        np.array([0.03, 0.04, 0.02], dtype=np.float32),
        ((23, 1, 1), (25, 0, 1)),
    )
    return CompactOperator(4, 2, indices, weights, fap_matrix, (eye,))


def _operator_full() -> CompactOperator:
    base = _operator()
    unidirectional = np.zeros(68, dtype=np.bool_)
    unidirectional[[2, 17]] = True  # open_jaw (3) and depress_chin (18) only move one way
    visemes = np.zeros((15, 68), dtype=np.float32)
    visemes[1, 2] = 200.0  # viseme 1 (p, b, m) ... opens the jaw by 200 FAPU here
    expressions = np.zeros((7, 68), dtype=np.float32)
    expressions[1, 5] = 150.0  # joy stretches the left lip corner
    return CompactOperator(
        base.vertices,
        base.feature_points,
        base.indices,
        base.weights,
        base.fap_matrix,
        # the eye also pushes forward with thrust_l_eyeball (27), ES/1024 = 0.003 per unit
        tuple(
            RigidPivot(p.name, p.vertices, p.pivot, p.rotations, ((27, 2, 1, 0.003),))
            for p in base.rigid
        ),
        unidirectional,
        visemes,
        expressions,
    )


def _mesh_info() -> MeshInfo:
    faces = ("demo", "alt_face")
    return MeshInfo("demo", DELTA_V, Codec.Q16Z, DELTA_STEP, 5.0, False, faces, "calibrated")


def valid_messages() -> list[tuple[str, str, Message, Codec | None]]:
    """(name, description, message, codec of its delta payload or None)."""
    frame = FapFrame.from_mapping(
        {3: 120.0, 4: -35.0, 19: 12.5, 48: 2000.0},
        viseme=Viseme(3, 7, 40, 0),
        expression=Expression(1, 63, 4, 20, 0, 0),
        number=42,
        timestamp=12.375,
    )
    out: list[tuple[str, str, Message, Codec | None]] = [
        ("hello_source", "a source joins session demo at 25 fps", SourceHello("demo", 25.0), None),
        (
            "hello_source_token",
            "a source with a token",
            SourceHello("lab-1", 60.0, "s3cr3t-token"),
            None,
        ),
        (
            "hello_viewer",
            "a viewer asks for mesh demo in q16z",
            ViewerHello("demo", "demo", Codec.Q16Z),
            None,
        ),
        (
            "hello_viewer_compact",
            "a viewer that deforms itself (compact mode), default mesh",
            ViewerHello("demo", None, Codec.F32, "tok", True),
            None,
        ),
        (
            "fap",
            "a FAP frame with viseme, expression and four low-level FAPs",
            FapMessage(frame),
            None,
        ),
        (
            "fap_minimal",
            "a FAP frame without timestamp, FAP 3 only",
            FapMessage(FapFrame.from_mapping({3: 512.0}, number=0)),
            None,
        ),
        ("bye", "bye without a reason", Bye(), None),
        ("bye_reason", "bye with a reason", Bye("end of clip"), None),
        ("welcome", "the server accepts a source", Welcome("demo", 60.0), None),
        (
            "mesh_info",
            "the server announces a 5-vertex mesh in q16z, played under the calibrated semantics",
            _mesh_info(),
            None,
        ),
        (
            "status",
            "source connected, rates measured",
            Status(True, 24.9, 24.8, 3, "ok"),
            None,
        ),
        ("status_minimal", "no source", Status(False, 0.0), None),
        ("error", "a rejected token", ErrorMessage(1008, "token rejected for session demo"), None),
        ("operator", "a compact operator: V=4, K=2, W=2, one rigid part", _operator(), None),
        (
            "operator_full",
            "the same operator with unidirectional flags and viseme/expression profiles",
            _operator_full(),
            None,
        ),
    ]
    for codec in Codec:
        payload = DeltaEncoder(codec, DELTA_V, DELTA_STEP).encode(DELTA_VALUES)
        out.append(
            (
                f"delta_{codec.value}",
                f"a delta frame of 5 vertices, codec {codec.value}, step {DELTA_STEP}",
                DeltaFrame(7, 0.28, 1765600000.5, codec, payload),
                codec,
            )
        )
    return out


def invalid_messages() -> list[tuple[str, str, bytes, int, str | None]]:
    """(name, description, bytes, close code, offending field)."""

    def pack(obj: object) -> bytes:
        return msgpack.packb(obj, use_bin_type=True)

    hello = {"type": "hello", "role": "source", "v": 1, "session": "demo", "fps": 25}
    good_q16z = DeltaEncoder(Codec.Q16Z, DELTA_V, DELTA_STEP).encode(DELTA_VALUES)
    corrupt = bytearray(good_q16z)
    corrupt[len(corrupt) // 2] ^= 0x5A
    return [
        ("bad_msgpack", "0xc1 is never used in msgpack", b"\xc1", 1007, None),
        ("bad_trailing", "a valid map followed by a stray byte", pack(hello) + b"\x00", 1007, None),
        ("bad_not_map", "an array, not a map", pack(["hello"]), 1007, None),
        ("bad_unknown_type", "type 'dance' does not exist", pack({"type": "dance"}), 1002, "type"),
        ("bad_version", "hello for protocol v2", pack({**hello, "v": 2}), 1002, "v"),
        (
            "bad_missing_session",
            "hello without session",
            pack({k: v for k, v in hello.items() if k != "session"}),
            1007,
            "session",
        ),
        ("bad_session", "session with a slash", pack({**hello, "session": "a/b"}), 1007, "session"),
        ("bad_fps", "fps 0", pack({**hello, "fps": 0}), 1007, "fps"),
        (
            "bad_fap_number",
            "FAP 69 does not exist",
            pack({"type": "fap", "n": 1, "f": {69: 1.0}}),
            1007,
            "f",
        ),
        (
            "bad_fap_value",
            "a FAP value beyond 2^20",
            pack({"type": "fap", "n": 1, "f": {3: 2.0**21}}),
            1007,
            "f.3",
        ),
        (
            "bad_fap_nan",
            "a NaN FAP value",
            pack({"type": "fap", "n": 1, "f": {3: float("nan")}}),
            1007,
            "f.3",
        ),
        (
            "bad_fap_string_key",
            "FAP numbers are integers, not strings",
            pack({"type": "fap", "n": 1, "f": {"3": 1.0}}),
            1007,
            "f",
        ),
        (
            "bad_codec",
            "codec png",
            pack({"type": "hello", "role": "viewer", "v": 1, "session": "demo", "codec": "png"}),
            1007,
            "codec",
        ),
        (
            "bad_delta_payload",
            "a q16z delta whose payload is corrupt (fails when decoded "
            "against mesh_info: V=5, step 0.001)",
            encode(DeltaFrame(7, None, 1.0, Codec.Q16Z, bytes(corrupt))),
            1007,
            "d",
        ),
    ]


def build() -> tuple[dict[str, bytes], list[dict[str, Any]]]:
    """All vector files (name → bytes) and the index entries."""
    files: dict[str, bytes] = {}
    index: list[dict[str, Any]] = []
    for name, description, msg, codec in valid_messages():
        data = encode(msg)
        files[f"{name}.msgpack"] = data
        entry: dict[str, Any] = {
            "name": name,
            "file": f"{name}.msgpack",
            "description": description,
            "valid": True,
            "expect": wire_json(msg),
        }
        if codec is not None:
            assert isinstance(msg, DeltaFrame)
            decoded = decode_deltas(codec, msg.payload, DELTA_V, DELTA_STEP)
            entry["deltas"] = {
                "vertices": DELTA_V,
                "step": DELTA_STEP,
                "source": DELTA_VALUES.astype(np.float64).tolist(),
                "decoded": decoded.astype(np.float64).tolist(),
                "max_error": 0.0 if codec is Codec.F32 else DELTA_STEP / 2,
            }
        index.append(entry)
    relayed = FapFrame.from_mapping(
        {3: 120.5, 4: -0.375, 19: 1000.25, 52: -3.0}, number=43, timestamp=12.4375
    )
    files["fap_float32.msgpack"] = encode_fap_f32(relayed)
    index.append(
        {
            "name": "fap_float32",
            "file": "fap_float32.msgpack",
            "description": "a FAP frame as relayed to compact viewers: every value a float32",
            "valid": True,
            "encoder": "encode_fap_f32",
            "expect": wire_json(FapMessage(relayed)),
        }
    )
    for name, description, data, code, fld in invalid_messages():
        files[f"{name}.msgpack"] = data
        entry = {
            "name": name,
            "file": f"{name}.msgpack",
            "description": description,
            "valid": False,
            "close_code": code,
            "field": fld,
        }
        if name == "bad_delta_payload":
            entry["mesh_info"] = {"vertices": DELTA_V, "step": DELTA_STEP, "codec": "q16z"}
        index.append(entry)
    return files, index


def hexdump(data: bytes, width: int = 16) -> str:
    return "\n".join(
        " ".join(f"{b:02x}" for b in data[i : i + width]) for i in range(0, len(data), width)
    )


def markdown(names: list[str] | None = None) -> str:
    files, index = build()
    parts = []
    for entry in index:
        if names and entry["name"] not in names:
            continue
        data = files[entry["file"]]
        parts.append(f"#### `{entry['file']}` — {entry['description']} ({len(data)} bytes)\n")
        parts.append("```\n" + hexdump(data) + "\n```\n")
        if entry["valid"]:
            parts.append("```json\n" + json.dumps(entry["expect"], indent=None) + "\n```\n")
        else:
            parts.append(f"→ close code {entry['close_code']}, field `{entry['field']}`\n")
    return "\n".join(parts)


def write(directory: Path = HERE) -> None:
    files, index = build()
    for name, data in files.items():
        (directory / name).write_bytes(data)
    text = json.dumps({"protocol": "facecast.v1", "vectors": index}, indent=1) + "\n"
    (directory / INDEX).write_text(text, encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--markdown", nargs="*", help="print hex examples (optionally: names)")
    args = parser.parse_args(argv)
    if args.markdown is not None:
        sys.stdout.write(markdown(args.markdown))
        return 0
    write()
    return 0


if __name__ == "__main__":
    sys.exit(main())
