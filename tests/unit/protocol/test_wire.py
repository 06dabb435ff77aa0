"""The wire form of every message: golden vectors, round trips, the key policy, and the
validation of every field a peer sends."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from protocol.codecs import decode_deltas
from protocol.errors import CloseCode, CodecError, WireError
from protocol.fap_wire import encode_fap_f32
from protocol.frame import Expression, FapFrame, Viseme
from protocol.limits import SUBPROTOCOL
from protocol.messages import (
    MESSAGE_TYPES,
    Bye,
    Codec,
    DeltaFrame,
    FapMessage,
    MeshInfo,
    Message,
    SourceHello,
    ViewerHello,
)
from protocol.wire import decode, encode, from_wire
from tests.support.paths import WEB
from tests.vectors import generate

VECTORS = Path(generate.__file__).resolve().parent
INDEX: list[dict[str, Any]] = json.loads((VECTORS / "vectors.json").read_text("utf-8"))["vectors"]
VALID = [v for v in INDEX if v["valid"]]
INVALID = [v for v in INDEX if not v["valid"]]


def pack(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


# --- golden vectors ---------------------------------------------------------------------------
@pytest.mark.parametrize("entry", VALID, ids=[v["name"] for v in VALID])
def test_golden_vector_decodes_to_its_expectation(entry: dict[str, Any]) -> None:
    data = (VECTORS / entry["file"]).read_bytes()
    msg = decode(data)
    assert generate.wire_json(msg) == entry["expect"]
    assert MESSAGE_TYPES[type(msg)] == entry["expect"]["type"]
    if entry.get("encoder") == "encode_fap_f32":  # the server's relay encoding
        assert isinstance(msg, FapMessage)
        assert encode_fap_f32(msg.frame) == data
    else:
        assert encode(msg) == data  # the Python encoder is canonical for these files


@pytest.mark.parametrize("entry", INVALID, ids=[v["name"] for v in INVALID])
def test_golden_invalid_vector_raises_its_close_code(entry: dict[str, Any]) -> None:
    data = (VECTORS / entry["file"]).read_bytes()
    caught: pytest.ExceptionInfo[WireError]
    if "mesh_info" in entry:
        msg = decode(data)
        assert isinstance(msg, DeltaFrame)
        info = entry["mesh_info"]
        with pytest.raises(CodecError) as caught:
            decode_deltas(info["codec"], msg.payload, info["vertices"], info["step"])
    else:
        with pytest.raises(WireError) as caught:
            decode(data)
    assert caught.value.close_code == entry["close_code"]
    assert caught.value.field == entry["field"]


def test_vector_files_match_the_generator() -> None:
    files, index = generate.build()
    assert [e["name"] for e in index] == [e["name"] for e in INDEX]
    for name, data in files.items():
        stored = (VECTORS / name).read_bytes()
        if name == "delta_q16z.msgpack":  # deflate bytes may differ between zlib builds
            a, b = decode(stored), decode(data)
            assert isinstance(a, DeltaFrame)
            assert isinstance(b, DeltaFrame)
            np.testing.assert_array_equal(
                decode_deltas("q16z", a.payload, 5, 0.001),
                decode_deltas("q16z", b.payload, 5, 0.001),
            )
        elif name != "bad_delta_payload.msgpack":
            assert stored == data, name


def test_vectors_cover_every_message_class_and_codec() -> None:
    classes = {type(decode((VECTORS / v["file"]).read_bytes())) for v in VALID}
    assert classes == set(MESSAGE_TYPES)
    assert {v["expect"]["codec"] for v in VALID if "deltas" in v} == {c.value for c in Codec}


# --- round trips ------------------------------------------------------------------------------
def _examples() -> list[Message]:
    return [m for _, _, m, _ in generate.valid_messages()]


@pytest.mark.parametrize("msg", _examples(), ids=lambda m: type(m).__name__)
def test_round_trip(msg: Message) -> None:
    assert decode(encode(msg)) == msg


def test_fap_frame_round_trip_keeps_mask_viseme_expression_and_time() -> None:
    frame = FapFrame.from_mapping(
        {3: 0.0, 68: -7.25},
        viseme=Viseme(1, 2, 3, 1),
        expression=Expression(6, 1, 0, 0, 1, 0),
        number=2**40,
        timestamp=-3.5,
    )
    back = decode(encode(FapMessage(frame)))
    assert isinstance(back, FapMessage)
    assert back.frame == frame
    assert back.frame.mask[2]  # a zero FAP is still carried
    assert back.frame.get(3) == 0.0
    assert back.frame.as_mapping() == {3: 0.0, 68: -7.25}


def test_integral_fap_values_travel_as_msgpack_ints() -> None:
    wire = msgpack.unpackb(
        encode(FapMessage(FapFrame.from_mapping({3: 512.0, 4: 0.5}))), strict_map_key=False
    )
    assert wire["f"] == {3: 512, 4: 0.5}
    assert isinstance(wire["f"][3], int)


def test_subprotocol_and_codec_names() -> None:
    assert SUBPROTOCOL == "facecast.v1"
    assert [c.value for c in Codec] == ["f32", "q16", "q16z"]


# --- forward compatibility and the key policy ---------------------------------------------
def test_unknown_keys_are_ignored_unless_strict() -> None:
    obj = {"type": "bye", "reason": "x", "future_field": [1, 2]}
    assert decode(pack(obj)) == Bye("x")
    with pytest.raises(WireError) as caught:
        from_wire(obj, ignore_unknown=False)
    assert caught.value.close_code == CloseCode.INVALID_PAYLOAD


FIELD_FAULTS: list[tuple[dict[str, Any], int, str]] = [
    ({"role": "source"}, 1007, "type"),
    ({"type": 3}, 1007, "type"),
    ({"type": "hello", "role": "robot", "v": 1, "session": "a"}, 1007, "role"),
    ({"type": "hello", "role": "source", "session": "a", "fps": 1}, 1007, "v"),
    ({"type": "hello", "role": "source", "v": True, "session": "a", "fps": 1}, 1007, "v"),
    ({"type": "hello", "role": "source", "v": 1, "session": "", "fps": 1}, 1007, "session"),
    (
        {"type": "hello", "role": "source", "v": 1, "session": "x" * 65, "fps": 1},
        1007,
        "session",
    ),
    ({"type": "hello", "role": "source", "v": 1, "session": "a", "fps": 241}, 1007, "fps"),
    ({"type": "hello", "role": "source", "v": 1, "session": "a", "fps": -1}, 1007, "fps"),
    ({"type": "hello", "role": "source", "v": 1, "session": "a", "fps": "30"}, 1007, "fps"),
    (
        {
            "type": "hello",
            "role": "source",
            "v": 1,
            "session": "a",
            "fps": 30,
            "token": "t" * 257,
        },
        1007,
        "token",
    ),
    (
        {
            "type": "hello",
            "role": "viewer",
            "v": 1,
            "session": "a",
            "codec": "q16",
            "compact": 1,
        },
        1007,
        "compact",
    ),
    (
        {
            "type": "hello",
            "role": "viewer",
            "v": 1,
            "session": "a",
            "codec": "q16",
            "mesh": "../etc",
        },
        1007,
        "mesh",
    ),
    ({"type": "fap", "f": {}}, 1007, "n"),
    ({"type": "fap", "n": -1, "f": {}}, 1007, "n"),
    ({"type": "fap", "n": 2**53, "f": {}}, 1007, "n"),
    ({"type": "fap", "n": 1}, 1007, "f"),
    ({"type": "fap", "n": 1, "f": [1, 2]}, 1007, "f"),
    ({"type": "fap", "n": 1, "f": {2: 1}}, 1007, "f"),
    ({"type": "fap", "n": 1, "f": {3: "1"}}, 1007, "f.3"),
    ({"type": "fap", "n": 1, "f": {3: float("inf")}}, 1007, "f.3"),
    ({"type": "fap", "n": 1, "f": {}, "t": float("nan")}, 1007, "t"),
    ({"type": "fap", "n": 1, "f": {}, "vis": [1, 2, 3]}, 1007, "vis"),
    ({"type": "fap", "n": 1, "f": {}, "vis": [15, 0, 0, 0]}, 1007, "vis"),
    ({"type": "fap", "n": 1, "f": {}, "exp": [0, 64, 0, 0, 0, 0]}, 1007, "exp"),
    ({"type": "bye", "reason": 5}, 1007, "reason"),
    ({"type": "bye", "reason": "x" * 1025}, 1007, "reason"),
    ({"type": "welcome", "session": "a", "max_fps": 0}, 1007, "max_fps"),
    (
        {
            "type": "mesh_info",
            "mesh": "m",
            "vertices": 0,
            "codec": "q16",
            "step": 1,
            "bbox_diagonal": 1,
        },
        1007,
        "vertices",
    ),
    (
        {
            "type": "mesh_info",
            "mesh": "m",
            "vertices": 3,
            "codec": "q16",
            "step": 0,
            "bbox_diagonal": 1,
        },
        1007,
        "step",
    ),
    (
        {
            "type": "mesh_info",
            "mesh": "m",
            "vertices": 3,
            "codec": "q16",
            "step": 1,
            "bbox_diagonal": 1,
            "faces": "m",
        },
        1007,
        "faces",
    ),
    (
        {
            "type": "mesh_info",
            "mesh": "m",
            "vertices": 3,
            "codec": "q16",
            "step": 1,
            "bbox_diagonal": 1,
            "semantics": "not an id!",
        },
        1007,
        "semantics",
    ),
    ({"type": "delta", "n": 1, "t_srv": 1.0, "codec": "q16", "d": "text"}, 1007, "d"),
    ({"type": "delta", "n": 1, "codec": "q16", "d": b""}, 1007, "t_srv"),
    ({"type": "status", "source": 1, "fps_in": 1.0}, 1007, "source"),
    ({"type": "status", "source": True, "fps_in": 1.0, "viewers": -1}, 1007, "viewers"),
    ({"type": "error", "code": 999, "message": "x"}, 1007, "code"),
    ({"type": "error", "code": 1008}, 1007, "message"),
]
"""Messages with one bad field: the close code and the field the error names."""


@pytest.mark.parametrize(("obj", "code", "fld"), FIELD_FAULTS)
def test_every_field_is_validated(obj: dict[str, Any], code: int, fld: str) -> None:
    with pytest.raises(WireError) as caught:
        decode(pack(obj))
    assert caught.value.close_code == code
    assert caught.value.field == fld


@pytest.mark.parametrize(
    "data",
    [b"", b"\x92\x01", b"\xa3abc", b"\xd4\x05\x00", pack({"type": "bye"})[:-1], b"\xff" * 3],
)
def test_malformed_msgpack_is_invalid_payload(data: bytes) -> None:
    with pytest.raises(WireError) as caught:
        decode(data)
    assert caught.value.close_code == CloseCode.INVALID_PAYLOAD


def test_msgpack_ext_types_are_refused() -> None:
    data = pack({"type": "bye", "reason": msgpack.ExtType(1, b"x")})
    with pytest.raises(WireError) as caught:
        decode(data)
    assert caught.value.close_code == CloseCode.INVALID_PAYLOAD


NODE = shutil.which("node")


JS_ENCODE = """
import { encodeMessage } from './src/protocol.js';
const out = [
  encodeMessage({ type: 'hello', role: 'source', v: 1, session: 'demo', fps: 30 }),
  encodeMessage({ type: 'hello', role: 'viewer', v: 1, session: 'demo', codec: 'q16',
                  compact: true }),
  encodeMessage({ type: 'fap', n: 9, t: 0.5, f: { 3: 512, 19: -0.25 }, vis: [1, 2, 3, 0] }),
  encodeMessage({ type: 'bye', reason: 'done' }),
];
console.log(JSON.stringify(out.map((b) => Buffer.from(b).toString('hex'))));
"""


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_python_decodes_what_the_javascript_mirror_encodes() -> None:
    web = WEB
    assert NODE is not None
    result = subprocess.run(
        [NODE, "--input-type=module", "-e", JS_ENCODE],
        cwd=web,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    hello_s, hello_v, fap, bye = (decode(bytes.fromhex(h)) for h in json.loads(result.stdout))
    assert hello_s == SourceHello("demo", 30.0)
    assert hello_v == ViewerHello("demo", None, Codec.Q16, None, True)
    assert isinstance(fap, FapMessage)
    assert fap.frame == FapFrame.from_mapping(
        {3: 512, 19: -0.25}, viseme=Viseme(1, 2, 3, 0), number=9, timestamp=0.5
    )
    assert bye == Bye("done")


def test_mesh_info_says_which_fap_semantics_is_in_force() -> None:
    info = MeshInfo("m", 3, Codec.Q16, 1.0, 1.0, semantics="calibrated")
    back = decode(encode(info))
    assert isinstance(back, MeshInfo)
    assert back.semantics == "calibrated"
    older = decode(encode(MeshInfo("m", 3, Codec.Q16, 1.0, 1.0)))
    assert isinstance(older, MeshInfo)
    assert older.semantics is None  # not said: an older server, the standard semantics
