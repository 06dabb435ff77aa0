"""Codec properties: the quantisation bound for every in-range input, and robust decoders."""

from __future__ import annotations

import zlib

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from protocol.codecs import Q16_MAX, DeltaEncoder, decode_deltas, step_for
from protocol.errors import CodecError
from protocol.messages import Codec

vertex_counts = st.integers(1, 40)
diagonals = st.floats(1e-3, 1e4)


@st.composite
def in_range_deltas(draw: st.DrawFn) -> tuple[np.ndarray, float]:
    v = draw(vertex_counts)
    step = step_for(draw(diagonals))
    bound = Q16_MAX * step  # the largest |delta| that q16 represents without saturating
    unit = draw(hnp.arrays(np.float64, (v, 3), elements=st.floats(-1.0, 1.0, allow_nan=False)))
    return (unit * bound).astype(np.float32), step


@given(in_range_deltas(), st.sampled_from([Codec.Q16, Codec.Q16Z]))
def test_quantisation_error_is_at_most_half_a_step(
    case: tuple[np.ndarray, float], codec: Codec
) -> None:
    deltas, step = case
    v = deltas.shape[0]
    encoder = DeltaEncoder(codec, v, step)
    back = decode_deltas(codec, encoder.encode(deltas), v, step)
    err = np.abs(back.astype(np.float64) - deltas.astype(np.float64))
    # step/2 from rounding, plus the float32 rounding of the decoded value itself
    limit = step / 2 * (1 + 1e-9) + np.abs(deltas.astype(np.float64)) * 2.0**-24
    assert np.all(err <= limit)
    assert encoder.saturated == 0


@given(in_range_deltas())
def test_q16z_decodes_to_exactly_q16(case: tuple[np.ndarray, float]) -> None:
    deltas, step = case
    v = deltas.shape[0]
    q16 = DeltaEncoder("q16", v, step).encode(deltas)
    q16z = DeltaEncoder("q16z", v, step).encode(deltas)
    assert zlib.decompress(q16z) == q16[0::2] + q16[1::2]  # low-byte plane | high-byte plane
    np.testing.assert_array_equal(
        decode_deltas("q16", q16, v, step), decode_deltas("q16z", q16z, v, step)
    )


@given(hnp.arrays(np.float32, (5, 3), elements=st.floats(-(2.0**20), 2.0**20, width=32)))
def test_f32_is_lossless(deltas: np.ndarray) -> None:
    payload = DeltaEncoder("f32", 5, 1.0).encode(deltas)
    np.testing.assert_array_equal(decode_deltas("f32", payload, 5, 1.0), deltas)


@given(hnp.arrays(np.float32, (6, 3), elements=st.floats(-(2.0**100), 2.0**100, width=32)))
def test_out_of_range_saturates_to_the_nearest_code(deltas: np.ndarray) -> None:
    step = 1e-3
    encoder = DeltaEncoder("q16", 6, step)
    codes = np.frombuffer(encoder.encode(deltas), "<i2").reshape(3, 6).T
    expected = np.clip(np.rint(deltas.astype(np.float64) / step), -Q16_MAX, Q16_MAX)
    np.testing.assert_array_equal(codes, expected)
    assert encoder.saturated == int(np.count_nonzero(np.abs(np.rint(deltas / step)) > Q16_MAX))


@given(st.sampled_from(list(Codec)), st.binary(max_size=300), vertex_counts)
def test_decoders_on_random_bytes_raise_only_codec_error(
    codec: Codec, payload: bytes, v: int
) -> None:
    try:
        out = decode_deltas(codec, payload, v, 0.01)
    except CodecError:
        return  # (CodecError's close code is fixed at 1007 by its constructor)
    assert out.shape == (v, 3)
    assert np.isfinite(out).all()


@given(in_range_deltas(), st.data())
def test_mutated_q16z_raises_only_codec_error(
    case: tuple[np.ndarray, float], data: st.DataObject
) -> None:
    deltas, step = case
    v = deltas.shape[0]
    payload = bytearray(DeltaEncoder("q16z", v, step).encode(deltas))
    i = data.draw(st.integers(0, len(payload) - 1))
    payload[i] ^= data.draw(st.integers(1, 255))
    if data.draw(st.booleans()):
        del payload[data.draw(st.integers(0, len(payload) - 1))]
    try:
        out = decode_deltas("q16z", bytes(payload), v, step)
    except CodecError:
        return
    assert out.shape == (v, 3)  # a mutation Adler-32 missed still yields a well-formed frame
