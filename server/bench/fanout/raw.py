"""The reference server of ``facecast bench fanout``: a minimal ``websockets`` ``broadcast()``.

What the fastest plain Python fan-out costs on this machine, to set facecast's figures beside:
``websockets.asyncio.server.serve`` with ``compression=None`` (per-message deflate off, as
facecast runs) and the ``facecast.v1`` subprotocol, so the same viewers and the same paced
source connect. Each frame the source sends is unpacked for its number ``n`` and stamp ``t``,
and answered with a ``delta`` message (the same msgpack map facecast sends: frame number,
server time, codec, the source's stamp, payload) around ``payloads[n % len(payloads)]``, the
payload facecast sent for that frame of the source's cycle, handed to ``broadcast()``, which
writes the one bytes object to every viewer without awaiting any of them. So both servers send
the same bytes in the same order, and the latency is source → viewer for both. A viewer's first
message (its ``hello``) is read for its role only; the reference does no validation, no deformation,
no encoding beyond the one ``unpackb``/``packb`` per frame, no per-viewer bookkeeping.

It runs as its own ``spawn`` process (:func:`raw_server_main`) so its CPU can be read from its
pid, and reports its port on a queue.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine
from typing import Any, Protocol

import msgpack
from websockets.asyncio.server import ServerConnection, broadcast, serve
from websockets.exceptions import ConnectionClosed
from websockets.typing import Subprotocol

from server.bench.fanout.worker import SUBPROTOCOL

MAX_SECONDS = 1800.0
Handler = Callable[[ServerConnection], Awaitable[None]]


class QueueLike(Protocol):
    def put(self, obj: Any, block: bool = ..., timeout: float | None = ...) -> None: ...


class EventLike(Protocol):
    def is_set(self) -> bool: ...


async def _member_until_closed(ws: ServerConnection, group: set[ServerConnection]) -> None:
    """Keep ``ws`` in ``group`` (a broadcast target) while it is open."""
    group.add(ws)
    try:
        await ws.wait_closed()
    finally:
        group.discard(ws)


@contextlib.asynccontextmanager
async def _listen(handler: Handler, out: QueueLike) -> AsyncIterator[None]:
    """Serve ``handler`` on 127.0.0.1 as facecast is served (no compression, the subprotocol),
    and tell the parent the port."""
    async with serve(
        handler,
        "127.0.0.1",
        0,
        compression=None,
        subprotocols=[Subprotocol(SUBPROTOCOL)],
        max_size=64 * 1024,
        backlog=4096,
    ) as server:
        port = next(iter(server.sockets)).getsockname()[1]
        out.put({"kind": "port", "port": int(port)})
        yield


async def _serve(
    payloads: list[bytes],
    codec: str,
    out: QueueLike,
    stop: EventLike,
    max_seconds: float,
) -> None:
    viewers: set[ServerConnection] = set()

    async def from_source(ws: ServerConnection) -> None:
        await ws.send(WELCOME)
        cycle = len(payloads)
        try:
            async for data in ws:
                if not isinstance(data, bytes):  # the protocol is binary only
                    continue
                frame = msgpack.unpackb(data, strict_map_key=False)  # FAP maps: int keys
                number = frame["n"]
                message = msgpack.packb(
                    {
                        "type": "delta",
                        "n": number,
                        "t_srv": time.time(),
                        "codec": codec,
                        "t_src": frame["t"],
                        "d": payloads[number % cycle],
                    },
                    use_bin_type=True,
                )
                broadcast(viewers, message)
        except ConnectionClosed:
            pass

    async def handler(ws: ServerConnection) -> None:
        hello = await _hello(ws)
        if hello is None:
            return
        if hello.get("role") == "source":
            await from_source(ws)
        else:
            await _member_until_closed(ws, viewers)

    async with _listen(handler, out):
        await _until_stopped(stop, max_seconds)
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(3.0):
                await asyncio.gather(
                    *(ws.close(1001, "benchmark over") for ws in list(viewers)),
                    return_exceptions=True,
                )


WELCOME = msgpack.packb({"type": "welcome", "v": 1, "session": "", "fps_budget": 45.0})
"""What both references answer a source's hello with (the load sources only wait for it)."""


async def _hello(ws: ServerConnection) -> dict[Any, Any] | None:
    """A connection's first message, unpacked; None when it closed or sent no map."""
    try:
        first = await ws.recv()
        hello = msgpack.unpackb(first if isinstance(first, bytes) else first.encode())
    except (ConnectionClosed, ValueError, TypeError):
        return None
    return hello if isinstance(hello, dict) else None


async def _until_stopped(stop: EventLike, max_seconds: float) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + min(max_seconds, MAX_SECONDS)
    # ``stop`` is a multiprocessing event (set by the parent): it can only be polled.
    while not stop.is_set() and loop.time() < deadline:  # noqa: ASYNC110
        await asyncio.sleep(0.1)


async def _relay(out: QueueLike, stop: EventLike, max_seconds: float) -> None:
    viewers: dict[str, set[ServerConnection]] = {}

    async def handler(ws: ServerConnection) -> None:
        hello = await _hello(ws)
        if hello is None:
            return
        session = str(hello.get("session"))
        if hello.get("role") == "source":
            await ws.send(WELCOME)
            try:
                async for message in ws:
                    broadcast(viewers.get(session, ()), message)
            except ConnectionClosed:
                pass
            return
        await _member_until_closed(ws, viewers.setdefault(session, set()))

    async with _listen(handler, out):
        await _until_stopped(stop, max_seconds)


def _run_on_servers_loop(main: Coroutine[Any, Any, None]) -> None:
    """Run ``main`` on the event loop ``facecast serve`` picks by default (uvloop when it is
    installed), so the two servers differ in their own code only."""
    from server.cli.serve import loop_factory

    with asyncio.Runner(loop_factory=loop_factory("auto")) as runner:
        runner.run(main)


def raw_relay_main(
    payloads: list[bytes],
    codec: str,
    fps: float,
    out: QueueLike,
    stop: EventLike,
    max_seconds: float = 600.0,
) -> None:
    """Process entry point of the sessions reference: a plain relay, source bytes to viewers.

    Each source's messages go, as received, to its session's viewers with ``broadcast()``: no
    validation, no decoding, no re-encoding; what receiving and sending a frame costs in plain
    ``websockets``, the floor under facecast's compact sessions. ``payloads``, ``codec`` and
    ``fps`` are unused (the signature matches :func:`raw_server_main`).
    """
    del payloads, codec, fps
    try:
        _run_on_servers_loop(_relay(out, stop, max_seconds))
    except Exception as exc:
        out.put({"kind": "error", "error": f"{type(exc).__name__}: {exc}"})


def raw_server_main(
    payloads: list[bytes],
    codec: str,
    fps: float,
    out: QueueLike,
    stop: EventLike,
    max_seconds: float = 600.0,
) -> None:
    """Process entry point (importable for ``spawn``): serve until ``stop`` or the deadline.

    ``payloads[k]`` answers a source frame numbered ``n`` with ``n % len(payloads) == k``;
    ``fps`` is unused (the source sets the pace).
    """
    del fps
    if not payloads:
        out.put({"kind": "error", "error": "no payloads to broadcast"})
        return
    try:
        _run_on_servers_loop(_serve(payloads, codec, out, stop, max_seconds))
    except Exception as exc:  # the parent waits for the port: tell it what went wrong
        out.put({"kind": "error", "error": f"{type(exc).__name__}: {exc}"})
