"""``facecast weights`` (compute and cache a face's deformation weights) and ``facecast morph``.

``weights MESH --fdp FDP [--mode M] [--out FILE]``: runs the initialisation with progress on
stderr, stores the result in the weights cache (so ``serve`` starts instantly) and optionally in
FILE, and prints a JSON summary with per-stage timings. ``MESH`` may be ``demo``.

``morph GENERIC --fdp F --target TARGET_FDP --out NEW.obj``: reshapes a generic face so its
feature points land on the target's positions (docs/ALGORITHM.md §8, the paper's §3.1) and
writes the new neutral mesh.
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
MIN_MORPH_TARGETS = 3
"""A similarity alignment (and so the morph) needs three feature points on both faces."""


def register(subparsers: Any) -> None:
    w = subparsers.add_parser("weights", help="compute and cache a face's deformation weights")
    w.add_argument("mesh", help=f"mesh file (OBJ/PLY/GLB/glTF/STL) or {DEMO!r}")
    w.add_argument("--fdp", help="FDP file (facecast-fdp/1 JSON, Xface, Greta); demo: optional")
    w.add_argument(
        "--mode", choices=MODES, default="robust", help="the fixes applied (docs/ALGORITHM.md §5)"
    )
    w.add_argument(
        "--angle-limit", type=float, default=None, help="eq. (1) limit, degrees (ALGORITHM.md §2.2)"
    )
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
    m.add_argument(
        "--target-mesh", help=f"mesh to resolve the target's vertex references, or {DEMO!r}"
    )
    m.add_argument("--mode", choices=MODES, default="robust")
    m.add_argument("--out", required=True, help="output mesh (.obj/.ply/.glb/.gltf/.stl)")
    m.set_defaults(func=_morph)


def _input(spec: str | None) -> str | None:
    """A path the command reads, or None for the built-in demo (nothing to overwrite)."""
    return None if spec is None or spec == DEMO else spec


def _load_mesh(spec: str) -> Any:
    if spec == DEMO:
        from server.core.demo.face import demo_mesh

        return demo_mesh()
    from server.core.mesh import load_mesh

    return load_mesh(spec)


def _angle_limit(degrees: float | None) -> float:
    """The eq. (1) limit in radians from ``--angle-limit`` in degrees (default 90)."""
    import math

    from server.errors import WeightsError

    if degrees is None:
        return math.pi / 2
    if not 0.0 < degrees <= 90.0:  # also rejects nan
        raise WeightsError(
            f"--angle-limit {degrees:g}°: must be in (0, 90] degrees (eq. 2 needs positive cosines)"
        )
    return math.radians(degrees)


def _cache_dir(explicit: str | None) -> Path:
    """The weights cache directory, refused up front when a file is in its place."""
    from server.core.cache import CACHE_ENV, default_cache_dir
    from server.errors import WeightsError

    path = default_cache_dir(explicit)
    if path.exists() and not path.is_dir():
        given = f"--cache-dir {path}" if explicit is not None else f"${CACHE_ENV} {path}"
        raise WeightsError(
            f"{given} is a file, not a directory; point it at a directory (or use --no-cache)"
        )
    return path


def _load(mesh_spec: str, fdp_path: str | None) -> tuple[Any, Any]:
    from server.errors import FdpError

    mesh = _load_mesh(mesh_spec)
    if mesh_spec == DEMO and fdp_path is None:
        from server.core.demo.face import demo_fdp

        return mesh, demo_fdp(mesh)
    if fdp_path is None:
        raise FdpError(f"{mesh_spec}: --fdp FDP is required for a mesh file")
    from server.core.fdp.model import load_fdp

    return mesh, load_fdp(fdp_path, mesh)


class _Progress:
    """Weights progress per stage, as ``stage: done/total feature points``
    (:mod:`client.cli.progress`: in place on a terminal, a few plain lines elsewhere)."""

    def __init__(self) -> None:
        from client.cli.progress import StderrProgress

        self._line = StderrProgress()

    def __call__(self, stage: str, done: int, total: int) -> None:
        self._line.count(stage, done, total, "feature points")


def _weights(args: argparse.Namespace) -> int:
    import math

    from server.cli.paths import check_output
    from server.core.cache import entry_path, save_weights, weights_key
    from server.core.face import skin_triangles
    from server.core.weights.compute import compute_weights
    from server.core.weights.params import Mode, WeightParams
    from server.errors import WeightsError

    # Everything the user typed is checked before the (possibly minutes-long) computation.
    limit = _angle_limit(args.angle_limit)
    cache_dir = None if args.no_cache else _cache_dir(args.cache_dir)
    out = None
    if args.out:
        inputs = [("the mesh", _input(args.mesh)), ("the FDP", args.fdp)]
        out = check_output("--out", args.out, inputs, WeightsError)
    started = time.perf_counter()
    mesh, fdp = _load(args.mesh, args.fdp)
    loaded = time.perf_counter()
    print(
        f"{mesh.source}: {mesh.vertex_count} vertices, {len(fdp.points)} feature points",
        file=sys.stderr,
    )
    params = WeightParams(Mode.parse(args.mode), limit)
    import numpy as np

    fps = np.array([p.vertex for p in fdp.points.values()], dtype=np.int64)
    masks = np.array([p.mask for p in fdp.points.values()], dtype=np.bool_).reshape(-1, 3)
    skin = skin_triangles(mesh, fdp)
    weights = compute_weights(mesh.vertices, skin, fps, masks, params, _Progress())
    key = weights_key(mesh.vertices, skin, fps, masks, params)
    written: list[str] = []
    if cache_dir is not None:
        path = entry_path(cache_dir, key)
        save_weights(path, key, weights)
        written.append(str(path))
    if out is not None:
        save_weights(out, key, weights)
        written.append(str(out))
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

    from server.core.fdp.formats import parse_fdp_file
    from server.errors import FdpError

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
            target_mesh = _load_mesh(args.target_mesh)
        assert rp.vertex is not None
        if not 0 <= rp.vertex < target_mesh.vertex_count:
            raise FdpError(f"{args.target}: {rp.item}: vertex {rp.vertex} is out of range")
        out[rp.fp] = target_mesh.vertices[rp.vertex].astype(np.float64)
    return out


def _morph_output(args: argparse.Namespace) -> Path:
    """``--out`` once it is known to be a new (or non-input) file of a format we write."""
    from server.cli.paths import check_output
    from server.core.mesh import MESH_SUFFIXES
    from server.errors import MeshError

    inputs = [
        ("the generic mesh", _input(args.generic)),
        ("the generic FDP", args.fdp),
        ("the target FDP", args.target),
        ("the target mesh", _input(args.target_mesh)),
    ]
    out = check_output("--out", args.out, inputs, MeshError)
    # the formats trimesh writes and load_mesh reads back (so `serve --mesh` takes the result)
    if out.suffix.lower() not in MESH_SUFFIXES:
        formats = ", ".join(MESH_SUFFIXES[:-1]) + " or " + MESH_SUFFIXES[-1]
        kind = f"{out.suffix!r} is not a mesh format" if out.suffix else "no file extension"
        raise MeshError(f"--out {out}: {kind}; write {formats}")
    return out


def _morph(args: argparse.Namespace) -> int:
    import trimesh

    from server.core.mesh import write_obj
    from server.core.morph import morph
    from server.errors import FdpError

    out_path = _morph_output(args)
    mesh, fdp = _load(args.generic, args.fdp)
    targets = _targets(args)
    if len(targets) < MIN_MORPH_TARGETS:
        raise FdpError(
            f"{args.target}: gives {len(targets)} feature point(s); the morph needs at least "
            f"{MIN_MORPH_TARGETS} that the generic FDP also has"
        )
    started = time.perf_counter()
    result = morph(mesh, fdp, targets, mode=args.mode, target_source=args.target)
    elapsed = time.perf_counter() - started
    if out_path.suffix.lower() == ".obj":
        write_obj(result.mesh, out_path)  # one file: trimesh adds a .mtl and a .png beside it
    else:
        out = trimesh.Trimesh(result.mesh.vertices, result.mesh.faces, process=False)
        if result.mesh.uvs is not None:
            out.visual = trimesh.visual.TextureVisuals(uv=result.mesh.uvs)  # type: ignore[no-untyped-call]
        out.export(str(out_path))
    print(
        json.dumps(
            {
                "out": str(out_path),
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
