"""The one reconnect loop and the protocol link both Python clients use (client/connection.py).

The loop runs against a client whose connect() is scripted and a clock the test moves; the link
against a scripted socket. No network: the same rules over real sockets are in
tests/integration/test_clients_reconnect.py.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, cast

import pytest
from websockets.exceptions import ConnectionClosedError
from websockets.frames import Close

import client.connection as connection
from client.backoff import BackoffPolicy
from client.connection import (
    RETRY_AFTER_CAP,
    STABLE_CONNECTION,
    Link,
    ReconnectingClient,
    is_fatal,
    parse_retry_after,
)
from client.errors import ConnectError, ServerRefused
from protocol.connection import ClientConnection
from protocol.limits import MAX_SERVER_MESSAGE
from protocol.messages import Bye, Codec, MeshInfo, Role, ViewerHello
from protocol.wire import encode

FAST = BackoffPolicy(initial=0.001, maximum=0.004, jitter=0.0, max_attempts=5)


class FakeSocket:
    """Stands in for a websockets connection: hands out ``incoming``, records the rest."""

    def __init__(self, *incoming: bytes | str) -> None:
        self.incoming = list(incoming)
        self.sent: list[bytes] = []
        self.closed: tuple[int, str] | None = None

    async def recv(self) -> bytes | str:
        return self.incoming.pop(0)

    async def send(self, data: bytes) -> None:
        self.sent.append(data)

    async def close(self, code: int = 1000, reason: str = "") -> None:
        self.closed = (code, reason)


def viewer_link(socket: FakeSocket, hello: ViewerHello) -> Link:
    link = Link("ws://127.0.0.1:1/ws/viewer", cast(Any, socket), ClientConnection(Role.VIEWER))
    link.conn.send(hello)
    link.conn.data_to_send()
    return link


def closed(code: int | None) -> ConnectionClosedError:
    return ConnectionClosedError(None if code is None else Close(code, "bye"), None)


@dataclass
class Counters:
    reconnects: int = 0


class Scripted(ReconnectingClient):
    """A client whose connection attempts fail or succeed as the test says."""

    def __init__(self, outcomes: list[Exception | None], policy: BackoffPolicy = FAST) -> None:
        super().__init__("ws://127.0.0.1:1/ws/viewer", reconnect=True, backoff=policy)
        self.outcomes = outcomes
        self.counters = Counters()
        self.attempts = 0

    async def connect(self) -> None:
        self.attempts += 1
        outcome = self.outcomes.pop(0)
        if outcome is not None:
            raise outcome
        self._established(viewer_link(FakeSocket(), ViewerHello("s")))

    async def close(self) -> None:
        await self._close_link("done")


async def test_failed_attempts_are_retried_until_one_connects_and_counted_once() -> None:
    client = Scripted([ConnectError("down"), ConnectError("down"), None])
    assert await client._reconnect()
    assert client.attempts == 3
    assert client.counters.reconnects == 1
    assert client._backoff.attempt == 3  # the delays start over only once the link works


async def test_a_refusal_is_not_retried_but_a_draining_servers_upgrade_refusal_is() -> None:
    client = Scripted([ServerRefused("u", "bad token", close_code=1008)])
    with pytest.raises(ServerRefused, match="bad token"):
        await client._reconnect()
    assert client.attempts == 1
    draining = ServerRefused("u", "draining", http_status=503, retry_after=0.2)
    client = Scripted([draining, None])
    started = asyncio.get_running_loop().time()
    assert await client._reconnect()
    assert client.attempts == 2
    assert asyncio.get_running_loop().time() - started >= 0.2  # Retry-After, not 0.002 s


async def test_the_loop_gives_up_after_the_policys_attempts() -> None:
    client = Scripted([ConnectError("down")] * 5)
    with pytest.raises(ConnectError, match="gave up after 5 reconnect attempts"):
        await client._reconnect()


async def test_a_closed_client_stops_reconnecting() -> None:
    client = Scripted([ConnectError("down")] * 5)
    client._closing = True
    assert not await client._reconnect()
    assert client.attempts == 0


@pytest.mark.parametrize(
    ("carried", "lasted", "restarts"),
    [(False, 0.1, False), (True, 0.1, True), (False, STABLE_CONNECTION, True)],
)
async def test_the_delays_start_over_only_after_a_connection_worked(
    monkeypatch: pytest.MonkeyPatch, carried: bool, lasted: float, restarts: bool
) -> None:
    now = [100.0]
    monkeypatch.setattr(connection, "time", SimpleNamespace(monotonic=lambda: now[0]))
    client = Scripted([None])
    client._backoff.attempt = 4
    await client.connect()
    link = client._link
    assert link is not None
    if carried:
        client._carried_frame()
    now[0] += lasted
    client._lost(link, closed(1001))
    assert client._link is None
    assert (client._backoff.attempt == 0) is restarts


async def test_a_loss_with_a_fatal_close_code_is_a_refusal() -> None:
    client = Scripted([None])
    await client.connect()
    link = client._link
    assert link is not None
    with pytest.raises(ServerRefused) as refused:
        client._lost(link, closed(1008))
    assert refused.value.close_code == 1008


async def test_a_reply_that_breaks_the_protocol_closes_the_link_with_its_code() -> None:
    answer = MeshInfo("m", 4, Codec.Q16, 1e-3, 1.0)  # a q16 answer to an f32 hello
    socket = FakeSocket(encode(answer))
    link = viewer_link(socket, ViewerHello("s", codec=Codec.F32))
    with pytest.raises(ServerRefused, match="codec q16 to a f32 hello") as refused:
        await link.receive()
    assert refused.value.close_code == 1007
    assert socket.closed is not None
    assert socket.closed[0] == 1007
    assert link.loss(closed(None)) is link.fault  # never retried


async def test_a_text_message_is_a_protocol_fault_1003() -> None:
    socket = FakeSocket("hello")
    link = viewer_link(socket, ViewerHello("s"))
    with pytest.raises(ServerRefused) as refused:
        await link.receive()
    assert refused.value.close_code == 1003


async def test_nothing_is_sent_once_the_server_said_bye() -> None:
    answer = MeshInfo("m", 4, Codec.Q16Z, 1e-3, 1.0)
    socket = FakeSocket(encode(answer), encode(Bye("restart")))
    link = viewer_link(socket, ViewerHello("s"))
    assert [type(m) for m in (await link.receive()).messages] == [MeshInfo]
    assert [type(m) for m in (await link.receive()).messages] == [Bye]
    socket.protocol = SimpleNamespace(close_exc=closed(1000))  # type: ignore[attr-defined]
    with pytest.raises(ConnectionClosedError):
        await link.send(Bye("me too"))
    assert socket.sent == []
    assert socket.closed == (1000, "")


def test_a_link_accepts_what_protocol_md_asks_clients_to_accept() -> None:
    assert ClientConnection(Role.VIEWER).max_size == MAX_SERVER_MESSAGE == 256 * 1024 * 1024


def test_retry_after_is_read_in_seconds_and_capped() -> None:
    assert parse_retry_after("1") == 1.0
    assert parse_retry_after(" 7 ") == 7.0
    assert parse_retry_after("86400") == RETRY_AFTER_CAP
    assert parse_retry_after(None) is None
    assert parse_retry_after("Wed, 21 Oct 2026 07:28:00 GMT") is None  # the back-off decides
    assert parse_retry_after("-3") is None


@pytest.mark.parametrize(
    ("code", "fatal"),
    [
        (1008, True),
        (1002, True),
        (1009, True),
        (4000, True),
        (4999, True),
        (1013, False),
        (1001, False),
        (1011, False),
        (1012, False),
        (5000, False),
        (None, False),
    ],
)
def test_which_codes_end_a_client_for_good(code: int | None, fatal: bool) -> None:
    assert is_fatal(code) is fatal  # PROTOCOL.md §5: 4000-4999 are treated like 1008
