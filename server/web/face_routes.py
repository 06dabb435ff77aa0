"""A face's own files over HTTP: its texture (read like its geometry), and its FDP, which the
page reads, previews and saves while the user fixes the feature points (docs/FDP.md, "Fixing
the points in the page")."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fastapi import FastAPI, HTTPException, Request, Response

from protocol.errors import TableError
from protocol.feature_points import FeaturePoint
from server.errors import FdpError, MeshError, WeightsError
from server.loading.face_jobs import rebuild_face
from server.loading.fdp_jobs import mesh_args, weights_job
from server.loading.registry import FaceEntry, ServedFace, UploadError, texture_bytes
from server.web.auth import bearer
from server.web.routes import _check_reader, _entry, _ready, client_host
from server.web.state import AppState, app_state

log = logging.getLogger(__name__)

MAX_FDP_BYTES = 4 * 1024 * 1024
"""Largest FDP document accepted (the demo face's is 20 kB; rigid parts list vertices)."""

CACHE_CONTROL = "public, max-age=60, must-revalidate"
"""As the geometry's: a browser revalidates by ETag."""


def face_routes(app: FastAPI) -> None:
    """``/api/meshes/{id}/texture`` and ``/api/meshes/{id}/fdp`` (read, preview, replace)."""
    _texture_route(app)
    _fdp_routes(app)


def _texture_route(app: FastAPI) -> None:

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


def _fdp_routes(app: FastAPI) -> None:
    @app.api_route("/api/meshes/{mesh_id}/fdp", methods=["GET", "HEAD"], tags=["meshes"])
    async def read_fdp(request: Request, mesh_id: str) -> Response:
        """The face's FDP as ``facecast-fdp/1`` JSON (what ``PUT`` takes back)."""
        from server.core.fdp.model import fdp_to_json

        _check_reader(request)
        face = _ready(_entry(app_state(request), mesh_id))
        text = await asyncio.to_thread(fdp_to_json, face.fdp)
        return Response(text, media_type="application/json")

    @app.put("/api/meshes/{mesh_id}/fdp", tags=["meshes"], status_code=202)
    async def replace_fdp(request: Request, mesh_id: str) -> dict[str, Any]:
        """A new FDP (``facecast-fdp/1`` JSON body) for an uploaded face; needs the admin token.
        The face is rebuilt in the background (``fdp_update`` at ``/api/meshes/{id}``) and
        served in place of the old one once ready."""
        st, entry, mesh = _editable(request, mesh_id)
        mesh_path = Path(mesh.source)
        if entry.update is not None and entry.update["state"] == "loading":
            raise UploadError(f"mesh {mesh_id!r} is already being rebuilt with a new FDP", 409)
        text = await _fdp_body(request)
        await asyncio.to_thread(_draft, mesh, text)
        path = mesh_path.with_name(f"fdp.r{entry.revision + 1}.json")
        await asyncio.to_thread(path.write_text, text, "utf-8")
        st.faces.reload_in_background(entry, _loader(st, mesh, path, mesh_id))
        log.info("fdp replaced id=%s revision=%d", mesh_id, entry.revision + 1)
        status = f"/api/meshes/{mesh_id}"
        return {"id": mesh_id, "revision": entry.revision + 1, "status": status}

    @app.post("/api/meshes/{mesh_id}/fdp/weights/{label}", tags=["meshes"], response_class=Response)
    async def preview_weights(request: Request, mesh_id: str, label: str) -> Response:
        """The heat-map of ``label`` under a draft FDP (the JSON body), as ``GET
        …/weights/{label}`` gives it for the saved one; needs the admin token."""
        st, entry, mesh = _editable(request, mesh_id)
        text = await _fdp_body(request)
        draft = await asyncio.to_thread(_draft, mesh, text)
        try:
            fp = FeaturePoint.parse(label)
        except TableError as exc:
            raise HTTPException(404, str(exc)) from None
        if fp not in draft.points:
            raise HTTPException(404, f"feature point {label} is not on a vertex in the draft FDP")
        args = (*mesh_args(mesh), text, st.config.weights_mode, _cache(st), fp.label)
        try:
            data = await asyncio.to_thread(_preview, st, args)
        except (FdpError, WeightsError, MeshError) as exc:
            raise UploadError(_hidden(entry, str(exc)), 422) from None
        headers = {"X-Vertex-Count": str(len(data) // 4), "X-Dtype": "float32"}
        return Response(data, media_type="application/octet-stream", headers=headers)


def _cache(st: AppState) -> str | None:
    return None if st.config.cache_dir is None else str(st.config.cache_dir)


def _hidden(entry: FaceEntry, message: str) -> str:
    return message.replace(entry.hide, "") if entry.hide else message


def _editable(request: Request, mesh_id: str) -> tuple[AppState, FaceEntry, Any]:
    """The admin's request on an uploaded, ready face, and its mesh (a
    :class:`~server.core.mesh.Mesh` whose ``source`` is the file in the upload's folder)."""
    st = app_state(request)
    st.auth.check_admin(bearer(request.headers.get("authorization")), client_host(request))
    entry = _entry(st, mesh_id)
    face = _ready(entry)
    folder = (st.upload_dir / mesh_id).resolve()
    mesh = getattr(face, "mesh", None)
    source = Path(getattr(mesh, "source", "")).resolve()
    if entry.origin != "upload" or source.parent != folder or not source.is_file():
        raise UploadError(
            f"mesh {mesh_id!r} was not uploaded to this server: only an uploaded face's FDP "
            "is edited here (upload the mesh, with or without an FDP)",
            409,
        )
    return st, entry, mesh


async def _fdp_body(request: Request) -> str:
    length = request.headers.get("content-length")
    if length is not None and (not length.isdigit() or int(length) > MAX_FDP_BYTES):
        raise UploadError(f"an FDP larger than {MAX_FDP_BYTES} bytes is refused", 413)
    body = await request.body()
    if len(body) > MAX_FDP_BYTES:
        raise UploadError(f"an FDP larger than {MAX_FDP_BYTES} bytes is refused", 413)
    try:
        return body.decode("utf-8")
    except UnicodeDecodeError:
        raise UploadError("the FDP is not UTF-8 text: send facecast-fdp/1 JSON") from None


def _draft(mesh: Any, text: str) -> Any:
    """The draft FDP resolved on the face's mesh; 422 saying what is wrong with it."""
    from server.core.fdp.facecast_json import parse_json
    from server.core.fdp.model import resolve_fdp

    try:
        return resolve_fdp(parse_json(text, "the FDP sent"), mesh)
    except FdpError as exc:
        raise UploadError(str(exc), 422) from None


def _preview(st: AppState, args: tuple[Any, ...]) -> bytes:
    """:func:`weights_job` of a draft, in a child (in this thread without children)."""
    if st.weights_processes is None:
        with st.inline_loads:
            return weights_job(*args)
    return st.weights_processes.run(weights_job, *args)


def _loader(st: AppState, mesh: Any, fdp_path: Path, face_id: str) -> Callable[[Any], ServedFace]:
    """The rebuild of a face with a new FDP: its weights in a child (in this thread without
    children), on the mesh it already has."""
    processes = st.weights_processes

    def rebuild(progress: Callable[[str, int, int], None]) -> ServedFace:
        mode, cache = st.config.weights_mode, st.config.cache_dir
        return rebuild_face(
            processes,
            mesh,
            fdp_path,
            mode=mode,
            cache_dir=cache,
            face_id=face_id,
            progress=progress,
        )

    def load(progress: Callable[[str, int, int], None]) -> ServedFace:
        if processes is not None:
            return rebuild(progress)
        with st.inline_loads:
            return rebuild(progress)

    return load
