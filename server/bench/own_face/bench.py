"""``facecast bench own-face``: upload and fix a 100k-vertex head in the page, timed end to end.

A real ``facecast serve`` (127.0.0.1, admin token, the default child process and standby) and
Debian's Chromium: the textured menpo3d "james" scan subdivided to ~100k vertices
(:mod:`server.bench.own_face.head`) is dropped on the page with no FDP, the server tags it
(``fdp auto`` in the upload child) and computes its weights, the page shows it with its
points; one point is dragged over the surface, its heat-map under the draft is computed, the
FDP is saved, and the rebuilt face is shown. The time from the drop to the rebuilt face on
screen leaves out only the user's thinking (the drag itself is scripted). Goal (issue 17):
under a minute.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

from server.bench.child import spawn_logged, stop_gracefully
from server.errors import BenchError

GOAL_SECONDS = 60.0
TARGET_VERTICES = 100_000
QUICK_VERTICES = 25_000
ADMIN = "bench-own-face-admin"
SERVING = "facecast serving: "
CHROMIUM = Path(os.environ.get("FACECAST_CHROMIUM", "/usr/bin/chromium"))


def register_bench(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "own-face",
        help="upload and fix a 100k-vertex head in the page (Chromium), timed (JSON)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--vertices", type=int, help=f"head size (default {TARGET_VERTICES:,})")
    p.add_argument("--quick", action="store_true", help=f"a {QUICK_VERTICES:,}-vertex head")
    p.add_argument("--chromium", type=Path, default=CHROMIUM, help="Chromium (%(default)s)")
    p.add_argument("--no-fetch", action="store_true", help="the canonical face, not james")
    p.add_argument("--json", metavar="OUT", help="also write the report to OUT")
    p.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    from server.cli.bench import machine_info, write_report

    result = run(args)
    result["machine"] = machine_info()
    write_report(result, args.json or None)
    return 0


def _head(args: argparse.Namespace, folder: Path) -> tuple[str, list[Path], int]:
    from server.bench.fdp_auto import heads
    from server.bench.own_face.head import subdivided_head, write_head

    target = args.vertices or (QUICK_VERTICES if args.quick else TARGET_VERTICES)
    if args.no_fetch:
        name, mesh = "canonical face", heads.canonical().mesh
    else:
        name, mesh = "menpo3d james scan", heads.james(heads.default_cache()).mesh
    big = subdivided_head(mesh, target)
    return f"{name}, subdivided", write_head(big, folder), big.vertex_count


def run(args: argparse.Namespace) -> dict[str, Any]:
    from server.bench.own_face.page import run_page

    chromium = Path(getattr(args, "chromium", CHROMIUM))
    try:
        import playwright  # noqa: F401
    except ImportError:
        return {"skipped": "playwright is not installed (the dev extra)"}
    if not chromium.exists():
        return {"skipped": f"{chromium} is absent: apt-get install chromium"}
    with tempfile.TemporaryDirectory(prefix="facecast-own-face-") as tmp:
        folder = Path(tmp)
        head, files, vertices = _head(args, folder / "head")
        size = sum(f.stat().st_size for f in files)
        print(f"== {head}: {vertices:,} vertices, {len(files)} files", file=sys.stderr)
        log: list[str] = []
        proc = spawn_logged(
            [
                sys.executable,
                "-m",
                "server.cli.serve",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--cache-dir",
                str(folder / "cache"),
                "--admin-token",
                ADMIN,
            ],
            {**_env(), "FACECAST_MAX_UPLOAD_BYTES": str(512 * 2**20)},
            log=log,
            ready=lambda line: line.startswith(SERVING),
            timeout=90.0,
            name="bench-own-face-server",
        )
        try:
            url = next((line[len(SERVING) :] for line in log if line.startswith(SERVING)), None)
            if url is None:
                raise BenchError("the server did not start:\n" + "\n".join(log[-20:]))
            # a session with no source: the demo's animation would keep SwiftShader drawing
            page_url = url.strip().split("?", 1)[0] + "?session=own-face-bench"
            page = run_page(chromium, page_url, files, ADMIN, log=_say)
        finally:
            stop_gracefully(proc, 15.0)
    page["server_log"] = _stage_seconds(log)
    return {
        "head": head,
        "vertices": vertices,
        "files_bytes": size,
        "goal_seconds": GOAL_SECONDS,
        "goal_met": page["seconds"] <= GOAL_SECONDS,
        **page,
    }


def _say(text: str) -> None:
    print(f"   {text}", file=sys.stderr)


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FACECAST_")}
    here = str(Path(__file__).resolve().parents[3])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    return env


_BUILT = re.compile(r"face built id=(\S+) parse_s=([\d.]+) weights_s=([\d.]+) cached=(\w+)")
_TAGGED = re.compile(r"face tagged (.*)")


def _stage_seconds(log: list[str]) -> list[dict[str, Any]]:
    """The server's ``face tagged`` and ``face built`` lines: the child's seconds per stage."""
    out: list[dict[str, Any]] = []
    for line in log:
        if tagged := _TAGGED.search(line):
            pairs = (item.split("=") for item in tagged[1].split())
            out.append({"tagged": {k: float(v) for k, v in pairs}})
        elif built := _BUILT.search(line):
            out.append(
                {
                    "face": built[1],
                    "parse_s": float(built[2]),
                    "weights_s": float(built[3]),
                    "cached": built[4] == "True",
                }
            )
    return out
