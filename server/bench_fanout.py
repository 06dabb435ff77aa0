"""``facecast bench fanout``: facecast's fan-out beside a raw ``websockets`` ``broadcast()``.

One run measures, side by side on the same machine and the same bytes:

1. **Server CPU per delivered frame.** The real server (``facecast serve`` in a subprocess on
   127.0.0.1, port 0, the demo face) with one source publishing the demo animation at 30 fps
   and N viewers on codec q16z, against :mod:`server.bench_fanout_raw` broadcasting the very
   payloads a facecast viewer received (recorded first) at 30 fps to the same N viewers. CPU is
   psutil's user+system seconds of the server process (every thread) over the measuring window,
   divided by the frames the viewers counted in that window. Goal: facecast/raw <= 1.2.
2. **Viewers held at 30 fps by one server process**, ramping N: held = median delivered fps
   >= 29.5, >= 99 % of the viewers connected, and >= 99 % of them saw no frame-number gap.
   Goal: >= 1,500 for the demo face.
3. **Source → viewer latency at 100 viewers**: the source stamps each frame with
   ``time.time()``; a viewer subtracts it from ``time.time()`` at receipt. Both run on this
   machine, so they read the same clock (no offset to correct). Goal: p99 <= 15 ms.
4. **Concurrent 10k-vertex sessions per core**: the demo face subdivided to 10,000 vertices
   (subdivision appends vertices, so the FDP's indices still hold), written with its FDP to a
   temporary directory and served with ``--mesh/--fdp``; S sessions, each with its own 30 fps
   source and one viewer. The most S where every session's viewer receives >= 29.5 fps, divided
   by the server's cores in use (its measured CPU, at least one: the event loop), since faces
   above ``offload_vertices`` are deformed on worker threads. Goal: >= 400.

Viewers and sources run in several ``spawn`` processes (:mod:`server.bench_fanout_worker`);
each reports its CPU, and a worker above 80 % of a core is flagged, because then the *client*
may be what limits the figures. All traffic stays on 127.0.0.1; every loop has a count and a
time bound. ``--quick`` (what ``bench all --quick`` runs) stays well under 90 s.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import multiprocessing as mp
import os
import queue as queue_module
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .bench_child import spawn_logged, stop_gracefully
from .bench_fanout_worker import WorkerConfig, worker_main
from .cli_serve import loop_factory

HOST = "127.0.0.1"
FPS = 30.0
HELD_FPS = 29.5
HELD_FRACTION = 0.99
WORKER_CPU_WARN = 80.0
FULL_STEPS = (250, 500, 1000, 1500, 2000)
QUICK_STEPS = (100, 300)
FULL_SESSIONS = (8, 16, 24, 32, 48, 64, 96, 128, 192, 250)
QUICK_SESSIONS = (4, 8)
MAX_VIEWERS = 4000
MAX_SESSIONS = 250
MAX_PROCESSES = 64
"""Load-generator processes at most: far beyond what one machine's cores can drive."""
"""The hub holds at most 256 sessions per process (``Hub.max_sessions``)."""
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
_URL_RE = re.compile(r"http://127\.0\.0\.1:(\d+)/")

Progress = Callable[[str], None]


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
        "--processes", type=int, help="load-generator processes (default: by viewer count)"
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
    from .cli_bench import write_report

    write_report(run(args), args.json)
    return 0


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


# --- the servers under test ------------------------------------------------------------------
def facecast_command() -> list[str]:
    """``facecast`` next to this interpreter (a venv's console script), else ``-m server.cli``."""
    script = Path(sys.executable).with_name("facecast")
    return [str(script)] if script.exists() else [sys.executable, "-m", "server.cli"]


@dataclass
class FacecastProcess:
    """``facecast serve --host 127.0.0.1 --port 0 ...`` as a child process."""

    extra: Sequence[str]
    proc: subprocess.Popen[str] | None = None
    port: int = 0
    log: list[str] = field(default_factory=list)

    def start(self, timeout: float = SERVER_START_TIMEOUT) -> None:
        cmd = [*facecast_command(), "serve", "--host", HOST, "--port", "0", *self.extra]
        # Every load-generator connection comes from 127.0.0.1: lift the per-address cap.
        env = {**os.environ, "FACECAST_MAX_CONNECTIONS_PER_HOST": "0"}

        def serving(line: str) -> bool:
            match = _URL_RE.search(line)
            if match:
                self.port = int(match.group(1))
            return match is not None

        self.proc = spawn_logged(
            cmd, env, log=self.log, ready=serving, timeout=timeout, name="facecast-serve-log"
        )
        if not self.port:
            self.stop()
            tail = "\n".join(self.log[-20:])
            raise RuntimeError(f"facecast serve did not start within {timeout:g} s:\n{tail}")

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def stop(self) -> None:
        stop_gracefully(self.proc, 15.0)


@dataclass
class RawProcess:
    """The raw ``broadcast()`` reference (:mod:`server.bench_fanout_raw`) in a spawn process."""

    payloads: list[bytes]
    codec: str
    relay: bool = False
    """True: the sessions reference (:func:`server.bench_fanout_raw.raw_relay_main`)."""
    proc: Any = None
    stop_event: Any = None
    port: int = 0

    def start(self, max_seconds: float) -> None:
        from .bench_fanout_raw import raw_relay_main, raw_server_main

        ctx = mp.get_context("spawn")
        out = ctx.Queue()
        self.stop_event = ctx.Event()
        self.proc = ctx.Process(
            target=raw_relay_main if self.relay else raw_server_main,
            args=(self.payloads, self.codec, FPS, out, self.stop_event, max_seconds),
            name="raw-broadcast",
            daemon=True,
        )
        self.proc.start()
        try:
            msg = out.get(timeout=30.0)
        except queue_module.Empty:
            self.stop()
            raise RuntimeError("the raw broadcast() server did not report its port") from None
        if msg.get("kind") != "port":
            self.stop()
            raise RuntimeError(f"the raw broadcast() server failed: {msg.get('error')}")
        self.port = int(msg["port"])

    @property
    def pid(self) -> int:
        return int(self.proc.pid)

    def stop(self) -> None:
        if self.proc is None:
            return
        self.stop_event.set()
        self.proc.join(10.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5.0)


# --- inputs ----------------------------------------------------------------------------------
def demo_wire_frames(count: int = 360) -> tuple[dict[str, Any], ...]:
    """The built-in demo animation (12 s at 30 fps) as ``fap`` wire maps without ``n``/``t``."""
    from protocol.messages import FapMessage, to_wire

    from .demo_animation import DemoAnimation

    animation = DemoAnimation(FPS)
    frames = []
    for i in range(count):
        wire = to_wire(FapMessage(animation.frame(i)))
        wire.pop("n", None)
        wire.pop("t", None)
        frames.append(wire)
    return tuple(frames)


def ten_k_face(directory: Path, vertices: int = TEN_K) -> tuple[Path, Path, int]:
    """The demo face subdivided to ``vertices`` vertices, as ``face10k.ply`` + FDP JSON.

    Two full midpoint subdivisions (468 → 6,990 vertices), then a third over the faces nearest
    the centre, as many as reach ``vertices``. Subdivision appends vertices, so the demo FDP's
    vertex indices (and rigid parts) are unchanged. Returns (mesh, fdp, vertex count).
    """
    import trimesh
    import trimesh.remesh

    from .demo import demo_fdp, demo_mesh
    from .fdp import save_fdp

    subdivide: Callable[..., tuple[Any, Any]] = trimesh.remesh.subdivide
    mesh = demo_mesh()
    fdp = demo_fdp(mesh)
    v, f = mesh.vertices, mesh.faces
    while True:
        nv, nf = subdivide(v, f)
        if len(nv) > vertices:
            break
        v, f = nv, nf
    centroids = v[f].mean(axis=1)
    order = np.argsort(np.linalg.norm(centroids - centroids.mean(axis=0), axis=1))
    lo, hi = 0, len(f)
    while lo < hi:  # the fewest faces whose subdivision reaches the target
        k = (lo + hi) // 2
        if len(subdivide(v, f, face_index=order[:k])[0]) < vertices:
            lo = k + 1
        else:
            hi = k
    v, f = subdivide(v, f, face_index=order[:lo])
    directory.mkdir(parents=True, exist_ok=True)
    mesh_path = directory / "face10k.ply"
    fdp_path = directory / "face10k.fdp.json"
    trimesh.Trimesh(v, f, process=False).export(mesh_path)
    save_fdp(fdp, fdp_path)
    return mesh_path, fdp_path, len(v)


async def capture_payloads(
    port: int, session: str, frames: Sequence[dict[str, Any]], codec: str, count: int = 60
) -> tuple[list[bytes], int]:
    """Payloads (``d``) of ``count`` consecutive delta frames one facecast viewer receives.

    Returns (payloads, whole message bytes of the last one).
    """
    import msgpack
    from websockets.asyncio.client import connect
    from websockets.typing import Subprotocol

    from protocol.messages import (
        SUBPROTOCOL,
        Codec,
        DeltaFrame,
        SourceHello,
        ViewerHello,
        decode,
        encode,
    )

    base = f"ws://{HOST}:{port}"
    proto = [Subprotocol(SUBPROTOCOL)]
    payloads: list[bytes] = []
    size = 0
    async with asyncio.timeout(30.0):
        async with (
            connect(f"{base}/ws/source", subprotocols=proto, compression=None) as source,
            connect(f"{base}/ws/viewer", subprotocols=proto, compression=None) as viewer,
        ):
            await source.send(encode(SourceHello(session, FPS)))
            await source.recv()  # welcome
            await viewer.send(encode(ViewerHello(session, codec=Codec(codec))))

            async def publish() -> None:
                start = time.monotonic()
                for n in range(10 * count):
                    wire = dict(frames[n % len(frames)], n=n, t=time.time())
                    await source.send(msgpack.packb(wire, use_bin_type=True))
                    await asyncio.sleep(max(0.0, start + (n + 1) / FPS - time.monotonic()))

            sender = asyncio.create_task(publish())
            try:
                while len(payloads) < count:
                    data = await viewer.recv()
                    assert isinstance(data, bytes)
                    msg = decode(data)
                    if isinstance(msg, DeltaFrame):
                        payloads.append(msg.payload)
                        size = len(data)
            finally:
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await sender
    return payloads, size


# --- one step --------------------------------------------------------------------------------
def _auto_processes(viewers: int) -> int:
    return min(8, max(2, math.ceil(viewers / 500)))


def _deal(items: Sequence[str], parts: int) -> list[tuple[str, ...]]:
    return [tuple(items[i::parts]) for i in range(parts)]


@dataclass(frozen=True, slots=True)
class Step:
    """One measured configuration: who connects to which server, for how long."""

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


async def run_step(step: Step, progress: Progress) -> dict[str, Any]:
    """Connect, warm up, measure one window, collect: the step's summary (see ``_summary``)."""
    import psutil

    n = len(step.viewers)
    parts = step.processes or _auto_processes(n)
    parts = max(1, min(parts, max(n, len(step.sources), 1)))
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    window = ctx.Array("d", [math.inf, math.inf], lock=False)
    stop = ctx.Event()
    connect_budget = 20.0 + n / 100.0
    max_seconds = connect_budget + step.warmup + step.seconds + 30.0
    workers = []
    viewer_shares = _deal(step.viewers, parts)
    source_shares = _deal(step.sources, parts)
    for i in range(parts):
        cfg = WorkerConfig(
            worker=i,
            host=HOST,
            port=step.port,
            viewers=viewer_shares[i],
            sources=source_shares[i],
            frames=step.frames,
            mesh=step.mesh,
            codec=step.codec,
            compact=step.compact,
            fps=FPS,
            phase=i / parts,
            max_seconds=max_seconds,
        )
        proc = ctx.Process(
            target=worker_main, args=(cfg, out, window, stop), name=f"fanout-{i}", daemon=True
        )
        proc.start()
        workers.append(proc)
    server = psutil.Process(step.pid)
    latest: dict[int, dict[str, Any]] = {}
    results: dict[int, dict[str, Any]] = {}
    errors: list[str] = []

    def drain() -> None:
        while True:
            try:
                msg = out.get_nowait()
            except queue_module.Empty:
                return
            if msg["kind"] == "progress":
                latest[msg["worker"]] = msg
            elif msg["kind"] == "result":
                results[msg["worker"]] = msg
            else:
                errors.append(f"worker {msg['worker']}: {msg['error']}")

    loop = asyncio.get_running_loop()
    server_cpu: list[float] = []
    try:
        started = loop.time()
        last_note = started
        while True:  # connecting
            await asyncio.sleep(0.2)
            drain()
            streaming = sum(p["streaming"] for p in latest.values())
            src = sum(p["sources"] for p in latest.values())
            if streaming >= n and src >= len(step.sources) and len(latest) == parts:
                break
            if errors or loop.time() - started > connect_budget:
                errors.append(f"only {streaming}/{n} viewers streaming after connecting")
                break
            if loop.time() - last_note > 2.0:
                last_note = loop.time()
                progress(f"  [{step.label}] connecting: {streaming}/{n} viewers streaming")
        await asyncio.sleep(step.warmup)
        t0 = time.time() + 0.3
        t1 = t0 + step.seconds
        window[0], window[1] = t0, t1
        await asyncio.sleep(max(0.0, t0 - time.time()))
        c0 = server.cpu_times()
        m0 = psutil.cpu_times()
        w0 = time.time()
        next_sample, last_cpu, last_t = w0 + 1.0, c0.user + c0.system, w0
        while time.time() < t1:
            await asyncio.sleep(max(0.0, min(next_sample, t1) - time.time()))
            now = time.time()
            if now >= next_sample:
                ct = server.cpu_times()
                total = ct.user + ct.system
                server_cpu.append(100.0 * (total - last_cpu) / (now - last_t))
                last_cpu, last_t, next_sample = total, now, next_sample + 1.0
        c1 = server.cpu_times()
        m1 = psutil.cpu_times()
        w1 = time.time()
        stop.set()
        deadline = loop.time() + 30.0
        while len(results) + len(errors) < parts and loop.time() < deadline:
            await asyncio.sleep(0.1)
            drain()
    finally:
        stop.set()
        for proc in workers:
            await asyncio.to_thread(proc.join, 10.0)
            if proc.is_alive():
                proc.terminate()
                await asyncio.to_thread(proc.join, 5.0)
        drain()
        out.close()
    cpu_s = (c1.user + c1.system) - (c0.user + c0.system)
    summary = _summary(step, [results[i] for i in sorted(results)], errors)
    frames = summary["frames"]
    wall = w1 - w0
    busy = (sum(m1) - m1.idle - m1.iowait) - (sum(m0) - m0.idle - m0.iowait)
    clients = sum(c["cpu_pct"] for c in summary["clients"]) / 100.0
    others = busy / wall - cpu_s / wall - clients
    summary["machine"] = {
        "busy_cores": round(busy / wall, 2),
        "other_processes_cores": round(max(0.0, others), 2),
        "load_average_1m": round(os.getloadavg()[0], 2),
    }
    if others > 0.25:
        summary["warnings"].append(
            f"other processes used {others:.2f} cores of {os.cpu_count()} during the window: "
            "latency and fps of this step are pessimistic"
        )
    summary["server"] = {
        "cpu_s": round(cpu_s, 4),
        "cores": round(cpu_s / (w1 - w0), 3),
        "cpu_pct_per_s_max": round(max(server_cpu, default=0.0), 1),
        "cpu_us_per_frame": round(1e6 * cpu_s / frames, 2) if frames else None,
        # kernel time is mostly the socket syscalls, which no user-space change removes
        "system_share": round((c1.system - c0.system) / cpu_s, 3) if cpu_s > 0 else None,
        "threads": server.num_threads(),
    }
    return summary


def _pct(values: np.ndarray[Any, Any], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if len(values) else None


def _summary(step: Step, results: list[dict[str, Any]], errors: list[str]) -> dict[str, Any]:
    n = len(step.viewers)
    fps = np.array([f for r in results for f in r["fps"]], dtype=np.float64)
    gaps = np.array([g for r in results for g in r["gaps"]], dtype=np.int64)
    frames = int(sum(sum(r["frames"]) for r in results))
    lat = (
        np.concatenate([np.frombuffer(r["latencies"], dtype=np.float64) for r in results]) * 1e3
        if results
        else np.zeros(0)
    )
    connected = int(sum(r["connected"] for r in results))
    no_gap = float(np.mean(gaps == 0)) if len(gaps) else 0.0
    median = float(np.median(fps)) if len(fps) else 0.0
    warnings = []
    for r in results:
        if r["cpu_max_pct"] > WORKER_CPU_WARN:
            warnings.append(
                f"load worker {r['worker']} at {r['cpu_max_pct']:.0f}% of a core (mean "
                f"{r['cpu_pct']:.0f}%): the client may limit this step"
            )
        errors.extend(f"worker {r['worker']}: {e} (x{c})" for e, c in r["errors"].items())
    per_session: dict[str, float] = {}
    for r in results:
        for session, f in zip(r["sessions"], r["fps"], strict=True):
            per_session[session] = min(f, per_session.get(session, math.inf))
    held = bool(median >= HELD_FPS and connected >= HELD_FRACTION * n and no_gap >= HELD_FRACTION)
    return {
        "label": step.label,
        "viewers": n,
        "sources": len(step.sources),
        "connected": connected,
        "window_s": step.seconds,
        "frames": frames,
        "fps_median": round(median, 3),
        "fps_p5": _pct(fps, 5),
        "fps_min": round(float(fps.min()), 3) if len(fps) else None,
        "viewers_without_gap": round(no_gap, 4),
        "gaps_total": int(gaps.sum()) if len(gaps) else 0,
        "latency_ms": {
            "p50": _pct(lat, 50),
            "p95": _pct(lat, 95),
            "p99": _pct(lat, 99),
            "max": round(float(lat.max()), 3) if len(lat) else None,
            "samples": len(lat),
        },
        "bytes_per_frame": round(sum(r["bytes"] for r in results) / frames, 1) if frames else 0,
        "sessions_min_fps": round(min(per_session.values()), 3) if per_session else None,
        "sessions_below_held": sum(1 for f in per_session.values() if f < HELD_FPS),
        "source_frames": int(sum(r["source_frames"] for r in results)),
        "source_late_ticks": int(sum(r["source_late"] for r in results)),
        "clients": [
            {
                "worker": r["worker"],
                "viewers": r["viewers"],
                "sources": r["sources"],
                "cpu_pct": round(r["cpu_pct"], 1),
                "cpu_max_pct": round(r["cpu_max_pct"], 1),
            }
            for r in results
        ],
        "held": held,
        "warnings": warnings,
        "errors": errors[:10],
    }


def _line(s: dict[str, Any]) -> str:
    lat = s["latency_ms"]
    srv = s.get("server", {})
    clients = "/".join(f"{c['cpu_pct']:.0f}" for c in s["clients"])
    return (
        f"  [{s['label']}] {'HELD' if s['held'] else 'not held'}: fps median {s['fps_median']:.2f}"
        f" min {s['fps_min']}, no-gap {100 * s['viewers_without_gap']:.1f}%, latency p50/p99 "
        f"{lat['p50']}/{lat['p99']} ms, server {srv.get('cores')} cores "
        f"{srv.get('cpu_us_per_frame')} us/frame, clients {clients}% cpu"
    )


# --- the benchmark ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Plan:
    """The checked run parameters: viewer counts, session counts, window seconds."""

    steps: tuple[int, ...]
    sessions: tuple[int, ...]
    seconds: float


def check_args(args: argparse.Namespace) -> Plan:
    """The run's plan from ``args``, or :class:`~server.errors.BenchError` naming the option
    that is out of range (checked before any server or load process starts)."""
    from .errors import BenchError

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


async def _run(args: argparse.Namespace, progress: Progress) -> dict[str, Any]:
    quick = bool(args.quick)
    plan_args = check_args(args)
    steps, sessions_steps, seconds = plan_args.steps, plan_args.sessions, plan_args.seconds
    notes: list[str] = [
        "one machine: source stamps and viewer receipt both read time.time() on the same clock",
        "server CPU = psutil user+system seconds of the server process (all threads) over the "
        "window / frames the viewers counted in it",
        "facecast frames come from a live source (decode, rate check, deform, encode per frame); "
        "the raw reference only packs a delta map around a recorded payload and broadcast()s it",
    ]
    frames = demo_wire_frames()
    tmp = Path(tempfile.mkdtemp(prefix="facecast-bench-fanout-"))
    report: dict[str, Any] = {
        "config": {
            "quick": quick,
            "steps": list(steps),
            "sessions": list(sessions_steps),
            "seconds": seconds,
            "warmup": args.warmup,
            "codec": args.codec,
            "fps": FPS,
            "sessions_codecs": list(args.sessions_codec),
            "cpus": os.cpu_count(),
            # both servers run on the loop `facecast serve` picks by default
            "event_loop": "asyncio" if loop_factory("auto") is None else "uvloop",
        },
        "goals": GOALS,
        "anchors": ANCHORS,
    }
    common = ("--cache-dir", str(tmp / "cache"), "--log-level", "warning")
    facecast = FacecastProcess(common)
    raw: RawProcess | None = None
    try:
        progress("fanout: starting facecast serve (demo face)")
        await asyncio.to_thread(facecast.start)
        payloads, message_bytes = await capture_payloads(facecast.port, "rec", frames, args.codec)
        progress(
            f"fanout: recorded {len(payloads)} {args.codec} payloads "
            f"({np.mean([len(p) for p in payloads]):.0f} B mean, message {message_bytes} B)"
        )
        report["payload"] = {
            "codec": args.codec,
            "frames": len(payloads),
            "payload_bytes_mean": round(float(np.mean([len(p) for p in payloads])), 1),
            "message_bytes": message_bytes,
        }
        if not args.skip_raw:
            raw = RawProcess(payloads, args.codec)
            await asyncio.to_thread(raw.start, 3600.0)
        fc_steps: list[dict[str, Any]] = []
        raw_steps: list[dict[str, Any]] = []
        at = int(args.latency_viewers)
        plan = steps if at in steps else (at, *steps)
        for count in plan:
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
                    seconds=seconds,
                    warmup=args.warmup,
                    processes=args.processes,
                ),
                progress,
            )
            progress(_line(fc))
            fc_steps.append(fc)
            if raw is not None:
                rs = await run_step(
                    Step(
                        f"raw {count}",
                        raw.port,
                        raw.pid,
                        ("raw",) * count,
                        codec=args.codec,
                        seconds=seconds,
                        warmup=args.warmup,
                        processes=args.processes,
                    ),
                    progress,
                )
                progress(_line(rs))
                raw_steps.append(rs)
        report["cpu_per_frame"] = _cpu_table(fc_steps, raw_steps)
        held_steps = [s for s in fc_steps if s["viewers"] in steps]
        held = [s["viewers"] for s in held_steps if s["held"]]
        raw_held = [s["viewers"] for s in raw_steps if s["held"] and s["viewers"] in steps]
        report["viewers_held_30fps"] = {
            "criterion": f"median fps >= {HELD_FPS}, >= 99 % connected, >= 99 % without gaps",
            "max_held": max(held, default=None),
            "raw_max_held": max(raw_held, default=None) if raw is not None else None,
            "goal": GOALS["viewers_held_min"],
            "met": bool(held) and max(held) >= GOALS["viewers_held_min"],
            "steps": [_brief(s) for s in held_steps],
            "raw_steps": [_brief(s) for s in raw_steps if s["viewers"] in steps],
        }
        at100 = next(s for s in fc_steps if s["viewers"] == at)
        raw100 = next((s for s in raw_steps if s["viewers"] == at), None)
        p99 = at100["latency_ms"]["p99"]
        report["latency_100"] = {
            **{k: at100["latency_ms"][k] for k in ("p50", "p95", "p99", "max", "samples")},
            "viewers": at,
            "unit": "ms",
            "basis": "source time.time() stamp -> viewer time.time() at receipt",
            "raw": None if raw100 is None else raw100["latency_ms"],
            "goal_p99_ms": GOALS["latency_p99_ms_max"],
            "met": p99 is not None and p99 <= GOALS["latency_p99_ms_max"],
        }
        for s in fc_steps + raw_steps:
            notes.extend(f"{s['label']}: {w}" for w in s["warnings"])
    finally:
        if raw is not None:
            await asyncio.to_thread(raw.stop)
        await asyncio.to_thread(facecast.stop)
    try:
        if not args.skip_sessions:
            report["sessions_10k_per_core"] = {
                codec: await _sessions(
                    args, codec, tmp, frames, sessions_steps, seconds, common, progress, notes
                )
                for codec in args.sessions_codec
            }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    report["notes"] = notes
    return report


def _brief(s: dict[str, Any]) -> dict[str, Any]:
    keep = (
        "viewers",
        "connected",
        "fps_median",
        "fps_p5",
        "fps_min",
        "viewers_without_gap",
        "gaps_total",
        "latency_ms",
        "bytes_per_frame",
        "held",
        "server",
        "clients",
        "errors",
    )
    return {k: s[k] for k in keep}


def _cpu_table(fc: list[dict[str, Any]], raw: list[dict[str, Any]]) -> dict[str, Any]:
    rows = []
    for f in fc:
        r = next((x for x in raw if x["viewers"] == f["viewers"]), None)
        fu = f["server"]["cpu_us_per_frame"]
        ru = None if r is None else r["server"]["cpu_us_per_frame"]
        rows.append(
            {
                "viewers": f["viewers"],
                "facecast_us": fu,
                "raw_us": ru,
                "ratio": round(fu / ru, 3) if fu and ru else None,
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


async def _sessions(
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
    progress("fanout: building the 10k-vertex face")
    mesh_path, fdp_path, vertices = await asyncio.to_thread(ten_k_face, tmp / "face10k")
    server = FacecastProcess(
        (*common, "--no-demo", "--mesh", str(mesh_path), "--fdp", str(fdp_path))
    )
    results: list[dict[str, Any]] = []
    relayed: dict[int, dict[str, Any]] = {}
    compact = codec == "compact"
    relay = RawProcess([], "fap", relay=True) if compact and not args.skip_raw else None
    try:
        progress(f"fanout: starting facecast serve with the {vertices}-vertex face")
        await asyncio.to_thread(server.start)
        if relay is not None:
            await asyncio.to_thread(relay.start, 3600.0)
        misses = 0
        for count in sorted(counts):
            names = tuple(f"s{count}-{k}" for k in range(count))
            step = await run_step(
                Step(
                    f"10k x {count} sessions",
                    server.port,
                    server.pid,
                    names,
                    names,
                    frames,
                    mesh=mesh_path.stem,
                    codec="q16z" if compact else codec,
                    compact=compact,
                    seconds=seconds,
                    warmup=args.warmup,
                    processes=2,
                ),
                progress,
            )
            step["held"] = _sessions_held(step, count)
            progress(_line(step) + f"; slowest session {step['sessions_min_fps']} fps")
            results.append(step)
            notes.extend(f"{step['label']}: {w}" for w in step["warnings"])
            if relay is not None:
                ref = await run_step(
                    Step(
                        f"raw relay x {count} sessions",
                        relay.port,
                        relay.pid,
                        names,
                        names,
                        frames,
                        codec="q16z",
                        compact=True,
                        seconds=seconds,
                        warmup=args.warmup,
                        processes=2,
                    ),
                    progress,
                )
                ref["held"] = _sessions_held(ref, count)
                progress(_line(ref))
                relayed[count] = ref
            misses = 0 if step["held"] else misses + 1
            if misses >= 2:
                break
    finally:
        if relay is not None:
            await asyncio.to_thread(relay.stop)
        await asyncio.to_thread(server.stop)
    held = [s for s in results if s["held"]]
    best = max(held, key=lambda s: s["sources"]) if held else None
    cores = None if best is None else float(best["server"]["cores"])
    us = None if best is None else best["server"]["cpu_us_per_frame"]
    by_cpu = None if us is None or not us else round(1e6 / (FPS * float(us)), 1)
    ref_best = None if best is None else relayed.get(int(best["sources"]))
    ref_us = None if ref_best is None else ref_best["server"]["cpu_us_per_frame"]
    return {
        "vertices": vertices,
        "codec": codec,
        "criterion": f"every session's viewer >= {HELD_FPS} fps",
        "max_sessions_held": None if best is None else best["sources"],
        "server_cores_at_max": cores,
        "held_per_process": None if best is None else best["sources"],
        "us_per_session_frame": us,
        "per_core": by_cpu,
        "per_core_basis": "1 s / (30 x server CPU per session-frame) at the largest step held: "
        "the sessions one fully used core carries (the step itself used `server_cores_at_max`; "
        "this machine's 2 cores also run the load generators, so no step can use a whole core)",
        "raw_relay_us_per_session_frame": ref_us,
        "ratio_to_raw_relay": None if not us or not ref_us else round(float(us) / ref_us, 2),
        "raw_relay_per_core": None if not ref_us else round(1e6 / (FPS * float(ref_us)), 1),
        "note": "faces above offload_vertices (5,000) deform on the hub's 2 worker threads; "
        "compact sessions do not deform on the server (the viewer does)",
        "goal": GOALS["sessions_10k_per_core_min"],
        "met": by_cpu is not None and by_cpu >= GOALS["sessions_10k_per_core_min"],
        "steps": [_session_row(s, relayed.get(int(s["sources"]))) for s in results],
    }


def _sessions_held(step: dict[str, Any], count: int) -> bool:
    return bool(step["connected"] >= count and step["sessions_below_held"] == 0)


def _session_row(s: dict[str, Any], ref: dict[str, Any] | None) -> dict[str, Any]:
    row = {
        "sessions": s["sources"],
        "held": s["held"],
        "sessions_min_fps": s["sessions_min_fps"],
        "sessions_below_held": s["sessions_below_held"],
        "fps_median": s["fps_median"],
        "latency_ms": s["latency_ms"],
        "bytes_per_frame": s["bytes_per_frame"],
        "server": s["server"],
        "clients": s["clients"],
        "errors": s["errors"],
    }
    if ref is not None:
        row["raw_relay"] = {
            "held": ref["held"],
            "sessions_min_fps": ref["sessions_min_fps"],
            "latency_ms": ref["latency_ms"],
            "server": ref["server"],
        }
    return row


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The fan-out report (see the module docstring); progress goes to stderr."""
    check_args(args)  # before the event loop and any process starts
    return asyncio.run(_run(args, _progress))
