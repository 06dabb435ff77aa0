"""Morph a generic face onto a specific person's feature points (docs/ALGORITHM.md §8).

The deformation that animates a face also reshapes it: align the target's FP positions to the
generic face with a similarity transform (scale, rotation, translation; least squares), set
D_i = aligned target FP - generic FP, apply eq. (5) once, and map the result back into the
target's frame. The new neutral mesh keeps the generic topology, UVs and vertex order, and
every FP that has a target lands exactly on it.

FPs without a target are not control points for the morph (their masks are cleared): they
follow their neighbours instead of pinning the generic shape in place.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.core.face import skin_triangles
from server.core.fdp.model import Fdp
from server.core.mesh import Mesh
from server.core.weights.compute import compute_weights
from server.core.weights.params import Mode, WeightParams
from server.errors import FdpError


@dataclass(frozen=True, slots=True)
class Similarity:
    """x -> scale * rotation @ x + translation (rotation (3, 3), translation (3,))."""

    scale: float
    rotation: NDArray[np.float64]
    translation: NDArray[np.float64]

    def apply(self, points: NDArray[np.floating]) -> NDArray[np.float64]:
        p = np.asarray(points, dtype=np.float64)
        return np.asarray(self.scale * p @ self.rotation.T + self.translation)

    def inverse(self) -> Similarity:
        r_inv = self.rotation.T
        return Similarity(1.0 / self.scale, r_inv, -(r_inv @ self.translation) / self.scale)


def fit_similarity(src: NDArray[np.floating], dst: NDArray[np.floating]) -> Similarity:
    """Least-squares similarity mapping ``src`` (N, 3) onto ``dst`` (N, 3) (Umeyama's method).

    With fewer than 3 points, or collinear ones, only scale-free translation is fitted.
    """
    a, b = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    a0, b0 = a - ca, b - cb
    var = float((a0**2).sum()) / len(a)
    if len(a) < 3 or np.linalg.matrix_rank(a0, tol=1e-9 * max(1.0, math.sqrt(var))) < 2:
        return Similarity(1.0, np.eye(3), cb - ca)
    u, s, vt = np.linalg.svd(b0.T @ a0 / len(a))
    fix = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        fix[2, 2] = -1.0  # no reflections
    rot = u @ fix @ vt
    scale = float(np.trace(np.diag(s) @ fix)) / var
    return Similarity(scale, rot, cb - scale * rot @ ca)


@dataclass(frozen=True, slots=True)
class MorphResult:
    """The morphed neutral mesh and how well the target fitted.

    Attributes:
        mesh: the new neutral mesh (generic topology, target's frame and size).
        alignment: target frame -> generic frame similarity.
        matched: FPs that had a target.
        residual: (len(matched),) distance of each matched FP from its target after the morph
            (0 up to rounding).
        fit_rms: RMS distance of the aligned targets from the generic FPs before the morph
            (how different the two faces are, in generic units).
    """

    mesh: Mesh
    alignment: Similarity
    matched: tuple[FeaturePoint, ...]
    residual: NDArray[np.float64]
    fit_rms: float


def morph(
    generic: Mesh,
    fdp: Fdp,
    targets: Mapping[FeaturePoint, NDArray[np.floating]],
    *,
    mode: str | Mode = Mode.ROBUST,
    target_source: str = "the target",
) -> MorphResult:
    """Reshape ``generic`` so that its FPs sit on ``targets`` (FP -> (3,) position).

    ``target_source`` names where the targets came from (a file) in error messages.
    """
    matched = tuple(fp for fp in fdp.points if fp in targets)
    if len(matched) < 3:
        raise FdpError(
            f"{target_source}: only {len(matched)} of its {len(targets)} feature points are "
            f"also in the generic FDP {fdp.source}; the morph needs at least 3 shared"
        )
    target = np.array([np.asarray(targets[fp], dtype=np.float64) for fp in matched])
    bad = [fp.label for fp, row in zip(matched, target, strict=True) if not np.isfinite(row).all()]
    if bad:
        raise FdpError(
            f"{target_source}: feature point position(s) {', '.join(bad)} are not finite; "
            "fix them or drop them from the target"
        )
    fps = list(fdp.points)
    fp_vertices = np.array([fdp.points[fp].vertex for fp in fps], dtype=np.int64)
    generic_pos = generic.vertices[[fdp.points[fp].vertex for fp in matched]]
    to_generic = fit_similarity(target, generic_pos)
    aligned = to_generic.apply(target)

    has_target = np.array([fp in targets for fp in fps])
    masks = np.repeat(has_target[:, None], 3, axis=1)
    skin = skin_triangles(generic, fdp)
    weights = compute_weights(
        generic.vertices, skin, fp_vertices, masks, WeightParams(Mode.parse(mode))
    )
    disp = np.zeros((len(fps), 3))
    pos = {fp: k for k, fp in enumerate(fps)}
    for i, fp in enumerate(matched):
        disp[pos[fp]] = aligned[i] - generic_pos[i]
    moved = generic.vertices + weights.apply(disp)
    _carry_rigid_parts(generic, fdp, moved)
    back = to_generic.inverse().apply(moved)

    residual = np.linalg.norm(back[[fdp.points[fp].vertex for fp in matched]] - target, axis=1)
    fit_rms = float(np.sqrt(((aligned - generic_pos) ** 2).sum(axis=1).mean()))
    mesh = Mesh(
        vertices=back,
        faces=generic.faces.copy(),
        uvs=None if generic.uvs is None else generic.uvs.copy(),
        submeshes={k: v.copy() for k, v in generic.submeshes.items()},
        source=f"morph of {generic.source}",
    )
    return MorphResult(mesh, to_generic, matched, residual, fit_rms)


def _carry_rigid_parts(generic: Mesh, fdp: Fdp, moved: NDArray[np.float64]) -> None:
    """Rigid parts (eyes, teeth) translate with the skin nearest to their pivot."""
    if not fdp.rigid_parts:
        return
    skin = np.zeros(generic.vertex_count, dtype=np.bool_)
    skin[skin_triangles(generic, fdp).reshape(-1)] = True
    skin_idx = np.flatnonzero(skin)
    if skin_idx.size == 0:
        return
    from scipy.spatial import cKDTree

    tree = cKDTree(generic.vertices[skin_idx])
    for part in fdp.rigid_parts:
        _, near = tree.query(part.pivot, k=min(8, skin_idx.size))
        nearest = skin_idx[np.atleast_1d(near)]
        shift = (moved[nearest] - generic.vertices[nearest]).mean(axis=0)
        moved[part.vertices] = generic.vertices[part.vertices] + shift
