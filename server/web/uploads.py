"""``POST /api/meshes``: an uploaded face (a mesh, its material files, and an FDP or none)
stored in this server's upload folder and loaded in the background (:mod:`server.loading`;
without an FDP it is tagged automatically first), its progress at ``/api/meshes/{id}``."""

from __future__ import annotations

import asyncio
import logging
import shutil
from collections.abc import Callable
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from starlette.datastructures import UploadFile
from starlette.types import Message, Receive

from server.config import SESSION_NAME
from server.core.mesh import MESH_SUFFIXES
from server.loading.face_jobs import FaceJob, load_face
from server.loading.registry import (
    FDP_SUFFIXES,
    ServedFace,
    UploadError,
    material_name,
    safe_id,
    suffix_of,
)
from server.web.auth import bearer
from server.web.routes import client_host
from server.web.state import AppState, app_state

log = logging.getLogger(__name__)

MAX_MATERIAL_FILES = 8
"""``material`` files one upload may carry (an OBJ's ``.mtl`` and its images)."""


def upload_routes(app: FastAPI) -> None:
    @app.post("/api/meshes", tags=["meshes"], status_code=202)
    async def upload(request: Request) -> JSONResponse:
        """Multipart ``mesh`` file, optional ``fdp`` (none: tagged automatically), ``material``
        files (an OBJ's ``.mtl`` and images, repeatable) and ``id``; needs the admin token."""
        st = app_state(request)
        st.auth.check_admin(bearer(request.headers.get("authorization")), client_host(request))
        return await _upload(st, request)


async def _upload(st: AppState, request: Request) -> JSONResponse:
    limit = st.config.max_upload_bytes
    _check_length(request, limit)
    request = Request(request.scope, _counted(request.receive, limit))
    parts = 2 + MAX_MATERIAL_FILES
    async with request.form(max_files=parts, max_fields=4, max_part_size=1024) as form:
        mesh, fdp = form.get("mesh"), form.get("fdp")
        if not isinstance(mesh, UploadFile) or not isinstance(fdp, UploadFile | None):
            raise UploadError("send multipart form file 'mesh' (and 'fdp', or none to tag it)")
        materials = [m for m in form.getlist("material") if isinstance(m, UploadFile)]
        names = [material_name(m.filename or "") for m in materials]
        given = form.get("id")
        face_id = _face_id(given if isinstance(given, str) else None, mesh.filename or "")
        mesh_suffix = suffix_of(mesh.filename or "", MESH_SUFFIXES, "mesh")
        fdp_suffix = None if fdp is None else suffix_of(fdp.filename or "", FDP_SUFFIXES, "fdp")
        existing = st.faces.get(face_id)
        if existing is not None and existing.state != "failed":
            raise UploadError(f"a face with id {face_id!r} already exists", 409)
        if existing is not None:
            st.faces.forget(face_id)  # a failed upload may be retried under its id
        # Reserved before the first await, so two uploads of one id cannot share its folder.
        entry = st.faces.reserve(face_id, "upload")
        folder = st.upload_dir / face_id
        entry.hide = str(folder)
        mesh_path = folder / f"mesh{mesh_suffix}"
        fdp_path = None if fdp is None else folder / f"fdp{fdp_suffix}"
        files = [
            (mesh, mesh_path),
            *((m, folder / n) for m, n in zip(materials, names, strict=True)),
        ]
        if fdp is not None and fdp_path is not None:
            files.append((fdp, fdp_path))
        try:
            size = await asyncio.to_thread(_save, folder, tuple(files))
        except OSError as exc:
            entry.state, entry.error = "failed", f"cannot store the upload: {exc.strerror}"
            raise UploadError(entry.error, 507) from None
    job = FaceJob(
        mesh_path,
        fdp_path,
        st.config.weights_mode,
        st.config.cache_dir,
        semantics=st.config.semantics,
    )
    st.faces.load_in_background(entry, _loader(st, job, face_id, folder))
    log.info("upload accepted id=%s bytes=%d", face_id, size)
    return JSONResponse(
        {"id": face_id, "state": entry.state, "status": f"/api/meshes/{face_id}"},
        status_code=202,
        headers={"Location": f"/api/meshes/{face_id}"},
    )


def _check_length(request: Request, limit: int) -> None:
    if "transfer-encoding" in request.headers and "content-length" in request.headers:
        # RFC 9112 §6.3: the two disagree on where the body ends; a proxy and this server may
        # read different bodies (request smuggling), and the length alone was what was checked.
        raise UploadError(
            "a request with both Content-Length and Transfer-Encoding is ambiguous; send one", 400
        )
    length = request.headers.get("content-length")
    if length is None:
        raise UploadError("uploads need a Content-Length header", 411)
    if not length.isdigit() or int(length) > limit:
        raise UploadError(f"upload larger than the limit of {limit} bytes", 413)


def _counted(receive: Receive, limit: int) -> Receive:
    """``receive`` that counts the body bytes actually received and stops past ``limit``:
    a declared length is only a claim."""
    received = 0

    async def counted() -> Message:
        nonlocal received
        message = await receive()
        if message["type"] == "http.request":
            received += len(message.get("body", b""))
            if received > limit:
                raise UploadError(f"upload larger than the limit of {limit} bytes", 413)
        return message

    return counted


def _face_id(given: str | None, mesh_filename: str) -> str:
    """The id the client chose, or one made from the mesh's file name."""
    if not given:
        return safe_id(mesh_filename)
    # An id the client chose is used as given, or refused: made "safe" it could collide with
    # another (scan.1 and scan.2 would both become scan).
    if not SESSION_NAME.fullmatch(given):
        raise UploadError(
            f"id {given[:80]!r}: use 1..64 of [A-Za-z0-9_.-], starting with a letter or digit"
        )
    return given


def _save(folder: Path, files: tuple[tuple[UploadFile, Path], ...]) -> int:
    """Write the uploaded files into ``folder``; their total size in bytes."""
    folder.mkdir(parents=True, exist_ok=True)
    size = 0
    for upload, path in files:
        upload.file.seek(0)
        with path.open("wb") as out:
            shutil.copyfileobj(upload.file, out)
            size += out.tell()
    return size


def _loader(
    st: AppState, job: FaceJob, face_id: str, folder: Path
) -> Callable[[Callable[[str, int, int], None]], ServedFace]:
    """What the face's loading thread runs: the job in a child process (parsing and weights
    hold the GIL for ~1 s per 100k vertices), this thread relaying progress and building the
    operator; with ``weights_processes = 0``, all of it in this thread, one upload at a time."""

    def load(progress: Callable[[str, int, int], None]) -> ServedFace:
        if st.weights_processes is not None:
            return load_face(st.weights_processes, job, face_id=face_id, progress=progress)
        if not st.inline_loads.acquire(blocking=False):
            progress("queued", 0, 0)
            st.inline_loads.acquire()
        try:
            return load_face(None, job, face_id=face_id, progress=progress)
        finally:
            st.inline_loads.release()

    def loader(progress: Callable[[str, int, int], None]) -> ServedFace:
        try:
            return load(progress)
        except Exception:
            # Its files serve nothing now (a retry uploads them again): never let failed
            # uploads pile up in the cache folder.
            shutil.rmtree(folder, ignore_errors=True)
            raise

    return loader
