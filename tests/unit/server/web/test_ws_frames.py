"""Framing once for every viewer: ``binary_frame`` must be exactly what a client parses.

The bytes are checked with the ``websockets`` library's own client-side frame parser (the
same code the Python viewer and the test clients run), at every length boundary of RFC 6455
§5.2 (7-bit, 16-bit and 64-bit payload lengths), and against the frames websockets itself
writes for the same message.
"""

from __future__ import annotations

from collections.abc import Generator

import pytest
from hypothesis import given
from hypothesis import strategies as st
from websockets.frames import Frame, Opcode
from websockets.streams import StreamReader

from server.web.ws_frames import binary_frame


def parse(data: bytes) -> tuple[Frame, bytes]:
    """One frame as a client reads it (unmasked expected), plus any bytes left over."""
    reader = StreamReader()
    reader.feed_data(data)
    reader.feed_eof()
    parser: Generator[None, None, Frame] = Frame.parse(
        reader.read_exact, mask=False, max_size=None, extensions=[]
    )
    try:
        next(parser)
    except StopIteration as done:
        frame: Frame = done.value
    else:  # pragma: no cover - the parser asked for more bytes than the frame holds
        pytest.fail("incomplete frame")
    rest = bytes(reader.buffer)
    return frame, rest


@pytest.mark.parametrize("size", [0, 1, 125, 126, 127, 65535, 65536, 200_000])
def test_every_length_encoding_parses_back(size: int) -> None:
    payload = bytes(range(256)) * (size // 256) + bytes(size % 256)
    frame, rest = parse(binary_frame(payload))
    assert frame.opcode is Opcode.BINARY
    assert frame.fin
    assert frame.data == payload
    assert rest == b"", "the frame must end exactly where its length says"


@pytest.mark.parametrize("size", [5, 126, 70_000])
def test_identical_to_what_websockets_writes(size: int) -> None:
    payload = b"\x07" * size
    expected = Frame(Opcode.BINARY, payload).serialize(mask=False, extensions=[])
    assert binary_frame(payload) == expected


@given(st.binary(max_size=70_000))
def test_round_trip_and_concatenation(payload: bytes) -> None:
    # Two frames back to back (what a viewer's socket carries) split where they should.
    frame, rest = parse(binary_frame(payload) + binary_frame(b"next"))
    assert frame.data == payload
    second, tail = parse(rest)
    assert second.data == b"next"
    assert tail == b""
