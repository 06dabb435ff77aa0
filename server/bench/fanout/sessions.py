"""Concurrent 10k-vertex sessions per core, the fourth figure of ``facecast bench fanout``.

The demo face subdivided to 10,000 vertices is served with ``--mesh/--fdp``; S sessions, each with
its own 30 fps source and one viewer, are measured for rising S until two steps in a row fail. With
compact viewers, a raw relay (:func:`server.bench.fanout.raw.raw_relay_main`) gets the same steps
as a reference.
"""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from client.load.held import (
    FRAMES_FRACTION,
    HELD_FPS,
    HELD_FRACTION,
    HeldRule,
    StepFigures,
    held_prefix,
)
from server.bench.fanout.plan import (
    FPS,
    GOALS,
    HUB_SESSION_CAP,
    SESSION_PROCESSES,
    Progress,
    Step,
)
from server.bench.fanout.servers import FacecastProcess, RawProcess, ten_k_face
from server.bench.fanout.step import run_step
from server.bench.fanout.summary import step_line


@dataclass(frozen=True)
class _SessionRun:
    """What every session step of one codec shares."""

    codec: str
    frames: tuple[dict[str, Any], ...]
    mesh: str
    seconds: float
    warmup: float
    processes: int
    progress: Progress
    notes: list[str]


async def measure_sessions(
    args: argparse.Namespace,
    codec: str,
    tmp: Path,
    frames: tuple[dict[str, Any], ...],
    counts: tuple[int, ...],
    seconds: float,
    common: Sequence[str],
    progress: Progress,
    notes: list[str],
) -> dict[str, Any]:
    """The sessions figures of viewer codec ``codec`` (``compact``: FAP frames), each step's
    warnings appended to ``notes``; ``common`` are the ``facecast serve`` options of the run."""
    progress("fanout: building the 10k-vertex face")
    mesh_path, fdp_path, vertices = await asyncio.to_thread(ten_k_face, tmp / "face10k")
    server = FacecastProcess(
        (*common, "--no-demo", "--mesh", str(mesh_path), "--fdp", str(fdp_path))
    )
    results: list[dict[str, Any]] = []
    relayed: dict[int, dict[str, Any]] = {}
    compact = codec == "compact"
    relay = RawProcess([], "fap", relay=True) if compact and not args.skip_raw else None
    run = _SessionRun(
        codec,
        frames,
        mesh_path.stem,
        seconds,
        args.warmup,
        args.processes or SESSION_PROCESSES,
        progress,
        notes,
    )
    try:
        progress(f"fanout: starting facecast serve with the {vertices}-vertex face")
        await asyncio.to_thread(server.start)
        if relay is not None:
            await asyncio.to_thread(relay.start, 3600.0)
        misses = 0
        for count in sorted(counts):
            step, ref = await _session_step(run, count, server, relay)
            results.append(step)
            if ref is not None:
                relayed[count] = ref
            misses = 0 if step["held"] else misses + 1
            if misses >= 2:
                break
    finally:
        if relay is not None:
            await asyncio.to_thread(relay.stop)
        await asyncio.to_thread(server.stop)
    return sessions_report(codec, vertices, results, relayed)


async def _session_step(
    run: _SessionRun, count: int, server: FacecastProcess, relay: RawProcess | None
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """``count`` sessions on facecast, then on the raw relay when there is one."""
    names = tuple(f"s{count}-{k}" for k in range(count))
    compact = run.codec == "compact"
    step = await run_step(
        Step(
            f"10k x {count} sessions",
            server.port,
            server.pid,
            names,
            names,
            run.frames,
            mesh=run.mesh,
            codec="q16z" if compact else run.codec,
            compact=compact,
            seconds=run.seconds,
            warmup=run.warmup,
            processes=run.processes,
            bench_pids=() if relay is None else (relay.pid,),
        ),
        run.progress,
    )
    step["held"] = sessions_held(step, count)
    run.progress(step_line(step) + f"; slowest session {step['sessions_min_fps']} fps")
    run.notes.extend(f"{step['label']}: {w}" for w in step["warnings"])
    if relay is None:
        return step, None
    ref = await run_step(
        Step(
            f"raw relay x {count} sessions",
            relay.port,
            relay.pid,
            names,
            names,
            run.frames,
            codec="q16z",
            compact=True,
            seconds=run.seconds,
            warmup=run.warmup,
            processes=run.processes,
            bench_pids=(server.pid,),
        ),
        run.progress,
    )
    ref["held"] = sessions_held(ref, count)
    run.progress(step_line(ref))
    run.notes.extend(f"{ref['label']}: {w}" for w in ref["warnings"])
    return step, ref


SESSION_RULE = HeldRule(every_viewer=True, count_frames=True)
"""A sessions step is held when every session's one viewer holds (:mod:`client.load.held`)."""


def sessions_report(
    codec: str,
    vertices: int,
    results: Sequence[dict[str, Any]],
    relayed: dict[int, dict[str, Any]],
) -> dict[str, Any]:
    """The sessions figures of one codec from its steps (``relayed``: the raw relay's, by S)."""
    top = held_prefix(results, "sources")
    best = None if top is None else next(s for s in results if s["sources"] == top)
    cores = None if best is None else float(best["server"]["cores"])
    us = None if best is None else best["server"]["cpu_us_per_frame"]
    by_cpu = None if us is None or not us else round(1e6 / (FPS * float(us)), 1)
    measured = None if top is None or cores is None else round(top / max(1.0, cores), 1)
    ref_best = None if best is None else relayed.get(int(best["sources"]))
    ref_us = None if ref_best is None else ref_best["server"]["cpu_us_per_frame"]
    return {
        "vertices": vertices,
        "codec": codec,
        "criterion": f"every session's viewer >= {HELD_FPS} fps and receiving for the whole "
        f"window, >= {HELD_FRACTION:.0%} of them without a frame-number gap, frames >= "
        f"{FRAMES_FRACTION:.0%} of sessions x {FPS:g} fps x window",
        "max_sessions_held": top,
        "max_sessions_held_basis": "the largest S such that every step <= S held",
        "max_sessions_held_any": max(
            (int(s["sources"]) for s in results if s["held"]), default=None
        ),
        "server_cores_at_max": cores,
        "held_per_process": top,
        "session_cap": HUB_SESSION_CAP,
        "us_per_session_frame": us,
        "per_core": by_cpu,
        "per_core_extrapolated": True,
        "per_core_basis": "1 s / (30 x server CPU per session-frame) at the largest step held: "
        "the sessions one fully used core carries (the step itself used `server_cores_at_max`; "
        "this machine's 2 cores also run the load generators, so no step can use a whole core, "
        f"and one process holds at most {HUB_SESSION_CAP} sessions, the hub's cap)",
        "measured_per_core": measured,
        "measured_per_core_basis": "max_sessions_held / max(1, server_cores_at_max): sessions "
        "held per core actually used (at least one, the event loop)",
        "goal_judged_on": "per_core (extrapolated from CPU)",
        "raw_relay_us_per_session_frame": ref_us,
        "ratio_to_raw_relay": None if not us or not ref_us else round(float(us) / ref_us, 2),
        "raw_relay_per_core": None if not ref_us else round(1e6 / (FPS * float(ref_us)), 1),
        "note": "faces above offload_vertices (5,000) deform on the hub's 2 worker threads; "
        "compact sessions do not deform on the server (the viewer does)",
        "goal": GOALS["sessions_10k_per_core_min"],
        "met": by_cpu is not None and by_cpu >= GOALS["sessions_10k_per_core_min"],
        "measured_met": measured is not None and measured >= GOALS["sessions_10k_per_core_min"],
        "steps": [session_row(s, relayed.get(int(s["sources"]))) for s in results],
    }


def sessions_held(step: dict[str, Any], count: int) -> bool:
    """Every one of the ``count`` sessions held: its viewer received >= HELD_FPS over the
    window and all of it, the frames due arrived, and (as for the viewer ramp) >= HELD_FRACTION
    of the viewers saw no frame-number gap: a session whose frames the server dropped is not
    one it carries (see :mod:`server.bench.fanout.bench`)."""
    figures = StepFigures(
        count,
        int(step["whole_window"]),
        below_held=int(step["sessions_below_held"]),
        without_gap=float(step["viewers_without_gap"]),
        frames=float(step["frames"]),
        frames_due=float(step["frames_expected"]),
    )
    return SESSION_RULE.holds(figures)


def session_row(s: dict[str, Any], ref: dict[str, Any] | None) -> dict[str, Any]:
    """One session step as the report lists it, with the raw relay's figures (``ref``) beside."""
    row = {
        "sessions": s["sources"],
        "held": s["held"],
        "sessions_min_fps": s["sessions_min_fps"],
        "sessions_below_held": s["sessions_below_held"],
        "fps_median": s["fps_median"],
        "connected": s["connected"],
        "whole_window": s["whole_window"],
        "ended_early": s["ended_early"],
        "frames": s["frames"],
        "frames_expected": s["frames_expected"],
        "latency_ms": s["latency_ms"],
        "latencies_lost": s["latencies_lost"],
        "bytes_per_frame": s["bytes_per_frame"],
        "server": s["server"],
        "machine": s["machine"],
        "clients": s["clients"],
        "source_late_ticks": s["source_late_ticks"],
        "workers_armed_late": s["workers_armed_late"],
        "warnings": s["warnings"],
        "errors": s["errors"],
    }
    if ref is not None:
        row["raw_relay"] = {
            "held": ref["held"],
            "sessions_min_fps": ref["sessions_min_fps"],
            "whole_window": ref["whole_window"],
            "latency_ms": ref["latency_ms"],
            "bytes_per_frame": ref["bytes_per_frame"],
            "server": ref["server"],
            "machine": ref["machine"],
            "warnings": ref["warnings"],
        }
    return row
