"""Slow and stuck viewers.

Among N well-behaved viewers (an out-of-process probe, 30 fps source) sit one viewer that reads
one message per second and stuck viewers that never read at all (a raw TCP socket with a tiny
receive buffer, after a proper handshake and hello). The others must keep >= 29.5 fps, the
server must stop writing to the stuck ones once their socket is full (frames are replaced in
their one-frame mailbox and counted as drops, never queued), and its RSS must stay flat.

CI form: N = 20, 10 s. Long form (FACECAST_SLOW=1): N = 100, 60 s, 5 stuck viewers.
"""

from __future__ import annotations

import asyncio
import socket
import time
from contextlib import ExitStack
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed

from protocol.messages import Codec, ViewerHello
from protocol.wire import encode
from tests.support.faults import (
    Probe,
    Spawn,
    alive,
    assert_fps,
    long_form,
    raw_ws,
    rss_mb,
    session_detail,
    ws_frame,
)
from tests.support.live_server import ServerProcess, ws_connect

RSS_GROWTH_MB = 20.0


async def _slow_reader(server: ServerProcess, session: str, seconds: float) -> dict[str, int]:
    """A viewer that reads one message per second (its client queue holds one message)."""
    got = {"messages": 0}
    # A small, fixed receive buffer: with autotuning the kernel would absorb megabytes of frames
    # for this reader, and the test would measure the client's buffers instead of the server.
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16384)
    sock.setblocking(False)
    await asyncio.get_running_loop().sock_connect(sock, ("127.0.0.1", server.port))
    # close_timeout: a client whose queue is full reads the close reply late; do not wait 10 s
    async with ws_connect(f"{server.ws}/ws/viewer", max_queue=1, close_timeout=1, sock=sock) as ws:
        await ws.send(encode(ViewerHello(session, None, Codec.F32)))
        deadline = time.monotonic() + seconds
        try:
            while time.monotonic() < deadline:
                await asyncio.wait_for(ws.recv(), 5)
                got["messages"] += 1
                await asyncio.sleep(1.0)
        except (ConnectionClosed, TimeoutError):
            pass
    return got


def _stuck(stack: ExitStack, server: ServerProcess, session: str) -> socket.socket:
    """A viewer that completes its handshake and hello, then never reads another byte."""
    sock, head = stack.enter_context(raw_ws(server.port, "/ws/viewer", rcvbuf=4096))
    assert b" 101 " in head.split(b"\r\n", 1)[0], head[:80]
    # f32 frames (12 bytes/vertex) fill the socket fastest: the worst case for server memory
    sock.sendall(ws_frame(encode(ViewerHello(session, None, Codec.F32))))
    return sock


async def _run(
    server: ServerProcess, session: str, *, viewers: int, seconds: float, stuck: int
) -> dict[str, Any]:
    probe = Probe(server, session, viewers=viewers, seconds=seconds).start()
    try:
        with ExitStack() as stack:
            await asyncio.sleep(1.0)
            rss_before = rss_mb(server)
            for _ in range(stuck):
                _stuck(stack, server, session)
            slow_task = asyncio.create_task(_slow_reader(server, session, seconds - 1.0))
            # once the stalled sockets are full the server must stop writing to them: compare
            # two snapshots taken after the buffers filled
            await asyncio.sleep(seconds / 2 - 1.0)
            early = await asyncio.to_thread(session_detail, server, session)
            await asyncio.sleep(seconds / 2 - 2.0)
            snapshot = await asyncio.to_thread(session_detail, server, session)
            rss_after = rss_mb(server)
            slow = await slow_task
            result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    return {
        "probe": result,
        "slow": slow,
        "early": early,
        "snapshot": snapshot,
        "rss_before": rss_before,
        "rss_after": rss_after,
    }


def _check(out: dict[str, Any], *, seconds: float, stuck: int) -> None:
    result, snap = out["probe"], out["snapshot"]
    print(
        f"\nslow viewers: probe min fps {result['min_fps']} median {result['median_fps']}, "
        f"slow viewer read {out['slow']['messages']}, RSS {out['rss_before']:.1f} -> "
        f"{out['rss_after']:.1f} MB"
    )
    assert_fps(result)
    early = {v["id"]: v for v in out["early"]["viewers"] if v["codec"] == "f32"}
    assert len(early) == stuck + 1, out["early"]["viewers"]  # the stuck ones and the slow one
    frames = snap["frames_in"] - out["early"]["frames_in"]  # frames between the snapshots
    span = seconds / 2 - 2.0
    # A stalled viewer may also have been cut off between the snapshots (keepalive); one that is
    # still there must have been sent at most what a 1-fps reader consumes, the rest replaced.
    for v in snap["viewers"]:
        if v["id"] not in early:
            continue
        sent = v["sent"] - early[v["id"]]["sent"]
        drops = v["drops"] - early[v["id"]]["drops"]
        assert sent <= span + 3, f"a stalled viewer was sent {sent} of {frames} frames"
        assert drops >= frames - span - 4, f"only {drops} of {frames} frames dropped"
    assert out["slow"]["messages"] <= seconds + 20
    growth = out["rss_after"] - out["rss_before"]
    assert growth <= RSS_GROWTH_MB, f"server RSS grew {growth:.1f} MB with stalled viewers"


@pytest.mark.timeout(90)
async def test_slow_and_stuck_viewers_do_not_slow_the_others(spawn: Spawn) -> None:
    """CI form: 20 viewers keep 30 fps next to a 1-fps reader and a never-reading socket.

    The server's per-connection send buffer is shrunk to 32 KiB (``send_buffer_bytes``) so
    the stalled sockets fill within a second instead of ~5 s; the long form uses the default.
    """
    server = spawn(env={"FACECAST_SEND_BUFFER_BYTES": "32768"})
    seconds = 10.0
    out = await _run(server, "slowci", viewers=20, seconds=seconds, stuck=1)
    assert alive(server)
    _check(out, seconds=seconds, stuck=1)


@long_form
@pytest.mark.slow
@pytest.mark.timeout(600)
async def test_slow_and_stuck_viewers_long_form(hard_server: ServerProcess) -> None:
    """Long form: 100 viewers, 5 stuck sockets and a 1-fps reader for a minute."""
    seconds = 60.0  # the default 256 KiB send buffer fills in ~5 s at 30 f32 frames/s
    out = await _run(hard_server, "slowlong", viewers=100, seconds=seconds, stuck=5)
    assert alive(hard_server)
    _check(out, seconds=seconds, stuck=5)


async def _wait_until_gone(server: ServerProcess, session: str, seconds: float) -> float:
    """Seconds until the session lists no f32 viewer (the stuck one); fails after ``seconds``."""
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        await asyncio.sleep(0.5)
        detail = await asyncio.to_thread(session_detail, server, session)
        if not any(v["codec"] == "f32" for v in detail["viewers"]):
            return time.monotonic() - start
    pytest.fail(f"the stuck viewer was still connected after {seconds:g} s")


@pytest.mark.timeout(90)
async def test_stuck_viewer_is_aborted_after_the_stall_timeout(spawn: Spawn) -> None:
    """A socket that never reads is cut off (its buffers freed), the others keep their rate.

    ``close()`` cannot end it (it waits for the full buffer to drain, and so does uvicorn's
    keepalive): the server aborts the transport once a send has waited ``viewer_stall_timeout``.
    """
    server = spawn(
        env={"FACECAST_SEND_BUFFER_BYTES": "32768", "FACECAST_VIEWER_STALL_TIMEOUT": "2"}
    )
    session = "stuckci"
    probe = Probe(server, session, viewers=5, seconds=12.0).start()
    try:
        with ExitStack() as stack:
            await asyncio.sleep(1.0)
            _stuck(stack, server, session)
            took = await _wait_until_gone(server, session, 20.0)
            result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    # buffer fill (< 1 s at 32 KiB) + the 2 s stall timeout + polling
    assert took < 10.0, f"aborted only after {took:.1f} s"
    assert server.logged("viewer stalled")
    assert_fps(result)
    assert alive(server)


@long_form
@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_stuck_viewer_is_eventually_disconnected(hard_server: ServerProcess) -> None:
    """Long form: default buffers and the default 30 s stall timeout."""
    session = "stuckforever"
    probe = Probe(hard_server, session, viewers=1, seconds=200.0).start()
    try:
        with ExitStack() as stack:
            _stuck(stack, hard_server, session)
            await _wait_until_gone(hard_server, session, 120.0)
    finally:
        probe.kill()
