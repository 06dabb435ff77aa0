"""``facecast weights`` (compute and cache a face's deformation weights) and ``facecast morph``.

``weights MESH --fdp FDP [--mode M] [--out FILE]``: runs the initialisation with progress on
stderr, stores the result in the weights cache (so ``serve`` starts instantly) and optionally in
FILE, and prints a JSON summary with per-stage timings. ``MESH`` may be ``demo``.

``morph GENERIC --fdp F --target TARGET_FDP --out NEW.obj``: reshapes a generic face so its
feature points land on the target's positions (paper §3.1) and writes the new neutral mesh.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

DEMO = "demo"
MODES = ("faithful", "robust", "continuous")


def register(subparsers: Any) -> None:
    w = subparsers.add_parser("weights", help="compute and cache a face's deformation weights")
    w.add_argument("mesh", help=f"mesh file (OBJ/PLY/GLB/glTF/STL) or {DEMO!r}")
    w.add_argument("--fdp", help="FDP file (facecast-fdp/1 JSON, Xface, Greta); demo: optional")
    w.add_argument("--mode", choices=MODES, default="robust", help="deformation.md §5 fixes")
    w.add_argument("--angle-limit", type=float, default=None, help="eq. (1) limit, degrees")
    w.add_argument("--out", help="also write the weights to this .npz file")
    w.add_argument(
        "--cache-dir", help="weights cache (default $FACECAST_CACHE_DIR or ./.facecast-cache)"
    )
    w.add_argument("--no-cache", action="store_true", help="do not write the cache")
    w.set_defaults(func=_weights)

    m = subparsers.add_parser("morph", help="morph a generic face onto target feature points")
    m.add_argument("generic", help=f"generic mesh file or {DEMO!r}")
    m.add_argument("--fdp", help="the generic mesh's FDP (demo: optional)")
    m.add_argument("--target", required=True, help="FDP file giving target FP positions")
    m.add_argument("--target-mesh", help="mesh to resolve the target's vertex references")
    m.add_argument("--mode", choices=MODES, default="robust")
    m.add_argument("--out", required=True, help="output mesh (.obj/.ply/.glb)")
    m.set_defaults(func=_morph)


def _load(mesh_spec: str, fdp_path: str | None) -> tuple[Any, Any]:
    from .errors import FdpError

    if mesh_spec == DEMO:
        from .demo import demo_fdp, demo_mesh

        mesh = demo_mesh()
        if fdp_path is None:
            return mesh, demo_fdp(mesh)
    else:
        from .mesh import load_mesh

        mesh = load_mesh(mesh_spec)
    if fdp_path is None:
        raise FdpError(f"{mesh_spec}: --fdp FDP is required for a mesh file")
    from .fdp import load_fdp

    return mesh, load_fdp(fdp_path, mesh)


class _Progress:
    """Progress on stderr: one self-overwriting line on a terminal, else a line per quarter."""

    def __init__(self) -> None:
        self._last = 0.0
        self._quarter = -1
        self._tty = sys.stderr.isatty()

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self._tty:
            quarter = 4 * done // max(total, 1)
            if quarter != self._quarter:
                self._quarter = quarter
                print(f"{stage}: {done}/{total} feature points", file=sys.stderr, flush=True)
            return
        now = time.perf_counter()
        if done < total and now - self._last < 0.1:
            return
        self._last = now
        end = "\n" if done >= total else ""
        print(f"\r{stage}: {done}/{total} feature points", end=end, file=sys.stderr, flush=True)


def _weights(args: argparse.Namespace) -> int:
    import math

    from .cache import default_cache_dir, entry_path, save_weights, weights_key
    from .face import skin_triangles
    from .weights import Mode, WeightParams, compute_weights

    started = time.perf_counter()
    mesh, fdp = _load(args.mesh, args.fdp)
    loaded = time.perf_counter()
    print(
        f"{mesh.source}: {mesh.vertex_count} vertices, {len(fdp.points)} feature points",
        file=sys.stderr,
    )
    limit = math.pi / 2 if args.angle_limit is None else math.radians(args.angle_limit)
    params = WeightParams(Mode.parse(args.mode), limit)
    import numpy as np

    fps = np.array([p.vertex for p in fdp.points.values()], dtype=np.int64)
    masks = np.array([p.mask for p in fdp.points.values()], dtype=np.bool_).reshape(-1, 3)
    skin = skin_triangles(mesh, fdp)
    weights = compute_weights(mesh.vertices, skin, fps, masks, params, _Progress())
    key = weights_key(mesh.vertices, skin, fps, masks, params)
    written: list[str] = []
    if not args.no_cache:
        path = entry_path(default_cache_dir(args.cache_dir), key)
        save_weights(path, key, weights)
        written.append(str(path))
    if args.out:
        save_weights(Path(args.out), key, weights)
        written.append(args.out)
    tables = weights.tables
    lengths = np.concatenate([t.row_lengths() for t in tables])
    summary = {
        "mesh": mesh.source,
        "vertices": mesh.vertex_count,
        "feature_points": len(fdp.points),
        "mode": params.mode.value,
        "angle_limit_deg": round(math.degrees(params.angle_limit), 6),
        "tables": len(tables),
        "nonzeros": int(sum(t.columns.size for t in tables)),
        "max_row": int(lengths.max(initial=0)),
        "mean_row": round(float(lengths.mean()), 3) if lengths.size else 0.0,
        "uncovered_vertices": int((tables[0].row_lengths() == 0).sum()) if tables else 0,
        "load_ms": round(1000 * (loaded - started), 2),
        "timings_ms": {k: round(1000 * v, 2) for k, v in weights.timings.items()},
        "timings_note": "the first run in a process includes loading the compiled kernels",
        "written": written,
        "key": key,
    }
    print(json.dumps(summary, indent=2))
    return 0


def _targets(args: argparse.Namespace) -> dict[Any, Any]:
    import numpy as np

    from .errors import FdpError
    from .fdp_formats import parse_fdp_file

    raw = parse_fdp_file(args.target)
    out: dict[Any, Any] = {}
    target_mesh = None
    for rp in raw.points:
        if rp.position is not None:
            out[rp.fp] = np.asarray(rp.position, dtype=np.float64)
            continue
        if target_mesh is None:
            if not args.target_mesh:
                raise FdpError(
                    f"{args.target}: {rp.item} gives a vertex, not a position; pass "
                    "--target-mesh MESH to resolve vertex references"
                )
            from .mesh import load_mesh

            target_mesh = load_mesh(args.target_mesh)
        assert rp.vertex is not None
        if not 0 <= rp.vertex < target_mesh.vertex_count:
            raise FdpError(f"{args.target}: {rp.item}: vertex {rp.vertex} is out of range")
        out[rp.fp] = target_mesh.vertices[rp.vertex].astype(np.float64)
    return out


def _morph(args: argparse.Namespace) -> int:
    import trimesh

    from .morph import morph

    mesh, fdp = _load(args.generic, args.fdp)
    targets = _targets(args)
    started = time.perf_counter()
    result = morph(mesh, fdp, targets, mode=args.mode)
    elapsed = time.perf_counter() - started
    out = trimesh.Trimesh(result.mesh.vertices, result.mesh.faces, process=False)
    if result.mesh.uvs is not None:
        out.visual = trimesh.visual.TextureVisuals(uv=result.mesh.uvs)  # type: ignore[no-untyped-call]
    out.export(args.out)
    print(
        json.dumps(
            {
                "out": args.out,
                "vertices": result.mesh.vertex_count,
                "matched_feature_points": len(result.matched),
                "unmatched_feature_points": len(fdp.points) - len(result.matched),
                "scale": round(result.alignment.scale, 6),
                "fit_rms_before": round(result.fit_rms, 6),
                "max_residual": float(result.residual.max()),
                "morph_ms": round(1000 * elapsed, 2),
            },
            indent=2,
        )
    )
    return 0
