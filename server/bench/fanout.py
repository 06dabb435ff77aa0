"""``facecast bench fanout``: facecast's fan-out beside a raw ``websockets`` ``broadcast()``.

One run measures, side by side on the same machine and the same bytes:

1. **Server CPU per delivered frame.** The real server (``facecast serve`` in a subprocess on
   127.0.0.1, port 0, the demo face) with one source publishing the demo animation at 30 fps
   and N viewers on codec q16z, against :mod:`server.bench.fanout_raw`, which gets the same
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

Viewers and sources run in several ``spawn`` processes (:mod:`server.bench.fanout_worker`;
``--processes``, else by viewer count, and 2 for the session steps); each reports its CPU, and a
worker above 80 % of a core, or whose loop saw the window late, is flagged, because then the
*client* may be what limits the figures. Each step also reports what other processes used of
the machine (``machine``). All traffic stays on 127.0.0.1; every loop has a count and a time
bound. ``--quick`` (what ``bench all --quick`` runs) stays well under 90 s.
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

from client.load.held import (
    FRAMES_FRACTION,
    HELD_FPS,
    HELD_FRACTION,
    HeldRule,
    StepFigures,
    held_prefix,
)
from server.bench.child import spawn_logged, stop_gracefully
from server.bench.fanout_worker import STALL_SECONDS, WorkerConfig, worker_main
from server.cli.serve import loop_factory

HOST = "127.0.0.1"
FPS = 30.0
VIEWER_RULE = HeldRule(count_frames=True)
"""A viewer step is held as ``facecast loadtest``'s are (client/load/held.py), the viewers
receiving for the whole window rather than at its end, and gaps and frames counted too."""
SESSION_RULE = HeldRule(every_viewer=True, count_frames=True)
"""A sessions step is held when every session's one viewer holds."""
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


# --- the servers under test ------------------------------------------------------------------
def facecast_command() -> list[str]:
    """``facecast`` next to this interpreter (a venv's console script), else
    ``-m server.cli.main``."""
    script = Path(sys.executable).with_name("facecast")
    return [str(script)] if script.exists() else [sys.executable, "-m", "server.cli.main"]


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
    """The raw ``broadcast()`` reference (:mod:`server.bench.fanout_raw`) in a spawn process."""

    payloads: list[bytes]
    codec: str
    relay: bool = False
    """True: the sessions reference (:func:`server.bench.fanout_raw.raw_relay_main`)."""
    proc: Any = None
    stop_event: Any = None
    port: int = 0

    def start(self, max_seconds: float) -> None:
        from server.bench.fanout_raw import raw_relay_main, raw_server_main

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
    from protocol.messages import FapMessage
    from protocol.wire import to_wire
    from server.hub.demo_source import DemoAnimation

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

    from server.core.demo.face import demo_fdp, demo_mesh
    from server.core.fdp.model import save_fdp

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
    port: int, session: str, frames: Sequence[dict[str, Any]], codec: str
) -> tuple[list[bytes], float]:
    """The payload (``d``) facecast sends for each frame of the cycle ``frames``, in its order.

    A source publishes ``frames`` cycled (at :data:`CAPTURE_FPS`, at most
    :data:`CAPTURE_CYCLES` cycles) and one viewer keeps each delta's payload by its frame
    number modulo ``len(frames)``, until every frame of the cycle has one; a viewer that is
    sent frame ``n`` of a source cycling ``frames`` from 0 gets ``payloads[n % len(frames)]``.

    Returns (payloads, one per frame of ``frames``; the mean bytes of the whole delta messages
    over the cycle).
    """
    import msgpack
    from websockets.asyncio.client import connect
    from websockets.typing import Subprotocol

    from protocol.limits import SUBPROTOCOL
    from protocol.messages import Codec, DeltaFrame, SourceHello, ViewerHello
    from protocol.wire import decode, encode

    base = f"ws://{HOST}:{port}"
    proto = [Subprotocol(SUBPROTOCOL)]
    cycle = len(frames)
    payloads: dict[int, bytes] = {}
    sizes: dict[int, int] = {}
    published = asyncio.Event()
    async with asyncio.timeout(10.0 + CAPTURE_CYCLES * cycle / CAPTURE_FPS):
        async with (
            connect(f"{base}/ws/source", subprotocols=proto, compression=None) as source,
            connect(f"{base}/ws/viewer", subprotocols=proto, compression=None) as viewer,
        ):
            await source.send(encode(SourceHello(session, CAPTURE_FPS)))
            await source.recv()  # welcome
            await viewer.send(encode(ViewerHello(session, codec=Codec(codec))))

            async def publish() -> None:
                start = time.monotonic()
                for n in range(CAPTURE_CYCLES * cycle):
                    wire = dict(frames[n % cycle], n=n, t=time.time())
                    await source.send(msgpack.packb(wire, use_bin_type=True))
                    await asyncio.sleep(max(0.0, start + (n + 1) / CAPTURE_FPS - time.monotonic()))
                published.set()

            sender = asyncio.create_task(publish())
            try:
                while len(payloads) < cycle:
                    # once the source is done, the last frames are due within a second
                    wait = 1.0 if published.is_set() else None
                    try:
                        async with asyncio.timeout(wait):
                            data = await viewer.recv()
                    except TimeoutError:
                        break
                    assert isinstance(data, bytes)
                    msg = decode(data)
                    if isinstance(msg, DeltaFrame):
                        k = msg.number % cycle
                        payloads.setdefault(k, msg.payload)
                        sizes.setdefault(k, len(data))
            finally:
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await sender
    if len(payloads) < cycle:
        raise RuntimeError(
            f"facecast delivered only {len(payloads)} of the {cycle} frames of the demo cycle "
            f"to the recording viewer in {CAPTURE_CYCLES} cycles; is the machine overloaded?"
        )
    return [payloads[k] for k in range(cycle)], float(np.mean(list(sizes.values())))


# --- server CPU ------------------------------------------------------------------------------
def process_cpu_clock(pid: int) -> int:
    """Linux's CPU-time clock id of process ``pid`` (what ``clock_getcpuclockid(3)`` returns).

    The kernel encodes it as the complemented pid shifted left by 3, or'ed with the clock type;
    type 2 (``CPUCLOCK_SCHED``) is the scheduler's runtime of every thread of the process,
    exited threads included, in ns, updated to the instant it is read.
    """
    return ((~pid) << 3) | 2


@dataclass
class CpuClock:
    """CPU seconds one process (all its threads) has used, at the best resolution available.

    ``source`` says which clock: ``"process-cpu-clock"`` (the kernel's per-process CPU clock,
    :func:`process_cpu_clock`, ns) or ``"psutil"`` (user+system from ``/proc/<pid>/stat``,
    counted in clock ticks, 10 ms); ``resolution_s`` its resolution in seconds.
    """

    pid: int
    source: str = "psutil"
    resolution_s: float = 0.01
    _clock: int | None = None

    def __post_init__(self) -> None:
        import psutil

        self._proc = psutil.Process(self.pid)
        if self.pid > 0 and _process_clock_works():
            clock = process_cpu_clock(self.pid)
            try:
                time.clock_gettime(clock)
                self.resolution_s = max(time.clock_getres(clock), 1e-9)
            except OSError:  # gone, or a kernel without per-process clocks: psutil
                return
            self._clock, self.source = clock, "process-cpu-clock"

    def seconds(self) -> float:
        """CPU seconds used so far (a process that has exited keeps its last reading)."""
        if self._clock is not None:
            try:
                return time.clock_gettime(self._clock)
            except OSError:
                self._clock, self.source, self.resolution_s = None, "psutil", 0.01
        t = self._proc.cpu_times()
        return float(t.user + t.system)

    def user_system(self) -> tuple[float, float]:
        """psutil's (user, system) seconds (ticks): only their share is used."""
        t = self._proc.cpu_times()
        return float(t.user), float(t.system)

    def describe(self) -> dict[str, Any]:
        return {"source": self.source, "resolution_s": self.resolution_s}


def _process_clock_works() -> bool:
    """Whether this kernel's per-process CPU clock reads this very process right: its reading
    must bracket ``time.process_time()`` (the same clock, read through its own id)."""
    clock = process_cpu_clock(os.getpid())
    try:
        before = time.clock_gettime(clock)
        mine = time.process_time()
        after = time.clock_gettime(clock)
    except (OSError, OverflowError, ValueError):
        return False
    return before <= mine <= after


# --- one step --------------------------------------------------------------------------------
def _auto_processes(viewers: int) -> int:
    return min(8, max(2, math.ceil(viewers / 500)))


def _deal(items: Sequence[str], parts: int) -> list[tuple[str, ...]]:
    return [tuple(items[i::parts]) for i in range(parts)]


@dataclass(frozen=True, slots=True)
class Step:
    """One measured configuration: who connects to which server, for how long.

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


@dataclass(frozen=True, slots=True)
class Snapshot:
    """What the driver reads at each end of the window (seconds; ``wall`` is Unix time).

    Attributes:
        wall: ``time.time()`` of the reading.
        server: the server's CPU seconds (:class:`CpuClock`).
        server_user, server_system: the same from psutil (ticks), for the kernel's share.
        busy: the machine's user+nice+system+irq+softirq seconds, all cores.
        steal: the machine's steal seconds (the hypervisor running other guests).
        driver: this process's CPU seconds.
        bench: CPU seconds of ``Step.bench_pids`` together.
    """

    wall: float
    server: float
    server_user: float
    server_system: float
    busy: float
    steal: float
    driver: float
    bench: float


def _machine_busy() -> tuple[float, float]:
    """(busy, steal) CPU seconds of the machine since boot, all cores."""
    import psutil

    m = psutil.cpu_times()
    # As bench upload: not sum() minus idle. Guest time is already inside user on Linux, and
    # steal (the hypervisor running someone else) is no work of this machine's processes.
    busy = sum(getattr(m, k, 0.0) for k in ("user", "nice", "system", "irq", "softirq"))
    return float(busy), float(getattr(m, "steal", 0.0))


def _cpu_of(procs: Sequence[Any]) -> float:
    total = 0.0
    for proc in procs:
        with contextlib.suppress(Exception):  # gone: it used nothing more
            t = proc.cpu_times()
            total += t.user + t.system
    return total


def _snapshot(clock: CpuClock, driver: Any, bench: Sequence[Any]) -> Snapshot:
    wall = time.time()
    server = clock.seconds()
    user, system = clock.user_system()
    busy, steal = _machine_busy()
    d = driver.cpu_times()
    return Snapshot(
        wall, server, user, system, busy, steal, float(d.user + d.system), _cpu_of(bench)
    )


def server_figures(
    a: Snapshot, b: Snapshot, frames: int, window: tuple[float, float], clock: CpuClock
) -> dict[str, Any]:
    """The server's CPU over the window [t0, t1) from the readings ``a`` and ``b`` around it.

    The readings fall a little after the window's edges (the driver's loop wakes late), so the
    CPU per frame is the server's CPU *rate* between them times the window's length, over the
    frames counted in the window. ``cpu_s`` is what was read between ``a`` and ``b``.
    """
    t0, t1 = window
    wall = max(b.wall - a.wall, 1e-9)
    cpu_s = b.server - a.server
    in_window = cpu_s / wall * (t1 - t0)
    user_system = (b.server_user - a.server_user) + (b.server_system - a.server_system)
    return {
        "cpu_s": round(cpu_s, 6),
        "wall_s": round(wall, 4),
        "cores": round(cpu_s / wall, 3),
        "cpu_us_per_frame": round(1e6 * in_window / frames, 2) if frames else None,
        # kernel time is mostly the socket syscalls, which no user-space change removes
        "system_share": (
            round((b.server_system - a.server_system) / user_system, 3) if user_system > 0 else None
        ),
        "cpu_clock": clock.source,
        "cpu_resolution_s": clock.resolution_s,
        "sampled_after_edges_ms": [round(1e3 * (a.wall - t0), 1), round(1e3 * (b.wall - t1), 1)],
    }


def machine_figures(a: Snapshot, b: Snapshot, clients_cores: float) -> dict[str, Any]:
    """Cores the machine was busy between ``a`` and ``b``, and how many of them were not this
    benchmark's: busy minus the server, the load workers (``clients_cores``, their own CPU
    measurement), this driver and the other benchmark processes; steal reported apart."""
    wall = max(b.wall - a.wall, 1e-9)
    busy = (b.busy - a.busy) / wall
    mine = ((b.server - a.server) + (b.driver - a.driver) + (b.bench - a.bench)) / wall
    mine += clients_cores
    return {
        "busy_cores": round(busy, 2),
        "bench_cores": round(mine, 2),
        "other_processes_cores": round(max(0.0, busy - mine), 2),
        "steal_cores": round(max(0.0, (b.steal - a.steal) / wall), 2),
        "load_average_1m": round(os.getloadavg()[0], 2),
    }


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
    max_seconds = connect_budget + step.warmup + ARM_LEAD + step.seconds + 30.0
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
    clock = CpuClock(step.pid)
    driver = psutil.Process()
    bench: list[Any] = []
    for pid in step.bench_pids:
        with contextlib.suppress(psutil.Error):
            bench.append(psutil.Process(pid))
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
        # Viewers read the window per message, so arming ahead is for the workers' CPU timing
        # and their armed_at report, which tells a stalled load worker.
        t0 = time.time() + ARM_LEAD
        t1 = t0 + step.seconds
        window[0], window[1] = t0, t1
        await asyncio.sleep(max(0.0, t0 - time.time()))
        s0 = _snapshot(clock, driver, bench)
        next_sample, last_cpu, last_t = s0.wall + 1.0, s0.server, s0.wall
        while time.time() < t1:
            await asyncio.sleep(max(0.0, min(next_sample, t1) - time.time()))
            now = time.time()
            if now >= next_sample:
                total = clock.seconds()
                server_cpu.append(100.0 * (total - last_cpu) / (now - last_t))
                last_cpu, last_t, next_sample = total, now, next_sample + 1.0
        s1 = _snapshot(clock, driver, bench)
        stop.set()
        deadline = loop.time() + 30.0
        while len(results) + len(errors) < parts and loop.time() < deadline:
            await asyncio.sleep(0.1)
            drain()
    finally:
        stop.set()
        killed = []
        for i, proc in enumerate(workers):
            await asyncio.to_thread(proc.join, 10.0)
            if proc.is_alive():
                proc.terminate()
                await asyncio.to_thread(proc.join, 5.0)
                killed.append(i)
        if killed:
            # A worker killed mid-write leaves half a message in the queue's pipe, and reading
            # it would wait forever (this process holds the write end too): what the others
            # sent was drained above; the killed ones are errors.
            errors.extend(f"worker {i}: did not stop within 10 s; terminated" for i in killed)
            out.cancel_join_thread()
        else:
            drain()
        out.close()
    summary = _summary(step, [results[i] for i in sorted(results)], errors, (t0, t1))
    clients = sum(c["cpu_pct"] for c in summary["clients"]) / 100.0
    machine = machine_figures(s0, s1, clients)
    summary["machine"] = machine
    others = machine["other_processes_cores"]
    if others > 0.25:
        summary["warnings"].append(
            f"other processes used {others:.2f} cores of {os.cpu_count()} during the window: "
            "latency and fps of this step are pessimistic"
        )
    if machine["steal_cores"] > 0.1:
        summary["warnings"].append(
            f"the hypervisor stole {machine['steal_cores']:.2f} cores during the window"
        )
    summary["server"] = server_figures(s0, s1, summary["frames"], (t0, t1), clock)
    summary["server"]["cpu_pct_per_s_max"] = round(max(server_cpu, default=0.0), 1)
    with contextlib.suppress(psutil.Error):
        summary["server"]["threads"] = psutil.Process(step.pid).num_threads()
    late = max(s0.wall - t0, s1.wall - t1)
    if late > SAMPLE_LATE_WARN:
        summary["warnings"].append(
            f"the driver read the server's CPU {1e3 * late:.0f} ms after a window edge: "
            "its CPU per frame assumes a steady rate over that time"
        )
    return summary


def _pct(values: np.ndarray[Any, Any], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if len(values) else None


def _summary(
    step: Step,
    results: list[dict[str, Any]],
    errors: list[str],
    window: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """One step's figures from its workers' results (:mod:`server.bench.fanout_worker`).

    ``window`` (Unix s, [t0, t1)) is what the parent armed; a worker whose loop first saw it
    after t0 is flagged (``workers_armed_late``). ``connected`` counts the viewers still
    connected and receiving at the window's end (as ``facecast loadtest``), ``whole_window``
    those receiving for all of it, which ``held`` requires of 99 % (see the module docstring).
    """
    n = len(step.viewers)
    window_s = step.seconds
    fps = np.array([f for r in results for f in r["fps"]], dtype=np.float64)
    gaps = np.array([g for r in results for g in r["gaps"]], dtype=np.int64)
    frames = int(sum(sum(r["frames"]) for r in results))
    expected = n * FPS * window_s
    lat = (
        np.concatenate([np.frombuffer(r["latencies"], dtype=np.float64) for r in results]) * 1e3
        if results
        else np.zeros(0)
    )
    connected = int(sum(r["connected"] for r in results))
    whole = int(sum(r["whole_window"] for r in results))
    no_gap = float(np.mean(gaps == 0)) if len(gaps) else 0.0
    median = float(np.median(fps)) if len(fps) else 0.0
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
        errors.extend(f"worker {r['worker']}: {e} (x{c})" for e, c in r["errors"].items())
    per_session: dict[str, float] = {}
    for r in results:
        for session, f in zip(r["sessions"], r["fps"], strict=True):
            per_session[session] = min(f, per_session.get(session, math.inf))
    figures = StepFigures(
        n, whole, fps_median=median, without_gap=no_gap, frames=frames, frames_due=expected
    )
    held = VIEWER_RULE.holds(figures)
    return {
        "label": step.label,
        "viewers": n,
        "sources": len(step.sources),
        "connected": connected,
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
        "latency_ms": {
            "p50": _pct(lat, 50),
            "p95": _pct(lat, 95),
            "p99": _pct(lat, 99),
            "max": round(float(lat.max()), 3) if len(lat) else None,
            "samples": len(lat),
        },
        "latencies_lost": int(sum(r["latencies_lost"] for r in results)),
        "bytes_per_frame": round(sum(r["bytes"] for r in results) / frames, 1) if frames else 0,
        "sessions_min_fps": round(min(per_session.values()), 3) if per_session else None,
        "sessions_below_held": sum(1 for f in per_session.values() if f < HELD_FPS),
        "source_frames": int(sum(r["source_frames"] for r in results)),
        "source_late_ticks": int(sum(r["source_late"] for r in results)),
        "workers_armed_late": armed_late,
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
        f"  [{s['label']}] {'HELD' if s['held'] else 'not held'}: {s['whole_window']}/"
        f"{s['viewers']} receiving all window, fps median {s['fps_median']:.2f}"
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


async def _run(args: argparse.Namespace, progress: Progress) -> dict[str, Any]:
    quick = bool(args.quick)
    plan_args = check_args(args)
    steps, sessions_steps, seconds = plan_args.steps, plan_args.sessions, plan_args.seconds
    notes: list[str] = [
        "one machine: source stamps and viewer receipt both read time.time() on the same clock",
        "server CPU = the server process's CPU time (all threads; `cpu_clock`) over the window "
        "/ frames the viewers counted in it",
        "facecast frames come from a live source (decode, rate check, deform, encode per frame); "
        "the raw reference gets the same paced source, unpacks each frame for its number and "
        "stamp, packs a delta map around the payload facecast sent for that frame and "
        "broadcast()s it",
    ]
    frames = demo_wire_frames()
    clock = CpuClock(os.getpid())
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
        report["payload"] = {
            "codec": args.codec,
            "frames": len(payloads),
            "cycle_frames": len(frames),
            "payload_bytes_mean": round(float(np.mean([len(p) for p in payloads])), 1),
            "message_bytes_mean": round(message_bytes, 1),
            "phase": "the raw reference answers source frame n with the payload facecast sent "
            f"for frame n mod {len(frames)}, as facecast's source cycles the same frames",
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
                    bench_pids=() if raw is None else (raw.pid,),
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
                        ("raw",),
                        frames,
                        codec=args.codec,
                        seconds=seconds,
                        warmup=args.warmup,
                        processes=args.processes,
                        bench_pids=(facecast.pid,),
                    ),
                    progress,
                )
                progress(_line(rs))
                raw_steps.append(rs)
        report["cpu_per_frame"] = _cpu_table(fc_steps, raw_steps)
        held_steps = [s for s in fc_steps if s["viewers"] in steps]
        ramp_raw = [s for s in raw_steps if s["viewers"] in steps]
        max_held = held_prefix(held_steps, "viewers")
        report["viewers_held_30fps"] = {
            "criterion": report["criteria"]["held"],
            "max_held": max_held,
            "max_held_basis": "the largest N such that every step <= N held",
            "max_held_any": max((s["viewers"] for s in held_steps if s["held"]), default=None),
            "raw_max_held": held_prefix(ramp_raw, "viewers") if raw is not None else None,
            "goal": GOALS["viewers_held_min"],
            "met": max_held is not None and max_held >= GOALS["viewers_held_min"],
            "steps": [_brief(s) for s in held_steps],
            "raw_steps": [_brief(s) for s in ramp_raw],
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
            "raw_basis": "source time.time() stamp -> viewer time.time() at receipt (the raw "
            "reference forwards the paced source's stamp)",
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


_BRIEF_KEYS = (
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


def _brief(s: dict[str, Any]) -> dict[str, Any]:
    return {k: s[k] for k in _BRIEF_KEYS}


def _cpu_table(fc: list[dict[str, Any]], raw: list[dict[str, Any]]) -> dict[str, Any]:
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
    processes = args.processes or SESSION_PROCESSES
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
                    processes=processes,
                    bench_pids=() if relay is None else (relay.pid,),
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
                        processes=processes,
                        bench_pids=(server.pid,),
                    ),
                    progress,
                )
                ref["held"] = _sessions_held(ref, count)
                progress(_line(ref))
                relayed[count] = ref
                notes.extend(f"{ref['label']}: {w}" for w in ref["warnings"])
            misses = 0 if step["held"] else misses + 1
            if misses >= 2:
                break
    finally:
        if relay is not None:
            await asyncio.to_thread(relay.stop)
        await asyncio.to_thread(server.stop)
    return _sessions_report(codec, vertices, results, relayed)


def _sessions_report(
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
        "steps": [_session_row(s, relayed.get(int(s["sources"]))) for s in results],
    }


def _sessions_held(step: dict[str, Any], count: int) -> bool:
    """Every one of the ``count`` sessions held: its viewer received >= HELD_FPS over the
    window and all of it, the frames due arrived, and (as for the viewer ramp) >= HELD_FRACTION
    of the viewers saw no frame-number gap: a session whose frames the server dropped is not
    one it carries (see the module docstring)."""
    figures = StepFigures(
        count,
        step["whole_window"],
        below_held=step["sessions_below_held"],
        without_gap=step["viewers_without_gap"],
        frames=step["frames"],
        frames_due=step["frames_expected"],
    )
    return SESSION_RULE.holds(figures)


def _session_row(s: dict[str, Any], ref: dict[str, Any] | None) -> dict[str, Any]:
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


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The fan-out report (see the module docstring); progress goes to stderr."""
    check_args(args)  # before the event loop and any process starts
    return asyncio.run(_run(args, _progress))
