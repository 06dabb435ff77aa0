"""Churn: connects and disconnects in a bounded loop, sources flapping.

Connections end every way a real network ends them: bye, a close frame, a TCP reset in the
middle of a session, a socket dropped before the handshake or before the hello. Afterwards the
server must be back where it started: no open connections in ``/healthz``, no viewers or
sources left in ``/api/sessions``, file descriptors back to the baseline, RSS within a bound.

CI form: 300 cycles. Long form (FACECAST_SLOW=1): 5,000 cycles.
"""

from __future__ import annotations

import asyncio
import random
import socket
import struct
import time
from collections import Counter
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed

from protocol.frame import FapFrame
from protocol.messages import Codec, FapMessage, MeshInfo, SourceHello, ViewerHello, Welcome
from protocol.wire import encode
from tests.support.faults import (
    Spawn,
    alive,
    healthz,
    long_form,
    process,
    raw_ws,
    rss_mb,
    sessions,
    settle,
    ws_frame,
)
from tests.support.live_server import ServerProcess, recv_until, ws_connect

SESSIONS = [f"churn{i}" for i in range(8)]
FD_SLACK = 6
"""File descriptors the server may legitimately hold open afterwards (logs, epoll, pools)."""


def _reset(sock: socket.socket) -> None:
    """Close with a TCP RST instead of a FIN: the rudest way a peer can leave."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()


async def _viewer_bye(server: ServerProcess, rng: random.Random) -> None:
    async with ws_connect(f"{server.ws}/ws/viewer") as ws:
        codec = rng.choice(list(Codec))
        await ws.send(
            encode(ViewerHello(rng.choice(SESSIONS), None, codec, None, rng.random() < 0.2))
        )
        await recv_until(ws, MeshInfo, 10.0)
        if rng.random() < 0.5:
            await ws.send(b"\x81\xa4type\xa3bye")


def _viewer_reset(server: ServerProcess, rng: random.Random) -> None:
    with raw_ws(server.port, "/ws/viewer") as (sock, head):
        assert b" 101 " in head.split(b"\r\n", 1)[0]
        sock.sendall(ws_frame(encode(ViewerHello(rng.choice(SESSIONS), None, Codec.Q16Z))))
        sock.recv(4096)  # mesh_info (or part of it)
        _reset(sock)


def _drop_before_handshake(server: ServerProcess, rng: random.Random) -> None:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=5)
    if rng.random() < 0.5:
        sock.sendall(b"GET /ws/viewer HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n")
    _reset(sock)


def _drop_before_hello(server: ServerProcess, rng: random.Random) -> None:
    with raw_ws(server.port, rng.choice(["/ws/viewer", "/ws/source"])) as (sock, _):
        _reset(sock)


async def _source_flap(server: ServerProcess, rng: random.Random) -> None:
    session = rng.choice(SESSIONS)
    try:
        async with ws_connect(f"{server.ws}/ws/source") as ws:
            await ws.send(encode(SourceHello(session, 60.0)))
            await recv_until(ws, Welcome, 10.0)
            for n in range(rng.randint(1, 8)):
                frame = FapFrame.from_mapping({3: float(n * 10)}, number=n)
                await ws.send(encode(FapMessage(frame)))
            if rng.random() < 0.5:
                await ws.send(b"\x81\xa4type\xa3bye")
    except (ConnectionClosed, AssertionError, TimeoutError):
        pass  # another flapping source held the session (1013): part of the churn


async def churn(server: ServerProcess, cycles: int, budget: float, seed: int = 8) -> Counter[str]:
    """``cycles`` connection lifetimes on 8 concurrent workers (bounded by ``budget`` s)."""
    done: Counter[str] = Counter()
    deadline = time.monotonic() + budget
    counter = iter(range(cycles))

    async def worker(wid: int) -> None:
        rng = random.Random(seed * 1000 + wid)
        for _ in counter:
            if time.monotonic() > deadline:
                return
            kind = rng.choice(["viewer_bye", "viewer_reset", "no_handshake", "no_hello", "source"])
            if kind == "viewer_bye":
                await _viewer_bye(server, rng)
            elif kind == "viewer_reset":
                await asyncio.to_thread(_viewer_reset, server, rng)
            elif kind == "no_handshake":
                await asyncio.to_thread(_drop_before_handshake, server, rng)
            elif kind == "no_hello":
                await asyncio.to_thread(_drop_before_hello, server, rng)
            else:
                await _source_flap(server, rng)
            done[kind] += 1

    await asyncio.gather(*(worker(w) for w in range(8)))
    return done


def _state(server: ServerProcess) -> dict[str, Any]:
    proc = process(server)
    return {
        "fds": proc.num_fds(),
        "threads": proc.num_threads(),
        "rss": rss_mb(server),
        "connections": healthz(server)["connections"],
    }


async def _churn_test(server: ServerProcess, cycles: int, budget: float) -> None:
    await churn(server, 40, 30.0, seed=1)  # warm-up: imports, pools, first sessions
    assert settle(lambda: healthz(server)["connections"] <= 1, 15.0)
    before = _state(server)
    t0 = time.monotonic()
    done = await churn(server, cycles, budget)
    elapsed = time.monotonic() - t0
    # the server notices resets and dropped handshakes within its hello timeout (2 s here)
    settled = await asyncio.to_thread(
        settle, lambda: healthz(server)["connections"] <= before["connections"], 20.0
    )
    after = _state(server)
    snap = sessions(server)
    print(
        f"\nchurn: {sum(done.values())} cycles in {elapsed:.1f} s {dict(done)}; "
        f"fds {before['fds']} -> {after['fds']}, threads {before['threads']} -> "
        f"{after['threads']}, RSS {before['rss']:.1f} -> {after['rss']:.1f} MB"
    )
    assert alive(server)
    assert sum(done.values()) == cycles, f"only {sum(done.values())} cycles within {budget} s"
    assert settled, f"connections left open: {healthz(server)}"
    for name in SESSIONS:
        if name in snap:
            assert snap[name]["viewers"] == 0, snap[name]
            assert not snap[name]["source_present"], snap[name]
    assert after["fds"] <= before["fds"] + FD_SLACK, (before, after)
    assert after["threads"] <= before["threads"] + 2, (before, after)
    assert after["rss"] - before["rss"] <= 25.0, (before, after)


@pytest.mark.timeout(120)
async def test_churn_leaves_no_connections_fds_or_memory(spawn: Spawn) -> None:
    """CI form: 300 connection lifetimes of every kind on a fresh server."""
    server = spawn(env={"FACECAST_HELLO_TIMEOUT": "1.0"})
    await _churn_test(server, 300, 60.0)


@long_form
@pytest.mark.slow
@pytest.mark.timeout(1800)
async def test_churn_long_form(spawn: Spawn) -> None:
    server = spawn(env={"FACECAST_HELLO_TIMEOUT": "1.0"})
    await _churn_test(server, 5000, 1500.0)
