"""What a load worker reports to the parent: typed records that cross the process boundary.

A worker (:mod:`client.load.worker`, started with ``spawn``) puts these on its queue: a
:class:`WorkerProgress` about once a second, then one :class:`WorkerResult`, or a
:class:`WorkerFailure` when it could not run. Their fields are builtins only (lists, dicts,
numbers, strings), so they pickle the same in any process, and the parent's summary
(:mod:`client.load.summary`) reads them by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, TypeAlias

from client.load.histogram import HIST_BINS


@dataclass(frozen=True, slots=True)
class WorkerProgress:
    """A worker's viewers right now (about once a second).

    Attributes:
        worker: the worker's index.
        connected: viewers whose connection is open.
        failed: viewers whose connection never opened.
        ended: viewers whose connection closed before the step's stop.
        fps_total: frames received per second over the last report interval, all viewers.
        cpu: the worker's CPU, percent of one core.
        measuring: the measuring window is open.
    """

    worker: int
    connected: int
    failed: int
    ended: int
    fps_total: float
    cpu: float
    measuring: bool


@dataclass(frozen=True, slots=True)
class WorkerResult:
    """A worker's figures for its share of the step (see :mod:`client.load.worker`).

    Attributes:
        worker: the worker's index.
        viewers: viewers it ran.
        connected: viewers still connected and receiving at the window's end.
        ever_connected: viewers whose connection opened at all.
        failed: viewers whose connection never opened.
        dropped_connections: viewers whose connection closed before the end.
        stalled: viewers still open but without a frame for a stall time at the end.
        ended_early: ``dropped_connections + stalled``.
        fps, frames, gaps: per viewer that opened: delivered fps, frames and frame-number gaps
            in the measuring window.
        bytes: bytes received in the window, all viewers.
        latency_hist: counts of :class:`~client.load.histogram.LatencyHistogram`.
        no_source_time: frames without a Unix source stamp (server latency counted instead).
        window_s: the measuring window, seconds (0 when it never opened).
        cpu_mean, cpu_max: the worker's CPU in the window, percent of one core.
        errors: the most common reasons viewers were lost, with their counts.
        config: the worker's configuration (tokens redacted).
    """

    worker: int
    viewers: int
    connected: int
    ever_connected: int
    failed: int
    dropped_connections: int
    stalled: int
    ended_early: int
    fps: list[float]
    frames: list[int]
    gaps: list[int]
    bytes: int
    latency_hist: list[int]
    no_source_time: int
    window_s: float
    cpu_mean: float
    cpu_max: float
    errors: dict[str, int]
    config: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def empty(cls, worker: int) -> WorkerResult:
        """The result of a worker that crashed: nothing measured, every field a real one has."""
        return cls(
            worker=worker,
            viewers=0,
            connected=0,
            ever_connected=0,
            failed=0,
            dropped_connections=0,
            stalled=0,
            ended_early=0,
            fps=[],
            frames=[],
            gaps=[],
            bytes=0,
            latency_hist=[0] * HIST_BINS,
            no_source_time=0,
            window_s=0.0,
            cpu_mean=0.0,
            cpu_max=0.0,
            errors={},
        )


@dataclass(frozen=True, slots=True)
class WorkerFailure:
    """A worker that could not run its share (bad configuration, a crash): why."""

    worker: int
    error: str


WorkerMessage: TypeAlias = WorkerProgress | WorkerResult | WorkerFailure
"""Anything a worker puts on its queue."""
