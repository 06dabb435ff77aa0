"""No token reaches the server's log, at debug level either: not in websockets' frame dumps (a
``hello`` ending with its token showed it whole), not in uvicorn's request lines (the query
string of ``/ws/viewer?token=...``)."""

from __future__ import annotations

import pytest

from protocol.messages import Codec, MeshInfo, SourceHello, ViewerHello, Welcome
from protocol.wire import encode
from tests.support.faults import Spawn
from tests.support.live_server import recv_until, ws_connect

SOURCE_TOKEN = "src12345"
VIEWER_TOKEN = "vw987654"


@pytest.mark.timeout(120)
async def test_tokens_never_reach_the_log_at_debug_level(spawn: Spawn) -> None:
    server = spawn(
        "--log-level",
        "debug",
        env={"FACECAST_SOURCE_TOKEN": SOURCE_TOKEN, "FACECAST_VIEWER_TOKEN": VIEWER_TOKEN},
    )
    hello = encode(SourceHello("secret-session", 30.0, SOURCE_TOKEN))
    assert hello.endswith(SOURCE_TOKEN.encode())  # the worst case: the token is the tail
    async with ws_connect(f"{server.ws}/ws/source") as source:
        await source.send(hello)
        await recv_until(source, Welcome)
    async with ws_connect(f"{server.ws}/ws/viewer?token={VIEWER_TOKEN}") as viewer:
        await viewer.send(encode(ViewerHello("secret-session", None, Codec.Q16Z, VIEWER_TOKEN)))
        await recv_until(viewer, MeshInfo)
    text = "\n".join(server.log)
    assert "BINARY [" in text, "the debug log did dump frames (so the test saw them)"
    assert "token=***" in text, "the request line with the query string was logged"
    for secret in (SOURCE_TOKEN, VIEWER_TOKEN):
        for form in (secret, secret.encode().hex(" "), secret.encode().hex()):
            assert form not in text, f"a token reached the log as {form!r}"
