"""One load-generator worker process: a share of the viewers on its own asyncio loop.

Started by :mod:`client.load.runner` with the ``spawn`` start method. The parent coordinates with
two events: ``measure`` (start counting: every viewer is connected and warmed up) and ``stop``.
The worker reports through a queue, as plain dicts (nothing but builtins crosses processes):

* ``{"kind": "progress", ...}`` about once a second (connected, failed, ended, frames in the
  last second, the worker's own CPU %);
* ``{"kind": "result", ...}`` once at the end: per-viewer delivered fps, gaps and bytes in the
  measuring window, a latency histogram (see :class:`LatencyHistogram`), CPU and errors.

Delivered fps is *frames received in the window / the window's length*, for every viewer whose
connection opened: a viewer the server closed or stopped feeding half-way shows half the fps,
not the rate of the frames it did get. At the window's end each viewer that opened is in one
of three states, counted in the result:

* ``connected`` — still open and a frame arrived within :data:`STALL_SECONDS` of the end;
* ``dropped_connections`` — closed before the end (by the server, cleanly or not, or an error);
* ``stalled`` — still open but no frame for :data:`STALL_SECONDS` (or none at all).

``ended_early`` is the last two together; ``ever_connected`` is all three; ``failed`` counts the
viewers whose connection never opened.

Every duration here (the measuring window, the stall test, the progress rate) is on
``time.monotonic()``: an NTP step of the wall clock during a step would otherwise stretch or
shrink the window and with it every viewer's fps and the held verdict. Only latency (the
source's or server's Unix stamp against the receipt) uses the wall clock, which
:class:`~client.viewer.ViewerClient` measures.

Viewers run with ``decode=False`` (header fields only): decoding every payload would make the
generator, not the server, the bottleneck, and the viewer library's decode path is tested
elsewhere.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import queue as queue_module
import resource
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from client.backoff import BackoffPolicy
from client.errors import ClientError
from client.source import ServerRefused
from client.viewer import ViewerClient

log = logging.getLogger(__name__)

MAX_VIEWERS_PER_WORKER = 2500
MAX_SECONDS = 600.0

HIST_MIN = 1e-5
"""Smallest latency bin edge, seconds (anything below lands in bin 0)."""
HIST_BINS_PER_DECADE = 60
HIST_DECADES = 7
HIST_BINS = HIST_BINS_PER_DECADE * HIST_DECADES
"""1e-5 .. 100 s on a log scale: each bin is 3.9 % wide."""
STALL_SECONDS = 1.0
"""An open viewer without a frame for this long at the window's end is stalled (30 frames due)."""


class EventLike(Protocol):
    def is_set(self) -> bool: ...


class QueueLike(Protocol):
    def put(self, obj: Any, block: bool = ..., timeout: float | None = ...) -> None: ...


@dataclass(frozen=True, slots=True)
class WorkerConfig:
    """What one worker does. Every field is a builtin so it crosses ``spawn`` unchanged."""

    worker: int
    url: str
    sessions: tuple[str, ...]
    viewers: int
    codec: str = "q16z"
    compact: bool = False
    token: str | None = None
    urls: tuple[str, ...] = ()
    """Several nodes: viewer ``i`` of worker ``w`` connects to ``urls[(i + w) % len]``."""
    connect_rate: float = 400.0
    connect_concurrency: int = 64
    max_seconds: float = 120.0


class LatencyHistogram:
    """Log-binned latency counts: bounded memory for any run, percentiles within one bin."""

    def __init__(self) -> None:
        self.counts = np.zeros(HIST_BINS, dtype=np.int64)
        self._scale = HIST_BINS_PER_DECADE / math.log(10.0)
        self._log_min = math.log(HIST_MIN)

    def add(self, seconds: float) -> None:
        if seconds <= HIST_MIN:
            self.counts[0] += 1
            return
        i = int((math.log(seconds) - self._log_min) * self._scale)
        self.counts[min(i, HIST_BINS - 1)] += 1


def percentile_from_histogram(counts: np.typing.ArrayLike, q: float) -> float | None:
    """The ``q``-th percentile (0..100) in seconds (geometric bin centre), None when empty."""
    c = np.asarray(counts, dtype=np.int64)
    total = int(c.sum())
    if total == 0:
        return None
    rank = max(1, math.ceil(q / 100.0 * total))
    i = int(np.searchsorted(np.cumsum(c), rank))
    return float(HIST_MIN * 10.0 ** ((i + 0.5) / HIST_BINS_PER_DECADE))


@dataclass(slots=True)
class _ViewerStats:
    frames: int = 0
    """Frames received inside the measuring window."""
    gaps: int = 0
    bytes: int = 0
    last_number: int | None = None
    last_seen: float | None = None
    """``time.monotonic()`` of the latest frame in any phase (warm-up included), for the stall
    test."""
    connected: bool = False
    """The connection opened (stays True after it closes)."""
    ended: bool = False
    """The connection closed, or the iteration ended, before the step's stop."""
    error: str | None = None

    def fps(self, window_s: float) -> float:
        """Delivered fps over the whole measuring window (0 for an empty window)."""
        return self.frames / window_s if window_s > 0 else 0.0

    def stalled(self, at: float) -> bool:
        """Open at ``at`` (``time.monotonic()``) but without a frame for :data:`STALL_SECONDS`."""
        if not self.connected or self.ended:
            return False
        return self.last_seen is None or at - self.last_seen > STALL_SECONDS

    def receiving(self, at: float) -> bool:
        return self.connected and not self.ended and not self.stalled(at)


@dataclass(slots=True)
class _State:
    measuring: bool = False
    stopping: bool = False
    window_start: float | None = None
    """``time.monotonic()`` when the measuring window opened (None: it never did)."""
    window_end: float = 0.0
    """``time.monotonic()`` when it closed."""
    hist: LatencyHistogram = field(default_factory=LatencyHistogram)
    frames_tick: int = 0
    no_source_time: int = 0


async def _run_viewer(
    cfg: WorkerConfig,
    index: int,
    stats: _ViewerStats,
    state: _State,
    gate: asyncio.Semaphore,
) -> None:
    session = cfg.sessions[index % len(cfg.sessions)]
    url = cfg.urls[(index + cfg.worker) % len(cfg.urls)] if cfg.urls else cfg.url
    client = ViewerClient(
        url,
        session,
        codec=cfg.codec,
        token=cfg.token,
        compact=cfg.compact,
        decode=False,
        reconnect=False,
        backoff=BackoffPolicy(max_attempts=0),
    )
    try:
        async with gate:
            await client.connect()
        stats.connected = True
        async for update in client:
            state.frames_tick += 1
            # Our own monotonic stamp, not ``received_at``: that one is wall-clock time, right
            # for latency but moved by any clock step, which would fake or hide a stall.
            stats.last_seen = time.monotonic()
            if not state.measuring:
                continue
            if (
                stats.frames
                and stats.last_number is not None
                and update.number > stats.last_number + 1
            ):
                stats.gaps += update.number - stats.last_number - 1
            stats.last_number = update.number
            stats.frames += 1
            stats.bytes += update.nbytes
            if update.latency is not None:
                state.hist.add(update.latency)
            else:
                state.no_source_time += 1
                if update.server_latency is not None:
                    state.hist.add(update.server_latency)
        # Only the parent's stop cancels this task; an iteration that ends by itself means the
        # server closed a non-fatal way (reconnect is off), which must not pass for a viewer
        # that stayed to the end.
        stats.ended = True
        stats.error = "connection closed by the server before the step's stop"
    except asyncio.CancelledError:
        raise
    except ServerRefused as exc:
        stats.ended = stats.connected
        stats.error = refusal_text(exc, "--viewer-token", given=cfg.token is not None)[:300]
    except (ClientError, OSError) as exc:
        stats.ended = stats.connected
        stats.error = str(exc)[:200]
    except Exception as exc:  # any other failure still loses this viewer: count it, say why
        stats.ended = stats.connected
        stats.error = f"{type(exc).__name__}: {exc}"[:200]
    finally:
        with contextlib.suppress(Exception):
            await client.close()


def refusal_text(exc: ServerRefused, option: str, *, given: bool) -> str:
    """A refusal in load-test terms: an auth refusal names the load test's own token option
    (``--viewer-token`` for the viewers, ``--source-token`` for the sources), not ``--token``.
    """
    what = (
        f"HTTP {exc.http_status}"
        if exc.http_status is not None
        else f"close code {exc.close_code}"
        if exc.close_code is not None
        else "refused"
    )
    text = f"{exc.url}: server refused the connection ({what}): {exc.reason}"
    # The server's auth refusals all name the token; 1008 alone also means "no such mesh".
    if exc.close_code == 1008 and "token" in exc.reason.lower():
        text += (
            f" ({option} is not the one the server expects)"
            if given
            else f" (give the server's token with {option})"
        )
    return text


def _raise_fd_limit(needed: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = min(hard, max(soft, needed + 256)) if hard != resource.RLIM_INFINITY else needed + 256
    if want > soft:
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))


async def _worker_main(
    cfg: WorkerConfig, out: QueueLike, measure: EventLike, stop: EventLike
) -> dict[str, Any]:
    import psutil

    proc = psutil.Process()
    proc.cpu_percent(None)
    state = _State()
    stats = [_ViewerStats() for _ in range(cfg.viewers)]
    gate = asyncio.Semaphore(cfg.connect_concurrency)
    tasks: list[asyncio.Task[None]] = []
    started = time.monotonic()
    hard_deadline = started + min(cfg.max_seconds, MAX_SECONDS)
    next_connect = started
    cpu_window: list[float] = []

    # Connect at a bounded rate so the server's accept loop is not the thing being measured.
    for i in range(cfg.viewers):
        tasks.append(asyncio.create_task(_run_viewer(cfg, i, stats[i], state, gate)))
        next_connect += 1.0 / cfg.connect_rate
        delay = next_connect - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        if stop.is_set() or time.monotonic() > hard_deadline:
            break

    last_report = time.monotonic()
    while not stop.is_set() and time.monotonic() < hard_deadline:
        await asyncio.sleep(0.1)
        if measure.is_set() and not state.measuring:
            state.measuring = True
            state.window_start = time.monotonic()
            proc.cpu_percent(None)
        now = time.monotonic()
        if now - last_report >= 1.0:
            cpu = proc.cpu_percent(None)
            if state.measuring:
                cpu_window.append(cpu)
            with contextlib.suppress(queue_module.Full):
                out.put(
                    {
                        "kind": "progress",
                        "worker": cfg.worker,
                        "connected": sum(1 for s in stats if s.connected and not s.ended),
                        "failed": sum(1 for s in stats if s.error is not None and not s.connected),
                        "ended": sum(1 for s in stats if s.ended),
                        "fps_total": state.frames_tick / (now - last_report),
                        "cpu": cpu,
                        "measuring": state.measuring,
                    },
                    timeout=1.0,
                )
            state.frames_tick = 0
            last_report = now
    state.measuring = False
    state.window_end = time.monotonic()
    # A stop before the window opened (nobody connected) measured nothing.
    window_s = 0.0 if state.window_start is None else state.window_end - state.window_start
    # Judged before the cancellation below, which would otherwise look like every viewer ending.
    end = state.window_end
    stalled = sum(1 for s in stats if s.stalled(end))
    receiving = sum(1 for s in stats if s.receiving(end))
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    errors: dict[str, int] = {}
    for s in stats:
        reason = s.error
        if reason is None and not s.connected:
            reason = "not connected by the step's stop"
        elif reason is None and s.stalled(end):
            reason = f"stalled: no frame in the last {STALL_SECONDS:g} s of the window"
        if reason is not None:
            errors[reason] = errors.get(reason, 0) + 1
    return {
        "kind": "result",
        "worker": cfg.worker,
        "viewers": cfg.viewers,
        "connected": receiving,
        "ever_connected": sum(1 for s in stats if s.connected),
        "failed": sum(1 for s in stats if not s.connected),
        "dropped_connections": sum(1 for s in stats if s.ended),
        "stalled": stalled,
        "ended_early": sum(1 for s in stats if s.ended) + stalled,
        "fps": [s.fps(window_s) for s in stats if s.connected],
        "frames": [s.frames for s in stats if s.connected],
        "gaps": [s.gaps for s in stats if s.connected],
        "bytes": int(sum(s.bytes for s in stats)),
        "latency_hist": state.hist.counts.tolist(),
        "no_source_time": state.no_source_time,
        "window_s": max(0.0, window_s),
        "cpu_mean": float(np.mean(cpu_window)) if cpu_window else proc.cpu_percent(None),
        "cpu_max": float(max(cpu_window)) if cpu_window else 0.0,
        "errors": dict(sorted(errors.items(), key=lambda kv: -kv[1])[:5]),
        "config": {**asdict(cfg), "token": "***" if cfg.token else None},
    }


def run_worker(cfg: WorkerConfig, out: QueueLike, measure: EventLike, stop: EventLike) -> None:
    """Process entry point (must be importable for ``spawn``)."""
    logging.basicConfig(level=logging.WARNING)
    if not 1 <= cfg.viewers <= MAX_VIEWERS_PER_WORKER:
        out.put({"kind": "error", "worker": cfg.worker, "error": "viewers out of range"})
        return
    _raise_fd_limit(cfg.viewers)
    try:
        result = asyncio.run(_worker_main(cfg, out, measure, stop))
    except Exception as exc:  # report any crash to the parent rather than dying silently
        out.put({"kind": "error", "worker": cfg.worker, "error": f"{type(exc).__name__}: {exc}"})
        return
    out.put(result)
