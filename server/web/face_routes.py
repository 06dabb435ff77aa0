"""A face's own files over HTTP: its texture (read like its geometry), and its FDP, which the
page reads, previews and saves while the user fixes the feature points (docs/FDP.md, "Fixing
the points in the page")."""

from __future__ import annotations

import asyncio

from fastapi import FastAPI, HTTPException, Request, Response

from server.loading.registry import texture_bytes
from server.web.routes import _check_reader, _entry, _ready
from server.web.state import app_state

CACHE_CONTROL = "public, max-age=60, must-revalidate"
"""As the geometry's: a browser revalidates by ETag."""


def face_routes(app: FastAPI) -> None:
    """``/api/meshes/{id}/texture``."""

    @app.api_route(
        "/api/meshes/{mesh_id}/texture",
        methods=["GET", "HEAD"],
        tags=["meshes"],
        response_class=Response,
    )
    async def texture(request: Request, mesh_id: str) -> Response:
        """The face's base-colour image as its file had it (PNG or JPEG); 404 without one."""
        _check_reader(request)
        entry = _entry(app_state(request), mesh_id)
        face = _ready(entry)
        if face.texture is None:
            raise HTTPException(404, f"mesh {mesh_id!r} has no texture")
        data, etag = await asyncio.to_thread(entry.cached, "texture", texture_bytes)
        headers = {"ETag": etag, "Cache-Control": CACHE_CONTROL}
        if etag in (request.headers.get("if-none-match") or ""):
            return Response(status_code=304, headers=headers)
        return Response(data, media_type=face.texture.media_type, headers=headers)
