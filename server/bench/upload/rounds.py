"""One measured upload of ``facecast bench upload``: the big face, a watching viewer, the figures.

Per upload, the window runs from the start of ``POST /api/meshes`` to the first poll (every
``POLL`` s) of ``GET /api/meshes/{id}`` that sees it ``ready``: loop lag max/p99 in that window,
viewer frame gap max/p99, the seconds to ready, and the machine's busy cores. The same figures
over the ``baseline`` seconds before the upload say what the machine does without it.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.bench.upload.servers import PROBE_FLUSH, BenchServer
from server.errors import BenchError

POLL = 0.05
"""Period of the upload's status polls: the resolution of ``ready_s``."""
TAIL = 0.3
"""Seconds the viewer keeps watching after ready (a gap ending just after it still counts)."""
READY_TIMEOUT = 180.0
FIRST_FRAME_TIMEOUT = 20.0
WORST = 3
"""Largest loop lags listed per upload, with when they happened."""
NUDGE = 1e-6
"""Mesh units added to vertex 0's x per upload: a new weights cache key, the same face."""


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


class CpuClock:
    """CPU seconds of the machine, the servers (their reaped children too) and this process."""

    def __init__(self, servers: Sequence[BenchServer]) -> None:
        import psutil

        self._machine = psutil.cpu_times
        self._procs = {s.mode: psutil.Process(s.pid) for s in servers}
        self._me = psutil.Process()

    def sample(self) -> dict[str, float]:
        """CPU seconds so far: the machine's ``busy`` and ``steal`` (all cores), each server's
        by its mode, and ``bench`` (this process)."""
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
    """Count, max, p99 and p50 of ``values`` (s) in ms; None figures when there are none."""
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
    clock: CpuClock,
    prefix: str = "bench-upload",
) -> dict[str, Any]:
    """Upload ``face`` (nudged for upload ``n``) to ``server`` with a viewer watching; the
    round's row of figures (see the module docstring)."""
    face_id = f"{prefix}-{n}"
    obj = face.obj(n)
    frames: list[float] = []
    first, stop = asyncio.Event(), asyncio.Event()
    deadline = time.monotonic() + baseline + READY_TIMEOUT + FIRST_FRAME_TIMEOUT + 10.0
    viewer = asyncio.create_task(_viewer(server.base, frames, first, stop, deadline))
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
        upload = await _upload(server, face_id, obj, face.fdp, clock)
        await asyncio.sleep(TAIL)
        if viewer.done():  # it stopped watching before the end: its gaps would mislead
            error = viewer.exception()
            raise BenchError(f"{server.mode}: the viewer ended early: {error!r}")
    finally:
        stop.set()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(viewer, 5.0)
    await asyncio.sleep(2 * PROBE_FLUSH)  # the probe's last rows reach its file
    row: dict[str, Any] = {"mode": server.mode, "face_id": face_id}
    row.update(_round_figures(server, upload, frames, baseline))
    return row


@dataclass(frozen=True)
class _Upload:
    """What one upload's window saw: the last status, its stages, its edges (monotonic s) and
    the CPU readings there."""

    details: dict[str, Any]
    stages: list[str]
    t0: float
    t1: float
    c0: dict[str, float]
    c1: dict[str, float]


async def _upload(
    server: BenchServer, face_id: str, obj: bytes, fdp: bytes, clock: CpuClock
) -> _Upload:
    """``POST /api/meshes``, then poll its status every ``POLL`` s until it is not loading."""
    import httpx

    stages: list[str] = []
    async with httpx.AsyncClient(base_url=server.base, trust_env=False, timeout=60) as http:
        c0 = clock.sample()
        t0 = time.monotonic()
        response = await http.post(
            "/api/meshes",
            files={"mesh": ("face.obj", obj), "fdp": ("face.fdp.json", fdp)},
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
    return _Upload(details, stages, t0, t1, c0, c1)


def _round_figures(
    server: BenchServer, up: _Upload, frames: Sequence[float], baseline: float
) -> dict[str, Any]:
    """The round's figures from its upload window and the viewer's frame stamps."""
    c0, c1, t0, t1, details = up.c0, up.c1, up.t0, up.t1, up.details
    wall = t1 - t0
    busy = (c1["busy"] - c0["busy"]) / wall
    servers = sum(c1[s] - c0[s] for s in c1 if s not in ("busy", "steal", "bench")) / wall
    bench = (c1["bench"] - c0["bench"]) / wall
    others = max(0.0, busy - servers - bench)
    return {
        "state": details.get("state"),
        "error": details.get("error"),
        "vertex_count": details.get("vertex_count"),
        "stages": up.stages,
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
