"""Compact mode: the viewer deforms the face itself from FAP frames (PROTOCOL.md §7).

A compact viewer receives the sparse deformation operator once (the ``operator`` message,
:class:`~protocol.compact_operator.CompactOperator`) and then the source's ``fap`` frames, a few
hundred bytes each whatever the vertex count. :class:`CompactDeformer` turns one frame into the
same (V, 3) displacements a ``delta`` frame would carry:

1. ``f`` (68,) = the frame's low-level values (FAP n at ``n - 1``, 0 where absent);
2. ``f += a·visemes[s1] + (1 − a)·visemes[s2]`` and ``f += (i1/63)·expressions[e1] + …``
   when the operator carries the FAP 1/2 profiles;
3. unidirectional FAPs clamped at 0 when the operator lists them;
4. ``fp = (A · f)`` reshaped (K, 3);
5. ``d[v] = Σ_j w[v, j] · fp[indices[v, j]]`` (ELL rows, shared or per-axis weights);
6. each rigid part (eyes, then the head) first turned about its pivot:
   ``d[i] = c + R·(p + d[i] − c) − p`` with ``R`` the product of the part's rotations, the
   first listed acting first, then shifted (an eyeball's thrust:
   ``d[i, axis] += sign·f[fap]·unit``), so that an eyeball turns about its own moved centre
   ``c + shift`` and the head, turning last, carries it along its forward axis.

The facecast server relays frames unfolded (a source's own bytes, ``vis``/``exp`` included)
and its operators carry the profiles and the clamp flags, so steps 2–3 are this viewer's job,
as they are the web page's (``compact.js``); with a minimal operator they do nothing.

Step 5 runs per axis: one gather of the K feature-point displacements into a (V, W) scratch
(all ELL slots at once) and one row-wise dot product with the weights, so a frame is six
vectorised passes over V × W plus the rigid rotations, into preallocated buffers; it allocates
only its result (and the rows of a rotated part that is not the whole head).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from client.errors import ConnectError
from protocol.compact_operator import CompactOperator, RigidPivot
from protocol.faps import AU_RADIANS, BLEND_MAX, NUM_FAPS
from protocol.frame import FapFrame
from protocol.rotations import axis_rotation


@dataclass(frozen=True, slots=True)
class _RigidPart:
    """One rigid part, prepared for per-frame use.

    Attributes:
        name: part name (``left_eye``, ``head`` …).
        vertices: (N,) intp vertex indices, or None when the part is every vertex in order
            (the head): then slices replace gathers and scatters.
        offset: (N, 3) float32 neutral positions of the part minus the pivot, mesh units.
        rotations: ((0-based FAP index, axis 0/1/2, sign ±1), ...) in application order.
        shifts: ((0-based FAP index, axis 0/1/2, sign × unit mesh units per FAP unit), ...),
            applied after the rotations (the part turns about its pivot, then moves with it).
    """

    name: str
    vertices: NDArray[np.intp] | None
    offset: NDArray[np.float32]
    rotations: tuple[tuple[int, int, int], ...]
    shifts: tuple[tuple[int, int, float], ...] = ()


class CompactDeformer:
    """Deforms one face from FAP frames with a server's compact operator.

    Not thread-safe: one deformer per connection (it reuses per-frame scratch buffers).

    Args:
        operator: the decoded ``operator`` message.
        neutral: (V, 3) float neutral vertex positions, mesh units (the face's geometry;
            the rigid rotations turn the displaced positions, not just the displacements).

    Raises:
        ConnectError: the operator does not fit the neutral mesh.
    """

    def __init__(self, operator: CompactOperator, neutral: NDArray[np.floating]) -> None:
        base = np.asarray(neutral)
        v = operator.vertices
        if base.shape != (v, 3):
            raise ConnectError(
                f"the compact operator is for {v} vertices, the face's geometry has "
                f"{base.shape[0] if base.ndim == 2 else base.shape} — the mesh changed "
                "between the geometry download and the operator; reconnect"
            )
        self.vertex_count = v
        self.feature_points = operator.feature_points
        k = operator.feature_points
        # Columns of A that are entirely zero never contribute: A @ f on the used ones only.
        # Rows reordered axis-major (row 3k + axis -> axis·K + k) so that A @ f comes out as
        # (3, K), one contiguous lookup table per axis.
        a = np.asarray(operator.fap_matrix, dtype=np.float32)
        self._used = np.flatnonzero(np.any(a != 0.0, axis=0)).astype(np.intp)
        by_axis = a.reshape(k, 3, NUM_FAPS).transpose(1, 0, 2).reshape(3 * k, NUM_FAPS)
        self._a_used = np.ascontiguousarray(by_axis[:, self._used])
        # intp indices: numpy's gather is several times faster with them than with uint8.
        self._indices = np.ascontiguousarray(operator.indices, dtype=np.intp)  # (V, W)
        weights = np.asarray(operator.weights, dtype=np.float32)
        if weights.ndim == 3:  # per axis: (3, V, W), each axis contiguous
            self._weights = tuple(np.ascontiguousarray(weights[:, :, ax]) for ax in range(3))
        else:
            shared = np.ascontiguousarray(weights)
            self._weights = (shared, shared, shared)
        self._unidirectional = (
            None
            if operator.unidirectional is None
            else np.flatnonzero(operator.unidirectional).astype(np.intp)
        )
        self._visemes = operator.viseme_profiles
        self._expressions = operator.expression_profiles
        neutral32 = np.ascontiguousarray(base, dtype=np.float32)
        self._rigid = tuple(self._prepare(part, neutral32) for part in operator.rigid)
        self._values = np.zeros(NUM_FAPS, dtype=np.float32)
        self._fp = np.zeros((3, k), dtype=np.float32)
        self._gather = np.empty(self._indices.shape, dtype=np.float32)
        self._scratch = np.empty((v, 3), dtype=np.float32)

    @staticmethod
    def _prepare(part: RigidPivot, neutral: NDArray[np.float32]) -> _RigidPart:
        verts = part.vertices.astype(np.intp)
        every = verts.size == len(neutral) and bool(
            np.array_equal(verts, np.arange(len(neutral), dtype=np.intp))
        )
        offset = (neutral if every else neutral[verts]) - np.asarray(part.pivot, np.float32)
        return _RigidPart(
            name=part.name,
            vertices=None if every else verts,
            offset=np.ascontiguousarray(offset, dtype=np.float32),
            rotations=tuple((fap - 1, axis, sign) for fap, axis, sign in part.rotations),
            shifts=tuple((fap - 1, axis, sign * unit) for fap, axis, sign, unit in part.shifts),
        )

    @property
    def rigid_parts(self) -> tuple[str, ...]:
        """Names of the rigid parts, in application order."""
        return tuple(part.name for part in self._rigid)

    def fap_vector(self, frame: FapFrame) -> NDArray[np.float32]:
        """(68,) float32 FAP vector of ``frame`` after steps 1–3 (a new array)."""
        self._fill_values(frame)
        return self._values.copy()

    def deform(self, frame: FapFrame) -> NDArray[np.float32]:
        """(V, 3) float32 displacements from the neutral face, mesh units (a new array)."""
        out = np.empty((self.vertex_count, 3), dtype=np.float32)
        self.deform_into(frame, out)
        return out

    def deform_into(self, frame: FapFrame, out: NDArray[np.float32]) -> None:
        """Write ``frame``'s (V, 3) float32 displacements into ``out`` (every element)."""
        if out.shape != (self.vertex_count, 3) or out.dtype != np.float32:
            raise ValueError(
                f"out must be a ({self.vertex_count}, 3) float32 array, got {out.shape} {out.dtype}"
            )
        values = self._fill_values(frame)
        fp = self._fp
        np.matmul(self._a_used, values[self._used], out=fp.reshape(-1))
        gather = self._gather
        for axis in range(3):
            np.take(fp[axis], self._indices, out=gather)  # fp of every ELL slot, (V, W)
            np.einsum("vw,vw->v", self._weights[axis], gather, out=out[:, axis])
        for part in self._rigid:
            # Turn, then thrust: the eyeball turns about its own moved centre (PROTOCOL.md §7).
            self._rotate(part, values, out)
            self._shift(part, values, out)

    def _fill_values(self, frame: FapFrame) -> NDArray[np.float32]:
        values = self._values
        np.copyto(values, frame.values)
        values[~frame.mask] = 0.0
        values[:2] = 0.0  # FAP 1/2 travel as viseme/expression fields, never as values
        if self._visemes is not None and frame.viseme is not None:
            vis = frame.viseme
            a = vis.blend / BLEND_MAX
            values += np.float32(a) * self._visemes[vis.select1]
            values += np.float32(1.0 - a) * self._visemes[vis.select2]
        if self._expressions is not None and frame.expression is not None:
            exp = frame.expression
            values += np.float32(exp.intensity1 / BLEND_MAX) * self._expressions[exp.select1]
            values += np.float32(exp.intensity2 / BLEND_MAX) * self._expressions[exp.select2]
        if self._unidirectional is not None:
            clamp = values[self._unidirectional]
            values[self._unidirectional] = np.maximum(clamp, 0.0)
        return values

    @staticmethod
    def _shift(part: _RigidPart, values: NDArray[np.float32], out: NDArray[np.float32]) -> None:
        for index, axis, scale in part.shifts:
            step = np.float32(scale * float(values[index]))
            if not step:
                continue
            if part.vertices is None:
                out[:, axis] += step
            else:
                out[part.vertices, axis] += step

    def _rotate(
        self, part: _RigidPart, values: NDArray[np.float32], out: NDArray[np.float32]
    ) -> None:
        rotation: NDArray[np.float64] | None = None
        for index, axis, sign in part.rotations:
            angle = sign * float(values[index]) * AU_RADIANS
            if angle:
                step = axis_rotation(axis, angle)
                rotation = step if rotation is None else step @ rotation  # first acts first
        if rotation is None:
            return
        turn = np.ascontiguousarray(rotation.T, dtype=np.float32)
        # d = c + R (p + d - c) - p: rotate the displaced point about the pivot c, relative to
        # the neutral one. (p - c) is the part's precomputed offset.
        if part.vertices is None:
            local = self._scratch
            np.add(out, part.offset, out=local)
            np.matmul(local, turn, out=out)
            out -= part.offset
        else:
            local = out[part.vertices]
            local += part.offset
            turned = local @ turn
            turned -= part.offset
            out[part.vertices] = turned
