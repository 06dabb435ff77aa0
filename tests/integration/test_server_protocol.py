"""Handshake, compression, malformed input and rate limits on a real server."""

from __future__ import annotations

import asyncio

import httpx
import msgpack
import pytest
from websockets.exceptions import InvalidStatus

from protocol.messages import Codec, DeltaFrame, FapMessage, SourceHello, Status
from protocol.wire import encode
from tests.support.live_server import (
    ServerProcess,
    close_code,
    collect_deltas,
    frame,
    recv_until,
    send_frames,
    source,
    viewer,
    ws_connect,
)


async def test_handshake_without_the_subprotocol_is_refused(dev_server: ServerProcess) -> None:
    for path in ("/ws/source", "/ws/viewer"):
        with pytest.raises(InvalidStatus) as info:
            async with ws_connect(f"{dev_server.ws}{path}", subprotocols=None):
                pass
        assert info.value.response.status_code == 403
    with pytest.raises(InvalidStatus):
        async with ws_connect(f"{dev_server.ws}/ws/viewer", subprotocols=["facecast.v0"]):
            pass


async def test_per_message_deflate_is_off_even_when_offered(dev_server: ServerProcess) -> None:
    async with ws_connect(f"{dev_server.ws}/ws/viewer", compression="deflate") as ws:
        assert ws.request is not None
        assert ws.response is not None
        assert "permessage-deflate" in ws.request.headers.get("Sec-WebSocket-Extensions", "")
        assert "Sec-WebSocket-Extensions" not in ws.response.headers
        assert ws.response.headers["Sec-WebSocket-Protocol"] == "facecast.v1"


@pytest.mark.parametrize(
    ("payload", "code"),
    [
        (b"\xc1 definitely not msgpack", 1007),
        (msgpack.packb([1, 2, 3]), 1007),
        (msgpack.packb({"type": "teleport"}), 1002),
        (msgpack.packb({"type": "hello", "role": "source", "v": 1, "session": "x"}), 1007),
        (
            msgpack.packb({"type": "hello", "role": "source", "v": 2, "session": "x", "fps": 30}),
            1002,
        ),
        (b"x" * (128 * 1024), 1009),
        ("a text frame", 1003),
    ],
    ids=[
        "not-msgpack",
        "not-a-map",
        "unknown-type",
        "missing-field",
        "bad-version",
        "too-big",
        "text",
    ],
)
async def test_malformed_messages_close_with_the_right_code_and_others_continue(
    dev_server: ServerProcess, payload: bytes | str, code: int, request: pytest.FixtureRequest
) -> None:
    session = f"malformed-{request.node.callspec.id}"
    async with (
        viewer(dev_server, session, Codec.F32) as (watcher, _),
        source(dev_server, session, fps=30) as src,
    ):
        async with ws_connect(f"{dev_server.ws}/ws/source") as bad:
            await bad.send(payload)
            assert await close_code(bad) == code
        # The good source and its viewer never noticed.
        await send_frames(src, range(1, 6), fps=50)
        deltas, _ = await collect_deltas(watcher, 5)
        assert [d.number for d in deltas][-5:] == [1, 2, 3, 4, 5]


async def test_malformed_frame_after_hello_closes_the_source(dev_server: ServerProcess) -> None:
    async with source(dev_server, "bad-frame") as src:
        await src.send(msgpack.packb({"type": "fap", "n": 1, "f": {3: float("nan")}}))
        assert await close_code(src) == 1007


async def test_no_hello_closes_after_the_hello_timeout(dev_server: ServerProcess) -> None:
    # The dev server runs with FACECAST_HELLO_TIMEOUT=1.0.
    async with ws_connect(f"{dev_server.ws}/ws/viewer") as ws:
        assert await close_code(ws, seconds=5.0) == 1008


async def test_a_source_flooding_far_above_its_rate_is_dropped_then_closed(
    dev_server: ServerProcess,
) -> None:
    session = "flood"
    async with viewer(dev_server, session, Codec.F32) as (watcher, _):
        async with ws_connect(f"{dev_server.ws}/ws/source") as src:
            await src.send(encode(SourceHello(session, 10.0)))
            for n in range(1, 600):
                try:
                    await src.send(encode(FapMessage(frame(n))))
                except Exception:
                    break
            assert await close_code(src) == 1008
        async with httpx.AsyncClient(base_url=dev_server.base, trust_env=False) as http:
            snap = (await http.get(f"/api/sessions/{session}")).json()
        assert snap["frames_rate_dropped"] > 0
        # Only about a second's budget (10 fps x 1.5, burst 15) got through.
        assert 1 <= snap["frames_in"] <= 40
        assert snap["source_present"] is False
        first = await recv_until(watcher, DeltaFrame)
        assert first.number >= 1


async def test_a_source_slightly_over_its_rate_is_trimmed_not_closed(
    dev_server: ServerProcess,
) -> None:
    session = "trim"
    async with source(dev_server, session, fps=10.0) as src:
        # 20 fps for 1.5 s against a 15 fps budget (burst 15): some frames dropped, no close.
        await send_frames(src, range(1, 31), fps=20)
        await asyncio.sleep(0.1)
        assert src.state.name == "OPEN"
        async with httpx.AsyncClient(base_url=dev_server.base, trust_env=False) as http:
            snap = (await http.get(f"/api/sessions/{session}")).json()
        assert snap["source_present"] is True
        assert snap["frames_in"] + snap["frames_rate_dropped"] == 30


@pytest.mark.parametrize("name", [".", "..", ".hidden"])
async def test_session_ids_with_a_leading_dot_are_refused(
    dev_server: ServerProcess, name: str
) -> None:
    for path, hello in (
        ("/ws/source", {"type": "hello", "role": "source", "v": 1, "session": name, "fps": 30}),
        (
            "/ws/viewer",
            {"type": "hello", "role": "viewer", "v": 1, "session": name, "codec": "f32"},
        ),
    ):
        async with ws_connect(f"{dev_server.ws}{path}") as ws:
            await ws.send(msgpack.packb(hello))
            assert await close_code(ws) == 1007


async def test_oversized_messages_are_counted_and_logged(dev_server: ServerProcess) -> None:
    async with httpx.AsyncClient(base_url=dev_server.base, trust_env=False) as http:

        async def closed_1009() -> float:
            text = (await http.get("/metrics")).text
            line = 'facecast_ws_closed_total{code="1009",role="viewer"} '
            hits = [row for row in text.splitlines() if row.startswith(line)]
            return float(hits[0].split()[-1]) if hits else 0.0

        before = await closed_1009()
        async with viewer(dev_server, "too-big-viewer", Codec.Q16) as (ws, _):
            await ws.send(bytes(100_000))
            assert await close_code(ws) == 1009
        await asyncio.sleep(0.2)
        assert await closed_1009() == before + 1
    assert dev_server.logged("protocol fault role=viewer")


async def test_a_source_gets_status_when_its_viewers_change(dev_server: ServerProcess) -> None:
    # PROTOCOL.md §3.7 promised it; sources never got one (only viewers did).
    async with source(dev_server, "status-to-source") as src:
        first = await recv_until(src, Status, seconds=3.0)
        assert first.source_present
        assert first.viewers == 0
        async with viewer(dev_server, "status-to-source", Codec.Q16Z):
            joined = await recv_until(src, Status, seconds=3.0)
            assert joined.viewers == 1
        left = await recv_until(src, Status, seconds=3.0)
        assert left.viewers == 0
