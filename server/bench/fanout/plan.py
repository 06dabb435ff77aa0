"""What ``facecast bench fanout`` runs: its constants, goals, criteria and the checked plan.

The measurements themselves are described in :mod:`server.bench.fanout.bench` (the benchmark's
``--help``).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

HOST = "127.0.0.1"
FPS = 30.0
ARM_LEAD = 1.0
"""Seconds from arming the window to its start: four of the workers' 0.25 s poll periods."""
SAMPLE_LATE_WARN = 0.05
"""Seconds the driver may read the server's CPU after a window edge before the step says so."""
CAPTURE_FPS = 120.0
"""Rate of the recording source: the 360-frame cycle in 3 s (facecast allows <= 240 fps)."""
CAPTURE_CYCLES = 4
"""Cycles the recording source publishes at most before the missing frames are an error."""
WORKER_CPU_WARN = 80.0
FULL_STEPS = (250, 500, 1000, 1500, 2000)
QUICK_STEPS = (100, 300)
FULL_SESSIONS = (8, 16, 24, 32, 48, 64, 96, 128, 192, 250)
QUICK_SESSIONS = (4, 8)
MAX_VIEWERS = 4000
MAX_SESSIONS = 250
MAX_PROCESSES = 64
"""Load-generator processes at most: far beyond what one machine's cores can drive."""
HUB_SESSION_CAP = 256
"""The hub holds at most 256 sessions per process (``Hub.max_sessions``)."""
SESSION_PROCESSES = 2
TEN_K = 10_000
SESSION_CODECS = ("f32", "q16", "q16z", "compact")
SERVER_START_TIMEOUT = 90.0
GOALS = {
    "cpu_ratio_max": 1.2,
    "viewers_held_min": 1500,
    "latency_p99_ms_max": 15.0,
    "sessions_10k_per_core_min": 400,
}
ANCHORS = {
    "broadcast_us_per_message": [9, 13],
    "uvicorn_websockets_sansio_us_per_message": [11, 15],
    "viewers_per_event_loop": [1000, 1500],
    "latency_p99_ms_at_100": [6, 14],
}

Progress = Callable[[str], None]
"""Where a run writes its progress lines (stderr for the CLI)."""


@dataclass(frozen=True)
class Plan:
    """The checked run parameters: viewer counts, session counts, window seconds."""

    steps: tuple[int, ...]
    sessions: tuple[int, ...]
    seconds: float


def check_args(args: argparse.Namespace) -> Plan:
    """The run's plan from ``args``, or :class:`~server.errors.BenchError` naming the option
    that is out of range (checked before any server or load process starts)."""
    from server.errors import BenchError

    quick = bool(args.quick)
    steps = tuple(args.steps or (QUICK_STEPS if quick else FULL_STEPS))
    sessions_steps = tuple(args.sessions or (QUICK_SESSIONS if quick else FULL_SESSIONS))
    seconds = float(args.seconds) if args.seconds is not None else (3.0 if quick else 8.0)
    if any(v > MAX_VIEWERS for v in steps):
        raise BenchError(f"--steps {','.join(map(str, steps))}: at most {MAX_VIEWERS} per step")
    if any(s > MAX_SESSIONS for s in sessions_steps):
        raise BenchError(
            f"--sessions {','.join(map(str, sessions_steps))}: at most {MAX_SESSIONS} "
            "(the hub's limit is 256)"
        )
    if not 1 <= args.latency_viewers <= MAX_VIEWERS:
        raise BenchError(f"--latency-viewers {args.latency_viewers}: must be in 1..{MAX_VIEWERS}")
    if not 0.5 <= seconds <= 120.0:  # also rejects nan
        raise BenchError(f"--seconds {seconds:g}: must be in 0.5..120")
    if not 0.0 <= args.warmup <= 60.0:
        raise BenchError(f"--warmup {args.warmup:g}: must be in 0..60 seconds")
    if args.processes is not None and not 1 <= args.processes <= MAX_PROCESSES:
        raise BenchError(f"--processes {args.processes}: must be in 1..{MAX_PROCESSES}")
    return Plan(steps, sessions_steps, seconds)


@dataclass(frozen=True, slots=True)
class Step:
    """One measured configuration: who connects to which server, for how long.

    ``viewers`` and ``sources`` are session names, one per connection; ``frames`` the sources'
    FAP wire maps (cycled); ``seconds`` the measuring window and ``warmup`` the wait before it.
    ``bench_pids`` are this benchmark's other processes (the idle server of the other kind),
    whose CPU is not counted as "other processes" of the machine.
    """

    label: str
    port: int
    pid: int
    viewers: tuple[str, ...]
    sources: tuple[str, ...] = ()
    frames: tuple[dict[str, Any], ...] = ()
    mesh: str | None = None
    codec: str = "q16z"
    compact: bool = False
    seconds: float = 8.0
    warmup: float = 1.5
    processes: int | None = None
    bench_pids: tuple[int, ...] = ()
