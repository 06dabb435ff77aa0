"""Vertex-delta payload codecs: (V, 3) float32 displacements ↔ the ``d`` bytes of ``delta``.

Every payload decodes on its own (no state carried between frames), so a viewer may join, drop
frames or skip ahead at any time.

``f32``
    V×3 little-endian float32, interleaved ``x0 y0 z0 x1 y1 z1 …`` (12·V bytes). Exact.
``q16``
    V×3 little-endian int16 codes, *planar* ``x0 … x(V-1) | y0 … | z0 …`` (6·V bytes);
    ``code = clamp(round_half_even(delta / step), -32767, 32767)``, ``delta ≈ code × step``.
    Planar order puts similar values next to each other, which is what makes ``q16z`` small.
    Error ≤ step/2 per component while |delta| ≤ 32767·step; beyond that the code saturates
    (counted in :attr:`DeltaEncoder.saturated`).
``q16z``
    The ``q16`` bytes split into two *byte planes* — the low byte of every code, then the high
    byte of every code (``lo0 lo1 … lo(3V-1) | hi0 … hi(3V-1)``) — and compressed with
    zlib-wrapped deflate (RFC 1950: 2-byte header, raw deflate stream, Adler-32 trailer).
    The high bytes of small deltas are long runs of 0x00/0xFF, which deflate codes almost for
    free; on the real animations this keeps every demo-face frame under 2 KB, where the plain
    q16 order left one frame in seven above it. Browsers inflate it natively with
    ``DecompressionStream("deflate")``, Python with stdlib :mod:`zlib`; the Adler-32 trailer
    catches corrupted payloads. The choice against zstd is measured in
    ``server/bench/codec.py`` (see PROTOCOL.md).

The step is a per-mesh constant announced in ``mesh_info``: :func:`step_for` picks
``1.99e-4 × bbox diagonal``, so the error is < 1e-4 × diagonal and codes reach ±6.5 diagonals.
"""

from __future__ import annotations

import zlib
from typing import Final

import numpy as np
from numpy.typing import NDArray

from protocol.errors import CodecError
from protocol.limits import STEP_RANGE
from protocol.messages import Codec

Q16_MAX: Final = 32767
"""Largest |code|; -32768 is never produced (the range stays symmetric)."""

STEP_FRACTION: Final = 1.99e-4
"""Default step as a fraction of the bbox diagonal. Rounding costs step/2 = 0.995e-4 × diagonal;
the 0.5 % margin absorbs the float32 rounding of the decoded value, so the total error stays
under 1e-4 × diagonal. Codes still reach ±32767 × step = ±6.5 diagonals."""

DEFLATE_LEVEL: Final = 1
"""zlib level for q16z: level 1 is within a few per cent of level 6 on deltas, several × faster."""

BYTES_PER_VERTEX: Final = {Codec.F32: 12, Codec.Q16: 6}
"""Uncompressed payload bytes per vertex."""

PAYLOAD_FIELD: Final = "d"
"""The ``delta`` message key that holds the payload (named in CodecError.field)."""

_F32: Final = np.dtype("<f4")
_I16: Final = np.dtype("<i2")


def step_for(bbox_diagonal: float, fraction: float = STEP_FRACTION) -> float:
    """The q16 step (mesh units) for a mesh: ``fraction × bbox_diagonal``."""
    if not bbox_diagonal > 0.0 or not np.isfinite(bbox_diagonal):
        raise CodecError(
            f"bbox diagonal {bbox_diagonal} must be a positive finite number", field="bbox_diagonal"
        )
    return float(bbox_diagonal) * fraction


def max_error(codec: Codec | str, step: float) -> float:
    """The worst per-component error of ``codec`` for in-range deltas, mesh units."""
    return 0.0 if Codec(codec) is Codec.F32 else step / 2.0


def payload_size(codec: Codec | str, vertex_count: int) -> int | None:
    """Exact payload bytes for f32/q16; None for q16z (compressed, variable)."""
    return BYTES_PER_VERTEX.get(Codec(codec), 0) * vertex_count or None


def _check_codec(codec: Codec | str) -> Codec:
    try:
        return Codec(codec)
    except ValueError:
        raise CodecError(f"{codec!r} is not a codec (f32, q16, q16z)", field="codec") from None


def _check_step(step: float) -> float:
    if not (
        isinstance(step, float | int)
        and not isinstance(step, bool)
        and STEP_RANGE[0] <= step <= STEP_RANGE[1]
    ):
        raise CodecError(
            f"step {step!r} must be a number from {STEP_RANGE[0]:g} to {STEP_RANGE[1]:g} "
            "(mesh units)",
            field="step",
        )
    return float(step)


class DeltaEncoder:
    """Encodes frames of one mesh with one codec, reusing its buffers (the server's hot path).

    Not thread-safe: one encoder per deforming task.

    Attributes:
        codec, vertex_count, step: as given.
        saturated: q16/q16z components clamped in the last frame (0 for f32).
        saturated_total: the same, summed over all frames.
    """

    def __init__(self, codec: Codec | str, vertex_count: int, step: float) -> None:
        self.codec = _check_codec(codec)
        if isinstance(vertex_count, bool) or not isinstance(vertex_count, int) or vertex_count < 1:
            raise CodecError(f"vertex count {vertex_count!r} must be >= 1", field="vertices")
        self.vertex_count = vertex_count
        self.step = _check_step(step)
        self.saturated = 0
        self.saturated_total = 0
        self._inv_step = 1.0 / self.step
        self._f32 = np.empty((vertex_count, 3), dtype=_F32)
        # float64 scaling keeps the bound at step/2 to ~1e-12 relative, not float32's ~1e-3 codes
        self._scaled = np.empty((3, vertex_count), dtype=np.float64)
        self._codes = np.empty((3, vertex_count), dtype=_I16)
        self._planes = np.empty((2, 3 * vertex_count), dtype=np.uint8)

    def encode(self, deltas: NDArray[np.floating]) -> bytes:
        """Payload bytes for ``deltas``: (V, 3) float32 (any float accepted), mesh units."""
        if deltas.shape != (self.vertex_count, 3):
            raise CodecError(
                f"deltas have shape {deltas.shape}, this encoder expects ({self.vertex_count}, 3)",
                field="deltas",
            )
        if self.codec is Codec.F32:
            np.copyto(self._f32, deltas, casting="same_kind")
            if not np.isfinite(self._f32).all():
                raise CodecError("deltas contain NaN or infinity", field="deltas")
            return self._f32.tobytes()
        scaled = self._scaled
        np.multiply(deltas.T, self._inv_step, out=scaled, dtype=np.float64)
        np.rint(scaled, out=scaled)
        # Two reductions settle the common case; NaN fails both comparisons, so NaN, inf and
        # saturation all take the slow branch, which allocates only when something is wrong.
        hi, lo = float(scaled.max()), float(scaled.min())
        over = 0
        if not (hi <= Q16_MAX and lo >= -Q16_MAX):
            if not np.isfinite(scaled).all():
                raise CodecError("deltas contain NaN or infinity", field="deltas")
            over = int(np.count_nonzero(scaled > Q16_MAX) + np.count_nonzero(scaled < -Q16_MAX))
            np.clip(scaled, -Q16_MAX, Q16_MAX, out=scaled)
        self.saturated = over
        self.saturated_total += over
        np.copyto(self._codes, scaled, casting="unsafe")
        if self.codec is Codec.Q16:
            return self._codes.tobytes()
        np.copyto(self._planes, self._codes.reshape(-1).view(np.uint8).reshape(-1, 2).T)
        return zlib.compress(self._planes.tobytes(), DEFLATE_LEVEL)


def encode_deltas(codec: Codec | str, deltas: NDArray[np.floating], step: float) -> bytes:
    """One-shot :meth:`DeltaEncoder.encode` (allocates; use an encoder per stream instead)."""
    return DeltaEncoder(codec, int(deltas.shape[0]) if deltas.ndim == 2 else 0, step).encode(deltas)


def _inflate(payload: bytes, expected: int) -> bytes:
    inflater = zlib.decompressobj()
    try:
        # max_length bounds the output: a small bomb cannot expand past the size we expect
        raw = inflater.decompress(payload, expected + 1)
    except zlib.error as exc:
        raise CodecError(f"q16z payload is not a zlib stream ({exc})", field=PAYLOAD_FIELD) from exc
    if len(raw) != expected or not inflater.eof:
        raise CodecError(
            f"q16z payload inflates to {len(raw)}{'' if inflater.eof else '+'} bytes, "
            f"expected {expected}",
            field=PAYLOAD_FIELD,
        )
    if inflater.unused_data:
        raise CodecError(
            f"{len(inflater.unused_data)} bytes after the q16z zlib stream", field=PAYLOAD_FIELD
        )
    return raw


def _from_planes(planes: bytes) -> bytes:
    """q16 bytes from q16z's low-byte plane | high-byte plane."""
    split = np.frombuffer(planes, dtype=np.uint8).reshape(2, -1)
    return np.ascontiguousarray(split.T).tobytes()


def decode_deltas(
    codec: Codec | str, payload: bytes | bytearray | memoryview, vertex_count: int, step: float
) -> NDArray[np.float32]:
    """(V, 3) float32 displacements (mesh units, a new writable array) from a payload.

    Raises CodecError when the payload does not match the codec, V or step.
    """
    kind = _check_codec(codec)
    if isinstance(vertex_count, bool) or not isinstance(vertex_count, int) or vertex_count < 1:
        raise CodecError(f"vertex count {vertex_count!r} must be >= 1", field="vertices")
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise CodecError(
            f"payload must be bytes, not {type(payload).__name__}", field=PAYLOAD_FIELD
        )
    if kind is Codec.F32:
        expected = 12 * vertex_count
        if len(payload) != expected:
            raise CodecError(
                f"f32 payload has {len(payload)} bytes, expected 12 × V = {expected}",
                field=PAYLOAD_FIELD,
            )
        out = np.frombuffer(payload, dtype=_F32).astype(np.float32).reshape(vertex_count, 3)
        if not np.isfinite(out).all():
            raise CodecError("f32 payload contains NaN or infinity", field=PAYLOAD_FIELD)
        return out
    step = _check_step(step)
    expected = 6 * vertex_count
    raw = _from_planes(_inflate(bytes(payload), expected)) if kind is Codec.Q16Z else payload
    if len(raw) != expected:
        raise CodecError(
            f"q16 payload has {len(raw)} bytes, expected 6 × V = {expected}", field=PAYLOAD_FIELD
        )
    codes = np.frombuffer(raw, dtype=_I16).reshape(3, vertex_count)
    # multiply in float64 and round once, as JavaScript does (code × step, then Float32Array)
    out = np.empty((vertex_count, 3), dtype=np.float32)
    np.multiply(codes.T, step, out=out, casting="same_kind", dtype=np.float64)
    return out


__all__ = [
    "BYTES_PER_VERTEX",
    "DEFLATE_LEVEL",
    "Q16_MAX",
    "STEP_FRACTION",
    "Codec",
    "DeltaEncoder",
    "decode_deltas",
    "encode_deltas",
    "max_error",
    "payload_size",
    "step_for",
]
