"""Hostile bytes against the message decoder and the sans-I/O connections.

Whatever arrives, the only exception that may escape is WireError (with a close code the
adapter can use); valid messages survive an encode/decode round trip unchanged.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.connection import ClientConnection, Connection, ServerConnection, State
from protocol.errors import CloseCode, WireError
from protocol.frame import Expression, FapFrame, Viseme
from protocol.messages import (
    Bye,
    Codec,
    DeltaFrame,
    ErrorMessage,
    FapMessage,
    MeshInfo,
    Message,
    Role,
    SourceHello,
    Status,
    ViewerHello,
    Welcome,
)
from protocol.wire import decode, encode
from tests.vectors import generate

VECTORS = Path(generate.__file__).resolve().parent
SAMPLES = [
    (VECTORS / v["file"]).read_bytes()
    for v in json.loads((VECTORS / "vectors.json").read_text("utf-8"))["vectors"]
]
CODES = {int(c) for c in CloseCode}

ident = st.from_regex(r"[A-Za-z0-9_.-]{1,64}", fullmatch=True)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e9, max_value=1e9)
text = st.text(max_size=50)
fap_values = st.dictionaries(
    st.integers(3, 68),
    st.floats(-(2.0**20), 2.0**20, allow_nan=False, width=32),
    max_size=66,
)


@st.composite
def fap_frames(draw: st.DrawFn) -> FapFrame:
    viseme = draw(
        st.none()
        | st.builds(
            Viseme, st.integers(0, 14), st.integers(0, 14), st.integers(0, 63), st.integers(0, 1)
        )
    )
    expression = draw(
        st.none()
        | st.builds(
            Expression,
            st.integers(0, 6),
            st.integers(0, 63),
            st.integers(0, 6),
            st.integers(0, 63),
            st.integers(0, 1),
            st.integers(0, 1),
        )
    )
    return FapFrame.from_mapping(
        draw(fap_values),
        viseme=viseme,
        expression=expression,
        number=draw(st.integers(0, 2**53 - 1)),
        timestamp=draw(st.none() | finite),
    )


messages: st.SearchStrategy[Message] = st.one_of(
    st.builds(SourceHello, ident, st.floats(0.001, 240), st.none() | st.text(max_size=256)),
    st.builds(
        ViewerHello,
        ident,
        st.none() | ident,
        st.sampled_from(list(Codec)),
        st.none() | text,
        st.booleans(),
    ),
    st.builds(FapMessage, fap_frames()),
    st.builds(Bye, st.none() | text),
    st.builds(Welcome, ident, st.floats(0.001, 240)),
    st.builds(
        MeshInfo,
        ident,
        st.integers(1, 1 << 24),
        st.sampled_from(list(Codec)),
        st.floats(1e-9, 1e6),
        st.floats(1e-9, 1e6),
        st.booleans(),
        st.none() | st.lists(ident, max_size=5).map(tuple),
    ),
    st.builds(
        DeltaFrame,
        st.integers(0, 2**53 - 1),
        st.none() | finite,
        finite,
        st.sampled_from(list(Codec)),
        st.binary(max_size=64),
    ),
    st.builds(
        Status,
        st.booleans(),
        st.floats(0, 1e6),
        st.none() | st.floats(0, 1e6),
        st.none() | st.integers(0, 2**31),
        st.none() | text,
    ),
    st.builds(ErrorMessage, st.integers(1000, 4999), text),
)

# Arbitrary msgpack documents, biased towards maps that look like messages.
leaves = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=10)
    | st.binary(max_size=10)
    | st.sampled_from(
        ["hello", "fap", "bye", "welcome", "mesh_info", "delta", "operator", "status", "error"]
    )
)
documents = st.recursive(
    leaves,
    lambda children: (
        st.lists(children, max_size=5)
        | st.dictionaries(
            st.sampled_from(
                [
                    "type",
                    "role",
                    "v",
                    "session",
                    "fps",
                    "n",
                    "t",
                    "f",
                    "codec",
                    "d",
                    "mesh",
                    "vertices",
                    "step",
                    "source",
                    "fps_in",
                    "code",
                    "message",
                ]
            )
            | st.integers(0, 70),
            children,
            max_size=8,
        )
    ),
    max_leaves=20,
)


def failure(data: bytes, conn: Connection | None = None) -> WireError | None:
    """The WireError that decoding (or feeding ``conn``) raised, None when it succeeded."""
    try:
        if conn is None:
            decode(data)
        else:
            conn.receive_data(data)
    except WireError as exc:
        return exc
    return None


@given(messages)
def test_every_valid_message_round_trips(msg: Message) -> None:
    assert decode(encode(msg)) == msg


@given(st.binary(max_size=200))
def test_random_bytes_raise_only_wire_error(data: bytes) -> None:
    exc = failure(data)
    assert exc is None or exc.close_code in CODES


@given(documents)
@settings(suppress_health_check=[HealthCheck.too_slow])
def test_arbitrary_msgpack_raises_only_wire_error(doc: object) -> None:
    data = msgpack.packb(doc, use_bin_type=True)
    exc = failure(data)
    if exc is None:
        msg = decode(data)
        assert decode(encode(msg)) == msg
    else:
        assert exc.close_code in (1002, 1007)


@given(st.sampled_from(SAMPLES), st.data())
def test_mutated_vectors_raise_only_wire_error(sample: bytes, data: st.DataObject) -> None:
    mutated = bytearray(sample)
    for _ in range(data.draw(st.integers(1, 4))):
        if not mutated:
            break
        i = data.draw(st.integers(0, len(mutated) - 1))
        op = data.draw(st.sampled_from(["flip", "drop", "insert"]))
        if op == "flip":
            mutated[i] ^= data.draw(st.integers(1, 255))
        elif op == "drop":
            del mutated[i]
        else:
            mutated.insert(i, data.draw(st.integers(0, 255)))
    exc = failure(bytes(mutated))
    assert exc is None or exc.close_code in CODES


@given(
    st.lists(st.sampled_from(SAMPLES) | st.binary(max_size=40), max_size=8),
    st.sampled_from([None, Role.SOURCE, Role.VIEWER]),
)
def test_server_connection_survives_any_sequence(inputs: list[bytes], role: Role | None) -> None:
    server = ServerConnection(role)
    for data in inputs:
        exc = failure(data, server)
        if exc is not None:
            assert exc.close_code in CODES
            assert server.state is State.CLOSING
            assert server.close_code == exc.close_code
    server.events_received()
    for data in server.data_to_send():
        decode(data)  # whatever the server queued is itself valid protocol


@given(
    st.lists(st.sampled_from(SAMPLES) | st.binary(max_size=40), max_size=8),
    st.sampled_from([Role.SOURCE, Role.VIEWER]),
)
def test_client_connection_survives_any_sequence(inputs: list[bytes], role: Role) -> None:
    client = ClientConnection(role)
    client.send(SourceHello("demo", 30.0) if role is Role.SOURCE else ViewerHello("demo"))
    for data in inputs:
        exc = failure(data, client)
        if exc is not None:
            assert exc.close_code in CODES
            assert client.state is State.CLOSING


def test_float32_fap_values_are_exact_on_the_wire() -> None:
    values = np.array([0.1, -1e-7, 1e6, 2.0**20], dtype=np.float32)
    frame = FapFrame.from_mapping(dict(zip(range(3, 7), values.tolist(), strict=True)))
    back = decode(encode(FapMessage(frame)))
    assert isinstance(back, FapMessage)
    np.testing.assert_array_equal(back.frame.values, frame.values)
