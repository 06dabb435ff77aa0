"""``facecast bench upload``: what a big upload costs the live sessions, thread vs child process.

Loading an uploaded face (parse the mesh and FDP, compute the weights) is Python, numpy and
scipy holding the GIL for about a second per 100k vertices. ``weights_processes = 0`` does it
in a thread of the server (the old path); ``weights_processes = 1`` in a child process
(:mod:`server.loading.processes`), a fresh one per upload or, with ``weights_standby`` (the
default), one started and warmed up before the upload came. One run measures the three side
by side:

* three real servers on 127.0.0.1, port 0, each in its own process (they share no GIL), each
  with the demo face and session and its own empty weights cache: ``thread``
  (``weights_processes = 0``), ``process`` (``= 1``, ``weights_standby = false``) and
  ``standby`` (``= 1``, ``weights_standby = true``);
* in each server, next to the app on the same event loop, a lag probe: a ``PROBE_TICK`` (5 ms)
  timer and how late it fires. The server's own probe (``facecast_loop_lag_seconds``, the
  ``loop_lag_max_ms`` of ``/healthz``) ticks every 100 ms, too seldom to catch most stalls
  of tens of ms, and its maximum is over the server's whole life; it is reported beside;
* a viewer on the built-in ``demo`` session (30 fps, q16z) counting the gaps between frames;
* the demo face subdivided to ``--vertices`` (default 100k), uploaded alternately to each
  server (the first server alternates too), ``--rounds`` times; every upload has a new id and
  one vertex nudged (1e-6 mesh units per upload), so its weights are never in a cache;
* before the rounds, one unmeasured warm-up upload per server: a server's first big face
  also builds what every later one reuses, a cost of the first upload and not of the mode.

Per upload, the window runs from the start of ``POST /api/meshes`` to the first poll (every
``POLL`` s) of ``GET /api/meshes/{id}`` that sees it ``ready``: loop lag max/p99 in that
window, viewer frame gap max/p99, and the seconds to ready. The same figures over
``--baseline`` seconds before the upload say what the machine does without it. Per mode the
report gives each round (and the warm-up) and the median over rounds; ``ratios`` are
process / thread and standby / thread of those medians. Each window also records the
machine's busy cores and what processes other than the servers and this one used: above
0.25 of a core the round is flagged in ``notes`` (the machine is shared; compare figures of
one run).

All traffic stays on 127.0.0.1; every loop has a count and a time bound; every server is
stopped (SIGINT, then SIGKILL) even on error. ``--quick``: ~20k vertices, 1 round, < 60 s.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.bench.upload.rounds import POLL, BigFace, CpuClock, big_face, upload_round
from server.bench.upload.servers import PROBE_TICK, BenchServer
from server.errors import BenchError
from server.loading.face_jobs import quiet_logger

MODES: tuple[tuple[str, int, bool], ...] = (
    ("thread", 0, False),
    ("process", 1, False),
    ("standby", 1, True),
)
"""Benchmark mode name and the server's ``weights_processes`` and ``weights_standby``."""
FULL_VERTICES = 100_000
QUICK_VERTICES = 20_000
MIN_VERTICES = 468
"""The demo face itself: subdivision only adds vertices."""
MAX_VERTICES = 500_000
FULL_ROUNDS = 3
QUICK_ROUNDS = 1
MAX_ROUNDS = 20
FULL_BASELINE = 1.5
QUICK_BASELINE = 1.0
OTHER_CORES_WARN = 0.25

Progress = Callable[[str], None]

_NOTES = (
    f"loop lag: a {PROBE_TICK * 1e3:g} ms timer on each server's event loop, how late it "
    "fires (the server's own 100 ms probe is `server_loop_lag_max_ms`, its whole life)",
    "frame gaps: one q16z viewer of the demo session (30 fps: 33 ms apart when nothing "
    "stalls), in this process, stamped with time.monotonic() as the probe is",
    f"upload window: POST start to the first {POLL * 1e3:g} ms status poll that sees ready "
    "(ready_s is that long, so up to one poll late)",
    "each upload: a new id and vertex 0 nudged, into a server with its own empty weights "
    "cache: weights are computed every time, never read from a cache",
    "the three servers run in their own processes on the same cores; the idle ones keep "
    "running their demo sessions (no viewer); the standby server starts and warms up a "
    "new standby child (~0.8 s of a core, niced) after each of its uploads",
    "one unmeasured warm-up upload per server first (`warmup`): its first big face also "
    "builds what later faces reuse",
)
"""The notes every report starts with."""


def register_bench(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "upload",
        help="a big face upload: loop lag, viewer frame gaps and time to ready, loaded in a "
        "thread vs a child process, fresh or standby (JSON)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--vertices",
        type=int,
        help=f"vertices of the uploaded face (default {FULL_VERTICES:,}; quick {QUICK_VERTICES:,})",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        help=f"uploads per mode (default {FULL_ROUNDS}; quick {QUICK_ROUNDS})",
    )
    parser.add_argument(
        "--baseline",
        type=float,
        help=f"seconds watched before each upload (default {FULL_BASELINE}; quick "
        f"{QUICK_BASELINE})",
    )
    parser.add_argument("--quick", action="store_true", help="CI-sized run (< 60 s)")
    parser.add_argument("--json", metavar="OUT", help="also write the report to OUT")
    parser.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    from server.cli.bench import write_report

    report = run(args)
    write_report(report, args.json)
    return 0 if report["all_ready"] else 1


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _median(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return round(statistics.median(known), 3) if known else None


SUMMARY_FIELDS: tuple[tuple[str, Callable[[dict[str, Any]], float | None]], ...] = (
    ("loop_lag_max_ms", lambda r: r["loop_lag_ms"]["max"]),
    ("loop_lag_p99_ms", lambda r: r["loop_lag_ms"]["p99"]),
    ("frame_gap_max_ms", lambda r: r["frame_gap_ms"]["max"]),
    ("frame_gap_p99_ms", lambda r: r["frame_gap_ms"]["p99"]),
    ("ready_s", lambda r: r["ready_s"]),
    ("baseline_loop_lag_max_ms", lambda r: r["baseline"]["loop_lag_ms"]["max"]),
    ("baseline_frame_gap_max_ms", lambda r: r["baseline"]["frame_gap_ms"]["max"]),
)


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per figure: the value of every round and their median."""
    out: dict[str, Any] = {"uploads": len(rows), "ready": sum(r["state"] == "ready" for r in rows)}
    for name, get in SUMMARY_FIELDS:
        values = [get(r) for r in rows]
        out[name] = {"median": _median(values), "rounds": values}
    return out


def ratios(thread: dict[str, Any], process: dict[str, Any]) -> dict[str, float | None]:
    """process / thread of the medians (None where either is missing or thread's is 0)."""
    out: dict[str, float | None] = {}
    for name, _ in SUMMARY_FIELDS[:5]:
        a, b = thread[name]["median"], process[name]["median"]
        out[name] = round(b / a, 3) if a and b is not None else None
    return out


async def _server_loop_lag(server: BenchServer) -> float | None:
    import httpx

    with contextlib.suppress(Exception):
        async with httpx.AsyncClient(base_url=server.base, trust_env=False, timeout=10) as http:
            return float((await http.get("/healthz")).json()["loop_lag_max_ms"])
    return None


@dataclass(frozen=True)
class _Plan:
    """The checked run parameters."""

    quick: bool
    vertices: int
    rounds: int
    baseline: float


def _plan(args: argparse.Namespace) -> _Plan:
    """The run's parameters from ``args`` (quick or full defaults), or BenchError naming the
    option out of range."""
    quick = bool(args.quick)

    def given(value: Any, quick_value: Any, full_value: Any) -> Any:
        return value if value is not None else quick_value if quick else full_value

    target = int(given(args.vertices, QUICK_VERTICES, FULL_VERTICES))
    rounds = int(given(args.rounds, QUICK_ROUNDS, FULL_ROUNDS))
    baseline = float(given(args.baseline, QUICK_BASELINE, FULL_BASELINE))
    if not MIN_VERTICES <= target <= MAX_VERTICES:
        raise BenchError(f"--vertices {target}: must be {MIN_VERTICES}..{MAX_VERTICES}")
    if not 1 <= rounds <= MAX_ROUNDS:
        raise BenchError(f"--rounds {rounds}: must be 1..{MAX_ROUNDS}")
    if not 0.2 <= baseline <= 30.0:
        raise BenchError(f"--baseline {baseline:g}: must be 0.2..30 seconds")
    return _Plan(quick, target, rounds, baseline)


def _config(plan: _Plan) -> dict[str, Any]:
    from server.cli.serve import loop_factory

    return {
        "quick": plan.quick,
        "vertices_target": plan.vertices,
        "rounds": plan.rounds,
        "baseline_s": plan.baseline,
        "probe_tick_ms": PROBE_TICK * 1e3,
        "poll_ms": POLL * 1e3,
        "cpus": os.cpu_count(),
        "load_average_1m": round(os.getloadavg()[0], 2),
        "event_loop": "asyncio" if loop_factory("auto") is None else "uvloop",
        "modes": {
            mode: {"weights_processes": wp, "weights_standby": standby}
            for mode, wp, standby in MODES
        },
    }


async def _run(args: argparse.Namespace, progress: Progress) -> dict[str, Any]:
    plan = _plan(args)
    notes = list(_NOTES)
    started = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix="facecast-bench-upload-"))
    report: dict[str, Any] = {"config": _config(plan)}
    servers = {mode: BenchServer(mode, wp, sb, tmp / mode) for mode, wp, sb in MODES}
    rows: dict[str, list[dict[str, Any]]] = {mode: [] for mode, _, _ in MODES}
    warmups: dict[str, dict[str, Any]] = {}
    try:
        progress(f"upload: building the demo face subdivided to ~{plan.vertices:,} vertices")
        face = await asyncio.to_thread(big_face, plan.vertices, tmp)
        report["face"] = {
            "vertices": face.vertices,
            "triangles": face.triangles,
            "obj_bytes": len(face.obj(0)),
        }
        names = ", ".join(servers)
        progress(f"upload: {face.vertices:,} vertices; starting the servers ({names})")
        await asyncio.gather(*(asyncio.to_thread(s.start) for s in servers.values()))
        clock = CpuClock(list(servers.values()))
        n = await _warm_up(servers, face, plan, clock, warmups, notes, progress)
        await _measured_rounds(servers, face, plan, clock, n, rows, notes, progress)
        for mode, server in servers.items():
            report.setdefault("server_loop_lag_max_ms", {})[mode] = await _server_loop_lag(server)
    finally:
        for server in servers.values():
            code = await asyncio.to_thread(server.stop)
            if code not in (0, None):
                notes.append(f"the {server.mode} server exited with code {code}")
        shutil.rmtree(tmp, ignore_errors=True)
    summary = {mode: summarise(mode_rows) for mode, mode_rows in rows.items()}
    report["modes"] = {
        mode: {"summary": summary[mode], "rounds": rows[mode], "warmup": warmups.get(mode)}
        for mode in rows
    }
    report["ratios_process_over_thread"] = ratios(summary["thread"], summary["process"])
    report["ratios_standby_over_thread"] = ratios(summary["thread"], summary["standby"])
    report["all_ready"] = all(
        r["state"] == "ready" for mode_rows in rows.values() for r in mode_rows
    )
    report["notes"] = notes
    report["wall_s"] = round(time.monotonic() - started, 1)
    return report


async def _warm_up(
    servers: dict[str, BenchServer],
    face: BigFace,
    plan: _Plan,
    clock: CpuClock,
    warmups: dict[str, dict[str, Any]],
    notes: list[str],
    progress: Progress,
) -> int:
    """One unmeasured upload per server into ``warmups``; the number of uploads made."""
    n = 0
    for mode in servers:
        # The server's first big face builds what later ones reuse (the deform kernels'
        # compiled variants, worker threads): a cost of the first upload, not of the mode.
        row = await upload_round(servers[mode], face, n, plan.baseline, clock, "bench-warmup")
        n += 1
        warmups[mode] = row
        progress(f"upload: warm-up {mode:7s} {row['state']} after {row['ready_s']} s")
        if row["state"] != "ready":
            notes.append(f"warm-up {mode}: ended {row['state']}: {row['error']}")
    return n


async def _measured_rounds(
    servers: dict[str, BenchServer],
    face: BigFace,
    plan: _Plan,
    clock: CpuClock,
    n: int,
    rows: dict[str, list[dict[str, Any]]],
    notes: list[str],
    progress: Progress,
) -> None:
    """``plan.rounds`` uploads per server into ``rows``, the server order reversed every other
    round; uploads are numbered from ``n``."""
    for r in range(plan.rounds):
        order = list(servers)
        if r % 2:
            order.reverse()
        for mode in order:
            row = await upload_round(servers[mode], face, n, plan.baseline, clock)
            row["round"] = r
            n += 1
            rows[mode].append(row)
            progress(
                f"upload: round {r + 1}/{plan.rounds} {mode:7s} {row['state']} after "
                f"{row['ready_s']} s, loop lag max {row['loop_lag_ms']['max']} ms, "
                f"frame gap max {row['frame_gap_ms']['max']} ms"
            )
            machine = row["machine"]
            for key, who in (
                ("other_processes_cores", "other processes"),
                ("steal_cores", "the hypervisor (steal)"),
            ):
                if machine[key] > OTHER_CORES_WARN:
                    notes.append(
                        f"round {r} {mode}: {who} took {machine[key]:.2f} cores during the "
                        "upload: its figures are pessimistic"
                    )
            if row["state"] != "ready":
                notes.append(f"round {r} {mode}: ended {row['state']}: {row['error']}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The upload report (see the module docstring); progress goes to stderr."""
    # httpx logs every request at info: dozens of status polls per upload
    with quiet_logger("httpx", logging.WARNING):
        return asyncio.run(_run(args, _progress))
