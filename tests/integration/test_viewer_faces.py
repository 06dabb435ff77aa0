"""The Python viewer against a scripted server: a face that changes across a reconnect, answers
that do not match the hello, and a geometry download that must go straight to the server."""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from PIL import Image
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

from client.errors import ConnectError, ServerRefused
from client.geometry import fetch_geometry_sync
from client.view.headless import run_headless
from client.viewer import ViewerClient
from protocol.codecs import encode_deltas
from protocol.limits import SUBPROTOCOL
from protocol.messages import Codec, DeltaFrame, MeshInfo, ViewerHello
from protocol.wire import decode, encode

STEP = 0.001
# Two faces: A a square of 4 vertices, B a pentagon-ish fan of 5 (another V, another mesh).
FACES: dict[str, tuple[list[list[float]], list[list[int]]]] = {
    "A": ([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]]),
    "B": (
        [[0, 0, 0], [1, 0, 0], [1.3, 0.8, 0], [0.5, 1.3, 0], [-0.3, 0.8, 0]],
        [[0, 1, 2], [0, 2, 3], [0, 3, 4]],
    ),
}


def _geometry_response(conn: ServerConnection, request: Request) -> Response | None:
    if not request.path.startswith("/api/meshes/"):
        return None  # the WebSocket upgrade
    mesh = request.path.split("/")[3]
    if mesh not in FACES:
        return conn.respond(HTTPStatus.NOT_FOUND, "no such mesh\n")
    vertices, triangles = FACES[mesh]
    body = json.dumps({"positions": vertices, "indices": triangles}).encode()
    return Response(200, "OK", Headers({"Content-Type": "application/json"}), body)


@asynccontextmanager
async def scripted(handler: Callable[[ServerConnection], Any]) -> AsyncIterator[str]:
    async with serve(
        handler,
        "127.0.0.1",
        0,
        subprotocols=[Subprotocol(SUBPROTOCOL)],
        process_request=_geometry_response,
    ) as server:
        port = next(iter(server.sockets)).getsockname()[1]
        yield f"ws://127.0.0.1:{port}"


def _delta(n: int, mesh: str, codec: Codec, lift: float) -> bytes:
    v = len(FACES[mesh][0])
    d = np.zeros((v, 3), np.float32)
    d[:, 2] = lift
    return encode(DeltaFrame(n, None, 1.0, codec, encode_deltas(codec, d, STEP)))


async def test_a_reconnect_to_another_face_is_drawn_on_that_face(tmp_path: Path) -> None:
    # The server restarts with another default face: the reconnect's mesh_info names B (5
    # vertices). The viewer used to add B's deltas to A's vertices (a numpy traceback).
    connections = 0

    async def handler(ws: ServerConnection) -> None:
        nonlocal connections
        connections += 1
        hello = decode(await ws.recv())  # type: ignore[arg-type]
        assert isinstance(hello, ViewerHello)
        mesh = "A" if connections == 1 else "B"
        await ws.send(encode(MeshInfo(mesh, len(FACES[mesh][0]), hello.codec, STEP, 1.0)))
        for n in range(1, 4):
            await ws.send(_delta(10 * connections + n, mesh, hello.codec, 0.1))
            await asyncio.sleep(0.01)
        if connections == 1:
            await ws.close(1001, "restarting")
        else:
            await ws.wait_closed()

    snapshot = tmp_path / "b.png"
    async with scripted(handler) as url:
        result = await run_headless(
            url, "s", codec="f32", frames=6, snapshot=snapshot, size=64, wait=15,
        )  # fmt: skip
    assert result.frames == 6
    assert result.reconnects == 1
    assert result.last_number == 23
    with Image.open(snapshot) as image:
        assert image.size == (64, 64)


@pytest.mark.parametrize(
    ("answer", "code", "what"),
    [
        ({"compact": False, "codec": Codec.F32}, 1002, "delta mode to a compact hello"),
        ({"compact": False, "codec": Codec.Q16}, 1007, "codec q16 to a f32 hello"),
    ],
)
async def test_a_mesh_info_that_does_not_answer_the_hello_is_refused(
    answer: dict[str, Any], code: int, what: str
) -> None:
    async def handler(ws: ServerConnection) -> None:
        await ws.recv()
        await ws.send(encode(MeshInfo("A", 4, answer["codec"], STEP, 1.0, answer["compact"])))
        await ws.wait_closed()

    compact = code == 1002
    async with scripted(handler) as url:
        viewer = ViewerClient(url, "s", codec="f32", compact=compact)
        with pytest.raises(ServerRefused, match=what) as refused:
            await viewer.connect()
    assert refused.value.close_code == code


class _Recorder(BaseHTTPRequestHandler):
    seen: ClassVar[list[str]] = []

    def do_GET(self) -> None:
        self.seen.append(f"{self.path} auth={self.headers.get('Authorization')}")
        if self.path.startswith("/redirect"):
            host = self.headers["Host"]
            self.send_response(302)
            self.send_header("Location", f"http://{host}/stolen")
            self.end_headers()
        else:
            self.send_response(502)
            self.end_headers()

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def recorder() -> Any:
    _Recorder.seen = []
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Recorder)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    server.server_close()


async def test_the_geometry_download_ignores_http_proxy(
    recorder: ThreadingHTTPServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A configured proxy used to receive the request, and the viewer token with it.
    monkeypatch.setenv("http_proxy", f"http://127.0.0.1:{recorder.server_port}")
    monkeypatch.delenv("no_proxy", raising=False)
    monkeypatch.delenv("NO_PROXY", raising=False)

    async def handler(ws: ServerConnection) -> None:
        await ws.wait_closed()

    async with scripted(handler) as url:
        base = url.replace("ws://", "http://")
        geometry = await asyncio.to_thread(fetch_geometry_sync, base, "A", "viewer-secret")
    assert geometry.vertices.shape == (4, 3)
    assert _Recorder.seen == []


def test_a_redirect_is_not_followed_with_the_token(recorder: ThreadingHTTPServer) -> None:
    base = f"http://127.0.0.1:{recorder.server_port}/redirect"
    with pytest.raises(ConnectError, match="redirected to"):
        fetch_geometry_sync(base, "A", "viewer-secret")
    assert all("/stolen" not in seen for seen in _Recorder.seen)
