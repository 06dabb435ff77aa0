"""Sans-I/O protocol v1 sessions: the rules of who may say what, when — with no sockets.

A :class:`Connection` is fed complete WebSocket messages by an I/O adapter and tells it what to
send; it never reads, writes, sleeps or looks at a clock. The contract (python-websockets style):

* ``receive_data(message)`` — one complete *binary* WebSocket message arrived. Raises
  :class:`~protocol.errors.WireError` when the peer broke the protocol; before raising, the
  connection has moved to CLOSING, queued an ``error`` message (server side) and recorded
  ``close_code`` / ``close_reason`` for the adapter's close frame.
* ``receive_text(text)`` — a text message arrived: always WireError(1003), v1 is binary-only.
* ``events_received()`` — the messages decoded since the last call (swap-and-return).
* ``send(msg)`` — queue a message; raises WireError(1011) when *this* side would break the
  protocol (a local bug, not the peer's fault).
* ``data_to_send()`` — the queued message bytes (swap-and-return); send each as one binary
  WebSocket message, in order.
* ``fail(code, message)`` — reject the peer (bad token, rate, server full): queues ``error``
  (server side), moves to CLOSING, records the close code.
* ``connection_lost()`` — the transport is gone: CLOSED.

The adapter closes the WebSocket with ``close_code`` once ``state`` is CLOSING and
``data_to_send()`` is drained.

States and transitions are data (:data:`TRANSITIONS`, drawn in PROTOCOL.md)::

    AWAIT_HELLO --hello / welcome / mesh_info--> OPEN --bye / error--> CLOSING --lost--> CLOSED
         \\------------------- error / bye / fail ------------------/
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from enum import IntEnum, StrEnum
from typing import Final, NoReturn, TypeAlias

from protocol.codecs import payload_size
from protocol.compact_operator import CompactOperator
from protocol.errors import CLOSE_CODES, CloseCode, WireError
from protocol.limits import MAX_CLIENT_MESSAGE, MAX_SERVER_MESSAGE
from protocol.messages import (
    MESSAGE_TYPES,
    Bye,
    DeltaFrame,
    ErrorMessage,
    FapMessage,
    MeshInfo,
    Message,
    Role,
    SourceHello,
    Status,
    ViewerHello,
    Welcome,
)
from protocol.wire import decode, encode


class State(IntEnum):
    AWAIT_HELLO = 0
    """Handshake not finished: the server waits for ``hello``; a client for its reply."""
    OPEN = 1
    CLOSING = 2
    """A ``bye`` or ``error`` was sent or received; late peer messages are dropped."""
    CLOSED = 3


class Side(StrEnum):
    SERVER = "server"
    CLIENT = "client"


class Direction(StrEnum):
    RECEIVE = "receive"
    SEND = "send"


Table: TypeAlias = Mapping[State, Mapping[Direction, Mapping[type[Message], State]]]

_R, _S = Direction.RECEIVE, Direction.SEND
_AH, _OP, _CL = State.AWAIT_HELLO, State.OPEN, State.CLOSING
_END: Final[Mapping[type[Message], State]] = {ErrorMessage: _CL, Bye: _CL}

TRANSITIONS: Final[Mapping[tuple[Side, Role], Table]] = {
    (Side.SERVER, Role.SOURCE): {
        _AH: {_R: {SourceHello: _OP}, _S: {**_END}},
        _OP: {_R: {FapMessage: _OP, Bye: _CL}, _S: {Welcome: _OP, Status: _OP, **_END}},
    },
    (Side.SERVER, Role.VIEWER): {
        _AH: {_R: {ViewerHello: _OP}, _S: {**_END}},
        _OP: {
            _R: {Bye: _CL},
            _S: {
                MeshInfo: _OP,
                DeltaFrame: _OP,
                CompactOperator: _OP,
                FapMessage: _OP,
                Status: _OP,
                **_END,
            },
        },
    },
    (Side.CLIENT, Role.SOURCE): {
        _AH: {_R: {Welcome: _OP, Status: _AH, **_END}, _S: {SourceHello: _AH, Bye: _CL}},
        _OP: {_R: {Status: _OP, **_END}, _S: {FapMessage: _OP, Bye: _CL}},
    },
    (Side.CLIENT, Role.VIEWER): {
        _AH: {_R: {MeshInfo: _OP, Status: _AH, **_END}, _S: {ViewerHello: _AH, Bye: _CL}},
        _OP: {
            _R: {
                DeltaFrame: _OP,
                CompactOperator: _OP,
                FapMessage: _OP,
                Status: _OP,
                **_END,
            },
            _S: {Bye: _CL},
        },
    },
}
"""(side, role) → state → direction → message class → next state. Anything absent is refused:
WireError(1002) when received, WireError(1011) when sent. CLOSING drops what it receives and
sends nothing; CLOSED accepts nothing."""


def _local(message: str) -> WireError:
    return WireError(message, CLOSE_CODES["internal"])


def _peer(message: str, fault: str = "wrong_state", fld: str | None = None) -> WireError:
    return WireError(message, CLOSE_CODES[fault], field=fld)


def _mode(compact: bool) -> str:
    return "compact" if compact else "delta"


def _check_answer(
    info: MeshInfo, hello: ViewerHello, fault: Callable[[str, str, str | None], WireError]
) -> None:
    """``mesh_info`` answers the viewer's hello: the same compact flag and, for a delta viewer,
    the codec it asked for (§3.4, §4; a compact viewer receives no deltas to decode)."""
    if info.compact != hello.compact:
        raise fault(
            f"mesh_info answers {_mode(info.compact)} mode to a {_mode(hello.compact)} hello "
            f"(mesh_info.compact {info.compact}, hello.compact {hello.compact}; mesh_info must "
            "answer the hello, PROTOCOL.md §4)",
            "wrong_state",
            "compact",
        )
    if not info.compact and info.codec != hello.codec:
        raise fault(
            f"mesh_info answers codec {info.codec.value} to a {hello.codec.value} hello (a "
            "delta viewer receives the codec it asked for)",
            "bad_field",
            "codec",
        )


class Connection:
    """One protocol v1 session as seen from ``side``.

    Args:
        side: SERVER or CLIENT.
        role: the peer role this connection carries (source or viewer). A server may pass None
            to learn it from the ``hello`` (one endpoint for both roles).
        max_size: largest message accepted by :meth:`receive_data`, bytes (1009 beyond).

    Attributes:
        state: the current :class:`State`.
        hello: the ``hello`` sent (client) or received (server), once known.
        mesh_info: the ``mesh_info`` of a viewer session, once sent/received.
        operator_sent: whether the compact operator went across (compact viewer sessions).
        close_code, close_reason: what the adapter should close with (None while open).
    """

    def __init__(self, side: Side, role: Role | None, *, max_size: int) -> None:
        self.side = Side(side)
        if role is None and self.side is Side.CLIENT:
            raise ValueError("a client connection must know its role")
        self.role: Role | None = None if role is None else Role(role)
        self.max_size = max_size
        self.state = State.AWAIT_HELLO
        self.hello: SourceHello | ViewerHello | None = None
        self.welcome: Welcome | None = None
        self.mesh_info: MeshInfo | None = None
        self.operator_sent = False
        self.close_code: int | None = None
        self.close_reason: str | None = None
        self._events: list[Message] = []
        self._outgoing: list[bytes] = []

    # --- the sans-I/O contract -----------------------------------------------------------
    def receive_data(self, data: bytes | bytearray | memoryview) -> None:
        """Feed one complete binary WebSocket message. Raises WireError on a peer fault."""
        if self.state is State.CLOSED:
            raise _local("receive_data() after connection_lost()")
        if self.state is State.CLOSING:
            return  # in flight when we said bye; nothing the peer says matters any more
        if len(data) > self.max_size:
            self._peer_fault(
                _peer(
                    f"message of {len(data)} bytes exceeds the limit of {self.max_size}",
                    "too_big",
                )
            )
        try:
            msg = decode(data)
            if type(msg) is FapMessage and self._takes_frames:
                # A source's frame on an open server connection: TRANSITIONS keeps the state
                # OPEN and no further rule applies (tested), so skip the general bookkeeping.
                self._events.append(msg)
                return
            self._receive(msg)
        except WireError as exc:
            self._peer_fault(exc)

    @property
    def _takes_frames(self) -> bool:
        """Whether a ``fap`` from the peer is accepted as is: a source's, the server open."""
        return self.state is State.OPEN and self.side is Side.SERVER and self.role is Role.SOURCE

    def receive_text(self, text: str) -> None:
        """A text WebSocket message arrived: protocol v1 is binary-only (1003)."""
        if self.state in (State.CLOSING, State.CLOSED):
            return
        self._peer_fault(
            _peer(
                "protocol v1 messages are binary WebSocket messages, not text",
                "text_frame",
            )
        )

    def events_received(self) -> list[Message]:
        """Messages received since the last call, oldest first."""
        events, self._events = self._events, []
        return events

    def send(self, msg: Message) -> None:
        """Queue ``msg``; raises WireError(1011) if sending it now breaks the protocol."""
        self._check_send(msg)
        self.state = self._next(Direction.SEND, msg)
        match msg:
            case SourceHello() | ViewerHello():
                self.hello = msg
            case Welcome():
                self.welcome = msg
            case MeshInfo():
                self.mesh_info = msg
            case CompactOperator():
                self.operator_sent = True
            case ErrorMessage(code, message):
                self._record_close(code, message)
            case Bye(reason):
                self._record_close(CloseCode.NORMAL, reason or "bye")
        self._outgoing.append(encode(msg))

    def data_to_send(self) -> list[bytes]:
        """Queued messages, each to be sent as one binary WebSocket message."""
        data, self._outgoing = self._outgoing, []
        return data

    def fail(self, code: CloseCode | int, message: str) -> None:
        """Reject the peer: queue ``error`` (server side), then close with ``code``."""
        if self.state in (State.CLOSING, State.CLOSED):
            return
        if self.side is Side.SERVER:
            self._outgoing.append(encode(ErrorMessage(int(code), message[:1024])))
        self.state = State.CLOSING
        self._record_close(code, message)

    def close(self, reason: str | None = None) -> None:
        """Say ``bye`` and close normally (no-op once closing)."""
        if self.state in (State.CLOSING, State.CLOSED):
            return
        self.send(Bye(reason))

    def connection_lost(self) -> None:
        """The transport closed (either way): nothing more can be sent or received."""
        self.state = State.CLOSED
        if self.close_code is None:
            self._record_close(CloseCode.GOING_AWAY, "connection lost")

    # --- rules -----------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        """True while messages may still be sent (AWAIT_HELLO or OPEN)."""
        return self.state in (State.AWAIT_HELLO, State.OPEN)

    @property
    def compact(self) -> bool:
        return self.mesh_info is not None and self.mesh_info.compact

    def _table(self) -> Table | None:
        if self.role is None:
            return None
        return TRANSITIONS[self.side, self.role]

    def _next(self, direction: Direction, msg: Message) -> State:
        kind = type(msg)
        if self.state in (State.CLOSING, State.CLOSED):
            allowed: Mapping[type[Message], State] = {}
        elif self.role is None:  # server, role learnt from hello
            allowed = {SourceHello: State.OPEN, ViewerHello: State.OPEN} if direction is _R else {}
            allowed = {**allowed, **_END} if direction is _S else allowed
        else:
            table = self._table()
            assert table is not None
            allowed = table.get(self.state, {}).get(direction, {})
        if kind not in allowed:
            who = "the peer" if direction is _R else "this side"
            text = (
                f"{who} may not send '{_type_name(msg)}' "
                f"in state {self.state.name} ({self.side.value}, {self._role_name()})"
            )
            raise _peer(text) if direction is _R else _local(text)
        return allowed[kind]

    def _role_name(self) -> str:
        return "role unknown" if self.role is None else f"{self.role.value} session"

    def _receive(self, msg: Message) -> None:
        self._check_receive(msg)
        self.state = self._next(Direction.RECEIVE, msg)
        match msg:
            case SourceHello() | ViewerHello():
                self.hello = msg
                if self.role is None:
                    self.role = Role.SOURCE if isinstance(msg, SourceHello) else Role.VIEWER
            case Welcome():
                self.welcome = msg
            case MeshInfo():
                self.mesh_info = msg
            case CompactOperator():
                self.operator_sent = True
            case ErrorMessage(code, message):
                self._record_close(code, message)
            case Bye(reason):
                self._record_close(CloseCode.NORMAL, reason or "bye")
        self._events.append(msg)

    def _check_receive(self, msg: Message) -> None:
        """Rules beyond the state table, for messages from the peer (WireError 1002/1007)."""
        if self.side is Side.SERVER:
            if self.role is not None and self.state is State.AWAIT_HELLO:
                expected = SourceHello if self.role is Role.SOURCE else ViewerHello
                if isinstance(msg, SourceHello | ViewerHello) and not isinstance(msg, expected):
                    role = "source" if isinstance(msg, SourceHello) else "viewer"
                    raise _peer(f"hello from a {role} on a {self.role.value} endpoint", fld="role")
            return
        if self.hello is None:
            raise _peer(f"server sent '{_type_name(msg)}' before the client's hello")
        if self.role is Role.VIEWER:
            if isinstance(msg, MeshInfo) and isinstance(self.hello, ViewerHello):
                _check_answer(msg, self.hello, _peer)
            self._check_viewer_stream(msg, peer=True)

    def _check_send(self, msg: Message) -> None:
        """Rules beyond the state table for our own messages (WireError 1011)."""
        if self.side is Side.CLIENT:
            if isinstance(msg, SourceHello | ViewerHello):
                if self.hello is not None:
                    raise _local("hello was already sent")
                if (self.role is Role.SOURCE) != isinstance(msg, SourceHello):
                    raise _local(f"a {self.role} connection must send its own role's hello")
            return
        if isinstance(msg, Welcome) and self.welcome is not None:
            raise _local("welcome was already sent")
        if self.role is Role.VIEWER:
            if isinstance(msg, MeshInfo) and self.mesh_info is not None:
                raise _local("mesh_info was already sent")
            if isinstance(msg, MeshInfo) and isinstance(self.hello, ViewerHello):
                _check_answer(msg, self.hello, lambda text, _kind, _fld: _local(text))
            self._check_viewer_stream(msg, peer=False)

    def _check_viewer_stream(self, msg: Message, *, peer: bool) -> None:
        """Order and size rules of the server → viewer stream (checked on both sides)."""

        def fault(text: str, kind: str = "wrong_state", fld: str | None = None) -> WireError:
            return _peer(text, kind, fld) if peer else _local(text)

        if not isinstance(msg, DeltaFrame | CompactOperator | FapMessage):
            return
        info = self.mesh_info
        if info is None:
            raise fault(f"'{_type_name(msg)}' before mesh_info")
        if isinstance(msg, DeltaFrame):
            if info.compact:
                raise fault("delta frames are not sent to a compact viewer")
            if msg.codec != info.codec:
                raise fault(
                    f"delta codec {msg.codec.value} differs from mesh_info codec "
                    f"{info.codec.value}",
                    "bad_field",
                    "codec",
                )
            expected = payload_size(msg.codec, info.vertices)
            if expected is not None and len(msg.payload) != expected:
                raise fault(
                    f"{msg.codec.value} payload of {len(msg.payload)} bytes for "
                    f"{info.vertices} vertices, expected {expected}",
                    "bad_payload",
                    "d",
                )
        elif isinstance(msg, CompactOperator):
            if not info.compact:
                raise fault("the compact operator is only sent to compact viewers")
            if self.operator_sent:
                raise fault("the compact operator was already sent")
            if msg.vertices != info.vertices:
                raise fault(
                    f"operator for {msg.vertices} vertices, mesh_info says {info.vertices}",
                    "bad_field",
                    "vertices",
                )
        elif not info.compact:  # FapMessage to a delta viewer
            raise fault("fap frames go to compact viewers only")
        elif not self.operator_sent:
            raise fault("expected the compact operator before the first fap frame (§7)")

    def _peer_fault(self, exc: WireError) -> NoReturn:
        if self.state not in (State.CLOSING, State.CLOSED):
            if self.side is Side.SERVER:
                self._outgoing.append(encode(ErrorMessage(int(exc.close_code), str(exc)[:1024])))
            self.state = State.CLOSING
            self._record_close(exc.close_code, str(exc))
        raise exc

    def _record_close(self, code: CloseCode | int, reason: str) -> None:
        if self.close_code is None:
            self.close_code = int(code)
            # a WebSocket close reason is at most 123 UTF-8 bytes
            self.close_reason = reason.encode()[:123].decode(errors="ignore")


def _type_name(msg: Message) -> str:
    return MESSAGE_TYPES.get(type(msg), type(msg).__name__)


class ServerConnection(Connection):
    """The server's end of one source or viewer WebSocket."""

    def __init__(self, role: Role | str | None = None, *, max_size: int = MAX_CLIENT_MESSAGE):
        super().__init__(Side.SERVER, None if role is None else Role(role), max_size=max_size)


class ClientConnection(Connection):
    """A source's or viewer's end of its WebSocket to the server."""

    def __init__(self, role: Role | str, *, max_size: int = MAX_SERVER_MESSAGE):
        super().__init__(Side.CLIENT, Role(role), max_size=max_size)


__all__ = [
    "TRANSITIONS",
    "ClientConnection",
    "Connection",
    "Direction",
    "ServerConnection",
    "Side",
    "State",
]
