"""Both I/O paths of the server behave the same: below ASGI (default) and plain ASGI.

With ``direct_io`` (facecast's uvicorn protocol) source frames are handled as the protocol
parses them and viewer frames are framed once and written to the transports; with
``FACECAST_DIRECT_IO=0`` everything goes through ASGI ``receive``/``send``. Each test runs on
one server of each kind: what a source and a viewer see must not depend on the path.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path

import httpx
import msgpack
import pytest

from protocol.messages import Bye, Codec, FapMessage, SourceHello, Welcome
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

IDLE = 0.8


@pytest.fixture(scope="module", params=["direct", "asgi"])
def server(request: pytest.FixtureRequest, weights_cache: Path) -> Iterator[ServerProcess]:
    env = {"FACECAST_SOURCE_IDLE_TIMEOUT": str(IDLE), "FACECAST_HELLO_TIMEOUT": "2"}
    if request.param == "asgi":
        env["FACECAST_DIRECT_IO"] = "0"
    proc = ServerProcess(["--cache-dir", str(weights_cache)], env)
    proc.start()
    yield proc
    proc.stop()


def _direct(server: ServerProcess) -> bool:
    return server.env.get("FACECAST_DIRECT_IO") != "0"


async def test_frames_reach_every_viewer_in_order(server: ServerProcess) -> None:
    session = "paths-order"
    numbers = range(1, 61)
    async with (
        httpx.AsyncClient(base_url=server.base, trust_env=False, timeout=10) as http,
        viewer(server, session, Codec.Q16Z) as (v1, _),
        viewer(server, session, Codec.F32) as (v2, _),
        source(server, session, fps=60) as src,
    ):
        got = await asyncio.gather(
            collect_deltas(v1, numbers[-1]),
            collect_deltas(v2, numbers[-1]),
            send_frames(src, numbers, fps=40),
        )
        await asyncio.sleep(0.2)
        snap = (await http.get(f"/api/sessions/{session}")).json()
        assert snap["source"]["io"] == ("direct" if _direct(server) else "asgi")
    for deltas, _ in got[:2]:
        seen = [d.number for d in deltas]
        assert seen == sorted(set(seen))
        assert seen[-1] == numbers[-1]
    assert snap["frames_in"] == len(numbers)
    if _direct(server):
        assert snap["frames_direct"] > 0
    else:
        assert snap["frames_direct"] == 0, "direct_io off must not use the direct writer"


async def test_frames_sent_before_the_welcome_are_kept_in_order(server: ServerProcess) -> None:
    # On the direct path the frames that arrived before the reader switched over sit in the
    # ASGI queue: they must come first, then the rest, none lost.
    session = "paths-early"
    async with (
        viewer(server, session, Codec.F32) as (watch, _),
        ws_connect(f"{server.ws}/ws/source") as src,
    ):
        await src.send(encode(SourceHello(session, 60.0)))
        for n in range(1, 21):  # no wait for the welcome
            await src.send(encode(FapMessage(frame(n))))
        await recv_until(src, Welcome)
        await send_frames(src, range(21, 31), fps=40)
        deltas, _ = await collect_deltas(watch, 30)
    seen = [d.number for d in deltas]
    assert seen == sorted(set(seen)), seen
    assert seen[-1] == 30


async def test_a_text_message_after_the_hello_closes_with_1003(server: ServerProcess) -> None:
    async with source(server, "paths-text") as src:
        await src.send("not binary")
        assert await close_code(src) == 1003


async def test_a_bad_frame_closes_with_1007(server: ServerProcess) -> None:
    async with source(server, "paths-nan") as src:
        await src.send(msgpack.packb({"type": "fap", "n": 1, "f": {3: float("nan")}}))
        assert await close_code(src) == 1007


async def test_bye_ends_the_source_normally(server: ServerProcess) -> None:
    async with source(server, "paths-bye") as src:
        await send_frames(src, range(1, 4), fps=30)
        await src.send(encode(Bye("done")))
        assert await close_code(src) == 1000


async def test_an_idle_source_is_closed_after_the_idle_timeout(server: ServerProcess) -> None:
    loop = asyncio.get_running_loop()
    async with source(server, "paths-idle") as src:
        await send_frames(src, range(1, 8), fps=20)  # longer than IDLE in total
        stopped = loop.time()
        assert await close_code(src, seconds=5) == 1001
    waited = loop.time() - stopped
    assert IDLE * 0.9 <= waited <= IDLE * 1.25 + 0.6, f"closed after {waited:.2f} s"


async def test_frames_then_an_immediate_close_are_all_delivered(server: ServerProcess) -> None:
    # The hello, the frames and the close can all be queued before the reader switches to the
    # direct path: the frames still go out, in order, and the disconnect still ends the source.
    session = "paths-burst-close"
    async with viewer(server, session, Codec.F32) as (watch, _):
        async with ws_connect(f"{server.ws}/ws/source") as src:
            await src.send(encode(SourceHello(session, 60.0)))
            for n in range(1, 6):
                await src.send(encode(FapMessage(frame(n))))
        deltas, _ = await collect_deltas(watch, 5)
        async with httpx.AsyncClient(base_url=server.base, trust_env=False, timeout=10) as http:
            await asyncio.sleep(0.3)
            snap = (await http.get(f"/api/sessions/{session}")).json()
    assert [d.number for d in deltas][-1] == 5
    assert snap["source_present"] is False, "the closed source must be gone"
    assert snap["frames_in"] == 5
