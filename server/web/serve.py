"""Running the app under uvicorn: the listening socket, uvicorn's settings, and a server that
drains viewers (1001) before uvicorn's own shutdown and reports the port it bound."""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import socket
from collections.abc import Awaitable, Callable
from typing import Any

import uvicorn
from fastapi import FastAPI

from server.config import ServerConfig
from server.web.http_guards import PendingLimits, guarded_protocol, raise_descriptor_limit
from server.web.lifecycle import stop_state
from server.web.state import AppState
from server.web.tls import TlsFiles
from server.web.uvicorn_ws import FacecastWebSocketProtocol

log = logging.getLogger(__name__)


FORCED_STOP_SECONDS = 5.0
"""How long a forced exit (a second Ctrl-C) still waits for recordings and children."""


class FacecastServer(uvicorn.Server):
    """uvicorn with facecast's shutdown: drain viewers and close them with 1001 first."""

    def __init__(
        self,
        config: uvicorn.Config,
        app: FastAPI,
        on_started: Callable[[int], None] | None = None,
    ) -> None:
        super().__init__(config)
        self.fc_app = app
        self.on_started = on_started
        self.bound_port: int | None = None

    async def startup(self, sockets: Any = None) -> None:
        # Faces, folders and the backend are set up before uvicorn's lifespan: an error there
        # (a bad face file, a record folder that is a file) then reaches the caller as the
        # exception itself, one clear line, instead of a traceback uvicorn logs before it
        # exits with status 3.
        state = self.fc_app.state
        start: Callable[[], Awaitable[AppState]] | None = getattr(state, "facecast_start", None)
        built = start is not None and getattr(state, "facecast", None) is None
        if start is not None and built:
            state.facecast = await start()
        try:
            await super().startup(sockets)
        except BaseException:
            # uvicorn did not start (it raises SystemExit then): nothing will run the
            # lifespan's shutdown, so the state built here is stopped here.
            if built and state.facecast is not None:
                await stop_state(state.facecast)
                state.facecast = None
            raise
        if self.started and self.servers:
            self.bound_port = int(self.servers[0].sockets[0].getsockname()[1])
            if self.on_started is not None:
                self.on_started(self.bound_port)

    async def shutdown(self, sockets: Any = None) -> None:
        st: AppState | None = getattr(self.fc_app.state, "facecast", None)
        if st is not None:
            st.hub.begin_shutdown(1001, "server shutting down")
            remaining = await st.hub.drain(st.config.shutdown_drain)
            log.info("drained remaining=%d", remaining)
        await super().shutdown(sockets)
        if self.force_exit and self.started:
            # A second Ctrl-C makes uvicorn skip the lifespan's shutdown, which is where the
            # recorder closes its files and the upload children are stopped (skipped, it also
            # ends in a logged CancelledError traceback). Run it anyway, bounded.
            log.warning("forced exit: stopping within %.0f s", FORCED_STOP_SECONDS)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(FORCED_STOP_SECONDS):
                    await self.lifespan.shutdown()


def bind_socket(config: ServerConfig) -> socket.socket:
    """The listening socket, with the per-connection send buffer set on it.

    Accepted sockets inherit SO_SNDBUF from the listener on Linux (and it turns off send-buffer
    autotuning, which would otherwise let megabytes of stale frames queue for a slow viewer).
    """
    infos = socket.getaddrinfo(config.host, config.port, type=socket.SOCK_STREAM)
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, config.send_buffer_bytes)
        sock.bind(address)
    except OSError as exc:
        sock.close()
        raise OSError(
            exc.errno,
            f"cannot listen on {config.host}:{config.port}: "
            + (
                "another program is listening there (a facecast serve still running?): stop it, "
                "or pick another port with --port N"
                if exc.errno == errno.EADDRINUSE
                else f"{exc.strerror}"
            ),
        ) from None
    sock.set_inheritable(True)
    return sock


def uvicorn_config(
    app: FastAPI, config: ServerConfig, tls: TlsFiles | None = None
) -> uvicorn.Config:
    """uvicorn settings facecast relies on: no per-message deflate, bounded message size;
    HTTPS and WSS with ``tls`` (uvicorn's own ``ssl_certfile``/``ssl_keyfile``)."""
    limits = PendingLimits(
        config.max_connections_per_host, raise_descriptor_limit(), config.handshake_timeout
    )
    return uvicorn.Config(
        app,
        host=config.host,
        port=config.port,
        http=guarded_protocol(limits),  # bounds from the TCP accept on (server/web/http_guards)
        ws=FacecastWebSocketProtocol,  # websockets-sansio + the fan-out's direct writer
        ws_per_message_deflate=False,  # compression is done once per frame by the codec
        ws_max_size=config.max_message_bytes,
        ws_ping_interval=20.0,
        ws_ping_timeout=20.0,
        lifespan="on",
        log_config=None,
        access_log=False,
        proxy_headers=False,  # peer addresses decide dev mode: never take them from headers
        timeout_graceful_shutdown=5,
        log_level=config.log_level,
        ssl_certfile=None if tls is None else tls.certfile,
        ssl_keyfile=None if tls is None or tls.keyfile is None else tls.keyfile,
    )
