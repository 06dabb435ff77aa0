"""Compact mode in the Python client: operator once, FAP frames deformed by the viewer.

Against the real server: a compact viewer and a q16z viewer of one session agree frame by frame,
``facecast view --compact --headless`` renders the same pose as the delta path, and a compact
load test runs. Against a scripted server (which can drop the connection on cue): a reconnect
asks for, and uses, a fresh operator.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import sys
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from pathlib import Path

import msgpack
import numpy as np
import pytest
from PIL import Image
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

from client.backoff import BackoffPolicy
from client.errors import ServerRefused
from client.source import SourceClient
from client.view.headless import run_headless
from client.viewer import ViewerClient, ViewerUpdate
from protocol.compact_operator import CompactOperator
from protocol.faps import NUM_FAPS, fap_index
from protocol.frame import FapFrame
from protocol.limits import SUBPROTOCOL
from protocol.messages import Codec, FapMessage, MeshInfo, ViewerHello
from protocol.wire import decode, encode
from tests.support.live_server import ServerProcess

CLI = "import sys; from server.cli.main import main; sys.exit(main(sys.argv[1:]))"


async def _collect(viewer: ViewerClient, out: dict[int, ViewerUpdate], last: int) -> None:
    async for update in viewer:
        out[update.number] = update
        if update.number >= last:
            return


def _moving_frame(n: int) -> FapFrame:
    """Jaw, lips, brows and a turning, nodding, tilting head: every stage of §7 but the eyes."""
    return FapFrame.from_mapping(
        {
            3: 25.0 * n,
            5: -8.0 * n,
            12: 6.0 * n,
            31: 40.0,
            48: 600.0 * n,
            49: -900.0 * n,
            50: 250.0 * n,
        },
        number=n,
    )


async def test_compact_and_q16z_viewers_agree_frame_by_frame(dev_server: ServerProcess) -> None:
    session = "clients-compact"
    last = 15
    async with (
        ViewerClient(dev_server.ws, session, compact=True) as compact,
        ViewerClient(dev_server.ws, session, codec="q16z") as deltas,
        ViewerClient(dev_server.ws, session, compact=True, decode=False) as counting,
    ):
        assert compact.compact
        assert not deltas.compact
        got: list[dict[int, ViewerUpdate]] = [{}, {}, {}]
        viewers = (compact, deltas, counting)
        tasks = [
            asyncio.create_task(_collect(v, out, last)) for v, out in zip(viewers, got, strict=True)
        ]
        async with SourceClient(dev_server.ws, session, fps=30) as source:
            for n in range(1, last + 1):
                await source.send(_moving_frame(n))
                await asyncio.sleep(1 / 30)
            await asyncio.wait_for(asyncio.gather(*tasks), 10.0)
        geometry = await compact.geometry()
    info = deltas.mesh_info
    assert info is not None
    assert info.semantics == "calibrated"  # the default semantics, folded into the operator
    by_compact, by_delta, by_count = got
    common = sorted(set(by_compact) & set(by_delta))
    assert last in common
    assert len(common) >= last // 2
    for n in common:
        a, b = by_compact[n].deltas, by_delta[n].deltas
        assert a is not None
        assert b is not None
        assert a.shape == b.shape == (info.vertices, 3)
        assert a.dtype == np.float32
        # q16z is within step/2 of the exact deformation; compact within float rounding.
        np.testing.assert_allclose(a, b, atol=info.step / 2 * 1.01, rtol=0)
    final = by_compact[last].deltas
    assert final is not None
    assert float(np.abs(final).max()) > 50 * info.step  # the head really turned
    # The head turned rigidly about its pivot: the face did not shrink or stretch.
    posed = geometry.vertices + final
    span = np.linalg.norm(posed.max(axis=0) - posed.min(axis=0))
    assert float(span) == pytest.approx(info.bbox_diagonal, rel=0.15)
    # Compact frames are small and carry only the source's stamp.
    first = min(by_compact)  # the connection's first frame: no latency (maybe the held pose)
    for n, u in by_compact.items():
        assert u.server_latency is None
        assert (u.latency is None) == (n == first)
        assert u.latency is None or 0.0 <= u.latency < 2.0
        assert u.nbytes < 200
    assert min(u.nbytes for u in by_delta.values()) > 2 * max(u.nbytes for u in by_compact.values())
    assert all(u.server_latency is not None for u in by_delta.values())
    # The counting (load-test) path sees the same frame numbers and decodes nothing.
    assert last in by_count
    assert all(u.deltas is None for u in by_count.values())
    assert compact.counters.undecodable == 0


async def _hold_jaw_open(url: str, session: str, stop: asyncio.Event) -> None:
    async with SourceClient(url, session, fps=30) as source:
        n = 1
        while not stop.is_set():
            await source.send(FapFrame.from_mapping({3: 600.0, 49: 8000.0}, number=n))
            n += 1
            await asyncio.sleep(1 / 30)


async def test_view_cli_compact_headless_renders_the_delta_paths_pose(
    dev_server: ServerProcess, tmp_path: Path
) -> None:
    session = "clients-compact-cli"
    neutral, compact_png, delta_png = (tmp_path / f"{n}.png" for n in ("n", "c", "d"))
    await run_headless(dev_server.ws, session, frames=0, snapshot=neutral, size=160)
    stop = asyncio.Event()
    source = asyncio.create_task(_hold_jaw_open(dev_server.ws, session, stop))
    try:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-c",
            CLI,
            "view",
            "--url",
            dev_server.ws,
            "--session",
            session,
            "--compact",
            "--headless",
            "--frames",
            "5",
            "--size",
            "160",
            "--wait",
            "20",
            "--snapshot",
            str(compact_png),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        _, stderr = await asyncio.wait_for(proc.communicate(), 60.0)
        result = await run_headless(
            dev_server.ws, session, codec="f32", frames=5, snapshot=delta_png, size=160
        )
    finally:
        stop.set()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(source, 5.0)
    text = stderr.decode("utf-8", "replace")
    assert proc.returncode == 0, text[-2000:]
    assert "5 frames (compact)" in text
    assert result.frames == 5
    assert not result.compact
    a = np.asarray(Image.open(neutral).convert("RGB"))
    c = np.asarray(Image.open(compact_png).convert("RGB"))
    d = np.asarray(Image.open(delta_png).convert("RGB"))
    assert c.shape == (160, 160, 3)
    assert np.any(c != a, axis=2).sum() > 50  # the held pose is not the neutral face
    # Same pose through both paths: at most a few edge pixels differ by float rounding.
    assert np.any(c != d, axis=2).mean() < 0.005


def test_loadtest_compact_runs_and_sends_small_frames(
    dev_server: ServerProcess, tmp_path: Path
) -> None:
    report_path = tmp_path / "load.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            CLI,
            "loadtest",
            "--url",
            dev_server.ws,
            "--session",
            "clients-compact-load",
            "--compact",
            "--viewers",
            "8",
            "--seconds",
            "2",
            "--processes",
            "1",
            "--json",
            str(report_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(report_path.read_text(encoding="utf-8"))
    assert report["config"]["compact"] is True
    (step,) = report["steps"]
    assert step["connected"] == 8
    assert step["frames"] > 8
    assert step["latency_basis"] == "source"
    assert 0 < step["bytes_per_frame"] < 200  # FAP frames, not (V, 3) deltas


# --- a scripted server: reconnects and protocol faults on cue ---------------------------------
FAST = BackoffPolicy(initial=0.01, maximum=0.05, jitter=0.0, max_attempts=20)
V = 5
NEUTRAL = np.arange(V * 3, dtype=np.float32).reshape(V, 3) / 10
TRIANGLES = np.array([[0, 1, 2], [2, 3, 4]], dtype=np.uint32)
JAW_UNIT = 1e-3
"""The scripted operator moves every vertex along +x by ``gain × JAW_UNIT`` per FAP 3 unit."""

Handler = Callable[[ServerConnection, int], Awaitable[None]]


def _scripted_operator(gain: float) -> CompactOperator:
    a = np.zeros((3, NUM_FAPS), dtype=np.float32)
    a[0, fap_index(3)] = JAW_UNIT
    return CompactOperator(
        V,
        1,
        np.zeros((V, 1), dtype=np.uint8),
        np.full((V, 1), gain, dtype=np.float32),
        a,
    )


@asynccontextmanager
async def scripted(handler: Handler) -> AsyncIterator[tuple[str, list[str]]]:
    """A loopback server: ``handler(ws, connection_number)`` per viewer, and the geometry
    endpoint over HTTP; yields (ws:// base URL, paths of the HTTP requests served)."""
    http_paths: list[str] = []
    count = 0
    body = msgpack.packb(
        {"positions": NEUTRAL.astype("<f4").tobytes(), "indices": TRIANGLES.tobytes()}
    )

    def process_request(conn: ServerConnection, request: Request) -> Response | None:
        if not request.path.startswith("/api/meshes/"):
            return None
        http_paths.append(request.path)
        headers = Headers({"Content-Type": "application/msgpack", "Content-Length": str(len(body))})
        return Response(200, "OK", headers, body)

    async def run(ws: ServerConnection) -> None:
        nonlocal count
        count += 1
        await handler(ws, count)

    async with serve(
        run,
        "127.0.0.1",
        0,
        subprotocols=[Subprotocol(SUBPROTOCOL)],
        process_request=process_request,
        max_size=None,
    ) as server:
        port = next(iter(server.sockets)).getsockname()[1]
        yield f"ws://127.0.0.1:{port}", http_paths


async def _viewer_hello(ws: ServerConnection) -> ViewerHello:
    hello = decode(await ws.recv())  # type: ignore[arg-type]
    assert isinstance(hello, ViewerHello)
    return hello


def _info(compact: bool) -> MeshInfo:
    return MeshInfo("scripted", V, Codec.F32, 1e-4, 3.0, compact=compact)


def _jaw(n: int) -> bytes:
    return encode(FapMessage(FapFrame.from_mapping({3: 10.0 * n}, number=n)))


async def test_reconnect_requests_and_uses_a_fresh_operator() -> None:
    hellos: list[ViewerHello] = []

    async def handler(ws: ServerConnection, connection: int) -> None:
        hellos.append(await _viewer_hello(ws))
        await ws.send(encode(_info(compact=True)))
        # The face changed between the connections (a re-upload): the gain doubles.
        await ws.send(encode(_scripted_operator(gain=float(connection))))
        numbers = (1, 2) if connection == 1 else (10, 11, 12)
        for n in numbers:
            await ws.send(_jaw(n))
        if connection == 1:
            await ws.close(1011, "simulated crash")
            return
        with contextlib.suppress(Exception):
            await ws.wait_closed()

    async with (
        scripted(handler) as (url, http_paths),
        ViewerClient(url, "s1", compact=True, backoff=FAST) as viewer,
    ):
        got: dict[int, ViewerUpdate] = {}
        await asyncio.wait_for(_collect(viewer, got, 12), 10.0)
        counters = viewer.counters
    assert [h.compact for h in hellos] == [True, True]
    assert counters.reconnects == 1
    assert sorted(got) == [1, 2, 10, 11, 12]
    for n, update in got.items():
        gain = 1.0 if n < 10 else 2.0
        assert update.deltas is not None
        np.testing.assert_allclose(update.deltas[:, 0], gain * JAW_UNIT * 10.0 * n, rtol=1e-6)
        assert not update.deltas[:, 1:].any()
    # The neutral geometry was downloaded once: the reconnect found the same mesh and size.
    assert http_paths == ["/api/meshes/scripted/geometry"]


async def test_fap_before_the_operator_is_refused_as_a_protocol_error() -> None:
    async def handler(ws: ServerConnection, connection: int) -> None:
        await _viewer_hello(ws)
        await ws.send(encode(_info(compact=True)))
        await ws.send(_jaw(1))
        with contextlib.suppress(Exception):
            await ws.wait_closed()

    async with scripted(handler) as (url, _):
        with pytest.raises(ServerRefused, match="expected the compact operator") as info:
            async with ViewerClient(url, "s1", compact=True, backoff=FAST):
                pass
    assert info.value.close_code == 1002


async def test_a_server_that_answers_deltas_to_a_compact_hello_is_refused() -> None:
    # mesh_info must answer the hello (PROTOCOL.md §4): a viewer set up for an operator and
    # fap frames does not silently switch to deltas; the protocol layer and the web client
    # refuse it too.
    async def handler(ws: ServerConnection, connection: int) -> None:
        hello = await _viewer_hello(ws)
        assert hello.compact
        await ws.send(encode(_info(compact=False)))
        with contextlib.suppress(Exception):
            await ws.wait_closed()

    async with scripted(handler) as (url, _):
        with pytest.raises(ServerRefused, match="delta mode to a compact hello") as info:
            async with ViewerClient(url, "s1", compact=True, backoff=FAST):
                pass
    assert info.value.close_code == 1002
