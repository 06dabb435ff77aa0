"""The client library against the real server: replay a real .fap, receive decoded deltas."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import numpy as np
import pytest

from client.errors import ServerRefused
from client.replay import load_fap, replay
from client.source import SourceClient
from client.viewer import ViewerClient, ViewerUpdate
from protocol.frame import FapFrame
from tests.support.live_server import ServerProcess
from tests.support.paths import SAMPLES


async def _collect(viewer: ViewerClient, out: list[ViewerUpdate], last: int) -> None:
    async for update in viewer:
        out.append(update)
        if update.number >= last:
            return


async def test_replayer_streams_a_real_fap_file_to_a_viewer(
    dev_server: ServerProcess,
) -> None:
    fap = load_fap(SAMPLES / "xface" / "joy.fap")
    assert len(fap.frames) > 50
    async with ViewerClient(dev_server.ws, "clients-joy", codec="q16z") as viewer:
        info = viewer.mesh_info
        assert info is not None
        updates: list[ViewerUpdate] = []
        last = len(fap.frames) - 1
        collector = asyncio.create_task(_collect(viewer, updates, last))
        async with SourceClient(dev_server.ws, "clients-joy", fps=fap.fps * 4) as source:
            result = await replay(fap.frames, fap.fps, source, speed=4.0)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(collector, 10.0)
        collector.cancel()
    assert result.frames == result.sent == len(fap.frames)
    assert result.dropped == 0
    assert result.pacing.achieved_fps == pytest.approx(fap.fps * 4, rel=0.1)
    # The server keeps the latest frame per viewer, so a few may be superseded, never reordered.
    numbers = [u.number for u in updates]
    assert len(updates) >= len(fap.frames) // 2
    assert numbers == sorted(numbers)
    assert numbers[-1] == last
    assert viewer.counters.received == len(updates)
    assert viewer.counters.gaps == last - numbers[0] - (len(numbers) - 1)
    for i, u in enumerate(updates):
        assert u.deltas is not None
        assert u.deltas.shape == (info.vertices, 3)
        assert u.deltas.dtype == np.float32
        assert np.isfinite(u.deltas).all()
        if i == 0:  # a connection's first frame may be the held pose: its age is no latency
            assert u.latency is None
            continue
        assert u.latency is not None
        assert 0.0 <= u.latency < 2.0
    # joy.fap moves the face: some frame is far from neutral.
    assert max(float(np.abs(u.deltas).max()) for u in updates if u.deltas is not None) > 0


async def test_codecs_decode_to_the_same_deltas(dev_server: ServerProcess) -> None:
    """f32 is exact; q16/q16z decode within step/2 of it, frame by frame."""
    session = "clients-codecs"
    async with (
        ViewerClient(dev_server.ws, session, codec="f32") as exact,
        ViewerClient(dev_server.ws, session, codec="q16") as q16,
        ViewerClient(dev_server.ws, session, codec="q16z") as q16z,
    ):
        viewers = (exact, q16, q16z)
        got: list[list[ViewerUpdate]] = [[], [], []]
        tasks = [
            asyncio.create_task(_collect(v, out, 12)) for v, out in zip(viewers, got, strict=True)
        ]
        async with SourceClient(dev_server.ws, session, fps=30) as source:
            for n in range(1, 13):
                await source.send(FapFrame.from_mapping({3: 40.0 * n, 48: 500.0}, number=n))
                await asyncio.sleep(1 / 30)
            await asyncio.wait_for(asyncio.gather(*tasks), 10.0)
    info = q16.mesh_info
    assert info is not None
    by_number = [{u.number: u.deltas for u in out} for out in got]
    common = set(by_number[0]) & set(by_number[1]) & set(by_number[2])
    assert 12 in common
    for n in common:
        reference = by_number[0][n]
        assert reference is not None
        for other in (by_number[1][n], by_number[2][n]):
            assert other is not None
            np.testing.assert_allclose(other, reference, atol=info.step / 2 * 1.001 + 1e-9)
    last = by_number[0][12]
    assert last is not None
    assert float(np.abs(last).max()) > 10 * info.step  # 12 × 40 FAPU of jaw


async def test_geometry_matches_mesh_info(dev_server: ServerProcess) -> None:
    async with ViewerClient(dev_server.ws, "demo") as viewer:
        geometry = await viewer.geometry()
        info = viewer.mesh_info
    assert info is not None
    assert geometry.vertices.shape == (info.vertices, 3)
    assert geometry.vertices.dtype == np.float32
    assert geometry.triangles.ndim == 2
    assert geometry.triangles.shape[1] == 3
    assert int(geometry.triangles.max()) < info.vertices
    extent = geometry.vertices.max(axis=0) - geometry.vertices.min(axis=0)
    assert float(np.linalg.norm(extent)) == pytest.approx(info.bbox_diagonal, rel=1e-3)


async def test_real_server_refuses_a_bad_source_token_with_1008(spawn: Any) -> None:
    server = spawn("--source-token", "clients-token-123")
    with pytest.raises(ServerRefused, match="token") as info:
        async with SourceClient(server.ws, "clients-auth", token="wrong-token-456"):
            pass
    assert info.value.close_code == 1008
    async with SourceClient(server.ws, "clients-auth", token="clients-token-123") as source:
        assert await source.send(FapFrame.from_mapping({3: 100.0}, number=1))
    assert source.counters.sent == 1
