"""Floods: sources far above their declared rate, over-size messages, too many
connections from one address, and sessions created by the thousand — limited, reported in
``/metrics`` (and close codes), and without effect on a well-behaved probe session.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus

from protocol.frame import FapFrame
from protocol.messages import Codec, FapMessage, MeshInfo, SourceHello, ViewerHello, Welcome
from protocol.wire import encode
from server.hub.hub import VIEWER_SESSIONS_PER_SESSION
from tests.support.faults import (
    Probe,
    Spawn,
    alive,
    assert_fps,
    long_form,
    metric,
    rss_mb,
    session_detail,
)
from tests.support.live_server import ServerProcess, recv_until, ws_connect

VIEWER_ONLY = VIEWER_SESSIONS_PER_SESSION * 256
"""Sessions with only viewers a default server keeps (server/hub/hub.py)."""
DECLARED = 30.0
RATE_SLACK = 1.5  # server default: a source may exceed its declared fps by this factor
BUDGET = DECLARED * RATE_SLACK


def _frame(n: int) -> bytes:
    return encode(FapMessage(FapFrame.from_mapping({3: float(n % 500), 19: 7.0}, number=n)))


async def _close_code(ws: Any, seconds: float = 10.0) -> tuple[int | None, list[int]]:
    errors: list[int] = []
    try:
        async with asyncio.timeout(seconds):
            while True:
                data = await ws.recv()
                if isinstance(data, bytes) and data[:1] == b"\x82" and b"error" in data[:16]:
                    errors.append(int.from_bytes(data[data.index(b"code") + 5 :][:2], "big"))
    except ConnectionClosed as exc:
        return (exc.rcvd.code if exc.rcvd is not None else None), errors
    except TimeoutError:
        return -1, errors


async def _flood(
    server: ServerProcess, session: str, rate: float | None, seconds: float
) -> dict[str, Any]:
    """A source declaring 30 fps that sends at ``rate`` (None: as fast as it can)."""
    sent = 0
    code: int | None = None
    async with ws_connect(f"{server.ws}/ws/source") as ws:
        await ws.send(encode(SourceHello(session, DECLARED)))
        welcome = await recv_until(ws, Welcome)
        start = time.monotonic()
        try:
            while time.monotonic() - start < seconds:
                await ws.send(_frame(sent))
                sent += 1
                if rate is not None:
                    delay = start + sent / rate - time.monotonic()
                    if delay > 0:
                        await asyncio.sleep(delay)
                elif sent % 50 == 0:
                    await asyncio.sleep(0)  # let the close frame in
        except ConnectionClosed as exc:
            code = exc.rcvd.code if exc.rcvd is not None else None
        elapsed = time.monotonic() - start
        if code is None and rate is None:
            code, _ = await _close_code(ws)
    return {"sent": sent, "elapsed": elapsed, "code": code, "max_fps": welcome.max_fps}


@pytest.mark.timeout(60)
async def test_source_flood_is_cut_off_and_reported(hard_server: ServerProcess) -> None:
    """A source at full speed (thousands of fps against 30 declared) is closed with 1008."""
    server = hard_server
    closed_before = metric(server, "facecast_ws_closed_total", role="source", code="1008")
    probe = Probe(server, "floodwatch", viewers=5, seconds=30.0).start()
    try:
        await asyncio.sleep(1.0)
        flood = await _flood(server, "flood", None, 4.0)
        await asyncio.sleep(2.0)  # the probe keeps measuring a while after the cut-off
        probe.stop()
        result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    print(f"\nflood: {flood}; probe min fps {result['min_fps']}")
    assert flood["max_fps"] == pytest.approx(BUDGET)
    assert flood["code"] == 1008, flood
    snap = session_detail(server, "flood")
    assert snap["frames_rate_dropped"] > 0
    # accepted frames stay within the budget plus its burst, whatever was sent
    assert snap["frames_in"] <= BUDGET * flood["elapsed"] + BUDGET + 5, snap
    assert metric(server, "facecast_frames_rate_dropped_total", session="flood") > 0
    assert (
        metric(server, "facecast_ws_closed_total", role="source", code="1008") == closed_before + 1
    )
    assert server.logged("source closed session=flood reason=rate")
    assert_fps(result)


@pytest.mark.timeout(60)
async def test_source_moderately_over_rate_is_throttled_not_closed(
    hard_server: ServerProcess,
) -> None:
    """90 fps against 30 declared: trimmed to the 45 fps budget, the connection stays up."""
    server = hard_server
    flood = await _flood(server, "overrate", 90.0, 3.0)
    assert flood["code"] is None, flood
    snap = session_detail(server, "overrate")
    accepted, dropped = snap["frames_in"], snap["frames_rate_dropped"]
    assert accepted + dropped == flood["sent"]
    assert accepted <= BUDGET * flood["elapsed"] + BUDGET + 5, snap
    assert dropped >= flood["sent"] - (BUDGET * flood["elapsed"] + BUDGET + 5), snap


@pytest.mark.timeout(60)
async def test_oversized_messages_are_refused_with_1009(hard_server: ServerProcess) -> None:
    for endpoint in ("source", "viewer"):
        closed_1009 = metric(hard_server, "facecast_ws_closed_total", code="1009")
        async with ws_connect(f"{hard_server.ws}/ws/{endpoint}") as ws:
            if endpoint == "source":
                await ws.send(encode(SourceHello("bigframes", DECLARED)))
                await recv_until(ws, Welcome)
            else:
                await ws.send(encode(ViewerHello("bigframes", None, Codec.Q16)))
                await recv_until(ws, MeshInfo)
            try:
                await ws.send(
                    b"\x82\xa4type\xa3fap\xa1p\xc6" + (1 << 20).to_bytes(4, "big") + bytes(1 << 20)
                )
            except OSError:
                # The server refused at the frame's header and closed while the body was still
                # in flight (a busy machine): TCP resets, and the close frame it sent is lost
                # with the reset. Its own count says which code it closed with.
                code = None
            else:
                code, _ = await _close_code(ws)
        if code is None:
            await asyncio.sleep(0.5)
            assert metric(hard_server, "facecast_ws_closed_total", code="1009") > closed_1009
        else:
            assert code == 1009, f"{endpoint}: {code}"
    assert alive(hard_server)


@pytest.mark.timeout(60)
async def test_oversized_messages_are_reported(spawn: Spawn) -> None:
    """uvicorn closes an over-size message with 1009 itself; the app still counts and logs it."""
    server = spawn()
    async with ws_connect(f"{server.ws}/ws/viewer") as ws:
        await ws.send(encode(ViewerHello("big", None, Codec.Q16)))
        await recv_until(ws, MeshInfo)
        await ws.send(bytes(100_000))
        code, _ = await _close_code(ws)
    assert code == 1009
    await asyncio.sleep(0.5)
    assert metric(server, "facecast_ws_closed_total", code="1009") >= 1
    assert server.logged("code=1009")


async def _hold(server: ServerProcess, session: str, count: int, hold: float) -> dict[str, int]:
    """``count`` viewers from 127.0.0.1 at once; how many were accepted and how many refused."""
    outcome = {"accepted": 0, "refused": 0}
    codes: list[int | None] = []

    async def one() -> None:
        try:
            async with ws_connect(f"{server.ws}/ws/viewer", open_timeout=30) as ws:
                await ws.send(encode(ViewerHello(session, None, Codec.Q16Z)))
                await recv_until(ws, MeshInfo, 20.0)
                outcome["accepted"] += 1
                await asyncio.sleep(hold)
        except ConnectionClosed as exc:
            # refused after the handshake (the limit is checked on accept): 1013
            codes.append(exc.rcvd.code if exc.rcvd is not None else None)
            outcome["refused"] += 1
        except InvalidStatus:
            outcome["refused"] += 1

    # In waves of 100: an address may also have at most max_connections_per_host connections
    # in their handshake at once (server/web/http_guards.py), and this counts the limit on open
    # WebSockets, which refuses with 1013.
    tasks = []
    for wave in range(0, count, 100):
        tasks += [asyncio.create_task(one()) for _ in range(min(100, count - wave))]
        await asyncio.sleep(0.5)
    await asyncio.gather(*tasks)
    assert set(codes) <= {1013}, codes
    return outcome


@pytest.mark.timeout(120)
async def test_too_many_connections_from_one_address_are_limited(spawn: Spawn) -> None:
    """300 viewers from 127.0.0.1 against max_connections_per_host (default 256)."""
    from server.config import ServerConfig

    limit = ServerConfig().max_connections_per_host
    assert 0 < limit < 290, "the test assumes a default limit below its 300 connections"
    server = spawn()
    outcome = await _hold(server, "crowd", 300, 2.0)
    print(f"\nper-host limit: {outcome}")
    assert outcome["accepted"] == limit, outcome
    assert outcome["refused"] == 300 - limit, outcome
    assert metric(server, "facecast_ws_closed_total", role="viewer", code="1013") == 300 - limit
    assert server.logged("reason=too-many-connections")
    # the slots come back when the connections close
    assert (await _hold(server, "crowd", 10, 0.1))["accepted"] == 10


@pytest.mark.timeout(120)
async def test_thousands_of_session_names_do_not_grow_memory(spawn: Spawn) -> None:
    """Viewers are open by default, so anyone can name sessions: 1,500 distinct names."""
    server = spawn()

    async def one(name: str) -> None:
        async with ws_connect(f"{server.ws}/ws/viewer") as ws:
            await ws.send(encode(ViewerHello(name, None, Codec.Q16Z)))
            await recv_until(ws, MeshInfo)

    # Fill the table of viewer-only sessions (4 x max_sessions) and the allocator's high-water
    # mark first: later names evict older sessions, so from here on memory must stay flat.
    for start in range(0, VIEWER_ONLY + 100, 10):
        await asyncio.gather(*(one(f"warm{i}") for i in range(start, start + 10)))
    before = rss_mb(server)
    for start in range(0, 1500, 10):
        await asyncio.gather(*(one(f"name{i}") for i in range(start, start + 10)))
    after = rss_mb(server)
    async with httpx.AsyncClient(base_url=server.base, trust_env=False) as client:
        text = (await client.get("/metrics")).text
    labelled = {
        line.split('session="', 1)[1].split('"', 1)[0]
        for line in text.splitlines()
        if 'session="' in line
    }
    print(f"\nsession names: RSS {before:.1f} -> {after:.1f} MB, {len(labelled)} label values")
    assert len(labelled) <= VIEWER_ONLY + 8, f"{len(labelled)} session label values in /metrics"
    assert after - before <= 4.0, f"RSS grew {after - before:.1f} MB for 1,500 session names"


@long_form
@pytest.mark.slow
@pytest.mark.timeout(600)
async def test_source_floods_long_form(hard_server: ServerProcess) -> None:
    """Two minutes of a flooder that reconnects as soon as it is cut off, next to a probe."""
    server = hard_server
    probe = Probe(server, "floodwatch-long", viewers=20, seconds=300.0).start()
    try:
        rss_before = rss_mb(server)
        deadline = time.monotonic() + 120.0
        rounds = 0
        while time.monotonic() < deadline:
            flood = await _flood(server, f"flood-long-{rounds % 4}", None, 4.0)
            assert flood["code"] == 1008, flood
            rounds += 1
        rss_after = rss_mb(server)
        probe.stop()
        result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    print(f"\nflood long: {rounds} floods, RSS {rss_before:.1f} -> {rss_after:.1f} MB")
    assert_fps(result)
    assert rss_after - rss_before <= 20.0
