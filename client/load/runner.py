"""Load generator: many viewers over several processes, fps and latency against viewer count.

One *step* runs N viewers for S seconds: the viewers are split over P worker processes
(:mod:`client.load.worker`, ``spawn``), each on its own asyncio loop, because one client
process saturates long before the server does (performance notes: at 500 viewers a single client
process was the bottleneck). The parent connects the workers' viewers, waits for a warm-up
second, opens the measuring window on every worker at once, and closes it after S seconds.

Per step it reports: per-viewer delivered fps (median, p5, min), which is the frames received
in the measuring window divided by the window (a viewer the server dropped or stopped feeding
half-way counts at its real, lower rate); how many viewers were still connected *and receiving*
at the window's end (``connected``) and how many ended early (``ended_early``: the
``dropped_connections`` closed before the end plus the ``stalled``, still open but without a
frame for a second); source → viewer latency p50/p95/p99 (from the source's timestamp; for the
built-in demo, whose frames carry animation time, from the server's deform time instead:
``latency_basis`` says which), frame gaps (drops the viewers saw), bytes per frame, the
generator's own CPU (parent and each worker; a worker above 80 % is flagged because then the
*client* limits the figures), and the server's CPU and memory (psutil on the pid when
self-hosted, else ``/metrics``).

``--ramp 100,500,1000`` (strictly ascending) runs one step per count. A step is *held at 30 fps*
when the median delivered fps >= 29.5, p99 latency <= ``--max-p99-ms`` (default 100 ms) and at
least 99 % of the viewers are still connected and receiving at the window's end. The ramp stops
after two consecutive steps that are not held (one miss may be noise on a shared machine). The
report's ``max_viewers_held`` is the largest N such that *every* step up to N was held (the held
prefix of the ramp: a server that failed at 500 is not reported as holding 1000 because the
1000 step then passed); ``max_viewers_held_any`` is the largest step held at all, which is
larger only when a step after a miss passed.
A first step in which no viewer connects (:class:`ConnectError`) or no frame arrives
(:class:`ClientError`) ends the test: its figures would all be zeros, which read like a server
too slow rather than the setup error they are.

Tokens: ``token`` is the synthetic sources' source token, ``viewer_token`` the one every load
viewer sends (a server started with ``--viewer-token``). The JSON report never holds either: it
writes ``"***"`` for a token that was given.

Sessions other than the built-in demo (which the server animates itself at 30 fps) get
``--sources`` synthetic sources paced at 30 fps by this process; with M > 1 sources the sessions
are ``S``, ``S.2`` … ``S.M`` and viewers are spread over them round-robin.

``--compact`` makes every viewer a compact one (PROTOCOL.md §7): the server sends the operator
once and relays FAP frames instead of deforming and encoding. The load viewers only count the
frames (a real compact viewer deforms on its own CPU, which is not what is measured here).
Relayed FAP frames carry the source's stamp and no server stamp, so their latency is always
source → viewer.

Several nodes (``url`` plus ``extra_urls``, e.g. two ``facecast serve --redis`` nodes): the
viewers are spread over the nodes round-robin and measured at the same time; the synthetic
sources connect to the first node only, so every other node's viewers get frames that crossed
the shared backend. Server CPU/RSS are reported per node (``servers``; ``server`` is the first).

Safety: only loopback URLs are accepted; viewers <= 5,000 in total and <= 2,500 per process,
seconds <= 600, and every wait has a deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import math
import multiprocessing as mp
import os
import queue as queue_module
import re
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO
from urllib.parse import urlsplit

import numpy as np

from client.errors import ClientError, ConnectError
from client.load.worker import (
    HIST_BINS,
    MAX_VIEWERS_PER_WORKER,
    WorkerConfig,
    percentile_from_histogram,
    refusal_text,
    run_worker,
)
from client.pacing import Pacer
from client.source import ServerRefused, SourceClient, check_url, http_base, synthetic_frame
from client.viewer import LOOPBACK_OPENER

log = logging.getLogger(__name__)

MAX_VIEWERS = 5000
MAX_SECONDS = 600.0
MAX_PROCESSES = 32
TARGET_FPS = 30.0
HELD_FPS = 29.5
HELD_CONNECTED = 0.99
WORKER_CPU_WARN = 80.0
DEMO_SESSION = "demo"
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})
SERVER_START_TIMEOUT = 60.0
CONNECT_TIMEOUT_PER_VIEWER = 0.01
_PORT_RE = re.compile(r"https?://(?:127\.0\.0\.1|localhost|\[::1\]):(\d+)")


@dataclass(frozen=True, slots=True)
class LoadtestConfig:
    """One load test (see the module docstring for the meaning of each figure)."""

    url: str | None
    session: str = DEMO_SESSION
    steps: tuple[int, ...] = (100,)
    sources: int | None = None
    seconds: float = 10.0
    codec: str = "q16z"
    compact: bool = False
    processes: int = 2
    max_p99_ms: float = 100.0
    token: str | None = None
    """Source token for the synthetic sources."""
    viewer_token: str | None = None
    """Viewer token every load viewer sends (a server with ``--viewer-token``)."""
    warmup: float = 1.0
    serve_args: tuple[str, ...] = ()
    extra_urls: tuple[str, ...] = ()
    """More nodes of the same cluster, load-tested at the same time as ``url``."""

    def __post_init__(self) -> None:
        if self.url is not None:
            check_loopback(self.url)
        for url in self.extra_urls:
            check_loopback(url)
        if self.extra_urls and self.url is None:
            raise ClientError("several nodes need a --url for each (no self-hosted server)")
        if not self.steps or any(not 1 <= n <= MAX_VIEWERS for n in self.steps):
            raise ClientError(f"viewer counts must be in 1..{MAX_VIEWERS}, got {self.steps}")
        # max_viewers_held is the held prefix of the ramp, which only means something when
        # each step asks more of the server than the one before.
        if any(later <= earlier for earlier, later in itertools.pairwise(self.steps)):
            raise ClientError(
                "--ramp must be strictly ascending viewer counts such as 100,500,1000; got "
                + ",".join(str(n) for n in self.steps)
            )
        if not 0.5 <= self.seconds <= MAX_SECONDS:
            raise ClientError(f"--seconds must be in 0.5..{MAX_SECONDS:g}, got {self.seconds}")
        if not 1 <= self.processes <= MAX_PROCESSES:
            raise ClientError(f"--processes must be in 1..{MAX_PROCESSES}, got {self.processes}")
        if max(self.steps) > self.processes * MAX_VIEWERS_PER_WORKER:
            raise ClientError(
                f"{max(self.steps)} viewers need at least "
                f"{math.ceil(max(self.steps) / MAX_VIEWERS_PER_WORKER)} processes "
                f"(at most {MAX_VIEWERS_PER_WORKER} per process)"
            )
        if self.sources is not None and not 0 <= self.sources <= 64:
            raise ClientError(f"--sources must be in 0..64, got {self.sources}")
        if not self.max_p99_ms > 0:
            raise ClientError(f"--max-p99-ms must be positive, got {self.max_p99_ms}")

    @property
    def urls(self) -> tuple[str, ...]:
        return (*((self.url,) if self.url is not None else ()), *self.extra_urls)

    @property
    def source_count(self) -> int:
        if self.sources is not None:
            return self.sources
        return 0 if self.session == DEMO_SESSION else 1

    def sessions(self) -> tuple[str, ...]:
        count = max(1, self.source_count)
        return (self.session, *(f"{self.session}.{k}" for k in range(2, count + 1)))


def check_loopback(url: str) -> None:
    """Refuse any URL whose host is not loopback: a load test must never leave the machine.

    Raises:
        ConnectError: not a ws(s)/http(s) URL with a host and a valid port.
        ClientError: the host is not 127.0.0.1, localhost or ::1.
    """
    host = check_url(url).hostname
    if host not in LOOPBACK_HOSTS:
        raise ClientError(
            f"refusing to load-test {url!r}: only 127.0.0.1 / localhost / ::1 are allowed"
        )


# --- the server under test -------------------------------------------------------------------
@dataclass(slots=True)
class ServerHandle:
    """The server being measured: its URL and, when self-hosted, its process."""

    url: str
    process: subprocess.Popen[str] | None = None
    log_lines: list[str] = field(default_factory=list)

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    def stop(self) -> None:
        proc = self.process
        if proc is None or proc.poll() is not None:
            return
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def facecast_command() -> list[str]:
    """The ``facecast`` console script next to this interpreter (a venv), else ``-m``."""
    script = Path(sys.executable).with_name("facecast")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "server.cli.main"]


def start_server(extra: Sequence[str] = (), timeout: float = SERVER_START_TIMEOUT) -> ServerHandle:
    """``facecast serve --host 127.0.0.1 --port 0`` as a child; waits for the URL it prints."""
    cmd = [*facecast_command(), "serve", "--host", "127.0.0.1", "--port", "0", *extra]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        bufsize=1,
    )
    handle = ServerHandle(url="", process=proc)
    port = _read_port(proc, handle.log_lines, timeout)
    if port is None:
        handle.stop()
        tail = "".join(handle.log_lines[-20:])
        raise ClientError(f"the server did not print its URL within {timeout:g} s:\n{tail}")
    handle.url = f"ws://127.0.0.1:{port}"
    return handle


def _read_port(proc: subprocess.Popen[str], lines: list[str], timeout: float) -> int | None:
    """Read the child's output (in a thread, with a deadline) until a loopback URL appears."""
    import threading

    found: list[int] = []
    ready = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        with proc.stdout:  # closed at the end of the output: the pipe is this thread's
            for line in proc.stdout:
                if len(lines) < 10_000:
                    lines.append(line)
                match = _PORT_RE.search(line)
                if match and not found:
                    found.append(int(match.group(1)))
                    ready.set()
        ready.set()

    threading.Thread(target=pump, name="facecast-serve-log", daemon=True).start()
    ready.wait(timeout)
    return found[0] if found else None


def _listening_pid(url: str) -> int | None:
    """The pid listening on ``url``'s loopback port, when this user may see it (else None)."""
    import psutil

    port = urlsplit(url).port
    if port is None:
        return None
    try:
        for conn in psutil.net_connections(kind="tcp"):
            if conn.status == psutil.CONN_LISTEN and conn.laddr and conn.laddr.port == port:
                return int(conn.pid) if conn.pid is not None else None
    except (psutil.Error, OSError):
        return None
    return None


class ServerProbe:
    """Server CPU % and RSS: psutil on the pid when known, else the Prometheus ``/metrics``."""

    def __init__(self, server: ServerHandle) -> None:
        self._base = http_base(server.url)
        self._proc: Any = None
        pid = server.pid if server.pid is not None else _listening_pid(server.url)
        self.method = "psutil" if pid is not None else "/metrics"
        if pid is not None:
            import psutil

            with contextlib.suppress(psutil.Error):
                self._proc = psutil.Process(pid)
                self._proc.cpu_percent(None)
        self._last: tuple[float, float] | None = None
        self.cpu: list[float] = []
        self.rss: list[float] = []

    def _metrics(self) -> tuple[float | None, float | None]:
        try:
            # no proxy, no redirects: the probe talks to the server under test only
            with LOOPBACK_OPENER.open(f"{self._base}/metrics", timeout=2.0) as response:
                text = response.read(8 * 1024 * 1024).decode("utf-8", "replace")
        except OSError:
            return None, None
        cpu = rss = None
        for line in text.splitlines():
            if line.startswith("process_cpu_seconds_total "):
                cpu = float(line.split()[1])
            elif line.startswith("process_resident_memory_bytes "):
                rss = float(line.split()[1])
        return cpu, rss

    def sample(self) -> tuple[float | None, float | None]:
        """(CPU % since the last sample, RSS MiB); blocking: call from a thread."""
        if self._proc is not None:
            import psutil

            try:
                with self._proc.oneshot():
                    cpu = float(self._proc.cpu_percent(None))
                    rss = self._proc.memory_info().rss / 2**20
                    for child in self._proc.children(recursive=True):
                        with contextlib.suppress(psutil.Error):
                            rss += child.memory_info().rss / 2**20
            except psutil.Error:
                return None, None
        else:
            total, rss_bytes = self._metrics()
            rss = None if rss_bytes is None else rss_bytes / 2**20
            cpu = None
            now = time.monotonic()
            if total is not None:
                if self._last is not None and now > self._last[0]:
                    cpu = 100.0 * (total - self._last[1]) / (now - self._last[0])
                self._last = (now, total)
        if cpu is not None:
            self.cpu.append(cpu)
        if rss is not None:
            self.rss.append(rss)
        return cpu, rss

    def reset(self) -> None:
        self.cpu.clear()
        self.rss.clear()


# --- one step --------------------------------------------------------------------------------
def _split(total: int, parts: int) -> list[int]:
    base, extra = divmod(total, parts)
    return [base + (1 if i < extra else 0) for i in range(parts) if base + (i < extra) > 0]


async def _drive_source(
    url: str, session: str, token: str | None, stop: asyncio.Event, ready: asyncio.Event
) -> None:
    """A synthetic 30 fps source for ``session`` until ``stop`` (the step's own source)."""
    async with SourceClient(url, session, token, fps=TARGET_FPS) as source:
        ready.set()
        pacer = Pacer(TARGET_FPS)
        number = 0
        while not stop.is_set():
            await pacer.tick()
            await source.send(synthetic_frame(number, TARGET_FPS))
            number += 1


def _step_summary(
    viewers: int, results: list[dict[str, Any]], cfg: LoadtestConfig, extra: dict[str, Any]
) -> dict[str, Any]:
    """One step's figures from its workers' results (see :mod:`client.load.worker`).

    ``connected`` counts the viewers still connected and receiving at the window's end, which
    is what ``held`` requires; ``ever_connected`` those whose connection opened at all.
    """
    fps = np.array([f for r in results for f in r["fps"]], dtype=np.float64)
    frames = int(sum(sum(r["frames"]) for r in results))
    gaps = int(sum(sum(r["gaps"]) for r in results))
    hist = np.zeros(HIST_BINS, dtype=np.int64)
    for r in results:
        hist += np.asarray(r["latency_hist"], dtype=np.int64)
    connected = int(sum(r["connected"] for r in results))
    measured = int(sum(len(r["fps"]) for r in results))
    no_source_time = int(sum(r["no_source_time"] for r in results))

    def pct(q: float) -> float | None:
        value = percentile_from_histogram(hist, q) if len(results) else None
        return None if value is None else value * 1e3

    p99 = pct(99)
    median_fps = float(np.median(fps)) if len(fps) else 0.0
    held = (
        median_fps >= HELD_FPS
        and p99 is not None
        and p99 <= cfg.max_p99_ms
        and connected >= HELD_CONNECTED * viewers
    )
    return {
        "viewers": viewers,
        "connected": connected,
        "ever_connected": int(sum(r["ever_connected"] for r in results)),
        "failed": int(sum(r["failed"] for r in results)),
        "ended_early": int(sum(r["ended_early"] for r in results)),
        "dropped_connections": int(sum(r["dropped_connections"] for r in results)),
        "stalled": int(sum(r["stalled"] for r in results)),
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
        "bytes_per_frame": (sum(r["bytes"] for r in results) / frames) if frames else 0.0,
        "window_s": max((r["window_s"] for r in results), default=0.0),
        "workers": [
            {
                "worker": r["worker"],
                "viewers": r["viewers"],
                "cpu_mean": r["cpu_mean"],
                "cpu_max": r["cpu_max"],
                "errors": r["errors"],
            }
            for r in results
        ],
        "held": bool(held),
        **extra,
    }


async def run_step(
    cfg: LoadtestConfig,
    server: ServerHandle,
    viewers: int,
    probe: ServerProbe,
    progress: Callable[[str], None],
    others: Sequence[tuple[ServerHandle, ServerProbe]] = (),
) -> dict[str, Any]:
    """Run one step of ``viewers`` viewers; returns its summary (see :func:`_step_summary`).

    ``others``: more nodes whose viewers are measured in the same window (sources stay on
    ``server``).
    """
    import psutil

    probes = [probe, *(p for _, p in others)]
    urls = (server.url, *(s.url for s, _ in others))

    sessions = cfg.sessions()
    # Sources first: they must be streaming before the viewers' warm-up starts, and connecting
    # them before the workers spawn keeps their handshake clear of the spawn CPU spike.
    source_stop = asyncio.Event()
    source_tasks: list[asyncio.Task[None]] = []
    for session in sessions if cfg.source_count else ():
        ready = asyncio.Event()
        task = asyncio.create_task(
            _drive_source(server.url, session, cfg.token, source_stop, ready)
        )
        source_tasks.append(task)
        waiter = asyncio.create_task(ready.wait())
        await asyncio.wait({task, waiter}, timeout=30.0, return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        if task.done():
            source_stop.set()
            await asyncio.gather(*source_tasks, return_exceptions=True)
            exc = task.exception()
            reason = (
                refusal_text(exc, "--source-token", given=cfg.token is not None)
                if isinstance(exc, ServerRefused)
                else str(exc)
            )
            raise ClientError(f"the load-test source for {session!r} failed: {reason}")

    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    measure = ctx.Event()
    stop = ctx.Event()
    shares = _split(viewers, min(cfg.processes, viewers))
    workers = []
    for i, share in enumerate(shares):
        wcfg = WorkerConfig(
            worker=i,
            url=server.url,
            urls=urls if len(urls) > 1 else (),
            sessions=sessions,
            viewers=share,
            codec=cfg.codec,
            compact=cfg.compact,
            token=cfg.viewer_token,
            max_seconds=cfg.seconds + 120.0,
        )
        proc = ctx.Process(
            target=run_worker, args=(wcfg, out, measure, stop), name=f"loadtest-{i}", daemon=True
        )
        proc.start()
        workers.append(proc)

    me = psutil.Process()
    me.cpu_percent(None)
    latest: dict[int, dict[str, Any]] = {}
    results: dict[int, dict[str, Any]] = {}
    errors: list[str] = []
    own_cpu: list[float] = []
    machine_cpu: list[float] = []
    psutil.cpu_percent(None)
    warnings: list[str] = []

    def drain() -> None:
        while True:
            try:
                msg = out.get_nowait()
            except queue_module.Empty:
                return
            kind = msg.get("kind")
            if kind == "progress":
                latest[msg["worker"]] = msg
            elif kind == "result":
                results[msg["worker"]] = msg
            elif kind == "error":
                errors.append(f"worker {msg['worker']}: {msg['error']}")
                results[msg["worker"]] = _empty_result(msg["worker"])

    phase = "connecting"
    started = time.monotonic()
    connect_deadline = started + 15.0 + viewers * CONNECT_TIMEOUT_PER_VIEWER
    measure_at: float | None = None
    stop_at: float | None = None
    final_deadline: float | None = None
    next_sample = started + 1.0
    try:
        while True:
            await asyncio.sleep(0.25)
            drain()
            now = time.monotonic()
            if not any(proc.is_alive() for proc in workers):
                drain()
                if len(results) < len(workers):
                    errors.append("every worker process exited before reporting")
                break
            for task in source_tasks:
                if task.done() and not task.cancelled() and task.exception() is not None:
                    raise ClientError(f"the load-test source failed: {task.exception()}")
            connected = sum(p["connected"] for p in latest.values())
            failed = sum(p["failed"] for p in latest.values())
            ended = sum(p["ended"] for p in latest.values())
            if phase == "connecting" and failed >= viewers:
                # Nobody connected: nothing to warm up or measure, collect the reasons now.
                phase = "collecting"
                stop.set()
                final_deadline = now + 30.0
            elif phase == "connecting" and (
                connected + failed + ended >= viewers or now > connect_deadline or len(errors)
            ):
                phase = "warmup"
                measure_at = now + cfg.warmup
            elif phase == "warmup" and measure_at is not None and now >= measure_at:
                phase = "measuring"
                measure.set()
                for node_probe in probes:
                    node_probe.reset()
                me.cpu_percent(None)
                stop_at = now + cfg.seconds
            elif phase == "measuring" and stop_at is not None and now >= stop_at:
                phase = "collecting"
                stop.set()
                final_deadline = now + 30.0
            if phase == "collecting" and (
                len(results) >= len(workers)
                or (final_deadline is not None and now > final_deadline)
            ):
                break
            if now >= next_sample:
                next_sample += 1.0
                cpu_server, rss = await asyncio.to_thread(probe.sample)
                for node_probe in probes[1:]:
                    await asyncio.to_thread(node_probe.sample)
                mine = float(me.cpu_percent(None))
                machine = float(psutil.cpu_percent(None))
                if phase == "measuring":
                    own_cpu.append(mine)
                    machine_cpu.append(machine)
                fps_total = sum(p["fps_total"] for p in latest.values())
                worker_cpu = [p["cpu"] for p in latest.values()]
                progress(
                    f"[{viewers:>5} viewers] {phase:<10} connected {connected}/{viewers}"
                    f"{f' failed {failed}' if failed else ''}"
                    f"{f' ended {ended}' if ended else ''}  "
                    f"fps/viewer {fps_total / max(connected, 1):5.1f}  "
                    f"cpu: self {mine:3.0f}% workers "
                    f"{'/'.join(f'{c:.0f}' for c in worker_cpu) or '-'}%  server "
                    f"{'-' if cpu_server is None else f'{cpu_server:.0f}%'}"
                    f"{'' if rss is None else f' {rss:.0f} MiB'}  machine {machine:.0f}%"
                )
                for p in latest.values():
                    if phase == "measuring" and p["cpu"] > WORKER_CPU_WARN:
                        text = (
                            f"worker {p['worker']} at {p['cpu']:.0f}% CPU: the load generator "
                            "may be the bottleneck (use more --processes)"
                        )
                        if text not in warnings[-len(workers) :]:
                            warnings.append(text)
                            progress("warning: " + text)
    finally:
        stop.set()
        source_stop.set()
        for task in source_tasks:
            task.cancel()
        await asyncio.gather(*source_tasks, return_exceptions=True)
        for proc in workers:
            await asyncio.to_thread(proc.join, 10.0)
            if proc.is_alive():
                proc.terminate()
                await asyncio.to_thread(proc.join, 5.0)
        drain()
        out.close()
    for r in results.values():
        if r["cpu_max"] > WORKER_CPU_WARN:
            text = f"worker {r['worker']} peaked at {r['cpu_max']:.0f}% CPU"
            warnings.append(text)
    ours = sum(float(np.mean(n.cpu)) for n in probes if n.cpu) + sum(
        r["cpu_mean"] for r in results.values()
    )
    cores = psutil.cpu_count() or 1
    busy = float(np.mean(machine_cpu)) if machine_cpu else None
    if busy is not None and busy > 85.0 and ours < 0.6 * busy * cores:
        warnings.append(
            f"the machine was {busy:.0f}% busy but the server and the generator used only "
            f"{ours / cores:.0f}%: other processes competed for the CPU, figures are pessimistic"
        )
    missing = [i for i in range(len(workers)) if i not in results]
    errors += [f"worker {i} reported no result" for i in missing]
    extra = {
        "generator_cpu": {
            "parent_mean": float(np.mean(own_cpu)) if own_cpu else None,
            "workers_mean": [results[i]["cpu_mean"] for i in sorted(results)],
            "note": "percent of one core",
        },
        "server": _probe_summary(probe),
        "servers": [{"url": u, **_probe_summary(n)} for u, n in zip(urls, probes, strict=True)],
        "machine": {
            "cpu_percent_mean": busy,
            "cpu_percent_note": "all cores, 100 = every core busy",
            "loadavg_1min": os.getloadavg()[0],
        },
        "warnings": warnings,
        "errors": errors,
    }
    return _step_summary(viewers, [results[i] for i in sorted(results)], cfg, extra)


def _probe_summary(probe: ServerProbe) -> dict[str, Any]:
    return {
        "cpu_mean": float(np.mean(probe.cpu)) if probe.cpu else None,
        "cpu_max": float(np.max(probe.cpu)) if probe.cpu else None,
        "rss_mib_max": float(np.max(probe.rss)) if probe.rss else None,
        "source": probe.method,
    }


def _empty_result(worker: int) -> dict[str, Any]:
    """The result of a worker that crashed: nothing measured, with every key a real one has."""
    return {
        "kind": "result",
        "worker": worker,
        "viewers": 0,
        "connected": 0,
        "ever_connected": 0,
        "failed": 0,
        "dropped_connections": 0,
        "stalled": 0,
        "ended_early": 0,
        "fps": [],
        "frames": [],
        "gaps": [],
        "bytes": 0,
        "latency_hist": [0] * HIST_BINS,
        "no_source_time": 0,
        "window_s": 0.0,
        "cpu_mean": 0.0,
        "cpu_max": 0.0,
        "errors": {},
    }


async def run_loadtest(cfg: LoadtestConfig, progress: Callable[[str], None]) -> dict[str, Any]:
    """All steps of ``cfg``; returns the JSON-ready report."""
    server: ServerHandle
    if cfg.url is None:
        progress("starting facecast serve --host 127.0.0.1 --port 0 ...")
        server = await asyncio.to_thread(start_server, cfg.serve_args)
        progress(f"server at {server.url} (pid {server.pid})")
    else:
        server = ServerHandle(cfg.url)
    started = time.time()
    steps: list[dict[str, Any]] = []
    misses = 0
    try:
        probe = await asyncio.to_thread(ServerProbe, server)
        others = []
        for url in cfg.extra_urls:
            handle = ServerHandle(url)
            others.append((handle, await asyncio.to_thread(ServerProbe, handle)))
        for viewers in cfg.steps:
            step = await run_step(cfg, server, viewers, probe, progress, others)
            if not steps:
                # A first step that measured nothing is a setup error (wrong port, no source);
                # a later one is a result (the server gave out) and stays in the report.
                _check_step(step, cfg, server.url)
            steps.append(step)
            progress(step_line(step))
            for text in step["warnings"]:
                if text.startswith("the machine was"):
                    progress("warning: " + text)
            misses = 0 if step["held"] else misses + 1
            if misses >= 2:
                break
    finally:
        if cfg.url is None:
            await asyncio.to_thread(server.stop)
    return {
        "kind": "facecast-loadtest/1",
        "started": started,
        "config": {
            **asdict(cfg),
            # Reports get pasted and committed: never a credential, only whether one was given.
            "token": redacted(cfg.token),
            "viewer_token": redacted(cfg.viewer_token),
            "url": server.url,
            "urls": [server.url, *cfg.extra_urls],
            "self_hosted": cfg.url is None,
        },
        "criterion": {
            "fps_median_min": HELD_FPS,
            "latency_p99_max_ms": cfg.max_p99_ms,
            "connected_min_fraction": HELD_CONNECTED,
            "connected_means": "still connected and receiving at the end of the window",
            "target_fps": TARGET_FPS,
        },
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
        "steps": steps,
        "max_viewers_held": held_prefix(steps),
        "max_viewers_held_any": max((s["viewers"] for s in steps if s["held"]), default=None),
    }


def held_prefix(steps: Sequence[dict[str, Any]]) -> int | None:
    """The largest viewer count N such that every step up to N was held (None: the first
    step was not). ``steps`` are in ramp order, which :class:`LoadtestConfig` keeps ascending."""
    best: int | None = None
    for step in steps:
        if not step["held"]:
            break
        best = int(step["viewers"])
    return best


def redacted(token: str | None) -> str | None:
    """What a report shows for a token: ``"***"`` when one was given, else None."""
    return "***" if token else None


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


def _check_step(step: dict[str, Any], cfg: LoadtestConfig, url: str) -> None:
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


def plot_path(path: Path) -> Path:
    """Where :func:`write_plot` writes ``path``: as given, or with ``.png`` when it has no suffix.

    Raises:
        ClientError: a suffix matplotlib cannot write (checked before a long run, not after).
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backend_bases import FigureCanvasBase

    path = path if path.suffix else path.with_name(path.name + ".png")
    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        raise ClientError(
            f"--plot {path}: matplotlib cannot write {path.suffix} files; use one of "
            f"{', '.join('.' + f for f in sorted(formats))}"
        )
    return path


def write_plot(report: dict[str, Any], path: Path) -> Path:
    """Delivered fps and latency percentiles against viewers (matplotlib, Agg).

    The format follows the suffix (``.png``, ``.svg``, ``.pdf`` ...); a path without one gets
    ``.png`` (:func:`plot_path`). Returns the path written.
    """
    path = plot_path(path)
    import matplotlib.pyplot as plt

    steps = report["steps"]
    x = [s["viewers"] for s in steps]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 7), sharex=True)
    ax1.plot(x, [s["fps_median"] for s in steps], "o-", label="median")
    ax1.plot(x, [s["fps_p5"] for s in steps], "s--", label="p5")
    ax1.axhline(HELD_FPS, color="grey", lw=0.8, ls=":", label=f"{HELD_FPS} fps")
    ax1.set_ylabel("delivered fps per viewer")
    ax1.legend(loc="lower left")
    ax1.grid(alpha=0.3)
    for q in ("p50", "p95", "p99"):
        ax2.plot(x, [s["latency_ms"][q] or math.nan for s in steps], "o-", label=q)
    ax2.axhline(
        report["criterion"]["latency_p99_max_ms"], color="grey", lw=0.8, ls=":", label="p99 bound"
    )
    ax2.set_ylabel("latency (ms)")
    ax2.set_xlabel("viewers")
    ax2.set_yscale("log")
    ax2.legend(loc="upper left")
    ax2.grid(alpha=0.3)
    held = report["max_viewers_held"]
    fig.suptitle(f"facecast load test — held at 30 fps: {held if held else 'none'}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, format=path.suffix[1:].lower())
    plt.close(fig)
    return path


def write_json(report: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2, sort_keys=False) + "\n", encoding="utf-8")


def stderr_progress(stream: TextIO | None = None) -> Callable[[str], None]:
    """Progress lines to ``stream``, by default whatever ``sys.stderr`` is when a line is
    written (a default bound at import would keep writing to a stream replaced since)."""

    def emit(line: str) -> None:
        out = sys.stderr if stream is None else stream
        out.write(line + "\n")
        out.flush()

    return emit
