"""Generated test meshes for the weights tests: a mirror-symmetric grid with a mouth-like slit."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class SlitGrid:
    """A planar grid, x in [-half, half] columns, rows 0..rows-1, spacing 1, z = bump.

    The middle row has a slit for |column| < slit: its vertices are duplicated, the copies
    (``lower``) belong to the triangles below, the originals (``upper``) to those above, so the
    two lips share no edge. FPs sit on a regular lattice off the slit row, at the slit's two
    ends (the "lip corners") and at both lips' middles. Triangulation and FPs are
    mirror-symmetric about x = 0.

    Attributes:
        vertices (V, 3) float64, triangles (F, 3) int64, fps (K,) int64 FP vertices,
        mirror (V,) int64 vertex -> its mirror image, fp_mirror (K,) int64 FP -> mirror FP,
        upper / lower: vertices of the two lips of the slit (same order, same positions),
        lip_fp_upper / lip_fp_lower: FP positions of the slit's middle points (column 0).
    """

    vertices: NDArray[np.float64]
    triangles: NDArray[np.int64]
    fps: NDArray[np.int64]
    mirror: NDArray[np.int64]
    fp_mirror: NDArray[np.int64]
    upper: NDArray[np.int64]
    lower: NDArray[np.int64]
    lip_fp_upper: int
    lip_fp_lower: int
    mid_row: int


def slit_grid(
    half: int = 8, rows: int = 17, slit: int = 5, step: int = 4, bump: float = 0.0
) -> SlitGrid:
    """Build a :class:`SlitGrid` (FPs every ``step`` columns/rows, plus both slit middles)."""
    cols = 2 * half + 1
    mid = rows // 2

    def vid(j: int, i: int) -> int:  # row j, column i in -half..half
        return j * cols + (i + half)

    xs = np.arange(-half, half + 1, dtype=np.float64)
    ys = np.arange(rows, dtype=np.float64)
    gx, gy = np.meshgrid(xs, ys)
    gz = bump * np.cos(gx / half * np.pi / 2) * np.cos((gy - mid) / rows * np.pi)
    verts = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    slit_cols = [i for i in range(-half, half + 1) if abs(i) < slit]
    dup = {vid(mid, i): verts.shape[0] + n for n, i in enumerate(slit_cols)}
    verts = np.concatenate([verts, verts[[vid(mid, i) for i in slit_cols]]])

    tris: list[list[int]] = []
    for j in range(rows - 1):
        for i in range(-half, half):
            a, b, c, d = vid(j, i), vid(j, i + 1), vid(j + 1, i), vid(j + 1, i + 1)
            if j + 1 == mid:  # the band just below the slit uses the lower copies on top
                c, d = dup.get(c, c), dup.get(d, d)
            if i >= 0:
                tris += [[a, b, d], [a, d, c]]
            else:  # mirrored diagonal
                tris += [[a, b, c], [b, d, c]]
    triangles = np.asarray(tris, dtype=np.int64)

    n = verts.shape[0]
    mirror = np.empty(n, dtype=np.int64)
    for j in range(rows):
        for i in range(-half, half + 1):
            mirror[vid(j, i)] = vid(j, -i)
    for i in slit_cols:
        mirror[dup[vid(mid, i)]] = dup[vid(mid, -i)]

    fp_list: list[int] = []
    for j in range(0, rows, step):
        for i in range(-(half // step) * step, half + 1, step):
            if j != mid:
                fp_list.append(vid(j, i))
    # Lip corners (like MPEG-4 2.4/2.5) at the slit's ends, then the two lip middles.
    fp_list += [vid(mid, -slit), vid(mid, slit), vid(mid, 0), dup[vid(mid, 0)]]
    fps = np.asarray(fp_list, dtype=np.int64)
    pos = {int(v): k for k, v in enumerate(fps)}
    fp_mirror = np.asarray([pos[int(mirror[v])] for v in fps], dtype=np.int64)
    upper = np.asarray([vid(mid, i) for i in slit_cols], dtype=np.int64)
    lower = np.asarray([dup[vid(mid, i)] for i in slit_cols], dtype=np.int64)
    return SlitGrid(
        verts, triangles, fps, mirror, fp_mirror, upper, lower, len(fp_list) - 2,
        len(fp_list) - 1, mid,
    )  # fmt: skip


def closed_mouth_face(folder: Path) -> tuple[Path, Path]:
    """MediaPipe's canonical face as it ships (mouth and eyes closed by faces across them)
    with the demo FDP, written as ``canonical_face.obj`` and ``canonical_face.fdp.json``:
    a face ``fdp check`` finds errors in (``closed``: mouth, left eye, right eye)."""
    from server.core.demo import face as demo

    mesh = demo.canonical_mesh()
    obj = folder / "canonical_face.obj"
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    obj.write_text("\n".join(lines) + "\n", encoding="ascii")
    fdp = folder / "canonical_face.fdp.json"
    fdp.write_text(demo.demo_fdp_text(), encoding="utf-8")
    return obj, fdp
