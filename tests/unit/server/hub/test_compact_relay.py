"""What compact viewers receive: the source's frame itself, unfolded, as it was validated.

``decode`` keeps a ``fap`` message's own bytes (``FapMessage.wire``) only when forwarding them
is safe — fast-path types, protocol fields only, bounded size — and ``compact_relay`` forwards
them, or encodes the frame when there are none. Either way a viewer decodes the same frame.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping

import msgpack
import numpy as np
import pytest

from protocol.faps import FAPS
from protocol.frame import Expression, FapFrame, Viseme
from protocol.limits import RELAY_MAX_BYTES
from protocol.messages import FapMessage
from protocol.wire import decode, encode
from server.hub.render import compact_relay


def _frames() -> list[FapFrame]:
    rng = np.random.default_rng(7)
    out = []
    for n in range(1, 41):
        values = {f.number: float(rng.uniform(-300, 300)) for f in FAPS[2:] if rng.random() < 0.5}
        viseme = Viseme(int(rng.integers(0, 15)), int(rng.integers(0, 15)), int(rng.integers(64)))
        expression = Expression(int(rng.integers(0, 7)), int(rng.integers(64)), 0, 0)
        out.append(
            FapFrame.from_mapping(
                values,
                number=n,
                timestamp=n / 30 if n % 3 else None,
                viseme=viseme if n % 2 else None,
                expression=expression if n % 4 == 1 else None,
            )
        )
    return out


def _same(a: FapFrame, b: FapFrame) -> None:
    np.testing.assert_array_equal(a.values, b.values)
    np.testing.assert_array_equal(a.mask, b.mask)
    assert (a.viseme, a.expression, a.number, a.timestamp) == (
        b.viseme,
        b.expression,
        b.number,
        b.timestamp,
    )


@pytest.mark.parametrize("frame", _frames()[:12], ids=lambda f: f"n{f.number}")
def test_a_sources_own_bytes_are_relayed_as_they_came(frame: FapFrame) -> None:
    data = encode(FapMessage(frame))
    msg = decode(data)
    assert isinstance(msg, FapMessage)
    assert msg.wire == data
    relayed = compact_relay(msg.frame, msg.wire)
    assert relayed is msg.wire  # forwarded, not encoded again
    again = decode(relayed)
    assert isinstance(again, FapMessage)
    _same(again.frame, frame)  # high-level fields included: the viewer folds them


def test_without_kept_bytes_the_frame_is_encoded_unfolded() -> None:
    for frame in _frames():
        relayed = decode(compact_relay(frame))
        assert isinstance(relayed, FapMessage)
        _same(relayed.frame, frame)


def _wire(
    extra: Mapping[str, object] | None = None, faps: Mapping[int, float] | None = None
) -> bytes:
    obj: dict[object, object] = {"type": "fap", "n": 5, "f": faps or {3: 100.0, 5: -20}}
    obj.update(extra or {})
    return bytes(msgpack.packb(obj))


def test_bytes_with_fields_a_viewer_would_skip_are_not_kept() -> None:
    msg = decode(_wire({"x-debug": "a" * 200}))
    assert isinstance(msg, FapMessage)
    assert msg.wire is None
    relayed = decode(compact_relay(msg.frame, msg.wire))
    assert isinstance(relayed, FapMessage)
    _same(relayed.frame, msg.frame)


def test_large_messages_are_not_kept() -> None:
    # every FAP as float64, with a timestamp and a viseme: the largest plain frame is kept
    full = {n: float(n) + 0.5 for n in range(3, 69)}
    padded = _wire({"t": 1.5, "vis": [1, 2, 30, 0]}, faps=full)
    kept = decode(padded)
    assert isinstance(kept, FapMessage)
    assert kept.wire == padded
    # protocol fields only, but padded past the bound with a repeated key: decoded (the last
    # one wins) and never forwarded, so relaying cannot amplify what a source sends
    repeats = 120
    entry = b"\x03\xcb" + struct.pack(">d", 7.0)
    big = (
        b"\x83"
        + bytes(msgpack.packb("type"))
        + bytes(msgpack.packb("fap"))
        + bytes(msgpack.packb("n"))
        + b"\x05"
        + bytes(msgpack.packb("f"))
        + b"\xde"
        + struct.pack(">H", repeats)
        + entry * repeats
    )
    assert len(big) > RELAY_MAX_BYTES
    msg = decode(big)
    assert isinstance(msg, FapMessage)
    assert msg.frame.values[2] == 7.0
    assert msg.wire is None


def _map(entries: list[tuple[bytes, bytes]]) -> bytes:
    """A msgpack map of already-encoded (key, value) pairs, repeats allowed."""
    assert len(entries) < 16
    return bytes([0x80 | len(entries)]) + b"".join(k + v for k, v in entries)


def _packed(value: object) -> bytes:
    return bytes(msgpack.packb(value))


@pytest.mark.parametrize(
    ("where", "entries"),
    [
        (
            "f repeats FAP 3",
            [
                (_packed("type"), _packed("fap")),
                (_packed("n"), b"\x05"),
                (_packed("f"), _map([(b"\x03", _packed(1.0)), (b"\x03", _packed(9.0))])),
            ],
        ),
        (
            "the message repeats n",
            [
                (_packed("type"), _packed("fap")),
                (_packed("n"), b"\x04"),
                (_packed("f"), _map([(b"\x03", _packed(9.0))])),
                (_packed("n"), b"\x05"),
            ],
        ),
        (
            "the message repeats f",
            [
                (_packed("type"), _packed("fap")),
                (_packed("n"), b"\x05"),
                (_packed("f"), _map([(b"\x03", _packed(1.0)), (b"\x04", _packed(2.0))])),
                (_packed("f"), _map([(b"\x03", _packed(9.0))])),
            ],
        ),
    ],
)
def test_bytes_with_a_repeated_key_are_decoded_but_never_relayed(
    where: str, entries: list[tuple[bytes, bytes]]
) -> None:
    # Decoders disagree on repeated keys (first wins, last wins, refuse): forwarding these
    # bytes could show viewers another frame than the one the server deformed.
    data = _map(entries)
    msg = decode(data)
    assert isinstance(msg, FapMessage), where
    assert msg.frame.number == 5
    assert msg.frame.values[2] == 9.0  # this library keeps the last
    assert msg.frame.values[3] == 0.0
    assert msg.wire is None, where
    relayed = decode(compact_relay(msg.frame, msg.wire))
    assert isinstance(relayed, FapMessage)
    _same(relayed.frame, msg.frame)


def test_the_same_entries_without_repeats_are_relayed() -> None:
    data = _map(
        [
            (_packed("type"), _packed("fap")),
            (_packed("n"), b"\x05"),
            (_packed("f"), _map([(b"\x03", _packed(1.0)), (b"\x04", _packed(9.0))])),
        ]
    )
    msg = decode(data)
    assert isinstance(msg, FapMessage)
    assert msg.wire == data


def test_wire_is_not_part_of_the_messages_value() -> None:
    frame = _frames()[0]
    kept = decode(encode(FapMessage(frame)))
    assert kept == FapMessage(frame)
    assert "wire" not in repr(kept)
