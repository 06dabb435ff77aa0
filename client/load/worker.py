"""One load-generator worker process: a share of the viewers on its own asyncio loop.

Started by :mod:`client.load.runner` with the ``spawn`` start method. The parent coordinates with
two events: ``measure`` (start counting: every viewer is connected and warmed up) and ``stop``.
The worker reports through a queue, with the records of :mod:`client.load.records`:

* a :class:`~client.load.records.WorkerProgress` about once a second (connected, failed, ended,
  frames in the last second, the worker's own CPU %);
* a :class:`~client.load.records.WorkerResult` once at the end: per-viewer delivered fps, gaps
  and bytes in the measuring window, a latency histogram
  (:class:`~client.load.histogram.LatencyHistogram`), CPU and errors;
* or a :class:`~client.load.records.WorkerFailure` when it could not run.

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
import queue as queue_module
import resource
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from client.backoff import BackoffPolicy
from client.errors import ClientError, ServerRefused
from client.load.histogram import LatencyHistogram
from client.load.records import WorkerFailure, WorkerMessage, WorkerProgress, WorkerResult
from client.viewer import ViewerClient

log = logging.getLogger(__name__)

MAX_VIEWERS_PER_WORKER = 2500
MAX_SECONDS = 600.0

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


async def _start_viewers(
    cfg: WorkerConfig, stats: list[_ViewerStats], state: _State, stop: EventLike, deadline: float
) -> list[asyncio.Task[None]]:
    """A task per viewer, started at a bounded rate so that the server's accept loop is not
    the thing being measured (fewer when the step stops first)."""
    gate = asyncio.Semaphore(cfg.connect_concurrency)
    tasks: list[asyncio.Task[None]] = []
    next_connect = time.monotonic()
    for i in range(cfg.viewers):
        tasks.append(asyncio.create_task(_run_viewer(cfg, i, stats[i], state, gate)))
        next_connect += 1.0 / cfg.connect_rate
        delay = next_connect - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        if stop.is_set() or time.monotonic() > deadline:
            break
    return tasks


def _progress(
    cfg: WorkerConfig, stats: list[_ViewerStats], state: _State, cpu: float, seconds: float
) -> WorkerProgress:
    return WorkerProgress(
        worker=cfg.worker,
        connected=sum(1 for s in stats if s.connected and not s.ended),
        failed=sum(1 for s in stats if s.error is not None and not s.connected),
        ended=sum(1 for s in stats if s.ended),
        fps_total=state.frames_tick / seconds,
        cpu=cpu,
        measuring=state.measuring,
    )


async def _watch(
    cfg: WorkerConfig,
    out: QueueLike,
    events: tuple[EventLike, EventLike],
    stats: list[_ViewerStats],
    state: _State,
    deadline: float,
) -> list[float]:
    """Open the window when ``measure`` is set, report progress each second, until ``stop``;
    returns the worker's CPU samples taken inside the window (percent of one core)."""
    import psutil

    measure, stop = events
    proc = psutil.Process()
    cpu_window: list[float] = []
    last_report = time.monotonic()
    while not stop.is_set() and time.monotonic() < deadline:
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
                out.put(_progress(cfg, stats, state, cpu, now - last_report), timeout=1.0)
            state.frames_tick = 0
            last_report = now
    return cpu_window


def _result(
    cfg: WorkerConfig, stats: list[_ViewerStats], state: _State, cpu: tuple[float, float]
) -> WorkerResult:
    """The worker's figures, each viewer judged at the window's end (``state.window_end``)."""
    # A stop before the window opened (nobody connected) measured nothing.
    window_s = 0.0 if state.window_start is None else state.window_end - state.window_start
    end = state.window_end
    stalled = sum(1 for s in stats if s.stalled(end))
    errors: dict[str, int] = {}
    for s in stats:
        reason = s.error
        if reason is None and not s.connected:
            reason = "not connected by the step's stop"
        elif reason is None and s.stalled(end):
            reason = f"stalled: no frame in the last {STALL_SECONDS:g} s of the window"
        if reason is not None:
            errors[reason] = errors.get(reason, 0) + 1
    opened = [s for s in stats if s.connected]
    return WorkerResult(
        worker=cfg.worker,
        viewers=cfg.viewers,
        connected=sum(1 for s in stats if s.receiving(end)),
        ever_connected=len(opened),
        failed=cfg.viewers - len(opened),
        dropped_connections=sum(1 for s in stats if s.ended),
        stalled=stalled,
        ended_early=sum(1 for s in stats if s.ended) + stalled,
        fps=[s.fps(window_s) for s in opened],
        frames=[s.frames for s in opened],
        gaps=[s.gaps for s in opened],
        bytes=int(sum(s.bytes for s in stats)),
        latency_hist=state.hist.counts.tolist(),
        no_source_time=state.no_source_time,
        window_s=max(0.0, window_s),
        cpu_mean=cpu[0],
        cpu_max=cpu[1],
        errors=dict(sorted(errors.items(), key=lambda kv: -kv[1])[:5]),
        config={**asdict(cfg), "token": "***" if cfg.token else None},
    )


async def _worker_main(
    cfg: WorkerConfig, out: QueueLike, measure: EventLike, stop: EventLike
) -> WorkerResult:
    """Run this worker's viewers until ``stop``, measuring while ``measure`` is set."""
    import psutil

    proc = psutil.Process()
    proc.cpu_percent(None)
    state = _State()
    stats = [_ViewerStats() for _ in range(cfg.viewers)]
    deadline = time.monotonic() + min(cfg.max_seconds, MAX_SECONDS)
    tasks = await _start_viewers(cfg, stats, state, stop, deadline)
    cpu_window = await _watch(cfg, out, (measure, stop), stats, state, deadline)
    state.measuring = False
    state.window_end = time.monotonic()
    # Judged before the cancellation below, which would otherwise look like every viewer ending.
    result = _result(
        cfg,
        stats,
        state,
        (
            float(np.mean(cpu_window)) if cpu_window else proc.cpu_percent(None),
            float(max(cpu_window)) if cpu_window else 0.0,
        ),
    )
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    return result


def run_worker(cfg: WorkerConfig, out: QueueLike, measure: EventLike, stop: EventLike) -> None:
    """Process entry point (must be importable for ``spawn``)."""
    logging.basicConfig(level=logging.WARNING)
    message: WorkerMessage
    if not 1 <= cfg.viewers <= MAX_VIEWERS_PER_WORKER:
        out.put(WorkerFailure(cfg.worker, "viewers out of range"))
        return
    _raise_fd_limit(cfg.viewers)
    try:
        message = asyncio.run(_worker_main(cfg, out, measure, stop))
    except Exception as exc:  # report any crash to the parent rather than dying silently
        message = WorkerFailure(cfg.worker, f"{type(exc).__name__}: {exc}")
    out.put(message)
