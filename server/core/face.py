"""A deformable face: mesh + feature points + weights, turning FAP frames into vertex deltas.

A :class:`Face` is built once (weights from the on-disk cache when possible) and then serves
frames: ``face.deform(frame)`` returns a new (V, 3) float32 array of displacements from the
neutral face; ``face.deform_into(frame, out)`` writes into a preallocated one (the hot path:
nothing of size V is allocated). Each face uses its own FAPU, so one FAP stream retargets to
any face.

Per frame: low-level FAPs + FAP 1/2 profiles (:mod:`server.core.highlevel`) -> unidirectional
clamp -> FP displacements (FAPU and the FDP's FP links folded in) -> ELL kernel
(:mod:`server.core.operator`) -> eyeball and head rotations (:mod:`server.core.rigid`).

Rigid parts from the FDP are kept out of the skin's edge graph (a lid must not drag the
eyeball): eyes turn about their pivots; lower teeth and tongue follow the jaw (FP 2.1) as a
rigid translation; upper teeth stay with the skull.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.errors import ProtocolError
from protocol.faps import AU_RADIANS, DISTANCE_FAPUS, FAPS, NUM_FAPS, Fapu, Motion
from protocol.feature_points import FeaturePoint
from protocol.frame import FapFrame
from protocol.semantics import FapSemantics, resolve_semantics, standard_semantics
from server.core.fdp.model import Fdp
from server.core.highlevel import HighLevel
from server.core.mesh import MESH_SUFFIXES, Mesh
from server.core.operator import DeformOperator
from server.core.rigid import EYE_FAPS, HEAD_FAPS, EyePart, RigidMotion, head_rotation
from server.core.weights.compute import compute_weights
from server.core.weights.params import Mode, ProgressFn, WeightParams
from server.core.weights.tables import Weights
from server.errors import FdpError, MeshError, WeightsError

log = logging.getLogger(__name__)

FrameLike = FapFrame | Mapping[int, float] | NDArray[np.floating]
"""What :meth:`Face.deform` accepts: a frame, ``{fap_number: value}``, or a (68,) FAP vector."""

JAW_FP = FeaturePoint(2, 1)
HEAD_PIVOT_FP = FeaturePoint(7, 1)
_JAW_PARTS = ("lower_teeth", "tongue")


class Face:
    """One face ready to animate. Build with :meth:`load`, :meth:`demo` or :meth:`from_parts`.

    Attributes:
        id: face identifier (file stem, ``"demo"``, or given).
        neutral: (V, 3) float32 neutral vertices, mesh units (read-only).
        triangles: (F, 3) int32.
        uvs: (V, 2) float32 or None.
        corner_uvs: (F, 3, 2) float32 UVs per triangle corner (seams kept), or None.
        texture: the mesh's base-colour image (:class:`~server.core.texture.Texture`) or None.
        fdp: the feature point definition.
        fapu: FAPU units: FAPU0 / 1024 mesh units for distances, AU = 1e-5 rad.
        params: weights parameters (mode, angle limit).
        semantics: what each FAP does to the feature points (:mod:`protocol.semantics`):
            the shipped calibrated semantics unless ``"standard"`` (or a file) was asked for.
        weights: the skin weights.
        operator: the compiled FAP -> delta operator.
        feature_points: the K FPs on the mesh, in operator column order.
        init_seconds: weights (or cache load) + operator build time.
        weights_cached: True if the weights came from the cache.
    """

    def __init__(
        self,
        *,
        face_id: str,
        mesh: Mesh,
        fdp: Fdp,
        weights: Weights,
        fapu: dict[Fapu, float],
        init_seconds: float = 0.0,
        weights_cached: bool = False,
        semantics: FapSemantics | None = None,
    ) -> None:
        self.id = face_id
        self.mesh = mesh
        self.neutral: NDArray[np.float32] = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
        self.neutral.flags.writeable = False
        self.triangles: NDArray[np.int32] = np.ascontiguousarray(mesh.faces, dtype=np.int32)
        self.uvs = mesh.uvs
        self.corner_uvs = mesh.corner_uvs
        self.texture = mesh.texture
        self.fdp = fdp
        self.fapu = dict(fapu)
        self.params = weights.params
        self.feature_points: tuple[FeaturePoint, ...] = tuple(fdp.points)
        self._fp_pos = {fp: k for k, fp in enumerate(self.feature_points)}
        self.weights = _attach_rigid_rows(weights, fdp, self._fp_pos)
        self.semantics = semantics or standard_semantics()
        self.operator = DeformOperator(
            self.weights,
            self.feature_points,
            self.fapu,
            links=fdp.links,
            semantics=self.semantics,
        )
        self.highlevel = HighLevel(fdp.viseme_profiles, fdp.expression_profiles, fdp.source)
        pivot = fdp.head_pivot
        if pivot is None:
            pos = fdp.position(HEAD_PIVOT_FP, mesh.vertices)
            pivot = pos if pos is not None else mesh.vertices.mean(axis=0)
        self.head_pivot = np.asarray(pivot, dtype=np.float64)
        self._eyes = [
            EyePart(p.name, p.vertices, np.asarray(p.pivot, np.float64), EYE_FAPS[p.name])
            for p in fdp.rigid_parts
            if p.name in EYE_FAPS
        ]
        self.rigid = RigidMotion(self.neutral, self.head_pivot, self._eyes, self.fapu, face_id)
        self.init_seconds = init_seconds
        self.weights_cached = weights_cached
        used = np.zeros(mesh.vertex_count, dtype=np.bool_)
        used[mesh.faces.reshape(-1)] = True  # unreferenced vertices (Greta's corners) excluded
        pts = mesh.vertices[used] if used.any() else mesh.vertices
        self._bbox_diagonal = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def from_parts(
        cls,
        mesh: Mesh,
        fdp: Fdp,
        *,
        mode: str | Mode = Mode.ROBUST,
        angle_limit: float = math.pi / 2,
        face_id: str | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
        use_cache: bool = False,
        progress: ProgressFn | None = None,
        weights: Weights | None = None,
        weights_cached: bool = False,
        semantics: str | FapSemantics | None = None,
    ) -> Face:
        """Build a face from a loaded mesh and FDP.

        ``semantics``: ``None`` or ``"calibrated"`` (the shipped calibrated semantics),
        ``"standard"`` (MPEG-4's one point, one axis per FAP, as Xface and Greta play it), a
        ``facecast-semantics/1`` file, or a :class:`~protocol.semantics.FapSemantics`.

        With ``use_cache`` the weights go through :mod:`server.core.cache` (``cache_dir`` or its
        default). ``weights`` given (computed elsewhere by :func:`face_weights` for this mesh,
        FDP and parameters, e.g. in a child process) are used as they are, after a check that
        they fit; ``weights_cached`` then says whether they came from the cache. Raises
        :class:`FdpError` for an FDP that does not fit the mesh, :class:`MeshError` for
        non-finite vertices, :class:`WeightsError` for bad parameters or weights that do not
        fit.
        """
        started = time.perf_counter()
        params = WeightParams(Mode.parse(mode), angle_limit)
        if weights is None:
            weights, cached = face_weights(
                mesh, fdp, params, cache_dir=cache_dir, use_cache=use_cache, progress=progress
            )
        else:
            _check_mesh(mesh)
            _check_fdp(fdp, mesh)
            _check_given_weights(weights, mesh, fdp, params)
            cached = weights_cached
        fapu = face_fapu(fdp, mesh.vertices)
        if face_id is None:
            src = Path(mesh.source)
            face_id = src.stem if src.suffix.lower() in MESH_SUFFIXES else "face"
        face = cls(
            face_id=face_id,
            mesh=mesh,
            fdp=fdp,
            weights=weights,
            fapu=fapu,
            semantics=resolve_semantics(semantics),
        )
        face.init_seconds = time.perf_counter() - started
        face.weights_cached = cached
        return face

    @classmethod
    def load(
        cls,
        mesh_path: str | os.PathLike[str],
        fdp_path: str | os.PathLike[str],
        mode: str | Mode = Mode.ROBUST,
        cache_dir: str | os.PathLike[str] | None = None,
        *,
        use_cache: bool = True,
        angle_limit: float = math.pi / 2,
        face_id: str | None = None,
        progress: ProgressFn | None = None,
        semantics: str | FapSemantics | None = None,
    ) -> Face:
        """Load a mesh file and its FDP file; weights come from the cache when possible.

        ``semantics`` as for :meth:`from_parts` (default: the shipped calibrated semantics).
        """
        from server.core.fdp.model import load_fdp
        from server.core.mesh import load_mesh

        mesh = load_mesh(Path(mesh_path))
        fdp = load_fdp(Path(fdp_path), mesh)
        return cls.from_parts(
            mesh,
            fdp,
            mode=mode,
            angle_limit=angle_limit,
            face_id=face_id or Path(mesh_path).stem,
            cache_dir=cache_dir,
            use_cache=use_cache,
            progress=progress,
            semantics=semantics,
        )

    @classmethod
    def demo(
        cls,
        mode: str | Mode = Mode.ROBUST,
        cache_dir: str | os.PathLike[str] | None = None,
        *,
        use_cache: bool | None = None,
        progress: ProgressFn | None = None,
        semantics: str | FapSemantics | None = None,
    ) -> Face:
        """The embedded demo face (MediaPipe canonical mesh, mouth and eyes open).

        Cached only when ``cache_dir`` is given (or ``use_cache=True``): the computation
        itself takes ~20 ms. ``semantics`` as for :meth:`from_parts` (default: the shipped
        calibrated semantics).
        """
        from server.core.demo.face import demo_fdp, demo_mesh

        mesh = demo_mesh()
        fdp = demo_fdp(mesh)
        cached = use_cache if use_cache is not None else cache_dir is not None
        return cls.from_parts(
            mesh,
            fdp,
            mode=mode,
            face_id="demo",
            cache_dir=cache_dir,
            use_cache=cached,
            progress=progress,
            semantics=semantics,
        )

    # -- sizes and lookups -------------------------------------------------------------------

    @property
    def vertex_count(self) -> int:
        return int(self.neutral.shape[0])

    @property
    def bbox_diagonal(self) -> float:
        """Bounding-box diagonal of the used vertices, mesh units."""
        return self._bbox_diagonal

    @property
    def mode(self) -> Mode:
        return self.params.mode

    def feature_point_vertex(self, fp: str | FeaturePoint) -> int:
        """The vertex index of a feature point (e.g. ``"2.1"``); FdpError if not on this face."""
        key = FeaturePoint.parse(fp)
        if key not in self._fp_pos:
            raise FdpError(f"face {self.id}: feature point {key} is not defined on the mesh")
        return self.fdp.points[key].vertex

    def fp_weights(self, fp: str | FeaturePoint) -> NDArray[np.float32]:
        """(V,) float32 raw weight W of ``fp`` at every vertex (max over axes), for heat maps."""
        key = FeaturePoint.parse(fp)
        if key not in self._fp_pos:
            raise FdpError(f"face {self.id}: feature point {key} is not defined on the mesh")
        return self.weights.fp_weight(self._fp_pos[key]).astype(np.float32)

    # -- frames ------------------------------------------------------------------------------

    def fap_values(self, frame: FrameLike) -> NDArray[np.float32]:
        """(68,) float32 total low-level FAP vector of a frame (FAP 1/2 profiles added)."""
        if isinstance(frame, FapFrame):
            values = frame.values.copy()
            if frame.viseme is not None or frame.expression is not None:
                self.highlevel.add_to(values, frame.viseme, frame.expression)
            return values
        if isinstance(frame, np.ndarray):
            values = np.array(frame, dtype=np.float32)
            if values.shape != (NUM_FAPS,):
                raise WeightsError(f"a FAP vector must be (68,), got shape {values.shape}")
            if not np.all(np.isfinite(values)):
                raise WeightsError("FAP values must be finite numbers")
            values[:2] = 0.0
            return values
        try:
            return FapFrame.from_mapping(frame).values
        except ProtocolError:
            raise
        except (TypeError, ValueError) as exc:
            raise WeightsError(f"not a FAP mapping {{fap number: value}}: {exc}") from exc

    def deform(self, frame: FrameLike) -> NDArray[np.float32]:
        """(V, 3) float32 displacements from the neutral face (mesh units), a new array."""
        out = np.empty((self.vertex_count, 3), dtype=np.float32)
        self.deform_into(frame, out)
        return out

    def deform_into(self, frame: FrameLike, out: NDArray[np.float32]) -> None:
        """Write the frame's (V, 3) float32 displacements into ``out`` (C-contiguous)."""
        if (
            out.shape != (self.vertex_count, 3)
            or out.dtype != np.float32
            or not out.flags.c_contiguous
        ):
            raise WeightsError(
                f"out must be a C-contiguous ({self.vertex_count}, 3) float32 array, got "
                f"{out.shape} {out.dtype}"
            )
        values = self.fap_values(frame)
        if not self.rigid.active(values):
            self.operator.apply(values, out)
        elif self.rigid.eyes_active(values):
            self.operator.apply(values, out)
            self.rigid.apply(values, out)
        else:  # head rotation only: fused into the kernel's single pass
            self.operator.apply_fp_rotated(
                self.operator.fp_displacements(values),
                out,
                self.neutral,
                head_rotation(values),
                self.head_pivot,
            )

    # -- the client-side operator ------------------------------------------------------------

    def rigid_parts(self) -> list[RigidPartSpec]:
        """(name, vertices, pivot, rotations, shifts) in application order: eyes, then the head.

        ``rotations`` are (fap, axis, sign) triples applied in order (see :mod:`server.core.rigid`);
        ``shifts`` are (fap, axis, sign, unit) moves applied after them (the part turns about
        its unmoved pivot, then moves with it): an eyeball's thrust, ``value × ES`` along +z
        (unit = the ES FAPU in mesh units).
        """
        parts: list[RigidPartSpec] = []
        es_unit = float(self.fapu.get(Fapu.ES, 0.0))
        for eye in self._eyes:
            pitch, yaw, thrust = eye.faps
            rots = tuple(_rotation_triple(n) for n in (pitch, yaw))
            shifts = ((thrust, 2, int(FAPS[thrust - 1].sign), es_unit),) if es_unit else ()
            parts.append(
                (
                    eye.name,
                    eye.vertices.astype(np.uint32),
                    eye.pivot.astype(np.float32),
                    rots,
                    shifts,
                )
            )
        parts.append(
            (
                "head",
                np.arange(self.vertex_count, dtype=np.uint32),
                self.head_pivot.astype(np.float32),
                tuple(_rotation_triple(n) for n in HEAD_FAPS),
                (),
            )
        )
        return parts

    def compact_operator(self) -> dict[str, NDArray[Any]]:
        """What a viewer needs to deform this face itself from FAP frames (numpy arrays only).

        Keys:
            indices: (V, W) uint8 FP index per ELL slot.
            weights: (V, W) float32 (axes share weights) or (V, W, 3) float32 (per axis).
            fap_matrix: (3K, 68) float32, FAP units -> FP displacement (row 3k + axis).
            unidirectional: (68,) bool FAPs to clamp at >= 0 before ``fap_matrix``.
            viseme_profiles: (15, 68) float32; expression_profiles: (7, 68) float32.
            fp_vertices: (K,) uint32; feature_points: (K,) str labels.
            rigid_names: (R,) str; rigid_pivots: (R, 3) float32; rigid_offsets: (R + 1,)
            int64 into rigid_vertices (N,) uint32; rigid_rotations: (R, 3, 3) int32 rows of
            (fap, axis, sign), fap = 0 for an unused row; rigid_shifts: (R, 3, 4) float32 rows
            of (fap, axis, sign, unit mesh units per FAP unit), fap = 0 for an unused row,
            applied after the part's rotations (eyeball thrust, FAPs 27/28: the eyeball turns
            about its pivot, then moves forward with it). Parts apply in order, the head last.
        """
        from server.core.operator import UNIDIRECTIONAL

        parts = self.rigid_parts()
        offsets = np.zeros(len(parts) + 1, dtype=np.int64)
        offsets[1:] = np.cumsum([p[1].size for p in parts])
        rotations = np.zeros((len(parts), 3, 3), dtype=np.int32)
        shifts = np.zeros((len(parts), 3, 4), dtype=np.float32)
        for i, p in enumerate(parts):
            for j, rot in enumerate(p[3]):
                rotations[i, j] = rot
            for j, shift in enumerate(p[4]):
                shifts[i, j] = shift
        return {
            "indices": self.operator.ell.indices,
            "weights": self.operator.ell.weights,
            "fap_matrix": self.operator.fap_matrix,
            "unidirectional": UNIDIRECTIONAL.copy(),
            "viseme_profiles": self.highlevel.visemes,
            "expression_profiles": self.highlevel.expressions,
            "fp_vertices": self.weights.fp_vertices.astype(np.uint32),
            "feature_points": np.array([fp.label for fp in self.feature_points]),
            "rigid_names": np.array([p[0] for p in parts]),
            "rigid_pivots": np.array([p[2] for p in parts], dtype=np.float32).reshape(-1, 3),
            "rigid_offsets": offsets,
            "rigid_vertices": np.concatenate([p[1] for p in parts]).astype(np.uint32),
            "rigid_rotations": rotations,
            "rigid_shifts": shifts,
        }

    def __repr__(self) -> str:
        return (
            f"Face(id={self.id!r}, vertices={self.vertex_count}, "
            f"feature_points={len(self.feature_points)}, mode={self.mode.value})"
        )


RigidPartSpec = tuple[
    str,
    NDArray[np.uint32],
    NDArray[np.float32],
    tuple[tuple[int, int, int], ...],
    tuple[tuple[int, int, int, float], ...],
]
"""(name, vertices, pivot, rotations, shifts) of a rigid part, as the compact operator sends it."""


def _rotation_triple(number: int) -> tuple[int, int, int]:
    f = FAPS[number - 1]
    assert f.axis is not None
    return (number, int(f.axis), int(f.sign))


def face_fapu(fdp: Fdp, vertices: NDArray[np.float64]) -> dict[Fapu, float]:
    """FAPU units of a face: FAPU0 / 1024 for the distance units, AU = 1e-5 rad.

    A unit that cannot be measured is left out (with one warning naming the FAPs it silences).
    """
    from server.core.fdp.model import compute_fapu0

    fapu0 = compute_fapu0(fdp, vertices, partial=True)
    units = {u: v / 1024.0 for u, v in fapu0.items()}
    units[Fapu.AU] = AU_RADIANS
    missing = [u for u in DISTANCE_FAPUS if u not in units]
    if missing:
        silenced = [
            f.number for f in FAPS if f.fapu in missing and f.motion is not Motion.HIGH_LEVEL
        ]
        log.warning(
            "%s: cannot measure FAPU %s; FAPs %s are ignored on this face (give fapu0 in the FDP)",
            fdp.source,
            ", ".join(u.value for u in missing),
            silenced,
        )
    return units


def face_weights(
    mesh: Mesh,
    fdp: Fdp,
    params: WeightParams,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    use_cache: bool = False,
    progress: ProgressFn | None = None,
) -> tuple[Weights, bool]:
    """The skin weights of a face and whether they came from the cache: the heavy part of
    :meth:`Face.from_parts`, which can run apart from it (a child process) and be handed back
    through its ``weights`` argument.

    Raises :class:`MeshError`, :class:`FdpError` or :class:`WeightsError` as ``from_parts``.
    """
    _check_mesh(mesh)
    _check_fdp(fdp, mesh)
    fps, masks = _fp_arrays(fdp)
    skin = skin_triangles(mesh, fdp)
    if use_cache:
        from server.core.cache import cached_weights

        return cached_weights(mesh.vertices, skin, fps, masks, params, cache_dir, progress)
    return compute_weights(mesh.vertices, skin, fps, masks, params, progress), False


def _fp_arrays(fdp: Fdp) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """(K,) int64 FP vertices and (K, 3) bool masks, in the FDP's (the operator's) order."""
    fps = np.array([p.vertex for p in fdp.points.values()], dtype=np.int64)
    masks = np.array([p.mask for p in fdp.points.values()], dtype=np.bool_).reshape(-1, 3)
    return fps, masks


def _check_given_weights(weights: Weights, mesh: Mesh, fdp: Fdp, params: WeightParams) -> None:
    """Weights computed elsewhere must be for this mesh, these FPs and these parameters."""
    fps, masks = _fp_arrays(fdp)
    if weights.vertex_count != mesh.vertex_count:
        raise WeightsError(
            f"{mesh.source}: the given weights are for {weights.vertex_count} vertices, the "
            f"mesh has {mesh.vertex_count}"
        )
    if not (np.array_equal(weights.fp_vertices, fps) and np.array_equal(weights.masks, masks)):
        raise WeightsError(f"{fdp.source}: the given weights are for other feature points")
    if weights.params != params:
        raise WeightsError(f"the given weights were computed with {weights.params}, not {params}")


def skin_triangles(mesh: Mesh, fdp: Fdp) -> NDArray[np.int64]:
    """(F', 3) triangles of the skin: the faces that touch no rigid-part vertex."""
    if not fdp.rigid_parts:
        return mesh.faces
    rigid = np.zeros(mesh.vertex_count, dtype=np.bool_)
    for part in fdp.rigid_parts:
        rigid[part.vertices] = True
    return mesh.faces[~rigid[mesh.faces].any(axis=1)]


def _attach_rigid_rows(weights: Weights, fdp: Fdp, fp_pos: dict[FeaturePoint, int]) -> Weights:
    """Rows of rigid-part vertices: the jaw FP for lower teeth/tongue, nothing for the rest."""
    if not fdp.rigid_parts:
        return weights
    jaw = fp_pos.get(JAW_FP)
    follow: list[NDArray[np.int64]] = []
    still: list[NDArray[np.int64]] = []
    for part in fdp.rigid_parts:
        (follow if part.name in _JAW_PARTS and jaw is not None else still).append(part.vertices)
    return weights.with_rows(
        np.concatenate(still) if still else np.empty(0, np.int64),
        np.concatenate(follow) if follow else np.empty(0, np.int64),
        jaw,
    )


def _check_mesh(mesh: Mesh) -> None:
    if not np.all(np.isfinite(mesh.vertices)):
        bad = int(np.flatnonzero(~np.isfinite(mesh.vertices).all(axis=1))[0])
        raise MeshError(f"{mesh.source}: vertex {bad} has a non-finite coordinate")


def _check_fdp(fdp: Fdp, mesh: Mesh) -> None:
    """The FDP errors the weights cannot recover from, phrased for the FDP's author."""
    n = mesh.vertex_count
    if not fdp.points:
        raise FdpError(f"{fdp.source}: no feature points on the mesh; nothing can move")
    owner: dict[int, FeaturePoint] = {}
    for fp, p in fdp.points.items():
        if not 0 <= p.vertex < n:
            raise FdpError(
                f"{fdp.source}: feature point {fp} is on vertex {p.vertex}, but {mesh.source} "
                f"has {n} vertices (0..{n - 1}); fix the index"
            )
        if p.vertex in owner:
            raise FdpError(
                f"{fdp.source}: feature points {owner[p.vertex]} and {fp} are both on vertex "
                f"{p.vertex}; give each its own vertex"
            )
        owner[p.vertex] = fp
    fdp.check_links()  # links may have been edited after loading (detach_far_points drops them)
    if fdp.head_pivot is not None and not np.all(np.isfinite(fdp.head_pivot)):
        raise FdpError(f"{fdp.source}: head pivot {fdp.head_pivot.tolist()} is not finite")
    for part in fdp.rigid_parts:
        if part.vertices.size and (part.vertices.min() < 0 or part.vertices.max() >= n):
            raise FdpError(f"{fdp.source}: rigid part {part.name} has a vertex outside 0..{n - 1}")
        if not np.all(np.isfinite(part.pivot)):
            raise FdpError(f"{fdp.source}: rigid part {part.name} has a non-finite pivot")
