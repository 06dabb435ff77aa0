"""A load step in figures: its workers' results summed up, judged, and said in one line.

:func:`step_summary` turns the :class:`~client.load.records.WorkerResult` of every worker into
the step's entry of the JSON report: delivered fps per viewer (median, p5, min), who was still
connected and receiving at the window's end, latency percentiles (from the source's stamp, or
the server's for frames without a Unix one: ``latency_basis``), gaps, bytes per frame, and the
verdict of :class:`client.load.held.HeldRule`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from client.errors import ClientError, ConnectError
from client.load.config import LoadtestConfig
from client.load.held import HeldRule, StepFigures
from client.load.histogram import HIST_BINS, percentile_from_histogram
from client.load.records import WorkerResult
from client.load.target import ServerProbe


def step_summary(
    viewers: int, results: Sequence[WorkerResult], cfg: LoadtestConfig, extra: dict[str, Any]
) -> dict[str, Any]:
    """One step's figures from its workers' results (see :mod:`client.load.worker`).

    ``connected`` counts the viewers still connected and receiving at the window's end, which
    is what ``held`` requires; ``ever_connected`` those whose connection opened at all.
    """
    fps = np.array([f for r in results for f in r.fps], dtype=np.float64)
    frames = int(sum(sum(r.frames) for r in results))
    gaps = int(sum(sum(r.gaps) for r in results))
    hist = np.zeros(HIST_BINS, dtype=np.int64)
    for r in results:
        hist += np.asarray(r.latency_hist, dtype=np.int64)
    connected = int(sum(r.connected for r in results))
    measured = int(sum(len(r.fps) for r in results))
    no_source_time = int(sum(r.no_source_time for r in results))

    def pct(q: float) -> float | None:
        value = percentile_from_histogram(hist, q) if len(results) else None
        return None if value is None else value * 1e3

    p99 = pct(99)
    median_fps = float(np.median(fps)) if len(fps) else 0.0
    held = HeldRule(max_p99_ms=cfg.max_p99_ms).holds(
        StepFigures(viewers, connected, fps_median=median_fps, latency_p99_ms=p99)
    )
    return {
        "viewers": viewers,
        "connected": connected,
        "ever_connected": int(sum(r.ever_connected for r in results)),
        "failed": int(sum(r.failed for r in results)),
        "ended_early": int(sum(r.ended_early for r in results)),
        "dropped_connections": int(sum(r.dropped_connections for r in results)),
        "stalled": int(sum(r.stalled for r in results)),
        "fps_basis": "frames received / measuring window, per viewer whose connection opened",
        "fps_median": median_fps,
        "fps_p5": float(np.percentile(fps, 5)) if len(fps) else 0.0,
        "fps_min": float(fps.min()) if len(fps) else 0.0,
        "fps_per_viewer_quantiles": {
            f"p{q}": float(np.percentile(fps, q)) if len(fps) else 0.0
            for q in (1, 5, 25, 50, 75, 99)
        },
        "latency_ms": {"p50": pct(50), "p95": pct(95), "p99": pct(99)},
        "latency_basis": ("server" if frames and no_source_time > frames // 2 else "source"),
        "frames": frames,
        "gaps": gaps,
        "gaps_per_viewer": gaps / measured if measured else 0.0,
        "bytes_per_frame": (sum(r.bytes for r in results) / frames) if frames else 0.0,
        "window_s": max((r.window_s for r in results), default=0.0),
        "workers": [
            {
                "worker": r.worker,
                "viewers": r.viewers,
                "cpu_mean": r.cpu_mean,
                "cpu_max": r.cpu_max,
                "errors": r.errors,
            }
            for r in results
        ],
        "held": bool(held),
        **extra,
    }


def probe_summary(probe: ServerProbe) -> dict[str, Any]:
    """A node's CPU and memory over the step, as the report shows them."""
    return {
        "cpu_mean": float(np.mean(probe.cpu)) if probe.cpu else None,
        "cpu_max": float(np.max(probe.cpu)) if probe.cpu else None,
        "rss_mib_max": float(np.max(probe.rss)) if probe.rss else None,
        "source": probe.method,
    }


def step_line(step: dict[str, Any]) -> str:
    """The human summary of one step: held or not, who was still there at the end, figures."""
    lat = step["latency_ms"]
    viewers = step["viewers"]
    ended = step["ended_early"]
    who = f"{step['connected']}/{viewers} viewers receiving at the end"
    if ended:
        who += (
            f", {ended} ended early ({step['dropped_connections']} closed, "
            f"{step['stalled']} stalled)"
        )
    if step["failed"]:
        who += f", {step['failed']} failed to connect"
    return (
        f"[{viewers:>5} viewers] {'HELD' if step['held'] else 'not held'}: {who}; "
        f"fps median {step['fps_median']:.2f} p5 {step['fps_p5']:.2f}, latency "
        f"p50 {_ms(lat['p50'])} p95 {_ms(lat['p95'])} p99 {_ms(lat['p99'])} "
        f"({step['latency_basis']}), gaps/viewer {step['gaps_per_viewer']:.2f}, "
        f"{step['bytes_per_frame']:.0f} B/frame"
    )


def first_failure(step: dict[str, Any]) -> str:
    """The most common viewer error of a step (or a worker's own error), for a message."""
    for worker in step["workers"]:
        for reason in worker["errors"]:
            return str(reason)
    errors = step.get("errors") or []
    return str(errors[0]) if errors else "no reason reported"


def check_step(step: dict[str, Any], cfg: LoadtestConfig, url: str) -> None:
    """Raise when a step measured nothing: a report of zeros would pass for a slow server.

    Raises:
        ConnectError: no viewer connected (server down, wrong port, refused every viewer).
        ClientError: viewers connected but not one frame arrived (no source on the session).
    """
    viewers = step["viewers"]
    where = ", ".join(cfg.urls) if cfg.urls else url
    # Viewers that connected and were then dropped are a result, not a setup error.
    opened = step.get("ever_connected", step["connected"])
    if opened == 0:
        raise ConnectError(f"0/{viewers} viewers connected to {where}: {first_failure(step)}")
    if step["frames"] == 0:
        hint = (
            "start a source on it, or let the load test drive it with --sources 1"
            if cfg.source_count == 0
            else "check the server log"
        )
        raise ClientError(
            f"{opened}/{viewers} viewers connected to {where} but no frame of "
            f"session {cfg.session!r} arrived in {cfg.seconds:g} s: {hint}"
        )


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}ms"
