"""The fast paths of the ``fap`` wire form against the general paths they stand in for.

Every path is built from the one definition, ``protocol.fap_wire.FAP_WIRE``. ``decode`` takes
``fast_fap_message`` for ``fap`` messages and hands anything it does not accept to the general
validator (``from_wire`` → ``fap_from_wire``). These tests pin what makes that safe: for every
input, valid or hostile, decoding gives exactly what the general path gives — the same message
down to the bits of the arrays, or the same WireError (message, close code, field) — and no
valid msgpack frame needs the general path. Likewise ``encode`` (``fast_fap_bytes``) writes for
every frame the bytes (or raises the error) that ``packb(to_wire(msg))`` does, and the float32
relay form (``encode_fap_f32``) decodes to the same message through both decoders.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from protocol.errors import WireError
from protocol.fap_wire import (
    FAP_KEYS,
    FAP_WIRE,
    encode_fap_f32,
    fast_fap_bytes,
    fast_fap_message,
)
from protocol.frame import Expression, FapFrame, Viseme
from protocol.limits import MAX_FAP_VALUE, MAX_FRAME_NUMBER
from protocol.messages import FapMessage, Message
from protocol.wire import decode, encode, from_wire, to_wire, unpack

M = MAX_FAP_VALUE
EDGE_NUMBERS = [
    0,
    -0.0,
    1,
    True,
    False,
    M,
    -M,
    int(M),
    -int(M),
    int(M) + 1,
    -int(M) - 1,
    math.nextafter(M, math.inf),
    math.nextafter(-M, -math.inf),
    math.nextafter(M, 0.0),
    M * (1 - 2**-30),
    M + 2**-4,  # rounds to 2^20 in float32 but is out of range in float64
    float(np.float32(0.1)),
    0.1,
    1e-45,  # float32 subnormal
    1e-46,  # below float32's smallest subnormal: rounds to 0
    3.4e38,
    1e39,  # overflows float32
    2**63 - 1,
    -(2**63),
    2**64 - 1,
    math.inf,
    -math.inf,
    math.nan,
]
"""Values that sit on a boundary of some check (range, finiteness, float32 rounding, type)."""

hostile_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.text(max_size=3),
    st.binary(max_size=3),
    st.lists(st.integers(0, 3), max_size=2),
    st.dictionaries(st.integers(0, 3), st.integers(0, 3), max_size=1),
)
numbers = st.one_of(
    st.sampled_from(EDGE_NUMBERS),
    st.integers(-(2**63), 2**64 - 1),
    st.integers(-3000, 3000),
    st.floats(),
    st.floats(-2000.0, 2000.0, width=32),
)
fap_value = numbers | hostile_leaf
fap_key = st.one_of(
    st.integers(3, 68),
    st.integers(3, 68),
    st.integers(-3, 80),
    st.sampled_from([3.0, 68.0, 3.5, True, False, "3", b"\x03", None, 2**64 - 1, -(2**63)]),
)


@st.composite
def fap_maps(draw: st.DrawFn) -> dict[Any, Any]:
    """``f`` maps: sparse, full and ordered (what encoders write), or anything at all."""
    kind = draw(st.sampled_from(["valid", "valid", "full", "full", "full_shuffled", "hostile"]))
    if kind == "hostile":
        return draw(st.dictionaries(fap_key, fap_value, max_size=70))
    valid = st.integers(-3000, 3000) | st.floats(-2000.0, 2000.0, width=32)
    if kind == "valid":
        keys = draw(st.lists(st.integers(3, 68), unique=True, max_size=66))
    else:
        keys = list(range(3, 69))
        if kind == "full_shuffled":
            keys = draw(st.permutations(keys))
    faps: dict[Any, Any] = {k: draw(valid) for k in keys}
    spoil = draw(st.booleans())
    if keys and spoil:  # one spoiled entry among valid ones
        faps[draw(st.sampled_from(keys))] = draw(fap_value)
    if draw(st.integers(0, 4)) == 0:
        faps[draw(fap_key)] = draw(fap_value)
    return faps


def mostly(draw: st.DrawFn, valid: st.SearchStrategy[Any], other: st.SearchStrategy[Any]) -> Any:
    """A draw from ``valid`` four times in five, else from ``other``: one bad field at a time
    lets the later checks run too."""
    return draw(valid) if draw(st.integers(0, 4)) else draw(other)


def int_fields(tops: tuple[int, ...]) -> st.SearchStrategy[Any]:
    return st.tuples(*(st.integers(0, top) for top in tops)).map(list)


def bad_int_fields(count: int) -> st.SearchStrategy[Any]:
    entry = st.integers(-2, 70) | st.sampled_from([True, False, 1.0, None, "1"])
    return st.lists(entry, min_size=count, max_size=count) | st.lists(entry, max_size=count + 2)


optional = st.sampled_from(["absent", "nil", "value", "value"])


@st.composite
def fap_documents(draw: st.DrawFn) -> dict[Any, Any]:
    """``fap`` message maps, each field valid or not, present or not."""
    doc: dict[Any, Any] = {"type": "fap"}
    if draw(st.integers(0, 19)):
        doc["n"] = mostly(
            draw,
            st.integers(0, MAX_FRAME_NUMBER),
            st.sampled_from([-1, MAX_FRAME_NUMBER + 1, 2**64 - 1, True, 1.0, None, "1"]),
        )
    if draw(st.integers(0, 19)):
        doc["f"] = mostly(draw, fap_maps(), hostile_leaf | st.lists(st.integers(3, 68), max_size=3))
    presence = draw(optional)
    if presence != "absent":
        doc["t"] = None if presence == "nil" else mostly(draw, numbers, hostile_leaf)
    for key, tops in (("vis", (14, 14, 63, 1)), ("exp", (6, 63, 6, 63, 1, 1))):
        presence = draw(optional)
        if presence != "absent":
            good = int_fields(tops)
            doc[key] = None if presence == "nil" else mostly(draw, good, bad_int_fields(len(tops)))
    if draw(st.integers(0, 5)) == 0:
        doc["future_key"] = draw(numbers | hostile_leaf)
    return doc


def outcome(fn: Any, *args: Any) -> tuple[str, Any]:
    try:
        return "ok", fn(*args)
    except WireError as exc:
        return "error", (str(exc), int(exc.close_code), exc.field)


def assert_same_message(fast: Message, general: Message) -> None:
    assert isinstance(fast, FapMessage)
    assert isinstance(general, FapMessage)
    assert fast == general
    a, b = fast.frame, general.frame
    for x, y in ((a.values, b.values), (a.mask, b.mask)):
        assert x.dtype == y.dtype
        assert x.shape == y.shape
        assert x.tobytes() == y.tobytes()  # bit for bit: -0.0, float32 rounding
        assert x.flags.writeable
        assert x.flags.c_contiguous
    assert type(a.number) is type(b.number)
    assert type(a.timestamp) is type(b.timestamp)
    assert a.viseme == b.viseme
    assert a.expression == b.expression


def pack(doc: object, single_float: bool) -> bytes:
    """msgpack bytes of ``doc``; floats as float32 (as some encoders write them) if asked."""
    try:
        return msgpack.packb(doc, use_bin_type=True, use_single_float=single_float)
    except OverflowError:  # a float beyond float32's range: float64 then
        return msgpack.packb(doc, use_bin_type=True)


@given(fap_documents(), st.booleans())
@settings(max_examples=1500, suppress_health_check=[HealthCheck.too_slow])
@example({"type": "fap", "n": 1, "f": {3: True}}, False)
@example({"type": "fap", "n": 1, "f": {3.0: 1}}, False)
@example({"type": "fap", "n": 1, "f": {True: 1, 3: 1}}, False)
@example({"type": "fap", "n": 1, "f": {3: M + 2**-4}}, False)
@example({"type": "fap", "n": 1, "f": dict.fromkeys(range(3, 69), M)}, False)
@example({"type": "fap", "n": 1, "f": dict.fromkeys(range(3, 69), 1e39)}, False)
@example({"type": "fap", "n": 1, "f": {}, "vis": [1, 2, 3, True]}, False)
def test_decode_matches_the_general_path(doc: dict[Any, Any], single_float: bool) -> None:
    data = pack(doc, single_float)
    got = outcome(decode, data)
    want = outcome(lambda d: from_wire(unpack(d)), data)
    assert got[0] == want[0], (got, want)
    if got[0] == "ok":
        assert_same_message(got[1], want[1])
    else:
        assert got == want


@given(fap_documents(), st.booleans())
@settings(max_examples=800, suppress_health_check=[HealthCheck.too_slow])
def test_the_fast_path_accepts_exactly_what_the_general_path_accepts(
    doc: dict[Any, Any], single_float: bool
) -> None:
    obj = unpack(pack(doc, single_float))
    fast = fast_fap_message(obj)
    general = outcome(from_wire, obj)
    if fast is None:
        # and no valid frame pays for the general path: the fast one knows every msgpack form
        assert general[0] == "error", general
    else:
        assert general[0] == "ok", general
        assert_same_message(fast, general[1])


viseme = st.builds(
    Viseme, st.integers(0, 14), st.integers(0, 14), st.integers(0, 63), st.integers(0, 1)
)
expression = st.builds(
    Expression,
    st.integers(0, 6),
    st.integers(0, 63),
    st.integers(0, 6),
    st.integers(0, 63),
    st.integers(0, 1),
    st.integers(0, 1),
)


@given(
    st.dictionaries(st.integers(3, 68), st.floats(-M, M, width=32), max_size=66),
    st.none() | viseme,
    st.none() | expression,
    st.integers(0, MAX_FRAME_NUMBER),
    st.none() | st.floats(allow_nan=False, allow_infinity=False),
)
def test_every_canonical_frame_takes_the_fast_path(
    faps: dict[int, float],
    vis: Viseme | None,
    exp: Expression | None,
    number: int,
    timestamp: float | None,
) -> None:
    frame = FapFrame.from_mapping(
        faps, viseme=vis, expression=exp, number=number, timestamp=timestamp
    )
    msg = FapMessage(frame)
    fast = fast_fap_message(unpack(encode(msg)))
    assert fast is not None
    assert fast == msg


@pytest.mark.parametrize("value", [M / 2, M, -M, math.nextafter(M, 0.0)])
def test_frames_of_large_values_take_the_exact_range_test(value: float) -> None:
    # each value is in range but their norm is not: the fast path tests each one exactly
    faps = dict.fromkeys(range(3, 69), value)
    msg = FapMessage(FapFrame.from_mapping(faps))
    fast = fast_fap_message(unpack(encode(msg)))
    assert fast is not None
    assert fast == msg
    spoiled = {**faps, 30: math.nextafter(M, math.inf)}
    assert fast_fap_message(unpack(pack({"type": "fap", "n": 0, "f": spoiled}, False))) is None


@pytest.mark.parametrize(
    ("faps", "fld", "text"),
    [
        ({3: True}, "f.3", "got bool"),
        ({3.0: 1}, "f", "got float"),
        ({3: math.nextafter(M, math.inf)}, "f.3", "out of range"),
        ({**dict.fromkeys(range(3, 69), 1), 40: "x"}, "f.40", "got str"),
        ({**dict.fromkeys(range(3, 69), 1.5), 68: math.nan}, "f.68", "not a finite"),
    ],
)
def test_rejections_on_the_fast_path_keep_the_general_error(
    faps: dict[Any, Any], fld: str, text: str
) -> None:
    data = pack({"type": "fap", "n": 7, "f": faps}, False)
    with pytest.raises(WireError, match=text) as caught:
        decode(data)
    assert caught.value.field == fld
    assert caught.value.close_code == 1007


def test_float32_wire_values_round_like_the_general_path() -> None:
    # a float64 just above a float32 tie must round the same way through both paths
    tie = struct.unpack("<f", struct.pack("<f", 1.0))[0] + 2**-24
    faps = {n: tie * (n - 2) for n in range(3, 69)}
    data = pack({"type": "fap", "n": 1, "f": faps}, False)
    fast, general = decode(data), from_wire(unpack(data))
    assert_same_message(fast, general)


# --- encoding ---------------------------------------------------------------------------------
def general_encode(msg: Message) -> bytes:
    """What ``encode`` wrote before its ``fap`` fast path: the reference bytes."""
    return msgpack.packb(to_wire(msg), use_bin_type=True)


frame_numbers = st.sampled_from(
    [0, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, MAX_FRAME_NUMBER]
) | st.integers(0, MAX_FRAME_NUMBER)
"""Frame numbers at every msgpack int size boundary (the encoder computes n's size itself)."""

encodable_values = st.sampled_from(
    [0.0, -0.0, 1.0, -1.0, 127.0, 128.0, -32.0, -33.0, 255.0, 256.0, 65535.0, 65536.0, M, -M]
) | st.floats(-M, M, width=32)


@st.composite
def encodable_frames(draw: st.DrawFn) -> FapFrame:
    kind = draw(st.sampled_from(["full", "partial", "ints", "floats"]))
    keys = (
        list(range(3, 69))
        if kind != "partial"
        else draw(st.lists(st.integers(3, 68), unique=True, max_size=66))
    )
    if kind == "ints":
        values = st.integers(-(2**20), 2**20).map(float)
    elif kind == "floats":
        values = st.floats(-M, M, width=32).filter(lambda v: not v.is_integer())
    else:
        values = encodable_values
    return FapFrame.from_mapping(
        {k: draw(values) for k in keys},
        viseme=draw(st.none() | viseme),
        expression=draw(st.none() | expression),
        number=draw(frame_numbers),
        timestamp=draw(st.none() | st.floats(allow_nan=False, allow_infinity=False)),
    )


@given(encodable_frames())
@settings(max_examples=400)
def test_encode_writes_the_general_bytes(frame: FapFrame) -> None:
    msg = FapMessage(frame)
    assert fast_fap_bytes(frame) is not None  # valid frames never need the general encoder
    data = encode(msg)
    assert data == general_encode(msg)
    decoded = decode(data)
    assert decoded == msg
    assert isinstance(decoded, FapMessage)
    assert fast_fap_bytes(decoded.frame) == data  # frames from the decoder take the fast path too


@pytest.mark.parametrize("count", [0, 1, 5, 6, 7, 15, 16, 17, 65, 66])
@pytest.mark.parametrize("extras", [(), ("t",), ("t", "vis", "exp")])
def test_encode_at_the_msgpack_header_boundaries(count: int, extras: tuple[str, ...]) -> None:
    # fixmap/map16 for f, fixarray/array16 for the packed items: both sides of each switch
    frame = FapFrame.from_mapping(
        {n: n * 1.5 for n in range(3, 3 + count)},
        viseme=Viseme(1) if "vis" in extras else None,
        expression=Expression(2) if "exp" in extras else None,
        number=300,
        timestamp=1.25 if "t" in extras else None,
    )
    msg = FapMessage(frame)
    assert encode(msg) == general_encode(msg)


MUTATIONS: list[tuple[str, Any]] = [
    ("values", math.nan),
    ("values", math.inf),
    ("values", 1e20),
    ("values", 2.0**63),
    ("values", 3e38),
    ("values_list", None),
    ("values_f64", None),
    ("mask_u8", None),
    ("number", 1.5),
    ("number", -1),
    ("number", True),
    ("number", 2**60),
    ("timestamp", "12.5"),
]


@pytest.mark.parametrize(("what", "value"), MUTATIONS)
@pytest.mark.parametrize("count", [5, 66])
def test_frames_mutated_after_validation_encode_as_before(
    what: str, value: Any, count: int
) -> None:
    # FapFrame is mutable: whatever a caller did to it, encode behaves as it always did
    msg = FapMessage(FapFrame.from_mapping({n: 10.0 for n in range(3, 3 + count)}, number=4))
    frame = msg.frame
    if what == "values":
        frame.values[3] = value
    elif what == "values_list":
        frame.values = frame.values.tolist()
    elif what == "values_f64":
        frame.values = frame.values.astype(np.float64)
    elif what == "mask_u8":
        frame.mask = frame.mask.astype(np.uint8)
    else:
        setattr(frame, what, value)
    assert outcome_any(encode, msg) == outcome_any(general_encode, msg)


def outcome_any(fn: Any, *args: Any) -> tuple[str, Any]:
    try:
        return "ok", fn(*args)
    except Exception as exc:
        return "error", (type(exc), str(exc))


@given(encodable_frames())
@settings(max_examples=300)
def test_float32_encoding_decodes_to_the_same_message(frame: FapFrame) -> None:
    data = encode_fap_f32(frame)
    msg = decode(data)
    assert msg == FapMessage(frame), "float32 on the wire must be exact for float32 values"
    assert decode(encode(FapMessage(frame))) == msg
    # the general decoder and a plain msgpack read agree (any client's decoder will)
    assert from_wire(unpack(data)) == msg
    plain = msgpack.unpackb(data, strict_map_key=False)
    assert plain["type"] == "fap"
    assert plain["n"] == frame.number


@given(encodable_frames())
@settings(max_examples=200)
def test_the_encoders_write_the_keys_in_the_order_the_definition_gives(frame: FapFrame) -> None:
    written = list(msgpack.unpackb(encode(FapMessage(frame)), strict_map_key=False))
    assert written == [key for key in FAP_WIRE.keys if key in written]
    relayed = list(msgpack.unpackb(encode_fap_f32(frame), strict_map_key=False))
    assert relayed == [key for key in FAP_WIRE.relay_keys if key in relayed]
    assert set(written) == set(relayed) <= FAP_KEYS
