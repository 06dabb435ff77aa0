"""``facecast fdp auto MESH --out FDP.json``: tag a head's feature points automatically.

Renders the mesh, runs MediaPipe Face Mesh (the ``vision`` extra) on the renders and writes a
``facecast-fdp/1`` FDP with a confidence per point (:mod:`server.core.fdp.auto`; docs/FDP.md,
"Automatic tagging"). When the mouth or an eye had to be opened, or the head had to be turned
into the MPEG-4 axes, a copy of the mesh is written beside the FDP (``--mesh-out``, default
``<FDP stem>.mesh.obj``) and the FDP names it. Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any


def register_auto(sub: Any) -> None:
    auto = sub.add_parser("auto", help="tag a head's feature points automatically (MediaPipe)")
    auto.add_argument("mesh", help="mesh file (OBJ with mtl + texture, GLB/glTF, PLY, STL)")
    auto.add_argument("--out", required=True, help="output facecast-fdp/1 .json path")
    auto.add_argument(
        "--mesh-out",
        help="where to write the opened/turned mesh copy when one is needed "
        "(default: beside --out, <stem>.mesh.obj)",
    )
    auto.add_argument("--quiet", action="store_true", help="no progress on stderr")
    auto.set_defaults(func=run_auto)


def mesh_copy_path(out: Path, given: str | None) -> Path:
    """Where the mesh copy goes: ``given``, else ``<FDP name without .json>.mesh.obj``."""
    if given:
        return Path(given)
    stem = out.name[: -len(".json")] if out.name.endswith(".json") else out.stem
    return out.with_name(f"{stem}.mesh.obj")


def _progress(quiet: bool) -> Any:
    from client.cli.progress import StderrProgress

    line = StderrProgress()

    def report(stage: str, done: int, total: int) -> None:
        if not quiet:
            final = done >= total
            line.update(f"{stage:<7} {done}/{total}", stage=stage, final=final)

    return report


def run_auto(args: argparse.Namespace) -> int:
    from client.tracking.facemesh import IMAGE_SETTINGS, FaceMesh
    from server.cli.paths import check_output
    from server.core.fdp.auto.output import auto_fdp
    from server.core.fdp.auto.pipeline import auto_tag
    from server.core.fdp.facecast_json import dump_json
    from server.core.mesh import load_mesh, write_obj
    from server.errors import FdpError

    out = Path(args.out)
    copy_path = mesh_copy_path(out, args.mesh_out)
    check_output("--out", args.out, [("the mesh", args.mesh)], FdpError)
    check_output("--mesh-out", str(copy_path), [("the mesh", args.mesh)], FdpError)
    started = time.perf_counter()
    mesh = load_mesh(args.mesh)
    with FaceMesh(IMAGE_SETTINGS) as face_mesh:
        result = auto_tag(mesh, face_mesh.landmarks, _progress(args.quiet))
    output = auto_fdp(mesh, result, Path(args.mesh).name)
    if output.mesh is not None:
        written = write_obj(output.mesh, copy_path, material=True)
        output.raw.mesh = copy_path.name
        extra = f" (its texture: {', '.join(p.name for p in written[1:])})" if written[1:] else ""
        print(f"wrote {copy_path}: the mesh copy this FDP is for{extra}", file=sys.stderr)
    out.write_text(dump_json(output.raw), encoding="utf-8")
    for note in output.notes:
        print(f"note: {note}", file=sys.stderr)
    low = output.raw.auto["low_confidence"] if output.raw.auto else []
    print(
        f"wrote {out}: {len(result.points)} feature points on {mesh.vertex_count} vertices in "
        f"{time.perf_counter() - started:.1f} s; {len(low)} with low confidence"
        + (
            f" ({', '.join(low)}): review them with facecast fdp check or on the page"
            if low
            else ""
        )
    )
    return 0
