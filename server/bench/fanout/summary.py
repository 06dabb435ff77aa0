"""The figures of ``facecast bench fanout``: one step's summary from its workers' results, the
one-line progress report, and the tables the report is built from."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from client.load.held import (
    HELD_FPS,
    HeldRule,
    StepFigures,
)
from server.bench.fanout.plan import (
    FPS,
    GOALS,
    WORKER_CPU_WARN,
    Step,
)

VIEWER_RULE = HeldRule(count_frames=True)
"""A viewer step is held as ``facecast loadtest``'s are (:mod:`client.load.held`), the viewers
receiving for the whole window rather than at its end, and gaps and frames counted too."""


def _pct(values: np.ndarray[Any, Any], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if len(values) else None


def summarise_step(
    step: Step,
    results: list[dict[str, Any]],
    errors: list[str],
    window: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """One step's figures from its workers' results (:mod:`server.bench.fanout.worker`).

    ``window`` (Unix s, [t0, t1)) is what the parent armed; a worker whose loop first saw it
    after t0 is flagged (``workers_armed_late``). ``connected`` counts the viewers still
    connected and receiving at the window's end (as ``facecast loadtest``), ``whole_window``
    those receiving for all of it, which ``held`` requires of 99 % (see
    :mod:`server.bench.fanout.bench`). The workers' own errors are appended to ``errors``.
    """
    n = len(step.viewers)
    window_s = step.seconds
    fps = np.array([f for r in results for f in r["fps"]], dtype=np.float64)
    gaps = np.array([g for r in results for g in r["gaps"]], dtype=np.int64)
    frames = int(sum(sum(r["frames"]) for r in results))
    expected = n * FPS * window_s
    whole = int(sum(r["whole_window"] for r in results))
    no_gap = float(np.mean(gaps == 0)) if len(gaps) else 0.0
    median = float(np.median(fps)) if len(fps) else 0.0
    warnings, armed_late = _worker_warnings(results, window)
    errors.extend(
        f"worker {r['worker']}: {e} (x{c})" for r in results for e, c in r["errors"].items()
    )
    per_session = _slowest_per_session(results)
    figures = StepFigures(
        n, whole, fps_median=median, without_gap=no_gap, frames=frames, frames_due=expected
    )
    held = VIEWER_RULE.holds(figures)
    return {
        "label": step.label,
        "viewers": n,
        "sources": len(step.sources),
        "connected": int(sum(r["connected"] for r in results)),
        "ever_connected": int(sum(r["ever_connected"] for r in results)),
        "whole_window": whole,
        "ended_early": int(sum(r["ended_early"] for r in results)),
        "closed_early": int(sum(r["closed_early"] for r in results)),
        "window_s": window_s,
        "frames": frames,
        "frames_expected": round(expected, 1),
        "frames_fraction": round(frames / expected, 4) if expected else None,
        "fps_median": round(median, 3),
        "fps_p5": _pct(fps, 5),
        "fps_min": round(float(fps.min()), 3) if len(fps) else None,
        "interval_max_ms": round(1e3 * max((r["interval_max_s"] for r in results), default=0), 1),
        "viewers_without_gap": round(no_gap, 4),
        "gaps_total": int(gaps.sum()) if len(gaps) else 0,
        "latency_ms": _latency_ms(results),
        "latencies_lost": int(sum(r["latencies_lost"] for r in results)),
        "bytes_per_frame": round(sum(r["bytes"] for r in results) / frames, 1) if frames else 0,
        "sessions_min_fps": round(min(per_session.values()), 3) if per_session else None,
        "sessions_below_held": sum(1 for f in per_session.values() if f < HELD_FPS),
        "source_frames": int(sum(r["source_frames"] for r in results)),
        "source_late_ticks": int(sum(r["source_late"] for r in results)),
        "workers_armed_late": armed_late,
        "clients": [_client_row(r) for r in results],
        "held": held,
        "warnings": warnings,
        "errors": errors[:10],
    }


def _worker_warnings(
    results: Sequence[dict[str, Any]], window: tuple[float, float] | None
) -> tuple[list[str], list[int]]:
    """Warnings about load workers that may limit the step (busy, or stalled when the window
    opened), and the workers that saw the window late."""
    warnings = []
    armed_late: list[int] = []
    for r in results:
        if r["cpu_max_pct"] > WORKER_CPU_WARN:
            warnings.append(
                f"load worker {r['worker']} at {r['cpu_max_pct']:.0f}% of a core (mean "
                f"{r['cpu_pct']:.0f}%): the client may limit this step"
            )
        if window is not None and (r["armed_at"] is None or r["armed_at"] > window[0]):
            armed_late.append(int(r["worker"]))
            when = (
                "never saw the window"
                if r["armed_at"] is None
                else f"saw the window {1e3 * (r['armed_at'] - window[0]):.0f} ms after it opened"
            )
            warnings.append(
                f"load worker {r['worker']} {when} (its event loop was stalled): its viewers "
                "still count every frame, but its CPU figure is partial and the client may "
                "limit this step"
            )
    return warnings, armed_late


def _slowest_per_session(results: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Session -> the lowest fps any of its viewers received."""
    per_session: dict[str, float] = {}
    for r in results:
        for session, f in zip(r["sessions"], r["fps"], strict=True):
            per_session[session] = min(f, per_session.get(session, math.inf))
    return per_session


def _latency_ms(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Source stamp -> viewer receipt percentiles (ms) over every sample of the step."""
    lat = (
        np.concatenate([np.frombuffer(r["latencies"], dtype=np.float64) for r in results]) * 1e3
        if results
        else np.zeros(0)
    )
    return {
        "p50": _pct(lat, 50),
        "p95": _pct(lat, 95),
        "p99": _pct(lat, 99),
        "max": round(float(lat.max()), 3) if len(lat) else None,
        "samples": len(lat),
    }


def _client_row(r: dict[str, Any]) -> dict[str, Any]:
    return {
        "worker": r["worker"],
        "viewers": r["viewers"],
        "sources": r["sources"],
        "cpu_pct": round(r["cpu_pct"], 1),
        "cpu_max_pct": round(r["cpu_max_pct"], 1),
    }


BRIEF_KEYS = (
    "viewers",
    "connected",
    "ever_connected",
    "whole_window",
    "ended_early",
    "closed_early",
    "frames",
    "frames_expected",
    "frames_fraction",
    "fps_median",
    "fps_p5",
    "fps_min",
    "interval_max_ms",
    "viewers_without_gap",
    "gaps_total",
    "latency_ms",
    "latencies_lost",
    "bytes_per_frame",
    "held",
    "server",
    "machine",
    "clients",
    "source_late_ticks",
    "workers_armed_late",
    "warnings",
    "errors",
)
"""The fields of a step the report keeps per step."""


def brief(s: dict[str, Any]) -> dict[str, Any]:
    """A step's summary as the report lists it (:data:`BRIEF_KEYS`)."""
    return {k: s[k] for k in BRIEF_KEYS}


def cpu_table(fc: list[dict[str, Any]], raw: list[dict[str, Any]]) -> dict[str, Any]:
    """Server CPU per frame, facecast beside raw, per viewer count and at the largest step
    both held (the goal's basis)."""
    rows = []
    for f in fc:
        r = next((x for x in raw if x["viewers"] == f["viewers"]), None)
        fu = f["server"]["cpu_us_per_frame"]
        ru = None if r is None else r["server"]["cpu_us_per_frame"]
        fb = f["bytes_per_frame"]
        rb = None if r is None else r["bytes_per_frame"]
        rows.append(
            {
                "viewers": f["viewers"],
                "facecast_us": fu,
                "raw_us": ru,
                "ratio": round(fu / ru, 3) if fu and ru else None,
                # mean whole-message bytes each server sent a viewer: the same bytes?
                "facecast_bytes_per_frame": fb,
                "raw_bytes_per_frame": rb,
                "bytes_ratio": round(fb / rb, 4) if fb and rb else None,
                "facecast_held": f["held"],
                "raw_held": None if r is None else r["held"],
                "facecast_cores": f["server"]["cores"],
                "raw_cores": None if r is None else r["server"]["cores"],
            }
        )
    both = [
        row for row in rows if row["ratio"] is not None and row["facecast_held"] and row["raw_held"]
    ]
    pick = max(both, key=lambda row: row["viewers"]) if both else (rows[-1] if rows else None)
    ratio = None if pick is None else pick["ratio"]
    return {
        "viewers": None if pick is None else pick["viewers"],
        "facecast_us": None if pick is None else pick["facecast_us"],
        "raw_us": None if pick is None else pick["raw_us"],
        "ratio": ratio,
        "basis": "largest step both servers held at 30 fps (else the last step)",
        "goal_ratio_max": GOALS["cpu_ratio_max"],
        "met": ratio is not None and ratio <= GOALS["cpu_ratio_max"],
        "per_step": rows,
    }


def step_line(s: dict[str, Any]) -> str:
    """A step's summary as one progress line."""
    lat = s["latency_ms"]
    srv = s.get("server", {})
    clients = "/".join(f"{c['cpu_pct']:.0f}" for c in s["clients"])
    return (
        f"  [{s['label']}] {'HELD' if s['held'] else 'not held'}: {s['whole_window']}/"
        f"{s['viewers']} receiving all window, fps median {s['fps_median']:.2f}"
        f" min {s['fps_min']}, no-gap {100 * s['viewers_without_gap']:.1f}%, latency p50/p99 "
        f"{lat['p50']}/{lat['p99']} ms, server {srv.get('cores')} cores "
        f"{srv.get('cpu_us_per_frame')} us/frame, clients {clients}% cpu"
    )
