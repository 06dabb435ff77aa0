"""``facecast bench upload``: what a big upload costs the live sessions, thread vs child process.

Loading an uploaded face (parse the mesh and FDP, compute the weights) is Python, numpy and
scipy holding the GIL for about a second per 100k vertices. ``weights_processes = 0`` does it
in a thread of the server (the old path); ``weights_processes = 1`` in a child process
(:mod:`server.loading.weights_process`), a fresh one per upload or, with ``weights_standby`` (the
default), one started and warmed up before the upload came. One run measures the three side
by side:

* three real servers on 127.0.0.1, port 0, each in its own process (they share no GIL), each
  with the demo face and session and its own empty weights cache: ``thread``
  (``weights_processes = 0``), ``process`` (``= 1``, ``weights_standby = false``) and
  ``standby`` (``= 1``, ``weights_standby = true``);
* in each server, next to the app on the same event loop, a lag probe: a ``PROBE_TICK`` (5 ms)
  timer and how late it fires. The server's own probe (``facecast_loop_lag_seconds``, the
  ``loop_lag_max_ms`` of ``/healthz``) ticks every 100 ms, too seldom to catch most stalls
  of tens of ms, and its maximum is over the server's whole life; it is reported beside;
* a viewer on the built-in ``demo`` session (30 fps, q16z) counting the gaps between frames;
* the demo face subdivided to ``--vertices`` (default 100k), uploaded alternately to each
  server (the first server alternates too), ``--rounds`` times; every upload has a new id and
  one vertex nudged (1e-6 mesh units per upload), so its weights are never in a cache;
* before the rounds, one unmeasured warm-up upload per server: a server's first big face
  also builds what every later one reuses, a cost of the first upload and not of the mode.

Per upload, the window runs from the start of ``POST /api/meshes`` to the first poll (every
``POLL`` s) of ``GET /api/meshes/{id}`` that sees it ``ready``: loop lag max/p99 in that
window, viewer frame gap max/p99, and the seconds to ready. The same figures over
``--baseline`` seconds before the upload say what the machine does without it. Per mode the
report gives each round (and the warm-up) and the median over rounds; ``ratios`` are
process / thread and standby / thread of those medians. Each window also records the
machine's busy cores and what processes other than the servers and this one used: above
0.25 of a core the round is flagged in ``notes`` (the machine is shared; compare figures of
one run).

All traffic stays on 127.0.0.1; every loop has a count and a time bound; every server is
stopped (SIGINT, then SIGKILL) even on error. ``--quick``: ~20k vertices, 1 round, < 60 s.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from server.bench.child import spawn_logged, stop_gracefully
from server.errors import BenchError
from server.loading.weights_process import quiet_logger

HOST = "127.0.0.1"
MODES: tuple[tuple[str, int, bool], ...] = (
    ("thread", 0, False),
    ("process", 1, False),
    ("standby", 1, True),
)
"""Benchmark mode name and the server's ``weights_processes`` and ``weights_standby``."""
FULL_VERTICES = 100_000
QUICK_VERTICES = 20_000
MIN_VERTICES = 468
"""The demo face itself: subdivision only adds vertices."""
MAX_VERTICES = 500_000
FULL_ROUNDS = 3
QUICK_ROUNDS = 1
MAX_ROUNDS = 20
FULL_BASELINE = 1.5
QUICK_BASELINE = 1.0
PROBE_TICK = 0.005
"""Period of the bench's lag probe in the servers (s)."""
PROBE_FLUSH = 0.1
"""The probe writes its samples to its file this often (s)."""
POLL = 0.05
"""Period of the upload's status polls: the resolution of ``ready_s``."""
TAIL = 0.3
"""Seconds the viewer keeps watching after ready (a gap ending just after it still counts)."""
READY_TIMEOUT = 180.0
FIRST_FRAME_TIMEOUT = 20.0
SERVER_START_TIMEOUT = 90.0
STOP_TIMEOUT = 15.0
OTHER_CORES_WARN = 0.25
WORST = 3
"""Largest loop lags listed per upload, with when they happened."""
MAX_UPLOAD_BYTES = 256 * 2**20
NUDGE = 1e-6
"""Mesh units added to vertex 0's x per upload: a new weights cache key, the same face."""

Progress = Callable[[str], None]


def register_bench(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "upload",
        help="a big face upload: loop lag, viewer frame gaps and time to ready, loaded in a "
        "thread vs a child process, fresh or standby (JSON)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--vertices",
        type=int,
        help=f"vertices of the uploaded face (default {FULL_VERTICES:,}; quick {QUICK_VERTICES:,})",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        help=f"uploads per mode (default {FULL_ROUNDS}; quick {QUICK_ROUNDS})",
    )
    parser.add_argument(
        "--baseline",
        type=float,
        help=f"seconds watched before each upload (default {FULL_BASELINE}; quick "
        f"{QUICK_BASELINE})",
    )
    parser.add_argument("--quick", action="store_true", help="CI-sized run (< 60 s)")
    parser.add_argument("--json", metavar="OUT", help="also write the report to OUT")
    parser.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    from server.cli.bench import write_report

    report = run(args)
    write_report(report, args.json)
    return 0 if report["all_ready"] else 1


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


# --- the servers under test ------------------------------------------------------------------
_SERVE_COMMAND = "from server.bench.upload import serve_main; raise SystemExit(serve_main())"
SERVING = "facecast serving: "


def serve_main(argv: Sequence[str] | None = None) -> int:
    """A bench server: ``python -c "...serve_main()" PROCESSES STANDBY CACHE_DIR LAG_FILE``.

    ``facecast serve`` on 127.0.0.1, port 0, with the demo face and session, the given
    ``weights_processes`` and ``weights_standby`` (0/1) and an empty cache, configured from
    nothing else (no environment, no ``facecast.toml``), plus the lag probe on its event
    loop. Prints the ``facecast serving: URL`` line once it listens; SIGINT stops it as it
    stops ``facecast serve``.
    """
    import logging

    from server.cli.serve import loop_factory
    from server.config import load_config
    from server.web.app import FacecastServer, bind_socket, create_app, uvicorn_config

    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 4:
        print("usage: serve_main PROCESSES STANDBY CACHE_DIR LAG_FILE", file=sys.stderr)
        return 2
    processes, standby = int(args[0]), bool(int(args[1]))
    cache_dir, lag_path = Path(args[2]), Path(args[3])
    config = load_config(
        None,
        env={},
        overrides={
            "host": HOST,
            "port": 0,
            "cache_dir": cache_dir,
            "weights_processes": processes,
            "weights_standby": standby,
            "max_upload_bytes": MAX_UPLOAD_BYTES,
            "log_level": "warning",
        },
    )
    logging.basicConfig(
        level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    app = create_app(config)

    def started(port: int) -> None:
        print(f"{SERVING}{config.url(port, 'demo')}", flush=True)

    server = FacecastServer(uvicorn_config(app, config), app, on_started=started)
    sock = bind_socket(config)
    try:
        with asyncio.Runner(loop_factory=loop_factory(config.event_loop)) as runner:
            runner.run(_serve_probed(server, sock, lag_path))
    except KeyboardInterrupt:  # uvicorn re-raises the SIGINT it handled
        pass
    finally:
        sock.close()
    return 0 if server.started else 1


async def _serve_probed(server: Any, sock: Any, lag_path: Path) -> None:
    probe = asyncio.create_task(lag_probe(lag_path), name="bench-lag-probe")
    try:
        await server.serve(sockets=[sock])
    finally:
        probe.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await probe


async def lag_probe(path: Path, tick: float = PROBE_TICK, flush: float = PROBE_FLUSH) -> None:
    """Append ``monotonic lag`` lines (seconds) to ``path``: how late a ``tick`` timer fired.

    The stamp is when the late timer ran, on ``time.monotonic()``, which every process of
    the machine shares (Linux, macOS). Rows are written in batches every ``flush`` s: a few
    hundred bytes, buffered, which costs the loop microseconds.
    """
    rows: list[str] = []
    with path.open("w", encoding="ascii") as out:
        last = time.monotonic()
        try:
            while True:
                before = time.monotonic()
                await asyncio.sleep(tick)
                now = time.monotonic()
                rows.append(f"{now:.6f} {max(0.0, now - before - tick):.6f}\n")
                if now - last >= flush:
                    out.writelines(rows)
                    out.flush()
                    rows.clear()
                    last = now
        finally:
            out.writelines(rows)


def _child_env() -> dict[str, str]:
    """This environment with the folder holding ``server`` first on the path."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("FACECAST_")}
    here = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@dataclass
class BenchServer:
    """One bench server (:func:`serve_main`) as a child process."""

    mode: str
    weights_processes: int
    standby: bool
    directory: Path
    proc: subprocess.Popen[str] | None = None
    base: str = ""
    log: list[str] = field(default_factory=list)

    @property
    def lag_path(self) -> Path:
        return self.directory / "lag.txt"

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def start(self, timeout: float = SERVER_START_TIMEOUT) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        args = [
            str(self.weights_processes),
            str(int(self.standby)),
            str(self.directory / "cache"),
            str(self.lag_path),
        ]

        def serving(line: str) -> bool:
            if line.startswith(SERVING):
                self.base = line[len(SERVING) :].strip().split("/?")[0]
                return True
            return False

        self.proc = spawn_logged(
            [sys.executable, "-P", "-c", _SERVE_COMMAND, *args],  # -P: not the cwd first
            _child_env(),
            log=self.log,
            ready=serving,
            timeout=timeout,
            name=f"bench-upload-{self.mode}",
            log_limit=2000,
        )
        if not self.base:
            self.stop()
            tail = "\n".join(self.log[-20:])
            raise BenchError(f"the {self.mode} server did not start within {timeout:g} s:\n{tail}")

    def stop(self) -> int | None:
        """SIGINT (graceful), SIGKILL after ``STOP_TIMEOUT`` s; the exit code."""
        return stop_gracefully(self.proc, STOP_TIMEOUT)

    def lags(self, start: float, end: float) -> list[tuple[float, float]]:
        """(stamp, lag) of the probe's samples stamped in ``[start, end]`` (s)."""
        out = []
        with contextlib.suppress(FileNotFoundError), self.lag_path.open(encoding="ascii") as fh:
            for line in fh:
                parts = line.split()
                if len(parts) == 2:
                    stamp, lag = float(parts[0]), float(parts[1])
                    if start <= stamp <= end:
                        out.append((stamp, lag))
        return out


# --- the uploaded face -----------------------------------------------------------------------
@dataclass(frozen=True)
class BigFace:
    """The demo face subdivided, as OBJ bytes (vertex 0's line apart) and FDP JSON bytes."""

    first: tuple[float, float, float]
    rest: bytes
    fdp: bytes
    vertices: int
    triangles: int

    def obj(self, n: int) -> bytes:
        """The OBJ of upload ``n``: vertex 0's x nudged by ``NUDGE * (n + 1)``."""
        x, y, z = self.first
        return f"v {x + NUDGE * (n + 1):.9f} {y:.9f} {z:.9f}\n".encode() + self.rest


def big_face(vertices: int, directory: Path) -> BigFace:
    """The demo face subdivided to about ``vertices`` (:func:`server.bench.deform.subdivided`:
    subdivision appends vertices, so the demo FDP's indices still hold)."""
    import io

    from server.bench.deform import subdivided
    from server.core.demo.face import demo_fdp, demo_mesh
    from server.core.fdp.model import save_fdp

    base = demo_mesh()
    mesh = subdivided(base, vertices)
    buf = io.BytesIO()
    np.savetxt(buf, mesh.vertices[1:], fmt="v %.9f %.9f %.9f")
    np.savetxt(buf, mesh.faces + 1, fmt="f %d %d %d")
    fdp_path = directory / "face.fdp.json"
    save_fdp(demo_fdp(base), fdp_path)
    v0 = mesh.vertices[0]
    return BigFace(
        (float(v0[0]), float(v0[1]), float(v0[2])),
        buf.getvalue(),
        fdp_path.read_bytes(),
        int(mesh.vertices.shape[0]),
        int(mesh.faces.shape[0]),
    )


# --- one upload ------------------------------------------------------------------------------
class _CpuClock:
    """CPU seconds of the machine, the servers (their reaped children too) and this process."""

    def __init__(self, servers: Sequence[BenchServer]) -> None:
        import psutil

        self._machine = psutil.cpu_times
        self._procs = {s.mode: psutil.Process(s.pid) for s in servers}
        self._me = psutil.Process()

    def sample(self) -> dict[str, float]:
        m = self._machine()
        # Not sum() minus idle: on Linux guest time is also in user, and steal (the
        # hypervisor running someone else) is no work of this machine's processes.
        busy = sum(getattr(m, k, 0.0) for k in ("user", "nice", "system", "irq", "softirq"))
        out = {"busy": busy, "steal": getattr(m, "steal", 0.0)}
        for mode, proc in self._procs.items():
            try:
                t = proc.cpu_times()
                out[mode] = t.user + t.system + t.children_user + t.children_system
            except Exception:  # the server died: the round reports it
                out[mode] = 0.0
        me = self._me.cpu_times()
        out["bench"] = me.user + me.system
        return out


def _stats_ms(values: Sequence[float]) -> dict[str, Any]:
    if not values:
        return {"n": 0, "max": None, "p99": None, "p50": None}
    a = np.asarray(values, dtype=np.float64) * 1e3
    return {
        "n": len(a),
        "max": round(float(a.max()), 2),
        "p99": round(float(np.percentile(a, 99)), 2),
        "p50": round(float(np.percentile(a, 50)), 2),
    }


def _lag_stats(samples: Sequence[tuple[float, float]], t0: float) -> dict[str, Any]:
    """:func:`_stats_ms` of the lags, and the ``WORST`` ones as [ms, s after ``t0``]: where in
    the upload a stall fell (its start: the form; its end: the face built in the server)."""
    out = _stats_ms([lag for _, lag in samples])
    worst = sorted(samples, key=lambda s: s[1], reverse=True)[:WORST]
    out["worst"] = [[round(lag * 1e3, 2), round(stamp - t0, 3)] for stamp, lag in worst]
    return out


def _gaps(frames: Sequence[float], start: float, end: float) -> list[float]:
    """Gaps (s) between consecutive frames, each gap ending in ``(start, end]``."""
    a = np.asarray(frames, dtype=np.float64)
    if len(a) < 2:
        return []
    gaps = np.diff(a)
    ends = a[1:]
    return [float(g) for g in gaps[(ends > start) & (ends <= end)]]


async def _viewer(
    base: str, frames: list[float], first: asyncio.Event, stop: asyncio.Event, deadline: float
) -> None:
    """Receive the demo session until ``stop`` (or ``deadline``), stamping each delta frame."""
    from websockets.asyncio.client import connect
    from websockets.typing import Subprotocol

    from protocol.limits import SUBPROTOCOL
    from protocol.messages import Codec, DeltaFrame, ViewerHello
    from protocol.wire import decode, encode

    url = base.replace("http://", "ws://") + "/ws/viewer"
    async with connect(
        url, subprotocols=[Subprotocol(SUBPROTOCOL)], compression=None, proxy=None, max_size=2**24
    ) as ws:
        await ws.send(encode(ViewerHello("demo", None, Codec.Q16Z, None, False)))
        while not stop.is_set() and time.monotonic() < deadline:
            try:
                data = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            if isinstance(data, bytes) and isinstance(decode(data), DeltaFrame):
                frames.append(time.monotonic())
                first.set()


async def upload_round(
    server: BenchServer,
    face: BigFace,
    n: int,
    baseline: float,
    clock: _CpuClock,
    prefix: str = "bench-upload",
) -> dict[str, Any]:
    """Upload ``face`` (nudged for upload ``n``) to ``server`` with a viewer watching."""
    import httpx

    face_id = f"{prefix}-{n}"
    obj = face.obj(n)
    frames: list[float] = []
    first, stop = asyncio.Event(), asyncio.Event()
    deadline = time.monotonic() + baseline + READY_TIMEOUT + FIRST_FRAME_TIMEOUT + 10.0
    viewer = asyncio.create_task(_viewer(server.base, frames, first, stop, deadline))
    row: dict[str, Any] = {"mode": server.mode, "face_id": face_id}
    try:
        try:
            await asyncio.wait_for(first.wait(), FIRST_FRAME_TIMEOUT)
        except TimeoutError:
            if viewer.done():
                viewer.result()  # its connection error says more
            raise BenchError(
                f"{server.mode}: no demo frame within {FIRST_FRAME_TIMEOUT:g} s"
            ) from None
        await asyncio.sleep(baseline)
        stages: list[str] = []
        async with httpx.AsyncClient(base_url=server.base, trust_env=False, timeout=60) as http:
            c0 = clock.sample()
            t0 = time.monotonic()
            response = await http.post(
                "/api/meshes",
                files={"mesh": ("face.obj", obj), "fdp": ("face.fdp.json", face.fdp)},
                data={"id": face_id},
            )
            if response.status_code != 202:
                raise BenchError(f"{server.mode}: upload refused: {response.text}")
            details: dict[str, Any] = {}
            ready_by = t0 + READY_TIMEOUT
            for _ in range(int(READY_TIMEOUT / POLL) + 1):
                details = (await http.get(f"/api/meshes/{face_id}")).json()
                stage = details.get("weights", {}).get("stage", "")
                if stage and stage not in stages:
                    stages.append(stage)
                if details.get("state") != "loading" or time.monotonic() > ready_by:
                    break
                await asyncio.sleep(POLL)
            t1 = time.monotonic()
            c1 = clock.sample()
        await asyncio.sleep(TAIL)
        if viewer.done():  # it stopped watching before the end: its gaps would mislead
            error = viewer.exception()
            raise BenchError(f"{server.mode}: the viewer ended early: {error!r}")
    finally:
        stop.set()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(viewer, 5.0)
    await asyncio.sleep(2 * PROBE_FLUSH)  # the probe's last rows reach its file
    wall = t1 - t0
    busy = (c1["busy"] - c0["busy"]) / wall
    servers = sum(c1[s] - c0[s] for s in c1 if s not in ("busy", "steal", "bench")) / wall
    bench = (c1["bench"] - c0["bench"]) / wall
    others = max(0.0, busy - servers - bench)
    row.update(
        {
            "state": details.get("state"),
            "error": details.get("error"),
            "vertex_count": details.get("vertex_count"),
            "stages": stages,
            "ready_s": round(wall, 3) if details.get("state") == "ready" else None,
            # a stall that the face's install ends is seen just after "ready": TAIL counts it
            "loop_lag_ms": _lag_stats(server.lags(t0, t1 + TAIL), t0),
            "frame_gap_ms": _stats_ms(_gaps(frames, t0, t1 + TAIL)),
            "baseline": {
                "seconds": baseline,
                "loop_lag_ms": _lag_stats(server.lags(t0 - baseline, t0), t0),
                "frame_gap_ms": _stats_ms(_gaps(frames, t0 - baseline, t0)),
            },
            "machine": {
                "busy_cores": round(busy, 2),
                "server_cores": round((c1[server.mode] - c0[server.mode]) / wall, 2),
                "bench_client_cores": round(bench, 2),
                "other_processes_cores": round(others, 2),
                "steal_cores": round((c1["steal"] - c0["steal"]) / wall, 2),
            },
        }
    )
    return row


# --- the run ---------------------------------------------------------------------------------
def _median(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return round(statistics.median(known), 3) if known else None


SUMMARY_FIELDS: tuple[tuple[str, Callable[[dict[str, Any]], float | None]], ...] = (
    ("loop_lag_max_ms", lambda r: r["loop_lag_ms"]["max"]),
    ("loop_lag_p99_ms", lambda r: r["loop_lag_ms"]["p99"]),
    ("frame_gap_max_ms", lambda r: r["frame_gap_ms"]["max"]),
    ("frame_gap_p99_ms", lambda r: r["frame_gap_ms"]["p99"]),
    ("ready_s", lambda r: r["ready_s"]),
    ("baseline_loop_lag_max_ms", lambda r: r["baseline"]["loop_lag_ms"]["max"]),
    ("baseline_frame_gap_max_ms", lambda r: r["baseline"]["frame_gap_ms"]["max"]),
)


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per figure: the value of every round and their median."""
    out: dict[str, Any] = {"uploads": len(rows), "ready": sum(r["state"] == "ready" for r in rows)}
    for name, get in SUMMARY_FIELDS:
        values = [get(r) for r in rows]
        out[name] = {"median": _median(values), "rounds": values}
    return out


def ratios(thread: dict[str, Any], process: dict[str, Any]) -> dict[str, float | None]:
    """process / thread of the medians (None where either is missing or thread's is 0)."""
    out: dict[str, float | None] = {}
    for name, _ in SUMMARY_FIELDS[:5]:
        a, b = thread[name]["median"], process[name]["median"]
        out[name] = round(b / a, 3) if a and b is not None else None
    return out


async def _server_loop_lag(server: BenchServer) -> float | None:
    import httpx

    with contextlib.suppress(Exception):
        async with httpx.AsyncClient(base_url=server.base, trust_env=False, timeout=10) as http:
            return float((await http.get("/healthz")).json()["loop_lag_max_ms"])
    return None


async def _run(args: argparse.Namespace, progress: Progress) -> dict[str, Any]:
    from server.cli.serve import loop_factory

    quick = bool(args.quick)

    def given(value: Any, quick_value: Any, full_value: Any) -> Any:
        return value if value is not None else quick_value if quick else full_value

    target = int(given(args.vertices, QUICK_VERTICES, FULL_VERTICES))
    rounds = int(given(args.rounds, QUICK_ROUNDS, FULL_ROUNDS))
    baseline = float(given(args.baseline, QUICK_BASELINE, FULL_BASELINE))
    if not MIN_VERTICES <= target <= MAX_VERTICES:
        raise BenchError(f"--vertices {target}: must be {MIN_VERTICES}..{MAX_VERTICES}")
    if not 1 <= rounds <= MAX_ROUNDS:
        raise BenchError(f"--rounds {rounds}: must be 1..{MAX_ROUNDS}")
    if not 0.2 <= baseline <= 30.0:
        raise BenchError(f"--baseline {baseline:g}: must be 0.2..30 seconds")
    notes = [
        f"loop lag: a {PROBE_TICK * 1e3:g} ms timer on each server's event loop, how late it "
        "fires (the server's own 100 ms probe is `server_loop_lag_max_ms`, its whole life)",
        "frame gaps: one q16z viewer of the demo session (30 fps: 33 ms apart when nothing "
        "stalls), in this process, stamped with time.monotonic() as the probe is",
        f"upload window: POST start to the first {POLL * 1e3:g} ms status poll that sees ready "
        "(ready_s is that long, so up to one poll late)",
        "each upload: a new id and vertex 0 nudged, into a server with its own empty weights "
        "cache: weights are computed every time, never read from a cache",
        "the three servers run in their own processes on the same cores; the idle ones keep "
        "running their demo sessions (no viewer); the standby server starts and warms up a "
        "new standby child (~0.8 s of a core, niced) after each of its uploads",
        "one unmeasured warm-up upload per server first (`warmup`): its first big face also "
        "builds what later faces reuse",
    ]
    started = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix="facecast-bench-upload-"))
    report: dict[str, Any] = {
        "config": {
            "quick": quick,
            "vertices_target": target,
            "rounds": rounds,
            "baseline_s": baseline,
            "probe_tick_ms": PROBE_TICK * 1e3,
            "poll_ms": POLL * 1e3,
            "cpus": os.cpu_count(),
            "load_average_1m": round(os.getloadavg()[0], 2),
            "event_loop": "asyncio" if loop_factory("auto") is None else "uvloop",
            "modes": {
                mode: {"weights_processes": wp, "weights_standby": standby}
                for mode, wp, standby in MODES
            },
        }
    }
    servers = {mode: BenchServer(mode, wp, sb, tmp / mode) for mode, wp, sb in MODES}
    rows: dict[str, list[dict[str, Any]]] = {mode: [] for mode, _, _ in MODES}
    warmups: dict[str, dict[str, Any]] = {}
    try:
        progress(f"upload: building the demo face subdivided to ~{target:,} vertices")
        face = await asyncio.to_thread(big_face, target, tmp)
        report["face"] = {
            "vertices": face.vertices,
            "triangles": face.triangles,
            "obj_bytes": len(face.obj(0)),
        }
        names = ", ".join(servers)
        progress(f"upload: {face.vertices:,} vertices; starting the servers ({names})")
        await asyncio.gather(*(asyncio.to_thread(s.start) for s in servers.values()))
        clock = _CpuClock(list(servers.values()))
        n = 0
        for mode in servers:
            # The server's first big face builds what later ones reuse (the deform kernels'
            # compiled variants, worker threads): a cost of the first upload, not of the mode.
            row = await upload_round(servers[mode], face, n, baseline, clock, "bench-warmup")
            n += 1
            warmups[mode] = row
            progress(f"upload: warm-up {mode:7s} {row['state']} after {row['ready_s']} s")
            if row["state"] != "ready":
                notes.append(f"warm-up {mode}: ended {row['state']}: {row['error']}")
        for r in range(rounds):
            order = list(servers)
            if r % 2:
                order.reverse()
            for mode in order:
                row = await upload_round(servers[mode], face, n, baseline, clock)
                row["round"] = r
                n += 1
                rows[mode].append(row)
                progress(
                    f"upload: round {r + 1}/{rounds} {mode:7s} {row['state']} after "
                    f"{row['ready_s']} s, loop lag max {row['loop_lag_ms']['max']} ms, "
                    f"frame gap max {row['frame_gap_ms']['max']} ms"
                )
                machine = row["machine"]
                for key, who in (
                    ("other_processes_cores", "other processes"),
                    ("steal_cores", "the hypervisor (steal)"),
                ):
                    if machine[key] > OTHER_CORES_WARN:
                        notes.append(
                            f"round {r} {mode}: {who} took {machine[key]:.2f} cores during the "
                            "upload: its figures are pessimistic"
                        )
                if row["state"] != "ready":
                    notes.append(f"round {r} {mode}: ended {row['state']}: {row['error']}")
        for mode, server in servers.items():
            report.setdefault("server_loop_lag_max_ms", {})[mode] = await _server_loop_lag(server)
    finally:
        for server in servers.values():
            code = await asyncio.to_thread(server.stop)
            if code not in (0, None):
                notes.append(f"the {server.mode} server exited with code {code}")
        shutil.rmtree(tmp, ignore_errors=True)
    summary = {mode: summarise(mode_rows) for mode, mode_rows in rows.items()}
    report["modes"] = {
        mode: {"summary": summary[mode], "rounds": rows[mode], "warmup": warmups.get(mode)}
        for mode in rows
    }
    report["ratios_process_over_thread"] = ratios(summary["thread"], summary["process"])
    report["ratios_standby_over_thread"] = ratios(summary["thread"], summary["standby"])
    report["all_ready"] = all(
        r["state"] == "ready" for mode_rows in rows.values() for r in mode_rows
    )
    report["notes"] = notes
    report["wall_s"] = round(time.monotonic() - started, 1)
    return report


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The upload report (see the module docstring); progress goes to stderr."""
    # httpx logs every request at info: dozens of status polls per upload
    with quiet_logger("httpx", logging.WARNING):
        return asyncio.run(_run(args, _progress))
