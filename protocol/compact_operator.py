"""The ``operator`` message of compact mode: the sparse deformation a viewer applies itself.

PROTOCOL.md §7: a compact viewer receives this once after ``mesh_info`` and then deforms every
``fap`` frame on its own (:class:`client.compact.CompactDeformer` in Python). Its array fields
travel as little-endian binary; building one from arrays (the server) or from the wire (a
viewer, through :mod:`protocol.wire`) runs the same checks, which bound every shape and index so
that a viewer never allocates or indexes outside what ``mesh_info`` announced.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np
from numpy.typing import NDArray

from protocol.faps import NUM_FAPS
from protocol.limits import (
    MAX_ELL_WIDTH,
    MAX_FEATURE_POINTS,
    MAX_MESH_UNITS,
    MAX_RIGID_PARTS,
    MAX_VERTICES,
    NUM_EXPRESSIONS,
    NUM_VISEMES,
)
from protocol.validators import (
    bad_field,
    check_array,
    check_float,
    check_ident,
    check_int,
    set_field,
)

U8: TypeAlias = NDArray[np.uint8]
F32: TypeAlias = NDArray[np.float32]
U32: TypeAlias = NDArray[np.uint32]


def _rigid_steps(
    steps: object, fld: str, form: str, most: int
) -> list[tuple[int, int, int, float]]:
    """Checked ``[fap, axis, sign]`` (rotations) or ``[fap, axis, sign, unit]`` (shifts)
    entries of a rigid part; a rotation's unit slot is 0.0 and dropped by the caller."""
    width = form.count(",") + 1
    if not isinstance(steps, list | tuple) or len(steps) > most:
        raise bad_field(f"expected at most {most} {form} entries", fld)
    out = []
    for step in steps:
        if not isinstance(step, list | tuple) or len(step) != width:
            raise bad_field(f"expected {form}", fld)
        fap_n = check_int(step[0], fld, 3, NUM_FAPS)
        axis = check_int(step[1], fld, 0, 2)
        sign = check_int(step[2], fld, -1, 1)
        if sign == 0:
            raise bad_field("sign must be -1 or +1", fld)
        # float32 like every other mesh-unit quantity, so the wire form round-trips
        unit = float(np.float32(check_float(step[3], fld, -1e6, 1e6))) if width == 4 else 0.0
        out.append((fap_n, axis, sign, unit))
    return out


@dataclass(frozen=True, slots=True, eq=False)
class RigidPivot:
    """A rigid part (eyeball, teeth, tongue, or the whole head) rotated about a pivot.

    First, for each ``(fap, axis, sign)`` in ``rotations``, in order, the part's vertices turn
    by ``sign × value(fap) × 1e-5`` rad about ``axis`` (0 = x, 1 = y, 2 = z) through ``pivot``,
    right-hand rule. Then, for each ``(fap, axis, sign, unit)`` in ``shifts``, they move by
    ``sign × value(fap) × unit`` mesh units along ``axis`` (an eyeball's thrust, FAPs 27/28:
    unit = ES / 1024): so a thrust eyeball turns about its own, moved centre. Both apply after
    the ELL operator displacement.

    Attributes:
        name: "left_eye", "right_eye", "upper_teeth", "lower_teeth", "tongue", "head", ...
        vertices: (N,) uint32 vertex indices.
        pivot: (3,) float32, mesh units.
        rotations: ((fap number, axis, sign), ...).
        shifts: ((fap number, axis, sign, unit mesh units per FAP unit), ...), at most 3.
    """

    name: str
    vertices: U32
    pivot: F32
    rotations: tuple[tuple[int, int, int], ...]
    shifts: tuple[tuple[int, int, int, float], ...] = ()

    def __post_init__(self) -> None:
        check_ident(self.name, "rigid.name")
        vertices = self.vertices
        if isinstance(vertices, bytes | bytearray | memoryview):
            count = len(vertices) // 4
            set_field(self, "vertices", check_array(vertices, "rigid.v", np.uint32, (count,)))
        elif isinstance(vertices, np.ndarray) and vertices.ndim == 1:
            set_field(self, "vertices", check_array(vertices, "rigid.v", np.uint32, vertices.shape))
        else:
            raise bad_field("expected (N,) vertex indices", "rigid.v")
        pivot = self.pivot
        if isinstance(pivot, list | tuple):
            # mesh units, bounded like every other mesh-unit field (a float32 must hold it)
            pivot = np.asarray(
                [check_float(p, "rigid.pivot", -MAX_MESH_UNITS, MAX_MESH_UNITS) for p in pivot],
                dtype=np.float32,
            )
        elif not isinstance(pivot, np.ndarray):  # the wire form is [x, y, z], never bin
            raise bad_field(f"expected [x, y, z], got {type(pivot).__name__}", "rigid.pivot")
        set_field(self, "pivot", check_array(pivot, "rigid.pivot", np.float32, (3,)))
        rotations = _rigid_steps(self.rotations, "rigid.rot", "[fap, axis, sign]", 8)
        set_field(self, "rotations", tuple(r[:3] for r in rotations))
        shifts = _rigid_steps(self.shifts, "rigid.shift", "[fap, axis, sign, unit]", 3)
        set_field(self, "shifts", tuple(shifts))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RigidPivot):
            return NotImplemented
        return (
            self.name == other.name
            and bool(np.array_equal(self.vertices, other.vertices))
            and bool(np.array_equal(self.pivot, other.pivot))
            and self.rotations == other.rotations
            and self.shifts == other.shifts
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, slots=True, eq=False)
class CompactOperator:
    """server → viewer (compact mode), once after ``mesh_info``: the viewer deforms itself.

    A viewer computes, for each ``fap`` frame with values ``f`` ((68,) FAP units, 0 where
    unmasked, index n-1 = FAP n)::

        fp = (A @ f).reshape(K, 3)                        # feature-point displacements, mesh units
        d[v] = sum_j weights[v, j] * fp[indices[v, j]]    # (V, 3) vertex displacements
        then each rigid part turns about its pivot (see RigidPivot)

    ``weights`` is (V, W) (one weight for all three axes) or (V, W, 3) (per axis). Padding
    slots have weight 0 (their index is arbitrary but < K).

    Optional extras (additive, absent in minimal operators): ``unidirectional`` marks FAPs a
    viewer clamps to >= 0 before ``A``; ``viseme_profiles`` / ``expression_profiles`` are the
    low-level FAP vectors a viewer adds for FAP 1 / FAP 2 (``f += blend/63·P[select1] + …``,
    see PROTOCOL.md).

    Attributes:
        vertices: V.
        feature_points: K (<= 255).
        indices: (V, W) uint8 feature-point index per ELL slot.
        weights: (V, W) or (V, W, 3) float32.
        fap_matrix: (3K, 68) float32, FAP units → feature-point displacement (mesh units).
        rigid: rigid parts, applied in order.
        unidirectional: (68,) bool, or None.
        viseme_profiles: (15, 68) float32 FAP vectors of visemes 0..14, or None.
        expression_profiles: (7, 68) float32 FAP vectors of expressions 0..6, or None.
    """

    vertices: int
    feature_points: int
    indices: U8
    weights: F32
    fap_matrix: F32
    rigid: tuple[RigidPivot, ...] = ()
    unidirectional: NDArray[np.bool_] | None = None
    viseme_profiles: F32 | None = None
    expression_profiles: F32 | None = None

    def __post_init__(self) -> None:
        v = check_int(self.vertices, "vertices", 1, MAX_VERTICES)
        k = check_int(self.feature_points, "feature_points", 1, MAX_FEATURE_POINTS)
        shape = _shape_of(self.indices, "ell_shape")
        if len(shape) != 2 or shape[0] != v or not 1 <= shape[1] <= MAX_ELL_WIDTH:
            raise bad_field(f"indices shape {shape}, expected ({v}, 1..{MAX_ELL_WIDTH})", "indices")
        width = shape[1]
        indices = check_array(self.indices, "indices", np.uint8, (v, width))
        if indices.size and int(indices.max()) >= k:
            raise bad_field(f"feature-point index {int(indices.max())} >= K = {k}", "indices")
        set_field(self, "indices", indices)
        wshape = _shape_of(self.weights, "weights_shape")
        if wshape not in ((v, width), (v, width, 3)):
            raise bad_field(f"weights shape {wshape}, expected ({v}, {width}[, 3])", "weights")
        set_field(self, "weights", check_array(self.weights, "weights", np.float32, wshape))
        set_field(
            self, "fap_matrix", check_array(self.fap_matrix, "A", np.float32, (3 * k, NUM_FAPS))
        )
        if not isinstance(self.rigid, tuple | list) or len(self.rigid) > MAX_RIGID_PARTS:
            raise bad_field(f"expected at most {MAX_RIGID_PARTS} rigid parts", "rigid")
        for part in self.rigid:
            if not isinstance(part, RigidPivot):
                raise bad_field("expected RigidPivot entries", "rigid")
            if part.vertices.size and int(part.vertices.max()) >= v:
                raise bad_field(f"part {part.name} has a vertex index >= V = {v}", "rigid.v")
        set_field(self, "rigid", tuple(self.rigid))
        if self.unidirectional is not None:
            uni = check_array(self.unidirectional, "unidirectional", np.uint8, (NUM_FAPS,))
            if uni.size and int(uni.max()) > 1:
                raise bad_field("expected 0/1 flags", "unidirectional")
            flags = uni.astype(np.bool_)
            flags.flags.writeable = False
            set_field(self, "unidirectional", flags)
        for name, rows, key in (
            ("viseme_profiles", NUM_VISEMES, "visemes"),
            ("expression_profiles", NUM_EXPRESSIONS, "expressions"),
        ):
            value = getattr(self, name)
            if value is not None:
                set_field(self, name, check_array(value, key, np.float32, (rows, NUM_FAPS)))

    @property
    def width(self) -> int:
        """W, the ELL row width."""
        return int(self.indices.shape[1])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CompactOperator):
            return NotImplemented
        return (
            self.vertices == other.vertices
            and self.feature_points == other.feature_points
            and bool(np.array_equal(self.indices, other.indices))
            and bool(np.array_equal(self.weights, other.weights))
            and bool(np.array_equal(self.fap_matrix, other.fap_matrix))
            and self.rigid == other.rigid
            and _same(self.unidirectional, other.unidirectional)
            and _same(self.viseme_profiles, other.viseme_profiles)
            and _same(self.expression_profiles, other.expression_profiles)
        )

    __hash__ = None  # type: ignore[assignment]


def _same(a: NDArray[Any] | None, b: NDArray[Any] | None) -> bool:
    if a is None or b is None:
        return a is b
    return bool(np.array_equal(a, b))


def _shape_of(value: object, fld: str) -> tuple[int, ...]:
    if isinstance(value, np.ndarray):
        return tuple(int(s) for s in value.shape)
    raise bad_field("expected a numpy array", fld)


__all__ = ["CompactOperator", "RigidPivot"]
