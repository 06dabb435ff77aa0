"""A connection past its hello but not yet in a session when the shutdown starts.

The drain counted connections in their handshake and those joined, not the ones in between:
a compact viewer whose operator was still being built (or a source whose claim was in
flight) was left out, the drain ended "with 0 remaining", and uvicorn cut it off with 1012.
It must be closed with 1001 like every other connection.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.typing import Subprotocol

import server.web.ws as ws_module
from protocol.compact_operator import CompactOperator
from protocol.limits import SUBPROTOCOL
from protocol.messages import Codec, MeshInfo, ViewerHello
from protocol.wire import decode
from protocol.wire import encode as encode_message
from server.config import load_config
from server.web.app import create_app
from server.web.serve import FacecastServer, bind_socket, uvicorn_config


@pytest.mark.timeout(60)
async def test_a_viewer_joining_during_the_shutdown_is_closed_with_1001(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    building = threading.Event()
    release = threading.Event()
    real = ws_module.operator_bytes  # type: ignore[attr-defined]

    def slow_operator(*args: Any, **kwargs: Any) -> bytes:
        building.set()
        release.wait(10)  # held until the shutdown has begun
        return real(*args, **kwargs)

    monkeypatch.setattr(ws_module, "operator_bytes", slow_operator)
    config = load_config(
        None,
        env={},
        overrides={"host": "127.0.0.1", "port": 0, "weights_processes": 0, "shutdown_drain": 5.0},
    )
    app = create_app(config)
    server = FacecastServer(uvicorn_config(app, config), app)
    sock = bind_socket(config)
    serving = asyncio.create_task(server.serve(sockets=[sock]))
    try:
        for _ in range(400):
            if server.started:
                break
            await asyncio.sleep(0.05)
        port = sock.getsockname()[1]
        url = f"ws://127.0.0.1:{port}/ws/viewer"
        async with connect(url, subprotocols=[Subprotocol(SUBPROTOCOL)], compression=None) as ws:
            await ws.send(encode_message(ViewerHello("demo", None, Codec.Q16Z, None, True)))
            assert isinstance(decode(await ws.recv()), MeshInfo)  # type: ignore[arg-type]
            assert await asyncio.to_thread(building.wait, 10)
            server.should_exit = True
            await asyncio.sleep(0.3)  # the drain is running: the viewer is not in a session yet
            # meanwhile a newcomer is told to come back, not "forbidden"
            with pytest.raises(InvalidStatus) as refused:
                async with connect(url, subprotocols=[Subprotocol(SUBPROTOCOL)]):
                    pass
            assert refused.value.response.status_code == 503
            assert refused.value.response.headers["Retry-After"] == "1"
            release.set()
            kinds: list[type] = []

            async def read_to_the_close() -> None:
                while True:
                    data = await asyncio.wait_for(ws.recv(), 10)
                    kinds.append(type(decode(data)))  # type: ignore[arg-type]

            with pytest.raises(ConnectionClosed) as closed:
                await read_to_the_close()
        assert CompactOperator in kinds
        assert closed.value.rcvd is not None
        assert closed.value.rcvd.code == 1001
    finally:
        release.set()
        server.should_exit = True
        await asyncio.wait_for(serving, 20)
        sock.close()
