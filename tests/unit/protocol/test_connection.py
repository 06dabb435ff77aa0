"""Sans-I/O sessions: a client and a server connection joined with no sockets."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.codecs import DeltaEncoder, decode_deltas
from protocol.compact_operator import CompactOperator
from protocol.connection import (
    TRANSITIONS,
    ClientConnection,
    Connection,
    Direction,
    ServerConnection,
    Side,
    State,
)
from protocol.errors import CloseCode, WireError
from protocol.frame import FapFrame
from protocol.limits import MAX_CLIENT_MESSAGE
from protocol.messages import (
    Bye,
    Codec,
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
from protocol.wire import encode

V = 4
STEP = 0.001


class ConnectionPair:
    """A client and a server connection; ``pump`` carries the queued bytes across."""

    def __init__(self, role: Role, server_role: Role | None = None) -> None:
        self.client = ClientConnection(role)
        self.server = ServerConnection(server_role)

    def client_sends(self, *msgs: Message) -> list[Message]:
        for msg in msgs:
            self.client.send(msg)
        for data in self.client.data_to_send():
            self.server.receive_data(data)
        return self.server.events_received()

    def server_sends(self, *msgs: Message) -> list[Message]:
        for msg in msgs:
            self.server.send(msg)
        for data in self.server.data_to_send():
            self.client.receive_data(data)
        return self.client.events_received()


def state(conn: Connection) -> State:
    """The state, read through a call so that mypy does not pin it after a first assert."""
    return conn.state


def frame(n: int) -> FapMessage:
    return FapMessage(FapFrame.from_mapping({3: 10.0 * n}, number=n, timestamp=n / 25))


def mesh_info(codec: Codec = Codec.Q16, *, compact: bool = False) -> MeshInfo:
    return MeshInfo("demo", V, codec, STEP, 1.0, compact)


def delta(codec: Codec = Codec.Q16, n: int = 1) -> DeltaFrame:
    deltas = np.full((V, 3), 0.01 * n, dtype=np.float32)
    return DeltaFrame(n, n / 25, 100.0, codec, DeltaEncoder(codec, V, STEP).encode(deltas))


def operator() -> CompactOperator:
    return CompactOperator(
        V, 1, np.zeros((V, 1), np.uint8), np.ones((V, 1), np.float32), np.zeros((3, 68), np.float32)
    )


# --- happy paths ------------------------------------------------------------------------------
def test_source_session() -> None:
    pair = ConnectionPair(Role.SOURCE)
    assert pair.client_sends(SourceHello("demo", 25.0)) == [SourceHello("demo", 25.0)]
    assert pair.server.state is State.OPEN
    assert state(pair.client) is State.AWAIT_HELLO  # until the welcome
    assert pair.server_sends(Welcome("demo", 30.0)) == [Welcome("demo", 30.0)]
    assert state(pair.client) is State.OPEN
    events = pair.client_sends(frame(1), frame(2))
    assert [e.frame.number for e in events if isinstance(e, FapMessage)] == [1, 2]
    pair.server_sends(Status(True, 25.0, viewers=2))
    assert pair.client_sends(Bye("done")) == [Bye("done")]
    assert state(pair.server) is State.CLOSING
    assert pair.server.close_code == CloseCode.NORMAL
    assert pair.client.close_code == CloseCode.NORMAL
    pair.server.connection_lost()
    assert state(pair.server) is State.CLOSED


def test_viewer_session_with_deltas() -> None:
    pair = ConnectionPair(Role.VIEWER)
    pair.client_sends(ViewerHello("demo", "demo", Codec.Q16))
    got = pair.server_sends(mesh_info(), delta(n=1), delta(n=2), Status(True, 25.0))
    assert pair.client.state is State.OPEN
    assert pair.client.mesh_info == mesh_info()
    d2 = got[2]
    assert isinstance(d2, DeltaFrame)
    back = decode_deltas(d2.codec, d2.payload, V, STEP)
    np.testing.assert_allclose(back, 0.02, atol=STEP / 2)


def test_compact_viewer_session() -> None:
    pair = ConnectionPair(Role.VIEWER)
    pair.client_sends(ViewerHello("demo", codec=Codec.F32, compact=True))
    got = pair.server_sends(mesh_info(Codec.F32, compact=True), operator(), frame(1))
    assert [type(m) for m in got] == [MeshInfo, CompactOperator, FapMessage]
    assert pair.client.compact
    with pytest.raises(WireError, match="compact viewer"):
        pair.server.send(delta(Codec.F32))


def test_server_learns_the_role_from_hello() -> None:
    server = ServerConnection()
    assert server.role is None
    server.receive_data(encode(ViewerHello("demo")))
    assert server.role is Role.VIEWER
    server = ServerConnection()
    server.receive_data(encode(SourceHello("demo", 30.0)))
    assert server.role is Role.SOURCE


def test_server_may_reject_with_fail() -> None:
    pair = ConnectionPair(Role.SOURCE, Role.SOURCE)
    pair.client_sends(SourceHello("demo", 30.0, "wrong"))
    pair.server.fail(CloseCode.POLICY_VIOLATION, "token rejected")
    assert pair.server.state is State.CLOSING
    assert pair.server.close_code == 1008
    got = pair.server_sends()
    assert got == [ErrorMessage(1008, "token rejected")]
    assert pair.client.state is State.CLOSING
    assert pair.client.close_code == 1008
    pair.server.fail(1011, "again")  # idempotent once closing
    assert pair.server.data_to_send() == []


# --- peer faults ------------------------------------------------------------------------------
def _expect(conn: Connection, data: bytes, code: int) -> WireError:
    with pytest.raises(WireError) as caught:
        conn.receive_data(data)
    assert caught.value.close_code == code
    assert conn.state is State.CLOSING
    assert conn.close_code == code
    return caught.value


def test_message_before_hello_is_a_protocol_error() -> None:
    server = ServerConnection(Role.SOURCE)
    err = _expect(server, encode(frame(1)), 1002)
    assert "'fap' in state AWAIT_HELLO" in str(err)
    # the server tells the peer why before closing
    (sent,) = server.data_to_send()
    assert sent == encode(ErrorMessage(1002, str(err)))


def test_second_hello_is_a_protocol_error() -> None:
    server = ServerConnection(Role.SOURCE)
    server.receive_data(encode(SourceHello("demo", 30.0)))
    _expect(server, encode(SourceHello("demo", 30.0)), 1002)


def test_hello_of_the_wrong_role_is_refused() -> None:
    server = ServerConnection(Role.SOURCE)
    err = _expect(server, encode(ViewerHello("demo")), 1002)
    assert err.field == "role"


def test_viewer_may_not_send_fap_frames() -> None:
    server = ServerConnection(Role.VIEWER)
    server.receive_data(encode(ViewerHello("demo")))
    _expect(server, encode(frame(1)), 1002)


def test_invalid_payload_and_text_and_size() -> None:
    _expect(ServerConnection(), b"\xc1", 1007)
    server = ServerConnection()
    with pytest.raises(WireError) as caught:
        server.receive_text('{"type": "hello"}')
    assert caught.value.close_code == 1003
    assert server.state is State.CLOSING
    _expect(ServerConnection(), b"\x00" * (MAX_CLIENT_MESSAGE + 1), 1009)
    small = ClientConnection(Role.VIEWER, max_size=10)
    small.send(ViewerHello("demo"))
    _expect(small, encode(mesh_info()), 1009)


def test_closing_drops_late_messages_silently() -> None:
    server = ServerConnection(Role.SOURCE)
    server.receive_data(encode(SourceHello("demo", 30.0)))
    server.send(Bye("shutting down"))
    server.receive_data(encode(frame(1)))  # was in flight
    server.receive_data(b"garbage")
    server.receive_text("late text")
    assert server.events_received() == [SourceHello("demo", 30.0)]
    server.connection_lost()
    with pytest.raises(WireError):
        server.receive_data(encode(frame(2)))


def test_client_checks_the_stream_against_mesh_info() -> None:
    def viewer() -> ClientConnection:
        client = ClientConnection(Role.VIEWER)
        client.send(ViewerHello("demo", codec=Codec.Q16))
        return client

    _expect(viewer(), encode(delta()), 1002)  # delta before mesh_info
    client = viewer()
    client.receive_data(encode(mesh_info()))
    err = _expect(client, encode(delta(Codec.F32)), 1007)
    assert err.field == "codec"
    client = viewer()
    client.receive_data(encode(mesh_info()))
    short = DeltaFrame(1, None, 1.0, Codec.Q16, b"\x00" * (6 * V - 2))
    assert _expect(client, encode(short), 1007).field == "d"
    client = viewer()
    client.receive_data(encode(mesh_info()))
    _expect(client, encode(operator()), 1002)  # operator to a non-compact viewer
    compact = ClientConnection(Role.VIEWER)
    compact.send(ViewerHello("demo", codec=Codec.Q16, compact=True))
    compact.receive_data(encode(mesh_info(compact=True)))
    _expect(compact, encode(frame(1)), 1002)  # fap before the operator


def test_client_checks_that_mesh_info_answers_its_hello() -> None:
    # A delta viewer told "compact" would wait for deltas forever; one given another codec
    # could not decode a frame. Both are the server's fault: 1002 / 1007 naming the field.
    def viewer(compact: bool = False) -> ClientConnection:
        client = ClientConnection(Role.VIEWER)
        client.send(ViewerHello("demo", codec=Codec.Q16, compact=compact))
        return client

    assert _expect(viewer(), encode(mesh_info(compact=True)), 1002).field == "compact"
    assert _expect(viewer(True), encode(mesh_info(compact=False)), 1002).field == "compact"
    assert _expect(viewer(), encode(mesh_info(Codec.F32)), 1007).field == "codec"
    ok = viewer(True)
    ok.receive_data(encode(mesh_info(Codec.F32, compact=True)))  # no deltas: codec unused
    assert ok.mesh_info is not None


def test_server_refuses_to_send_a_mesh_info_that_does_not_answer_the_hello() -> None:
    server = ServerConnection(Role.VIEWER)
    server.receive_data(encode(ViewerHello("demo", codec=Codec.Q16)))
    with pytest.raises(WireError, match="asked for") as err:
        server.send(mesh_info(Codec.F32))
    assert err.value.close_code == 1011


def test_client_refuses_server_messages_before_its_hello() -> None:
    client = ClientConnection(Role.SOURCE)
    _expect(client, encode(Welcome("demo", 30.0)), 1002)


def test_client_records_a_server_error() -> None:
    client = ClientConnection(Role.VIEWER)
    client.send(ViewerHello("demo"))
    client.receive_data(encode(ErrorMessage(4004, "no such session")))
    assert client.state is State.CLOSING
    assert client.close_code == 4004
    assert client.events_received() == [ErrorMessage(4004, "no such session")]


# --- local faults (our bugs) are 1011 ---------------------------------------------------------
def test_local_protocol_violations_are_internal_errors() -> None:
    client = ClientConnection(Role.SOURCE)
    with pytest.raises(WireError) as caught:
        client.send(frame(1))  # before hello/welcome
    assert caught.value.close_code == CloseCode.INTERNAL_ERROR
    client.send(SourceHello("demo", 30.0))
    with pytest.raises(WireError, match="already sent"):
        client.send(SourceHello("demo", 30.0))
    with pytest.raises(WireError):
        ClientConnection(Role.SOURCE).send(ViewerHello("demo"))

    server = ServerConnection(Role.VIEWER)
    with pytest.raises(WireError):
        server.send(mesh_info())  # before the hello
    server.receive_data(encode(ViewerHello("demo", codec=Codec.Q16)))
    with pytest.raises(WireError, match="before mesh_info"):
        server.send(delta())
    with pytest.raises(WireError, match=r"hello\.compact"):
        server.send(mesh_info(compact=True))
    server.send(mesh_info())
    with pytest.raises(WireError, match="already sent"):
        server.send(mesh_info())
    with pytest.raises(WireError, match="expected 24"):
        server.send(DeltaFrame(1, None, 1.0, Codec.Q16, b"\x00" * 3))
    server.close("bye")
    assert server.state is State.CLOSING
    with pytest.raises(WireError):
        server.send(delta())
    assert not server.is_open


def test_welcome_is_sent_once() -> None:
    server = ServerConnection(Role.SOURCE)
    server.receive_data(encode(SourceHello("demo", 30.0)))
    server.send(Welcome("demo", 30.0))
    with pytest.raises(WireError, match="already sent"):
        server.send(Welcome("demo", 30.0))


def test_close_reason_fits_a_websocket_close_frame() -> None:
    server = ServerConnection()
    server.fail(1008, "é" * 200)
    assert server.close_reason is not None
    assert len(server.close_reason.encode()) <= 123


def _fap_outcome(conn: Connection, data: bytes) -> tuple[object, ...]:
    try:
        conn.receive_data(data)
        error = None
    except WireError as exc:
        error = (str(exc), exc.close_code, exc.field)
    return (error, conn.events_received(), conn.state, conn.close_code, conn.data_to_send())


def _fap_scenarios() -> list[tuple[str, Connection]]:
    def server(role: Role | None, *hellos: Message) -> ServerConnection:
        conn = ServerConnection(role)
        for msg in hellos:
            conn.receive_data(encode(msg))
        conn.events_received()
        return conn

    closing = server(Role.SOURCE, SourceHello("demo", 30.0))
    closing.close("done")
    closing.data_to_send()
    compact = ClientConnection(Role.VIEWER)
    compact.send(ViewerHello("demo", compact=True))
    compact.receive_data(encode(mesh_info(compact=True)))
    compact.receive_data(encode(operator()))
    compact.events_received()
    early = ClientConnection(Role.VIEWER)
    early.send(ViewerHello("demo", compact=True))
    early.receive_data(encode(mesh_info(compact=True)))
    return [
        ("source open", server(Role.SOURCE, SourceHello("demo", 30.0))),
        ("source learnt", server(None, SourceHello("demo", 30.0))),
        ("source before hello", server(Role.SOURCE)),
        ("role unknown", server(None)),
        ("viewer open", server(Role.VIEWER, ViewerHello("demo"))),
        ("closing", closing),
        ("compact viewer", compact),
        ("before the operator", early),
    ]


@pytest.mark.parametrize("index", range(len(_fap_scenarios())))
def test_the_source_frame_shortcut_changes_nothing(
    index: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # receive_data() skips the general bookkeeping for a source's frames on an open server
    # connection; with the shortcut off, every connection must end up exactly the same
    data = encode(frame(7))
    _, fast = _fap_scenarios()[index]
    got = _fap_outcome(fast, data)
    monkeypatch.setattr(Connection, "_takes_frames", property(lambda self: False))
    _, general = _fap_scenarios()[index]
    assert got == _fap_outcome(general, data)


def test_the_shortcut_rests_on_the_transition_table() -> None:
    source = TRANSITIONS[Side.SERVER, Role.SOURCE][State.OPEN]
    assert source[Direction.RECEIVE][FapMessage] is State.OPEN
    server = ServerConnection(Role.SOURCE)
    server.receive_data(encode(SourceHello("demo", 30.0)))
    assert server._takes_frames
    assert not ServerConnection(Role.SOURCE)._takes_frames  # before the hello
    viewer = ServerConnection(Role.VIEWER)
    viewer.receive_data(encode(ViewerHello("demo")))
    assert not viewer._takes_frames


def test_transition_table_is_complete_and_consistent() -> None:
    for (side, role), table in TRANSITIONS.items():
        assert set(table) == {State.AWAIT_HELLO, State.OPEN}, (side, role)
        for state, directions in table.items():
            for targets in directions.values():
                for target in targets.values():
                    assert target >= state  # states only move forward
    # a bye or error always ends the session, in either direction, on every side
    for table in TRANSITIONS.values():
        for directions in table.values():
            for targets in directions.values():
                if Bye in targets:
                    assert targets[Bye] is State.CLOSING
                if ErrorMessage in targets:
                    assert targets[ErrorMessage] is State.CLOSING
    assert Side.SERVER.value == "server"
