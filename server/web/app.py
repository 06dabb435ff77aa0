"""The FastAPI application: HTTP API, WebSocket endpoints and the web page.

:func:`create_app` builds an app whose state (faces, hub, auth, recorder, metrics) is created in
the lifespan and reachable as ``app.state.facecast``; nothing lives in module globals, so
several apps can run in one process (tests). :mod:`server.web.serve` runs it under uvicorn.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator, Mapping

from fastapi import FastAPI, WebSocket

from server.config import ServerConfig
from server.loading.registry import ServedFace
from server.web.auth import Authenticator
from server.web.face_routes import face_routes
from server.web.lifecycle import FaceFactory, build_state, load_startup_faces, stop_state
from server.web.log_redaction import install_secret_filter
from server.web.origins import OriginGuard, OriginPolicy
from server.web.routes import api_routes
from server.web.state import AppState, app_state
from server.web.static import default_web_dir, mount_static
from server.web.uploads import upload_routes
from server.web.ws import Endpoints


def create_app(
    config: ServerConfig,
    *,
    face_factory: FaceFactory = load_startup_faces,
    faces: Mapping[str, ServedFace] | None = None,
) -> FastAPI:
    """The facecast app. ``faces`` (already built) skip ``face_factory`` (tests, embedding)."""
    Authenticator.check_startup(config)
    install_secret_filter()  # before any connection: debug logs print frames

    async def start_state() -> AppState:
        return await build_state(config, face_factory, faces)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # FacecastServer builds the state before uvicorn's lifespan (see its startup); any
        # other ASGI server gets it built here.
        st: AppState = getattr(app.state, "facecast", None) or await start_state()
        app.state.facecast = st
        try:
            yield
        finally:
            await stop_state(st)
            # A stopped state is never reused: serving this app again builds a new one.
            app.state.facecast = None

    app = FastAPI(
        title="facecast",
        version="1",
        summary="MPEG-4 facial animation server: FAP streams in, vertex deltas out",
        lifespan=lifespan,
    )
    app.state.facecast_start = start_state
    api_routes(app, config)
    upload_routes(app)
    face_routes(app)

    @app.websocket("/ws/source")
    async def ws_source(websocket: WebSocket) -> None:
        await Endpoints(app_state(websocket)).source(websocket)

    @app.websocket("/ws/viewer")
    async def ws_viewer(websocket: WebSocket) -> None:
        await Endpoints(app_state(websocket)).viewer(websocket)

    mount_static(app, config.web_dir or default_web_dir())
    dev_mode = config.loopback and not config.any_token
    app.add_middleware(OriginGuard, policy=OriginPolicy(config, dev_mode))
    return app
