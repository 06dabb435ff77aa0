"""``facecast bench fanout``: facecast's fan-out beside a raw ``websockets`` ``broadcast()``.

One run measures, side by side on the same machine and the same bytes:

1. **Server CPU per delivered frame.** The real server (``facecast serve`` in a subprocess on
   127.0.0.1, port 0, the demo face) with one source publishing the demo animation at 30 fps
   and N viewers on codec q16z, against :mod:`server.bench.fanout.raw`, which gets the same
   paced source and answers each of its frames by ``broadcast()``-ing the q16z payload a
   facecast viewer received for that frame of the cycle (all 360 frames recorded first, played
   in the same order and phase, so both servers send the same bytes: each row reports both
   servers' mean message size). CPU is the server process's CPU time (every thread; Linux's
   per-process CPU clock, in ns, else psutil's 10 ms ticks: ``cpu_clock`` in the JSON) over the
   measuring window, divided by the frames the viewers counted in it. Goal: facecast/raw <= 1.2.
2. **Viewers held at 30 fps by one server process**, ramping N. A viewer's fps is the frames it
   received inside the measuring window / the window's length. A step is held when the median
   fps >= 29.5, >= 99 % of the viewers were connected and receiving for the whole window (open
   before it and at its end, no second without a frame; a close by the server, any code, ends
   that), >= 99 % saw no frame-number gap, and the viewers together received >= 98 % of the
   N x 30 x window frames due. ``max_held`` is the largest N such that every step up to N held.
   Goal: >= 1,500 for the demo face.
3. **Source → viewer latency at 100 viewers**: the source stamps each frame with
   ``time.time()``; a viewer subtracts it from ``time.time()`` at receipt. Both run on this
   machine, so they read the same clock (no offset to correct). The raw reference forwards the
   source's stamp, so its figure has the same basis. Goal: p99 <= 15 ms.
4. **Concurrent 10k-vertex sessions per core**: the demo face subdivided to 10,000 vertices
   (subdivision appends vertices, so the FDP's indices still hold), written with its FDP to a
   temporary directory and served with ``--mesh/--fdp``; S sessions, each with its own 30 fps
   source and one viewer, held when every session's viewer holds (the criterion of 2, for every
   viewer). Two figures: ``measured_per_core`` = the most S held (every step up to it held) /
   the server's cores in use at that step (its measured CPU, at least one: the event loop); and
   ``per_core`` = 1 s / (30 x server CPU per session-frame) at that step, what one fully used
   core would carry, *extrapolated* from CPU (``per_core_extrapolated``: one process holds at
   most 256 sessions, the hub's cap, and on a 2-core machine the load generators share the
   cores). The goal is judged on the extrapolated ``per_core``. Goal: >= 400.

Viewers and sources run in several ``spawn`` processes (:mod:`server.bench.fanout.worker`;
``--processes``, else by viewer count, and 2 for the session steps); each reports its CPU, and a
worker above 80 % of a core, or whose loop saw the window late, is flagged, because then the
*client* may be what limits the figures. Each step also reports what other processes used of
the machine (``machine``). All traffic stays on 127.0.0.1; every loop has a count and a time
bound. ``--quick`` (what ``bench all --quick`` runs) stays well under 90 s.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from client.load.held import (
    FRAMES_FRACTION,
    HELD_FPS,
    HELD_FRACTION,
    held_prefix,
)
from server.bench.fanout.cpu import CpuClock
from server.bench.fanout.plan import (
    ANCHORS,
    FPS,
    GOALS,
    SESSION_CODECS,
    SESSION_PROCESSES,
    Plan,
    Progress,
    Step,
    check_args,
)
from server.bench.fanout.servers import (
    FacecastProcess,
    RawProcess,
    capture_payloads,
    demo_wire_frames,
)
from server.bench.fanout.sessions import measure_sessions
from server.bench.fanout.step import run_step
from server.bench.fanout.summary import brief, cpu_table, step_line
from server.bench.fanout.worker import STALL_SECONDS
from server.cli.serve import loop_factory

_NOTES = (
    "one machine: source stamps and viewer receipt both read time.time() on the same clock",
    "server CPU = the server process's CPU time (all threads; `cpu_clock`) over the window "
    "/ frames the viewers counted in it",
    "facecast frames come from a live source (decode, rate check, deform, encode per frame); "
    "the raw reference gets the same paced source, unpacks each frame for its number and "
    "stamp, packs a delta map around the payload facecast sent for that frame and "
    "broadcast()s it",
)
"""The notes every report starts with."""


def register_bench(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "fanout",
        help="fan-out: server CPU/frame vs raw websockets broadcast(), viewers at 30 fps, "
        "latency, 10k-vertex sessions per core (JSON)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--quick", action="store_true", help="CI-sized run (< ~90 s)")
    parser.add_argument("--json", metavar="OUT", help="also write the report to OUT")
    parser.add_argument(
        "--steps",
        type=_counts,
        help="viewer counts of the ramp (default 250,...,2000; quick 100,300)",
    )
    parser.add_argument(
        "--sessions", type=_counts, help="10k-vertex session counts tried (ascending)"
    )
    parser.add_argument("--seconds", type=float, help="measuring window per step (8; quick 3)")
    parser.add_argument("--warmup", type=float, default=1.5, help="seconds before measuring")
    parser.add_argument(
        "--processes",
        type=int,
        help="load-generator processes of every step (default: by viewer count, 2 for the "
        "session steps)",
    )
    parser.add_argument(
        "--latency-viewers",
        type=int,
        default=100,
        help="viewer count of the latency figure (added to the ramp if absent)",
    )
    parser.add_argument("--codec", default="q16z", choices=("f32", "q16", "q16z"))
    parser.add_argument(
        "--sessions-codec",
        type=_codecs,
        default=("q16z", "compact"),
        help="comma-separated codecs of the 10k-vertex sessions' viewers, each measured in "
        "turn (compact: FAP frames, the viewer deforms; default q16z,compact)",
    )
    parser.add_argument("--skip-raw", action="store_true", help="no raw broadcast() reference")
    parser.add_argument("--skip-sessions", action="store_true", help="no 10k-vertex sessions")
    parser.set_defaults(func=_handler)


def _codecs(text: str) -> tuple[str, ...]:
    names = tuple(part.strip() for part in text.split(",") if part.strip())
    bad = [n for n in names if n not in SESSION_CODECS]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated list of {', '.join(SESSION_CODECS)}, got {text!r}"
        )
    return names


def _counts(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated counts, got {text!r}") from None
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"counts must be positive, got {text!r}")
    return values


def _handler(args: argparse.Namespace) -> int:
    from server.cli.bench import write_report

    write_report(run(args), args.json)
    return 0


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The fan-out report (see the module docstring); progress goes to stderr."""
    check_args(args)  # before the event loop and any process starts
    return asyncio.run(_run(args, _progress))


async def _run(args: argparse.Namespace, progress: Progress) -> dict[str, Any]:
    plan = check_args(args)
    notes: list[str] = list(_NOTES)
    frames = demo_wire_frames()
    tmp = Path(tempfile.mkdtemp(prefix="facecast-bench-fanout-"))
    report = _report_head(args, plan, CpuClock(os.getpid()))
    common = ("--cache-dir", str(tmp / "cache"), "--log-level", "warning")
    facecast = FacecastProcess(common)
    raw: RawProcess | None = None
    try:
        progress("fanout: starting facecast serve (demo face)")
        await asyncio.to_thread(facecast.start)
        payloads, message_bytes = await capture_payloads(facecast.port, "rec", frames, args.codec)
        progress(
            f"fanout: recorded the {len(payloads)} {args.codec} payloads of the demo cycle "
            f"({np.mean([len(p) for p in payloads]):.0f} B mean, message {message_bytes:.0f} B "
            "mean)"
        )
        report["payload"] = _payload_figures(args.codec, payloads, message_bytes, len(frames))
        if not args.skip_raw:
            raw = RawProcess(payloads, args.codec)
            await asyncio.to_thread(raw.start, 3600.0)
        fc_steps, raw_steps = await _viewer_steps(args, plan, facecast, raw, frames, progress)
        report["cpu_per_frame"] = cpu_table(fc_steps, raw_steps)
        report["viewers_held_30fps"] = _viewers_held(
            report["criteria"]["held"], plan.steps, fc_steps, raw_steps, raw is not None
        )
        report["latency_100"] = _latency_figure(int(args.latency_viewers), fc_steps, raw_steps)
        for s in fc_steps + raw_steps:
            notes.extend(f"{s['label']}: {w}" for w in s["warnings"])
    finally:
        if raw is not None:
            await asyncio.to_thread(raw.stop)
        await asyncio.to_thread(facecast.stop)
    try:
        if not args.skip_sessions:
            report["sessions_10k_per_core"] = {
                codec: await measure_sessions(
                    args, codec, tmp, frames, plan.sessions, plan.seconds, common, progress, notes
                )
                for codec in args.sessions_codec
            }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    report["notes"] = notes
    return report


def _report_head(args: argparse.Namespace, plan: Plan, clock: CpuClock) -> dict[str, Any]:
    """The report's ``config``, ``criteria``, ``goals`` and ``anchors``."""
    return {
        "config": {
            "quick": bool(args.quick),
            "steps": list(plan.steps),
            "sessions": list(plan.sessions),
            "seconds": plan.seconds,
            "warmup": args.warmup,
            "codec": args.codec,
            "fps": FPS,
            "sessions_codecs": list(args.sessions_codec),
            "cpus": os.cpu_count(),
            # both servers run on the loop `facecast serve` picks by default
            "event_loop": "asyncio" if loop_factory("auto") is None else "uvloop",
            "cpu_clock": clock.describe(),
            "processes": args.processes,
            "session_processes": args.processes or SESSION_PROCESSES,
        },
        "criteria": {
            "fps_basis": "frames received inside the window / window length, per viewer "
            "(one that never connected counts 0)",
            "connected_means": "still connected and receiving at the window's end",
            "whole_window_means": "open before the window and at its end, first and last frames "
            f"within {STALL_SECONDS:g} s of its edges, no {STALL_SECONDS:g} s without a frame",
            "held": f"median fps >= {HELD_FPS}, >= {HELD_FRACTION:.0%} of the viewers receiving "
            f"for the whole window, >= {HELD_FRACTION:.0%} without a frame-number gap, frames "
            f">= {FRAMES_FRACTION:.0%} of viewers x {FPS:g} fps x window",
        },
        "goals": GOALS,
        "anchors": ANCHORS,
    }


def _payload_figures(
    codec: str, payloads: Sequence[bytes], message_bytes: float, cycle: int
) -> dict[str, Any]:
    """What the recorded payloads of the demo cycle weigh."""
    return {
        "codec": codec,
        "frames": len(payloads),
        "cycle_frames": cycle,
        "payload_bytes_mean": round(float(np.mean([len(p) for p in payloads])), 1),
        "message_bytes_mean": round(message_bytes, 1),
        "phase": "the raw reference answers source frame n with the payload facecast sent "
        f"for frame n mod {cycle}, as facecast's source cycles the same frames",
    }


async def _viewer_steps(
    args: argparse.Namespace,
    plan: Plan,
    facecast: FacecastProcess,
    raw: RawProcess | None,
    frames: tuple[dict[str, Any], ...],
    progress: Progress,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The viewer ramp (the latency step first when it is not on the ramp), each count on
    facecast and then on the raw reference: (facecast's steps, the raw reference's)."""
    fc_steps: list[dict[str, Any]] = []
    raw_steps: list[dict[str, Any]] = []
    at = int(args.latency_viewers)
    counts = plan.steps if at in plan.steps else (at, *plan.steps)
    for count in counts:
        session = f"bench{count}"
        fc = await run_step(
            Step(
                f"facecast {count}",
                facecast.port,
                facecast.pid,
                (session,) * count,
                (session,),
                frames,
                codec=args.codec,
                seconds=plan.seconds,
                warmup=args.warmup,
                processes=args.processes,
                bench_pids=() if raw is None else (raw.pid,),
            ),
            progress,
        )
        progress(step_line(fc))
        fc_steps.append(fc)
        if raw is not None:
            rs = await run_step(
                Step(
                    f"raw {count}",
                    raw.port,
                    raw.pid,
                    ("raw",) * count,
                    ("raw",),
                    frames,
                    codec=args.codec,
                    seconds=plan.seconds,
                    warmup=args.warmup,
                    processes=args.processes,
                    bench_pids=(facecast.pid,),
                ),
                progress,
            )
            progress(step_line(rs))
            raw_steps.append(rs)
    return fc_steps, raw_steps


def _viewers_held(
    criterion: str,
    ramp: tuple[int, ...],
    fc_steps: list[dict[str, Any]],
    raw_steps: list[dict[str, Any]],
    with_raw: bool,
) -> dict[str, Any]:
    """Viewers held at 30 fps by one server process, over the ramp's steps."""
    held_steps = [s for s in fc_steps if s["viewers"] in ramp]
    ramp_raw = [s for s in raw_steps if s["viewers"] in ramp]
    max_held = held_prefix(held_steps, "viewers")
    return {
        "criterion": criterion,
        "max_held": max_held,
        "max_held_basis": "the largest N such that every step <= N held",
        "max_held_any": max((s["viewers"] for s in held_steps if s["held"]), default=None),
        "raw_max_held": held_prefix(ramp_raw, "viewers") if with_raw else None,
        "goal": GOALS["viewers_held_min"],
        "met": max_held is not None and max_held >= GOALS["viewers_held_min"],
        "steps": [brief(s) for s in held_steps],
        "raw_steps": [brief(s) for s in ramp_raw],
    }


def _latency_figure(
    at: int, fc_steps: list[dict[str, Any]], raw_steps: list[dict[str, Any]]
) -> dict[str, Any]:
    """Source -> viewer latency at ``at`` viewers, facecast's and the raw reference's."""
    at100 = next(s for s in fc_steps if s["viewers"] == at)
    raw100 = next((s for s in raw_steps if s["viewers"] == at), None)
    p99 = at100["latency_ms"]["p99"]
    return {
        **{k: at100["latency_ms"][k] for k in ("p50", "p95", "p99", "max", "samples")},
        "viewers": at,
        "unit": "ms",
        "basis": "source time.time() stamp -> viewer time.time() at receipt",
        "raw": None if raw100 is None else raw100["latency_ms"],
        "raw_basis": "source time.time() stamp -> viewer time.time() at receipt (the raw "
        "reference forwards the paced source's stamp)",
        "goal_p99_ms": GOALS["latency_p99_ms_max"],
        "met": p99 is not None and p99 <= GOALS["latency_p99_ms_max"],
    }
