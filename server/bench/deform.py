"""``facecast bench deform``: weights init, cached load and per-frame cost against the memory bound.

Meshes: the demo face, and the demo face subdivided (trimesh; subdivision appends vertices, so
the FDP's vertex indices stay valid) to about 10k, 100k and 1M vertices (``--quick`` skips 1M).

Per mesh:

* ``init_ms``: weights from scratch + operator build (``Face.from_parts`` without cache), after
  one warm-up face (``first_face_in_process_ms`` includes loading the compiled kernels);
* ``cached_load_ms``: the same face with its weights read from the on-disk cache;
* ``frame_us_median``: one ``Face.deform_into`` of a typical speech + expression frame (no head
  rotation), median over samples; ``frame_rot_us_median``: the same with head rotation;
* ``bound_us``: bytes the ELL kernel touches per frame (operator read + deltas written) divided
  by the copy bandwidth measured in the same run (a large ``np.copyto``, read + write bytes);
* ``ratio`` = frame_us_median / bound_us.

``bound_us`` and the ratios of every row use ``copy_bandwidth_gb_s``, the best bandwidth of the
whole run (re-measured after each mesh: the machine is shared). ``goals`` lists each goal with
its figure and ``met``.

The figures are for this machine at this moment: read the ratios, not the absolute times.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TARGETS = (10_000, 100_000, 1_000_000)
FRAME = {3: 300.0, 5: -150.0, 12: 80.0, 13: 80.0, 31: 150.0, 32: 150.0, 53: 60.0, 54: 60.0,
         19: 200.0, 20: 200.0, 59: 40.0, 60: 40.0}  # fmt: skip
HEAD = {48: 6000.0, 49: -9000.0, 50: 2500.0}


def register_bench(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "deform", help="weights init, cached load, frame vs memory bound"
    )
    p.add_argument("--quick", action="store_true", help="CI-sized: skip the 1M-vertex mesh")
    p.add_argument("--json", nargs="?", const="", default=None, metavar="OUT",
                   help="print the JSON report (and write it to OUT when given)")  # fmt: skip
    p.add_argument("--mode", default="robust", choices=("faithful", "robust", "continuous"))
    p.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    from server.cli.bench import machine_info, write_report

    result = run(args)
    result["machine"] = machine_info()
    write_report(result, args.json or None)
    return 0


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def copy_bandwidth(nbytes: int = 256 * 2**20, repeats: int = 5) -> float:
    """Bytes per second moved by ``np.copyto`` of a large array (read + write), best of N."""
    import numpy as np

    src = np.ones(nbytes // 8)
    dst = np.empty_like(src)
    np.copyto(dst, src)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - t)
    return 2.0 * src.nbytes / best


def _median_us(fn: Any, min_sample_s: float = 2e-3, samples: int = 31) -> float:
    """Median time of one call, in µs; calls are batched so each sample lasts >= min_sample_s."""
    import numpy as np

    fn()
    t = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t, 1e-7)
    inner = max(1, int(min_sample_s / one))
    times = []
    for _ in range(samples):
        t = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t) / inner)
    return float(np.median(times) * 1e6)


def subdivided(mesh: Any, target: int) -> Any:
    """The mesh subdivided to about ``target`` vertices; original vertices keep their indices."""
    import numpy as np
    import trimesh

    from server.core.mesh import Mesh

    v, f = mesh.vertices, mesh.faces
    while True:
        edges = len(trimesh.geometry.faces_to_edges(f)) // 2  # type: ignore[no-untyped-call]
        if len(v) + edges <= target:
            v, f = trimesh.remesh.subdivide(v, f)  # type: ignore[no-untyped-call]
            continue
        frac = (target - len(v)) / max(edges, 1)
        if frac > 0.02:  # a partial pass over the first faces gets close to the target
            first = np.arange(int(len(f) * frac))
            v, f = trimesh.remesh.subdivide(v, f, face_index=first)  # type: ignore[no-untyped-call]
        break
    return Mesh(vertices=v, faces=f, source=f"demo face subdivided to {len(v)} vertices")


def _measure(
    name: str, mesh: Any, fdp: Any, mode: str, bandwidth: float, cache: Path
) -> dict[str, Any]:
    import numpy as np

    from server.core.face import Face

    _log(f"[{name}] {mesh.vertex_count} vertices: weights ...")
    t = time.perf_counter()
    face = Face.from_parts(mesh, fdp, mode=mode, face_id=name)
    init_ms = (time.perf_counter() - t) * 1e3
    timings = {k: round(v * 1e3, 2) for k, v in face.weights.timings.items()}
    Face.from_parts(mesh, fdp, mode=mode, face_id=name, use_cache=True, cache_dir=cache)
    t = time.perf_counter()
    cached = Face.from_parts(mesh, fdp, mode=mode, face_id=name, use_cache=True, cache_dir=cache)
    cached_ms = (time.perf_counter() - t) * 1e3
    assert cached.weights_cached

    _log(f"[{name}] init {init_ms:.1f} ms, cached load {cached_ms:.1f} ms; frames ...")
    from protocol.frame import FapFrame

    frame = FapFrame.from_mapping(FRAME)
    rot_frame = FapFrame.from_mapping({**FRAME, **HEAD})
    out = np.empty((face.vertex_count, 3), dtype=np.float32)
    frame_us = _median_us(lambda: face.deform_into(frame, out))
    rot_us = _median_us(lambda: face.deform_into(rot_frame, out))
    op = face.operator
    disp = op.fp_displacements(face.fap_values(frame))
    kernel_us = _median_us(lambda: op.apply_fp(disp, out))
    bound_us = op.bytes_per_frame / bandwidth * 1e6
    # Sanity: the compiled kernel agrees with the scipy float64 reference on this mesh.
    face.deform_into(frame, out)
    err = float(np.abs(out - op.apply_reference(face.fap_values(frame))).max())
    row = {
        "mesh": name,
        "vertices": face.vertex_count,
        "feature_points": len(face.feature_points),
        "ell_width": op.ell.width,
        "ell_layout": "shared" if op.ell.shared else "per_axis",
        "init_ms": round(init_ms, 2),
        "init_stages_ms": timings,
        "cached_load_ms": round(cached_ms, 2),
        "frame_us_median": round(frame_us, 2),
        "frame_rot_us_median": round(rot_us, 2),
        "kernel_us_median": round(kernel_us, 2),
        "bytes_per_frame": op.bytes_per_frame,
        "bound_us": round(bound_us, 3),
        "ratio": round(frame_us / bound_us, 2),
        "kernel_ratio": round(kernel_us / bound_us, 2),
        "max_abs_error_vs_scipy": err,
    }
    _log(
        f"[{name}] frame {frame_us:.1f} µs (kernel {kernel_us:.1f}), bound {bound_us:.2f} µs, "
        f"ratio {row['ratio']}"
    )
    return row


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the benchmark; returns ``{"results": [...], ...}`` (see module docstring)."""
    from server.core.demo.face import demo_fdp, demo_mesh

    quick = bool(getattr(args, "quick", False))
    mode = str(getattr(args, "mode", "robust"))
    _log("measuring copy bandwidth ...")
    bandwidth = copy_bandwidth()
    _log(f"copy bandwidth {bandwidth / 1e9:.1f} GB/s")
    base = demo_mesh()
    fdp = demo_fdp(base)
    from server.core.face import Face

    # The first face of a process also pays numba loading its compiled kernels from the
    # on-disk cache (or compiling them once); report it apart from the steady-state init.
    t = time.perf_counter()
    Face.from_parts(base, fdp, mode=mode)
    first_face_ms = (time.perf_counter() - t) * 1e3
    _log(f"first face in this process: {first_face_ms:.1f} ms (kernel loading included)")
    meshes = [("demo", base)]
    for target in TARGETS:
        if quick and target >= 1_000_000:
            continue
        meshes.append((f"demo_{target // 1000}k", subdivided(base, target)))
    results = []
    with tempfile.TemporaryDirectory(prefix="facecast-bench-") as tmp:
        for name, mesh in meshes:
            results.append(_measure(name, mesh, fdp, mode, bandwidth, Path(tmp)))
            bandwidth = max(bandwidth, copy_bandwidth())  # re-measure: the machine is shared
    # Every row against the best bandwidth of the whole run, the one the report gives: a row
    # measured before a quieter moment would otherwise look closer to the bound than it is.
    for row in results:
        row["bound_us"] = round(row["bytes_per_frame"] / bandwidth * 1e6, 3)
        row["ratio"] = round(row["frame_us_median"] / row["bound_us"], 2)
        row["kernel_ratio"] = round(row["kernel_us_median"] / row["bound_us"], 2)
    return {
        "benchmark": "deform",
        "mode": mode,
        "quick": quick,
        "copy_bandwidth_gb_s": round(bandwidth / 1e9, 2),
        "first_face_in_process_ms": round(first_face_ms, 1),
        "frame": {str(k): v for k, v in FRAME.items()},
        "results": results,
        "goals": deform_goals(results),
    }


GOALS = (
    # (row, key, limit, what)
    ("demo", "init_ms", 50.0, "weights init of the demo face ≤ 50 ms"),
    ("demo", "cached_load_ms", 50.0, "cached load of the demo face ≤ 50 ms"),
    ("demo_100k", "init_ms", 2000.0, "weights init at 100k vertices ≤ 2 s"),
    ("demo_100k", "ratio", 3.0, "frame ≤ 3 × the memory bound at 100k vertices"),
    ("demo_1000k", "ratio", 3.0, "frame ≤ 3 × the memory bound at 1M vertices"),
)


def deform_goals(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each goal of this benchmark with its figure and whether it is met (None: not run)."""
    rows = {row["mesh"]: row for row in results}
    out = []
    for mesh, key, limit, what in GOALS:
        value = rows[mesh][key] if mesh in rows else None
        out.append(
            {
                "goal": what,
                "mesh": mesh,
                "key": key,
                "limit": limit,
                "value": value,
                "met": None if value is None else bool(value <= limit),
            }
        )
    return out
