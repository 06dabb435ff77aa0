"""Web pages of other sites cannot drive the server, and DNS rebinding finds no one home.

In dev mode any loopback peer may publish and upload without a token, and a browser lets any
page try: a cross-site WebSocket published into ``demo`` and a cross-site multipart POST
uploaded a face (202). Now ``Origin`` is checked on upgrades and state-changing requests, and
``Host`` on every request (server/web/origins.py).
"""

from __future__ import annotations

import socket

import httpx
import pytest
from websockets.exceptions import InvalidStatus

from protocol.messages import SourceHello, Welcome
from protocol.wire import encode
from tests.support.faults import Spawn
from tests.support.live_server import ServerProcess, recv_until, ws_connect

TETRA_OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n"


async def _publishes(server: ServerProcess, origin: str | None) -> bool:
    headers = {"Origin": origin} if origin else {}
    try:
        async with ws_connect(f"{server.ws}/ws/source", additional_headers=headers) as ws:
            await ws.send(encode(SourceHello(f"o{abs(hash(origin)) % 1000}", 30.0)))
            await recv_until(ws, Welcome)
            return True
    except InvalidStatus as exc:
        return _refused(exc)


def _refused(exc: InvalidStatus) -> bool:
    """False, after checking that the upgrade was refused as forbidden (not failed otherwise)."""
    if exc.response.status_code != 403:
        raise exc
    return False


def _upload_status(server: ServerProcess, headers: dict[str, str]) -> int:
    files = {"mesh": ("t.obj", TETRA_OBJ), "fdp": ("t.json", b"{}")}
    with httpx.Client(base_url=server.base, trust_env=False) as client:
        return client.post("/api/meshes", files=files, headers=headers).status_code


async def test_in_dev_mode_only_the_server_and_localhost_pages_may_publish(
    hard_server: ServerProcess,
) -> None:
    own = hard_server.base
    assert await _publishes(hard_server, None)  # not a browser
    assert await _publishes(hard_server, own)
    assert await _publishes(hard_server, "http://localhost:5173")  # a dev page on this machine
    assert not await _publishes(hard_server, "https://evil.example")
    assert not await _publishes(hard_server, "null")  # a sandboxed page or a file
    assert _upload_status(hard_server, {"Origin": "https://evil.example"}) == 403
    assert _upload_status(hard_server, {"Origin": own}) in (202, 400)  # reaches the upload


def test_a_rebound_host_name_is_not_served(hard_server: ServerProcess) -> None:
    with httpx.Client(trust_env=False) as client:
        rebound = client.get(
            f"{hard_server.base}/healthz", headers={"Host": "attacker-rebind.example"}
        )
        assert rebound.status_code == 421
        assert client.get(f"{hard_server.base}/healthz").status_code == 200
        by_name = client.get(
            f"{hard_server.base}/healthz", headers={"Host": f"localhost:{hard_server.port}"}
        )
        assert by_name.status_code == 200


@pytest.mark.timeout(120)
async def test_outside_dev_mode_localhost_pages_need_allowed_origins(spawn: Spawn) -> None:
    server = spawn(
        env={
            "FACECAST_SOURCE_TOKEN": "origin-token-123",
            "FACECAST_ALLOWED_ORIGINS": "https://app.example",
        }
    )
    headers = {"Origin": "http://localhost:5173"}
    with pytest.raises(InvalidStatus) as refused:
        async with ws_connect(f"{server.ws}/ws/source", additional_headers=headers):
            pass
    assert refused.value.response.status_code == 403
    async with ws_connect(
        f"{server.ws}/ws/source", additional_headers={"Origin": "https://app.example"}
    ) as ws:
        await ws.send(encode(SourceHello("app", 30.0, "origin-token-123")))
        await recv_until(ws, Welcome)


def test_a_rebound_host_name_cannot_open_a_websocket(hard_server: ServerProcess) -> None:
    request = (
        "GET /ws/source HTTP/1.1\r\nHost: attacker-rebind.example\r\nUpgrade: websocket\r\n"
        "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
        "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: facecast.v1\r\n\r\n"
    )
    with socket.create_connection(("127.0.0.1", hard_server.port), timeout=5) as sock:
        sock.sendall(request.encode())
        head = sock.recv(4096).decode("latin-1")
    assert head.startswith("HTTP/1.1 421"), head[:80]
