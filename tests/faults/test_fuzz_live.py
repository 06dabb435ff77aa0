"""Protocol fuzzing against a live server.

Random bytes, mutated valid messages, wrong types, truncations, huge announced lengths, text
frames, messages in the wrong state or role, wrong subprotocols and raw-socket garbage are sent
to a real uvicorn server while an out-of-process probe (a 30 fps source and a viewer) watches its
own session. Every connection must end with exactly the close code the reference oracle
(``fuzzing.oracle``: PROTOCOL.md §5 as code) predicts, preceded by an ``error`` message carrying
the same code; the server must never crash; the probe viewer must keep >= 29.5 fps.

CI form: a few thousand messages. Long form (FACECAST_SLOW=1): >= 1,000,000 messages.
"""

from __future__ import annotations

import asyncio
import collections
import os
import random
import socket
import time
from dataclasses import dataclass, field
from typing import Any

import msgpack
import pytest
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed, InvalidStatus

from tests.support.faults import (
    Probe,
    alive,
    assert_fps,
    healthz,
    long_form,
    process,
    raw_ws,
    read_close_code,
    ws_frame,
)
from tests.support.fuzzing import ACCEPTED, Case, make_case, oracle
from tests.support.live_server import ServerProcess, ws_connect

SEED = int(os.environ.get("FACECAST_FUZZ_SEED", "20261213"))
WORKERS = 6


@dataclass
class Tally:
    messages: int = 0
    connections: int = 0
    by_code: collections.Counter[str] = field(default_factory=collections.Counter)
    mismatches: list[str] = field(default_factory=list)
    seconds: float = 0.0
    server_cpu: float = 0.0
    """Server CPU time over wall time while fuzzing (1.0 = one core busy)."""


async def _close_of(ws: ClientConnection, seconds: float) -> tuple[int | None, list[int]]:
    """Read until the server closes: (close code, codes of the error messages seen)."""
    errors: list[int] = []
    try:
        async with asyncio.timeout(seconds):
            while True:
                data = await ws.recv()
                if isinstance(data, bytes):
                    try:
                        obj = msgpack.unpackb(data, strict_map_key=False)
                    except ValueError:
                        continue
                    if isinstance(obj, dict) and obj.get("type") == "error":
                        errors.append(int(obj.get("code", -1)))
    except ConnectionClosed as exc:
        return (exc.rcvd.code if exc.rcvd is not None else None), errors
    except TimeoutError:
        return -1, errors
    return None, errors


async def run_case(server: ServerProcess, case: Case, tally: Tally) -> None:
    expected, decisive = oracle(case)
    async with ws_connect(f"{server.ws}/ws/{case.endpoint}", open_timeout=20) as ws:
        sent = 0
        try:
            for message in case.messages[:decisive]:
                await ws.send(message)
                sent += 1
            if expected == ACCEPTED:
                await ws.send(msgpack.packb({"type": "bye", "reason": "fuzz case done"}))
                sent += 1
        except ConnectionClosed:
            pass
        code, errors = await _close_of(ws, 15.0)
    tally.messages += sent
    tally.connections += 1
    want = {1000} if expected == ACCEPTED else {expected}
    if expected == ACCEPTED and case.endpoint == "source" and sent <= 2:
        want.add(1013)  # a mutated session name may collide with a live session: busy
    tally.by_code[str(code)] += 1
    problem = None
    if code not in want:
        problem = f"closed with {code}, expected {sorted(want)}"
    elif code not in (1000, 1009) and errors != [code]:
        problem = f"error messages {errors} before close {code} (expected exactly [{code}])"
    if problem is not None and len(tally.mismatches) < 20:
        shown = [m[:80] if isinstance(m, bytes) else m[:40] for m in case.messages[:decisive]]
        tally.mismatches.append(f"{case.kind} on /ws/{case.endpoint}: {problem}; sent {shown}")


async def fuzz(
    server: ServerProcess, *, target_messages: int, max_valid: int, budget: float
) -> Tally:
    """Random cases on WORKERS concurrent connections until ``target_messages`` or ``budget``."""
    tally = Tally()
    rng = random.Random(SEED)
    deadline = time.monotonic() + budget
    counter = iter(range(10**9))

    async def worker(wid: int) -> None:
        local = random.Random(rng.randrange(2**32) + wid)
        while tally.messages < target_messages and time.monotonic() < deadline:
            case = make_case(local, next(counter), max_valid=max_valid)
            await run_case(server, case, tally)

    await asyncio.gather(*(worker(w) for w in range(WORKERS)))
    return tally


async def fixed_cases(server: ServerProcess) -> list[str]:
    """Handshake-level and timing cases that random scripts do not reach."""
    problems: list[str] = []
    # wrong or missing subprotocol: the handshake is refused (HTTP 403, PROTOCOL.md §1)
    for offered in (["facecast.v2"], ["FACECAST.V1"], [], ["x", "y"]):
        try:
            async with ws_connect(f"{server.ws}/ws/source", subprotocols=offered or None):
                problems.append(f"subprotocols {offered} were accepted")
        except InvalidStatus as exc:
            if exc.response.status_code != 403:
                problems.append(f"subprotocols {offered}: HTTP {exc.response.status_code}")
    # no hello at all: closed with 1008 after the hello timeout (slow-loris handshake)
    async with ws_connect(f"{server.ws}/ws/viewer") as ws:
        code, _ = await _close_of(ws, 10.0)
        if code != 1008:
            problems.append(f"silent viewer closed with {code}, expected 1008")
    # a message over the 64 KiB limit: 1009 on both endpoints; exactly 64 KiB is fine
    for endpoint in ("source", "viewer"):
        async with ws_connect(f"{server.ws}/ws/{endpoint}") as ws:
            await ws.send(b"\x81\xa4type\xa3bye" + b"\x00" * (64 * 1024))
            code, _ = await _close_of(ws, 10.0)
            if code != 1009:
                problems.append(f"over-size message on {endpoint} closed with {code}")
    pad = 64 * 1024 - 20
    exact = msgpack.packb({"type": "bye", "p": "x" * pad})
    exact = msgpack.packb({"type": "bye", "p": "x" * (pad + 64 * 1024 - len(exact))})
    assert len(exact) == 64 * 1024, len(exact)
    async with ws_connect(f"{server.ws}/ws/source") as ws:
        await ws.send(exact)  # a legal size: refused as bye-before-hello (1002), not as 1009
        code, _ = await _close_of(ws, 10.0)
        if code != 1002:
            problems.append(f"a message of exactly 64 KiB closed with {code}, expected 1002")
    return problems


def raw_garbage_cases(server: ServerProcess, count: int) -> list[str]:
    """Transport-level garbage on raw sockets: not HTTP, broken frames, unmasked frames."""
    rng = random.Random(SEED + 1)
    problems: list[str] = []
    for i in range(count):
        kind = i % 4
        if kind == 0:  # not even HTTP
            with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
                sock.sendall(bytes(rng.randrange(256) for _ in range(rng.randint(1, 2000))))
                sock.shutdown(socket.SHUT_WR)
                try:
                    while sock.recv(65536):
                        pass
                except (TimeoutError, ConnectionResetError):
                    pass
            continue
        with raw_ws(server.port, "/ws/source") as (sock, head):
            if b" 101 " not in head.split(b"\r\n", 1)[0]:
                problems.append(f"raw handshake failed: {head[:60]!r}")
                continue
            rest = head.split(b"\r\n\r\n", 1)[1]
            if kind == 1:  # random bytes where frames belong
                sock.sendall(bytes(rng.randrange(256) for _ in range(rng.randint(2, 600))))
            elif kind == 2:  # an unmasked client frame: RFC 6455 says close with 1002
                sock.sendall(ws_frame(b"\x80", mask=False))
            else:  # a reserved opcode
                sock.sendall(ws_frame(b"abc", opcode=rng.choice([0x3, 0x4, 0xB, 0xF])))
            code = read_close_code(sock, rest, timeout=10.0)
            if kind in (2, 3) and code != 1002:
                problems.append(f"raw frame case {kind}: close code {code}, expected 1002")
    return problems


async def _fuzz_with_probe(
    server: ServerProcess, *, target: int, max_valid: int, budget: float
) -> tuple[Tally, dict[str, Any], list[str]]:
    probe = Probe(server, "fuzzwatch", viewers=1, seconds=budget + 30.0).start()
    try:
        cpu0, t0 = sum(process(server).cpu_times()[:2]), time.monotonic()
        tally = await fuzz(server, target_messages=target, max_valid=max_valid, budget=budget)
        tally.seconds = time.monotonic() - t0
        tally.server_cpu = (sum(process(server).cpu_times()[:2]) - cpu0) / tally.seconds
        problems = await fixed_cases(server)
        problems += await asyncio.to_thread(raw_garbage_cases, server, 40)
        probe.stop()
        result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    return tally, result, problems


@pytest.mark.timeout(150)
async def test_fuzz_live_server_closes_each_bad_connection_correctly(
    hard_server: ServerProcess,
) -> None:
    """CI form: ~10,000 fuzz messages; exact close codes, server alive, probe at full rate."""
    tally, result, problems = await _fuzz_with_probe(
        hard_server, target=10_000, max_valid=12, budget=8.0
    )
    print(
        f"\nfuzz: {tally.messages} messages on {tally.connections} connections in "
        f"{tally.seconds:.1f} s (server CPU {tally.server_cpu:.0%}), close codes "
        f"{dict(tally.by_code)}; probe min fps {result['min_fps']} "
        f"(source late {result['source_late']})"
    )
    assert alive(hard_server), "the server died during fuzzing:\n" + "\n".join(
        hard_server.log[-30:]
    )
    assert healthz(hard_server)["status"] == "ok"
    assert tally.messages >= 2000, f"only {tally.messages} messages in the time budget"
    assert not tally.mismatches, "\n".join(tally.mismatches)
    assert not problems, "\n".join(problems)
    assert_fps(result)
    assert not any("Traceback" in line for line in hard_server.log), "\n".join(
        hard_server.log[-60:]
    )


@long_form
@pytest.mark.slow
@pytest.mark.timeout(3600)
async def test_fuzz_live_long_form(hard_server: ServerProcess) -> None:
    """Long form: >= 1,000,000 messages (most of them frames on fuzzed source sessions)."""
    tally, result, problems = await _fuzz_with_probe(
        hard_server, target=1_000_000, max_valid=150, budget=3000.0
    )
    print(
        f"\nfuzz long: {tally.messages} messages on {tally.connections} connections in "
        f"{tally.seconds:.1f} s (server CPU {tally.server_cpu:.0%}), close codes "
        f"{dict(tally.by_code)}; probe min fps {result['min_fps']} "
        f"(source late {result['source_late']}); {len(tally.mismatches)} mismatches"
    )
    assert alive(hard_server)
    assert tally.messages >= 1_000_000
    assert not tally.mismatches, "\n".join(tally.mismatches)
    assert not problems, "\n".join(problems)
    assert_fps(result)
