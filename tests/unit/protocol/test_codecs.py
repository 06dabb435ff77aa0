"""Vertex-delta codecs: byte layouts, error bound, saturation, and hostile payloads."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from protocol.codecs import (
    BYTES_PER_VERTEX,
    Q16_MAX,
    STEP_FRACTION,
    DeltaEncoder,
    decode_deltas,
    encode_deltas,
    max_error,
    payload_size,
    step_for,
)
from protocol.errors import CloseCode, CodecError
from protocol.messages import Codec

DELTAS = np.array([[0.001, -0.002, 0.003], [0.5, 0.0, -0.25]], dtype=np.float32)


def test_f32_is_interleaved_little_endian_float32_and_exact() -> None:
    payload = DeltaEncoder("f32", 2, 0.1).encode(DELTAS)
    assert payload == DELTAS.astype("<f4").tobytes()
    assert np.frombuffer(payload, "<f4")[3] == np.float32(0.5)  # x of vertex 1 is the 4th value
    np.testing.assert_array_equal(decode_deltas("f32", payload, 2, 0.1), DELTAS)


def test_q16_is_planar_int16_codes_on_the_step() -> None:
    payload = DeltaEncoder(Codec.Q16, 2, 0.001).encode(DELTAS)
    codes = np.frombuffer(payload, "<i2")
    # x0 x1 | y0 y1 | z0 z1, code = round(delta / step)
    assert codes.tolist() == [1, 500, -2, 0, 3, -250]
    np.testing.assert_allclose(decode_deltas("q16", payload, 2, 0.001), DELTAS, atol=0.0005)


def test_q16z_is_zlib_of_the_q16_byte_planes() -> None:
    q16 = DeltaEncoder("q16", 2, 0.001).encode(DELTAS)
    q16z = DeltaEncoder("q16z", 2, 0.001).encode(DELTAS)
    assert q16z[0] == 0x78  # zlib header (RFC 1950), deflate with a 32 KiB window
    assert zlib.decompress(q16z) == _planes(q16)
    np.testing.assert_array_equal(
        decode_deltas("q16z", q16z, 2, 0.001), decode_deltas("q16", q16, 2, 0.001)
    )


def test_q16_error_is_within_half_a_step() -> None:
    rng = np.random.default_rng(7)
    step = step_for(0.25)
    deltas = (rng.uniform(-1, 1, (1000, 3)) * 0.25).astype(np.float32)
    for codec in (Codec.Q16, Codec.Q16Z):
        back = decode_deltas(codec, DeltaEncoder(codec, 1000, step).encode(deltas), 1000, step)
        err = np.abs(back.astype(np.float64) - deltas)
        assert err.max() <= step / 2 * (1 + 1e-6) + 1e-7
        assert err.max() > step / 4  # the bound is meaningful: errors do approach it
    assert max_error("q16", step) == step / 2
    assert max_error("f32", step) == 0.0


def test_step_for_meets_the_1e4_diagonal_bound_and_covers_6_diagonals() -> None:
    diag = 0.3
    step = step_for(diag)
    assert step == pytest.approx(STEP_FRACTION * diag)
    assert step / 2 <= 1e-4 * diag * (1 + 1e-12)
    assert Q16_MAX * step >= 6.5 * diag
    with pytest.raises(CodecError):
        step_for(0.0)
    with pytest.raises(CodecError):
        step_for(float("nan"))


def test_saturation_is_clamped_and_counted() -> None:
    encoder = DeltaEncoder("q16", 2, 0.001)
    big = np.array([[40.0, -40.0, 1.0], [0.0, 0.0, 0.0]], dtype=np.float32)
    codes = np.frombuffer(encoder.encode(big), "<i2")
    assert codes.tolist() == [Q16_MAX, 0, -Q16_MAX, 0, 1000, 0]
    assert encoder.saturated == 2
    encoder.encode(DELTAS)
    assert encoder.saturated == 0
    assert encoder.saturated_total == 2


def test_encoder_reuses_its_buffers_but_returns_independent_bytes() -> None:
    encoder = DeltaEncoder("q16", 2, 0.001)
    first = encoder.encode(DELTAS)
    second = encoder.encode(DELTAS * 2)
    assert first != second
    assert first == DeltaEncoder("q16", 2, 0.001).encode(DELTAS)


def test_encoder_accepts_float64_and_non_contiguous_input() -> None:
    wide = np.zeros((2, 6), dtype=np.float64)
    wide[:, ::2] = DELTAS
    view = wide[:, ::2]
    assert not view.flags.c_contiguous
    assert DeltaEncoder("q16", 2, 0.001).encode(view) == DeltaEncoder("q16", 2, 0.001).encode(
        DELTAS
    )
    assert encode_deltas("f32", DELTAS, 1.0) == DELTAS.tobytes()


@pytest.mark.parametrize("codec", list(Codec))
def test_encoder_refuses_bad_input(codec: Codec) -> None:
    encoder = DeltaEncoder(codec, 2, 0.001)
    with pytest.raises(CodecError, match="shape"):
        encoder.encode(np.zeros((3, 3), np.float32))
    bad = DELTAS.copy()
    bad[1, 2] = np.nan
    with pytest.raises(CodecError, match="NaN"):
        encoder.encode(bad)


def test_encoder_refuses_bad_parameters() -> None:
    with pytest.raises(CodecError):
        DeltaEncoder("png", 2, 0.1)
    with pytest.raises(CodecError):
        DeltaEncoder("q16", 0, 0.1)
    with pytest.raises(CodecError):
        DeltaEncoder("q16", 2, 0.0)
    with pytest.raises(CodecError):
        DeltaEncoder("q16", 2, float("inf"))


@pytest.mark.parametrize(
    ("codec", "payload", "match"),
    [
        ("f32", b"\x00" * 23, "24"),
        ("f32", np.array([0, 0, np.inf, 0, 0, 0], "<f4").tobytes(), "NaN or infinity"),
        ("q16", b"\x00" * 11, "12"),
        ("q16z", zlib.compress(b"\x00" * 11), "inflates to 11"),
        ("q16z", zlib.compress(b"\x00" * 12)[:-2], "inflates"),
        ("q16z", zlib.compress(b"\x00" * 12) + b"\x00", "after the q16z"),
        ("q16z", b"\x00" * 12, "not a zlib stream"),
        ("q16z", zlib.compress(b"\x00" * 10_000_000), "inflates to 13"),  # a bomb stops early
        ("q16z", b"", "inflates to 0"),
    ],
)
def test_decoder_refuses_bad_payloads(codec: str, payload: bytes, match: str) -> None:
    with pytest.raises(CodecError, match=match) as caught:
        decode_deltas(codec, payload, 2, 0.001)
    assert caught.value.close_code == CloseCode.INVALID_PAYLOAD
    assert caught.value.field == "d"


def test_corrupted_q16z_is_caught_by_the_checksum() -> None:
    payload = bytearray(DeltaEncoder("q16z", 2, 0.001).encode(DELTAS))
    payload[-1] ^= 0x01  # the Adler-32 trailer
    with pytest.raises(CodecError):
        decode_deltas("q16z", bytes(payload), 2, 0.001)


def test_decoder_refuses_bad_parameters() -> None:
    good = DeltaEncoder("q16", 2, 0.001).encode(DELTAS)
    with pytest.raises(CodecError):
        decode_deltas("q16", good, 2, 0.0)
    with pytest.raises(CodecError):
        decode_deltas("q16", good, 0, 0.001)
    with pytest.raises(CodecError):
        decode_deltas("zz", good, 2, 0.001)


def test_decoded_arrays_are_fresh_writable_float32() -> None:
    for codec in Codec:
        payload = DeltaEncoder(codec, 2, 0.001).encode(DELTAS)
        out = decode_deltas(codec, memoryview(payload), 2, 0.001)
        assert out.dtype == np.float32
        assert out.shape == (2, 3)
        assert out.flags.writeable
        assert out.flags.c_contiguous


def test_payload_sizes() -> None:
    assert payload_size("f32", 1257) == 12 * 1257 == BYTES_PER_VERTEX[Codec.F32] * 1257
    assert payload_size("q16", 1257) == 6 * 1257
    assert payload_size("q16z", 1257) is None


def _planes(q16: bytes) -> bytes:
    """q16z's inflated layout: every code's low byte, then every code's high byte."""
    return q16[0::2] + q16[1::2]
