"""``facecast fdp check`` (lint an FDP against its mesh) and ``facecast fdp import``.

``check MESH FDP [--json]`` prints one row per finding (see :mod:`server.core.fdp.check`) and exits
1 when there is an error. ``MESH`` may be ``demo`` (the embedded MediaPipe face; FDP then
defaults to the shipped demo FDP). ``import IN --mesh MESH --out OUT.json`` converts an Xface
``.fdp`` or old-Greta ``*_FDPs.txt`` file to ``facecast-fdp/1`` JSON for that mesh.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

DEMO = "demo"


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("fdp", help="feature point definitions: check, import, auto")
    sub = parser.add_subparsers(dest="fdp_command", metavar="ACTION")
    parser.set_defaults(func=lambda args: _usage(parser))

    check = sub.add_parser("check", help="lint an FDP against its mesh")
    check.add_argument("mesh", help=f"mesh file (OBJ/PLY/GLB/glTF/STL) or {DEMO!r}")
    check.add_argument("fdp", nargs="?", help="FDP file (facecast-fdp/1 JSON, Xface, Greta)")
    check.add_argument("--json", action="store_true", help="print the findings as JSON")
    check.set_defaults(func=lambda args: _quietly(_check, args))

    imp = sub.add_parser("import", help="convert an Xface/Greta FDP to facecast-fdp/1 JSON")
    imp.add_argument("input", help="Xface .fdp or old-Greta *_FDPs.txt")
    imp.add_argument("--mesh", required=True, help="the mesh the FDP belongs to")
    imp.add_argument("--out", required=True, help="output .json path")
    imp.add_argument(
        "--point",
        action="append",
        default=[],
        metavar="FP=VERTEX",
        help="add or replace a feature point, e.g. --point 9.15=2151 (repeatable)",
    )
    imp.set_defaults(func=lambda args: _quietly(_import, args))

    from server.cli.fdp_auto import register_auto

    register_auto(sub)


@contextlib.contextmanager
def notes_printed_here() -> Iterator[None]:
    """Hold back the FDP model's log line for each note it records, for a command that prints
    the notes itself (``serve`` has only its log, so the model logs them): said once, not twice.
    """
    logger = logging.getLogger("server.core.fdp.model")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _quietly(command: Any, args: argparse.Namespace) -> int:
    with notes_printed_here():
        return int(command(args))


def _load_mesh(spec: str) -> Any:
    if spec == DEMO:
        from server.core.demo.face import demo_mesh

        return demo_mesh()
    from server.core.mesh import load_mesh

    return load_mesh(spec)


def _check(args: argparse.Namespace) -> int:
    from server.core.fdp.check import Severity, check_fdp, format_table
    from server.core.fdp.facecast_json import parse_json
    from server.core.fdp.raw import RawFdp
    from server.errors import FdpError

    mesh = _load_mesh(args.mesh)
    source: RawFdp | str
    if args.fdp is None:
        if args.mesh != DEMO:
            raise FdpError(
                "fdp check: give the FDP file after the mesh (only 'demo' has a default)"
            )
        from server.core.demo.face import DEMO_FDP_RESOURCE, demo_fdp_text

        source = parse_json(demo_fdp_text(), f"server/core/demo/data/{DEMO_FDP_RESOURCE}")
    else:
        source = args.fdp
    findings = check_fdp(mesh, source)
    if args.json:
        doc = {
            "mesh": args.mesh,
            "fdp": args.fdp,
            "vertex_count": mesh.vertex_count,
            "findings": [f.to_dict() for f in findings],
        }
        print(json.dumps(doc, indent=2))
    else:
        sys.stdout.write(format_table(findings))
    return 1 if any(f.severity is Severity.ERROR for f in findings) else 0


def _import(args: argparse.Namespace) -> int:
    from server.cli.paths import check_output
    from server.core.fdp.formats import parse_fdp_file
    from server.core.fdp.model import detach_far_points, resolve_fdp, save_fdp
    from server.errors import FdpError

    mesh_input = None if args.mesh == DEMO else args.mesh
    inputs = [("the FDP", args.input), ("the mesh", mesh_input)]
    check_output("--out", args.out, inputs, FdpError)
    raw = parse_fdp_file(args.input)
    mesh = _load_mesh(args.mesh)
    _apply_point_options(raw, args.point)
    fdp = resolve_fdp(raw, mesh, strict=False)
    notes = list(fdp.warnings) + detach_far_points(fdp, mesh)
    fdp.mesh_name = Path(args.mesh).name if args.mesh != DEMO else None
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    save_fdp(fdp, args.out)
    print(
        f"wrote {args.out}: {len(fdp.points)} feature points on {mesh.vertex_count} vertices, "
        f"{len(fdp.reference_points)} off the mesh, {len(fdp.rigid_parts)} rigid parts, "
        f"FAPU0 given: {', '.join(u.value for u in fdp.fapu0) or 'none'}"
    )
    return 0


def _apply_point_options(raw: Any, options: list[str]) -> None:
    from protocol.errors import TableError
    from protocol.feature_points import FeaturePoint
    from server.core.fdp.raw import RawPoint
    from server.errors import FdpError

    for option in options:
        label, sep, vertex = option.partition("=")
        if not sep or not label.strip() or not vertex.strip():
            raise FdpError(f"--point {option!r}: expected FP=VERTEX, e.g. 9.15=2151")
        try:
            key = FeaturePoint.parse(label.strip())
        except TableError as exc:  # names the label and the valid range
            raise FdpError(f"--point {option!r}: {exc}") from None
        try:
            index = int(vertex)
        except ValueError:
            raise FdpError(
                f"--point {option!r}: vertex {vertex!r} is not a whole number; "
                "give a 0-based vertex index, e.g. 9.15=2151"
            ) from None
        raw.points = [p for p in raw.points if p.fp != key]
        raw.points.append(RawPoint(fp=key, vertex=index, item=f"--point {option}"))
