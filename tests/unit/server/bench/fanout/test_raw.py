"""The raw broadcast() reference answers each source frame with the payload facecast sent for it."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import msgpack
import pytest

import server.bench.fanout.worker as worker


# --- the raw reference's bytes ---------------------------------------------------------------
class _Out:
    def __init__(self) -> None:
        self.items: list[dict[str, Any]] = []
        self.ready = threading.Event()

    def put(self, obj: Any, block: bool = True, timeout: float | None = None) -> None:
        self.items.append(obj)
        self.ready.set()


def _binary(data: str | bytes) -> bytes:
    assert isinstance(data, bytes), "the protocol is binary only"
    return data


@pytest.mark.timeout(30)
async def test_raw_reference_answers_each_source_frame_with_its_cycle_payload() -> None:
    """Frame n gets payload n % cycle, with the source's own stamp: same bytes, same basis."""
    from websockets.asyncio.client import connect
    from websockets.typing import Subprotocol

    from server.bench.fanout.raw import _serve

    payloads = [f"payload-{k}".encode() * (k + 1) for k in range(7)]
    out, stop = _Out(), threading.Event()
    server = asyncio.create_task(_serve(payloads, "q16z", out, stop, 20.0))
    try:
        async with asyncio.timeout(15.0):
            assert await asyncio.to_thread(out.ready.wait, 10.0), "no port reported"
            base = f"ws://127.0.0.1:{out.items[0]['port']}"
            proto = [Subprotocol(worker.SUBPROTOCOL)]
            async with (
                connect(f"{base}/ws/viewer", subprotocols=proto) as viewer,
                connect(f"{base}/ws/source", subprotocols=proto) as source,
            ):
                await viewer.send(msgpack.packb({"type": "hello", "role": "viewer"}))
                await source.send(msgpack.packb({"type": "hello", "role": "source"}))
                welcome = msgpack.unpackb(_binary(await source.recv()))
                assert welcome["type"] == "welcome"
                await asyncio.sleep(0.2)  # the viewer's hello is in before the frames
                numbers = list(range(3, 3 + 2 * len(payloads)))
                for n in numbers:
                    frame = {"type": "fap", "n": n, "t": 100.0 + n, "f": {1: 2}}
                    await source.send(msgpack.packb(frame, use_bin_type=True))
                got = [msgpack.unpackb(_binary(await viewer.recv())) for _ in numbers]
    finally:
        stop.set()
        await server
    assert [m["n"] for m in got] == numbers
    assert [m["d"] for m in got] == [payloads[n % len(payloads)] for n in numbers]
    assert [m["t_src"] for m in got] == [100.0 + n for n in numbers]
    assert {m["codec"] for m in got} == {"q16z"}
