"""Faces that are too big, too many times instanced, or poisoned, and the viewers they have.

* a glTF whose node instancing flattens past the vertex budget is refused in its upload child,
  quickly, with the server's memory unchanged;
* a face whose FDP values overflow is refused when its FDP is read (it used to load, then fail
  every frame of its session for every face);
* a 300k-vertex face watched in the probe's own session does not slow the session's other
  viewers (each face is deformed on its own, off the loop);
* 12 stalled viewers of that face share the frame they are stuck on instead of holding a copy
  each.

All while 5 well-behaved viewers keep >= 29.5 fps with no wait over 100 ms between frames.
"""

from __future__ import annotations

import asyncio
import io
import json
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from protocol.messages import Codec, FapMessage, MeshInfo, SourceHello, ViewerHello, Welcome
from protocol.wire import encode
from tests.support.faults import (
    MAX_GAP_MS,
    Probe,
    Spawn,
    alive,
    assert_fps,
    raw_ws,
    rss_mb,
    ws_frame,
)
from tests.support.live_server import ServerProcess, recv_until, ws_connect

BIG = 300_000


@pytest.fixture(scope="module")
def big_face(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from server.bench.fanout.servers import ten_k_face

    mesh, fdp, _ = ten_k_face(tmp_path_factory.mktemp("big-face"), BIG)
    return mesh, fdp


def _instancing_bomb(nodes: int) -> bytes:
    """A small GLB: one 162-vertex sphere placed by ``nodes`` scene nodes."""
    import trimesh

    piece = trimesh.creation.icosphere(subdivisions=2)
    scene = trimesh.Scene()
    for i in range(nodes):
        transform = np.eye(4)
        transform[:3, 3] = (i % 100, i // 100, 0)
        scene.add_geometry(piece, geom_name="piece", node_name=f"n{i}", transform=transform)
    data: bytes = scene.export(file_type="glb")  # type: ignore[no-untyped-call]
    return data


def _upload(server: ServerProcess, name: str, mesh: bytes, fdp: bytes) -> dict[str, Any]:
    """POST a face and wait for it to be ready or failed; its final details."""
    with httpx.Client(base_url=server.base, timeout=30) as client:
        response = client.post("/api/meshes", files={"mesh": (name, mesh), "fdp": ("f.json", fdp)})
        assert response.status_code == 202, response.text
        status = response.json()["status"]
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            details: dict[str, Any] = client.get(status).json()
            if details["state"] != "loading":
                return details
            threading.Event().wait(0.2)  # this runs in a worker thread
    raise AssertionError(f"{name} still loading after 60 s")


@pytest.mark.timeout(180)
async def test_an_instancing_bomb_and_a_poisoned_face_are_refused_in_their_upload(
    spawn: Spawn,
) -> None:
    from server.core.demo.face import demo_fdp_text

    server = spawn()
    probe = Probe(server, "probe-bombs", viewers=5, seconds=12.0).start()
    try:
        await asyncio.sleep(1.0)
        rss_before = rss_mb(server)
        bomb = _instancing_bomb(13_000)  # 2.1 M vertices once flattened
        started = time.monotonic()
        bombed = await asyncio.to_thread(
            _upload, server, "bomb.glb", bomb, demo_fdp_text().encode()
        )
        bomb_seconds = time.monotonic() - started
        poisoned_fdp = json.loads(demo_fdp_text())
        poisoned_fdp["fapu0"] = {"MNS": 1e308}
        obj = io.StringIO()
        from server.core.demo.face import demo_mesh

        mesh = demo_mesh()
        obj.writelines(f"v {x} {y} {z}\n" for x, y, z in mesh.vertices)
        obj.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in mesh.faces)
        poisoned = await asyncio.to_thread(
            _upload,
            server,
            "poisoned.obj",
            obj.getvalue().encode(),
            json.dumps(poisoned_fdp).encode(),
        )
        rss_after = rss_mb(server)
        result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    print(f"\nbomb: {bombed['state']} in {bomb_seconds:.1f} s ({bombed.get('error')}); poisoned: "
          f"{poisoned.get('error')}; RSS {rss_before:.0f} -> {rss_after:.0f} MB; probe min fps "
          f"{result['min_fps']}, longest wait {result['max_gap_ms']} ms")  # fmt: skip
    assert bombed["state"] == "failed"
    assert "vertices once flattened" in bombed["error"]
    assert bomb_seconds < 20
    assert poisoned["state"] == "failed"
    assert "fapu0.MNS" in poisoned["error"]
    assert rss_after - rss_before < 50, "the server grew with the bomb"
    assert_fps(result, max_gap_ms=MAX_GAP_MS)
    assert alive(server)


def _stuck_viewer(stack: ExitStack, server: ServerProcess, session: str, mesh: str) -> None:
    """A viewer that completes its handshake and hello, then never reads another byte."""
    sock, head = stack.enter_context(raw_ws(server.port, "/ws/viewer", rcvbuf=4096))
    assert b" 101 " in head.split(b"\r\n", 1)[0], head[:80]
    sock.sendall(ws_frame(encode(ViewerHello(session, mesh, Codec.F32))))


async def _stuck_growth(server: ServerProcess, big: str, viewers: int) -> float:
    """MB the server grows by while ``viewers`` stuck viewers of the big face sit in a session
    of their own for 4 s of a 30 fps source (they joined before its first frame)."""
    session = f"stuck-{viewers}"
    with ExitStack() as stack:
        for _ in range(viewers):
            _stuck_viewer(stack, server, session, big)
        await asyncio.sleep(0.5)
        before = rss_mb(server)
        await _big_face_source(server, session, 4.0)
        return rss_mb(server) - before


async def _big_face_source(server: ServerProcess, session: str, seconds: float) -> None:
    from tests.support.live_server import frame

    async with ws_connect(f"{server.ws}/ws/source") as ws:
        await ws.send(encode(SourceHello(session, 30.0)))
        await recv_until(ws, Welcome)
        start = time.monotonic()
        n = 0
        while time.monotonic() - start < seconds:
            await ws.send(encode(FapMessage(frame(n, jaw=float(n % 400)))))
            n += 1
            await asyncio.sleep(max(0.0, start + n / 30.0 - time.monotonic()))


@pytest.mark.timeout(240)
async def test_a_big_face_neither_slows_its_session_nor_is_copied_per_stalled_viewer(
    spawn: Spawn, big_face: tuple[Path, Path]
) -> None:
    mesh, fdp = big_face
    server = spawn("--mesh", str(mesh), "--fdp", str(fdp))
    big = mesh.stem
    # the probe's 5 viewers watch the demo face; one more viewer of its session watches the
    # big face, so every probe frame has a big face to deform in the same session
    probe = Probe(server, "probe-big", viewers=5, seconds=14.0).start()
    try:
        async with ws_connect(f"{server.ws}/ws/viewer", max_size=2**26) as watcher:
            await watcher.send(encode(ViewerHello("probe-big", big, Codec.Q16Z)))
            info = await recv_until(watcher, MeshInfo)
            assert info.vertices >= BIG
            one = await _stuck_growth(server, big, 1)
            twelve = await _stuck_growth(server, big, 12)
            result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    frame_mb = info.vertices * 12 / 1e6
    print(f"\nbig face ({info.vertices} vertices, f32 frame {frame_mb:.1f} MB): RSS grew "
          f"{one:.0f} MB with 1 stuck viewer, {twelve:.0f} MB with 12; probe min fps "
          f"{result['min_fps']}, longest wait {result['max_gap_ms']} ms")  # fmt: skip
    # A copy per stuck viewer would be 11 x 3.6 MB more; shared, the same frame for all.
    assert twelve - one < 2 * frame_mb + 6
    assert_fps(result, max_gap_ms=MAX_GAP_MS)
    assert alive(server)
