"""The FastAPI application: HTTP API, WebSocket endpoints, static web page, and its runner.

:func:`create_app` builds an app whose state (faces, hub, auth, recorder, metrics) is created in
the lifespan and reachable as ``app.state.facecast`` — nothing lives in module globals, so
several apps can run in one process (tests). :class:`FacecastServer` is a uvicorn server that
drains viewers and closes them with 1001 before uvicorn's own shutdown, and reports the port it
bound (``--port 0``).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import os
import shutil
import socket
import tempfile
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import uvicorn
from fastapi import FastAPI, HTTPException, Request, Response, WebSocket
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from starlette.datastructures import UploadFile
from starlette.staticfiles import StaticFiles

from protocol.errors import TableError
from protocol.feature_points import FeaturePoint
from server.config import SESSION_NAME, FaceSpec, ServerConfig
from server.core.cache import sweep_stale_temporaries
from server.errors import AuthError, ConfigError, ServerError
from server.hub.backend import HubBackend, MemoryBackend, default_node_id
from server.hub.hub import Hub
from server.hub.metrics import Metrics
from server.hub.recording import Recorder
from server.loading.registry import (
    FDP_SUFFIXES,
    MESH_SUFFIXES,
    FaceEntry,
    FaceRegistry,
    Loader,
    ServedFace,
    UploadError,
    call_with_progress,
    geometry_bytes,
    safe_id,
    suffix_of,
)
from server.loading.weights_process import FaceJob, WeightsProcesses, load_face, warm_face_job
from server.web.auth import Authenticator, bearer
from server.web.uvicorn_ws import FacecastWebSocketProtocol
from server.web.ws import Endpoints, HostLimits

log = logging.getLogger(__name__)

WEB_PACKAGES = ("three", "@msgpack/msgpack", "@mediapipe/face_mesh")
"""The only node_modules packages the page may load from this server."""
DEMO_SESSION = "demo"
DEMO_FACE = "demo"


def default_web_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "client" / "web"


@dataclass(eq=False)
class AppState:
    """Everything one running app owns; created by the lifespan, closed at shutdown."""

    config: ServerConfig
    metrics: Metrics
    auth: Authenticator
    faces: FaceRegistry
    hub: Hub
    recorder: Recorder | None
    upload_dir: Path
    limits: HostLimits
    weights_processes: WeightsProcesses | None
    """Where uploaded faces are parsed and their weights computed (child processes); None
    (``weights_processes = 0``): in their loading threads, in this process."""
    inline_loads: threading.Lock = field(default_factory=threading.Lock)
    """With ``weights_processes = 0``: held by the one upload loading in this process (the
    others wait, stage ``queued``): loads in threads would otherwise run all at once, each
    holding a big face's memory and competing for the GIL."""
    started: float = field(default_factory=time.time)
    tasks: list[asyncio.Task[None]] = field(default_factory=list)
    loop_lag_max: float = 0.0
    """Worst event-loop lag seen (seconds), see :func:`watch_loop`."""
    _own_upload_dir: bool = False


LOOP_TICK = 0.1
"""Period of the lag probe. How late the timer fires measures a stall at any period; a 10 ms
probe cost 0.009 of a core on an idle server (measured), a 100 ms one a tenth of that."""


async def watch_loop(st: AppState) -> None:
    """Measure event-loop lag: how late a periodic timer fires (CPU work on the loop shows here)."""
    observe = st.metrics.loop_lag_seconds.observe
    while True:
        before = time.monotonic()
        await asyncio.sleep(LOOP_TICK)
        lag = max(0.0, time.monotonic() - before - LOOP_TICK)
        observe(lag)
        if lag > st.loop_lag_max:
            st.loop_lag_max = lag
            if lag > 0.1:
                log.warning("event loop stalled seconds=%.3f", lag)


FaceFactory = Callable[[ServerConfig, FaceRegistry], None]
"""Loads the start-up faces into the registry (blocking; runs in a worker thread)."""


Progress = Callable[[str, int, int], None]


def _with_log(entry: FaceEntry, loader: Loader) -> Loader:
    """``loader`` whose progress also goes to the log (stderr), at most once a second."""
    last = [0.0]

    def progress(stage: str, done: int, total: int) -> None:
        entry.progress(stage, done, total)
        now = time.monotonic()
        if now - last[0] >= 1.0 or done >= total:
            last[0] = now
            log.info("weights face=%s stage=%s done=%d total=%d", entry.id, stage, done, total)

    return lambda _progress: loader(progress)


def load_startup_faces(config: ServerConfig, registry: FaceRegistry) -> None:
    """The demo face (unless disabled) and every configured ``--mesh/--fdp`` pair."""
    from server.core.face import Face

    if config.demo:
        entry = registry.reserve(DEMO_FACE, "demo")
        registry.load_now(
            entry,
            lambda progress: call_with_progress(Face.demo, progress, mode=config.weights_mode),
        )
    for spec in config.faces:
        entry = registry.reserve(spec.face_id(), "config")
        log.info("loading face id=%s mesh=%s fdp=%s", entry.id, spec.mesh, spec.fdp)

        def load(progress: Progress, spec: FaceSpec = spec) -> ServedFace:
            face: ServedFace = call_with_progress(
                Face.load,
                progress,
                spec.mesh,
                spec.fdp,
                mode=config.weights_mode,
                cache_dir=config.cache_dir,
            )
            return face

        registry.load_now(entry, _with_log(entry, load))


def make_backend(config: ServerConfig, metrics: Metrics) -> HubBackend:
    """In-memory (one node) unless ``redis`` is configured."""
    node_id = config.node_id or default_node_id()
    if config.redis is None:
        return MemoryBackend(node_id)
    from server.hub.redis_backend import RedisBackend, redacted

    log.info("node id=%s sharing sessions through redis=%s", node_id, redacted(config.redis))
    return RedisBackend(config.redis, node_id, metrics=metrics, heartbeat=config.redis_heartbeat)


async def cluster_sessions(st: AppState) -> dict[str, dict[str, Any]]:
    """Session id -> {"viewers": total, "source_present": any, "nodes": [...]} over every node.

    Empty for a single node. Another node's entry comes from its last heartbeat.
    """
    backend = st.hub.backend
    if not backend.shared:
        return {}
    summaries = {backend.node_id: st.hub.node_summary()}
    summaries.update(await backend.cluster())
    out: dict[str, dict[str, Any]] = {}
    for node in sorted(summaries):
        for session, summary in summaries[node].items():
            entry = out.setdefault(session, {"viewers": 0, "source_present": False, "nodes": []})
            entry["viewers"] += int(summary.get("viewers", 0))
            entry["source_present"] |= bool(summary.get("source_present"))
            entry["nodes"].append({"node": node, **summary})
    return out


def _cluster_view(session_id: str, entry: dict[str, Any]) -> dict[str, Any]:
    """A session that only other nodes serve, in the shape of a local snapshot."""
    nodes = entry["nodes"]
    source = next((n for n in nodes if n.get("source_present")), None)
    return {
        "id": session_id,
        "source_present": entry["source_present"],
        "source": None
        if source is None
        else {"declared_fps": source.get("declared_fps"), "builtin": False, "node": source["node"]},
        "fps_in": max((float(n.get("fps_in", 0.0)) for n in nodes), default=0.0),
        "fps_out": sum(float(n.get("fps_out", 0.0)) for n in nodes),
        "latest_frame": None if source is None else source.get("latest_frame"),
        "viewers": entry["viewers"],
        "nodes": nodes,
    }


def _state(request: Request | WebSocket) -> AppState:
    state: AppState = request.app.state.facecast
    return state


def _host(request: Request) -> str | None:
    return request.client.host if request.client is not None else None


def _check_reader(request: Request) -> None:
    """The faces' data (a customer's face scan, possibly) is the viewers' to read."""
    token = bearer(request.headers.get("authorization"))
    _state(request).auth.check_reader(token, _host(request))


def _entry(st: AppState, mesh_id: str) -> FaceEntry:
    entry = st.faces.get(mesh_id)
    if entry is None:
        raise HTTPException(404, f"no mesh {mesh_id!r}; see /api/meshes")
    return entry


def _ready(entry: FaceEntry) -> ServedFace:
    if entry.face is None or entry.state != "ready":
        raise HTTPException(409, f"mesh {entry.id!r} is {entry.state}")
    return entry.face


def create_app(
    config: ServerConfig,
    *,
    face_factory: FaceFactory = load_startup_faces,
    faces: Mapping[str, ServedFace] | None = None,
) -> FastAPI:
    """The facecast app. ``faces`` (already built) skip ``face_factory`` (tests, embedding)."""
    Authenticator.check_startup(config)

    async def start_state() -> AppState:
        return await _start(config, face_factory, faces)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # FacecastServer builds the state before uvicorn's lifespan (see its startup); any
        # other ASGI server gets it built here.
        st: AppState = getattr(app.state, "facecast", None) or await start_state()
        app.state.facecast = st
        try:
            yield
        finally:
            await _stop(st)
            # A stopped state is never reused: serving this app again builds a new one.
            app.state.facecast = None

    app = FastAPI(
        title="facecast",
        version="1",
        summary="MPEG-4 facial animation server: FAP streams in, vertex deltas out",
        lifespan=lifespan,
    )
    app.state.facecast_start = start_state
    _routes(app, config)

    @app.websocket("/ws/source")
    async def ws_source(websocket: WebSocket) -> None:
        await Endpoints(_state(websocket)).source(websocket)

    @app.websocket("/ws/viewer")
    async def ws_viewer(websocket: WebSocket) -> None:
        await Endpoints(_state(websocket)).viewer(websocket)

    _static(app, config.web_dir or default_web_dir())
    return app


GC_THRESHOLDS = (10_000, 50, 1_000)
"""Young-generation collections every 10k allocations instead of 700, old ones far rarer."""


def _settle_garbage_collector() -> None:
    """Keep CPython's cyclic collector off the fan-out path.

    Measured by ``facecast bench fanout``: with the default thresholds a full collection walks
    every object the imports and the faces created and pauses the event loop 120-756 ms every
    few seconds under 1,000 viewers (every viewer then sees a frame gap). Freezing what exists
    after start-up removes it from every later collection, and the higher thresholds leave
    only collections of the per-connection objects, short and rare (no pause seen at 1,000
    viewers). Memory is watched by the soak test.
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)


async def _start(
    config: ServerConfig, face_factory: FaceFactory, faces: Mapping[str, ServedFace] | None
) -> AppState:
    metrics = Metrics(config.metrics_cache)
    registry = FaceRegistry()
    if faces is not None:
        for face_id, face in faces.items():
            entry = registry.reserve(face_id, "given")
            registry.load_now(entry, lambda _progress, face=face: face)  # type: ignore[misc]
    else:
        await asyncio.to_thread(face_factory, config, registry)
    # Folders before the hub: a failure here leaves no hub or backend running.
    recorder = Recorder(config.record_dir, metrics) if config.record_dir is not None else None
    if config.cache_dir is not None:
        # A folder of this server's own under the cache's "uploads" (on the cache's disk,
        # not a small /tmp), removed at shutdown: servers sharing a cache folder never
        # share an upload folder, and uploads are not kept across runs (not reloaded).
        parent = config.cache_dir / "uploads"
        try:
            parent.mkdir(parents=True, exist_ok=True)
            upload_dir = Path(tempfile.mkdtemp(prefix="server-", dir=parent))
        except OSError as exc:
            raise ConfigError(
                f"cache_dir {config.cache_dir}: cannot create a folder in {parent} "
                f"({exc.strerror}); point cache_dir at a writable directory"
            ) from None
        await asyncio.to_thread(sweep_stale_temporaries, config.cache_dir)
    else:
        upload_dir = Path(tempfile.mkdtemp(prefix="facecast-uploads-"))
    own = True
    hub = Hub(
        registry,
        metrics,
        offload_vertices=config.offload_vertices,
        threads=config.deform_threads,
        max_sessions=config.max_sessions,
        backend=make_backend(config, metrics),
    )
    await hub.start()
    _settle_garbage_collector()
    auth = Authenticator(config)
    limits = HostLimits(config.max_connections_per_host)
    st = AppState(
        config,
        metrics,
        auth,
        registry,
        hub,
        recorder,
        upload_dir,
        limits,
        (
            WeightsProcesses(
                config.weights_processes,
                timeout=config.weights_timeout,
                standby=warm_face_job if config.weights_standby else None,
            )
            if config.weights_processes
            else None
        ),
        _own_upload_dir=own,
    )
    if auth.dev_mode:
        log.warning(
            "dev mode: listening on loopback with no token configured; loopback peers may "
            "publish and upload without a token (set tokens before exposing this server)"
        )
    st.tasks.append(_supervised(watch_loop(st), "loop-watch"))
    if config.demo and registry.ready_face(DEMO_FACE) is not None:
        from server.hub.demo_source import DemoAnimation, drive

        hub.pin(DEMO_SESSION)
        st.tasks.append(_supervised(drive(hub, DEMO_SESSION, DemoAnimation()), "demo-animation"))
    return st


def _supervised(coro: Coroutine[Any, Any, None], name: str) -> asyncio.Task[None]:
    """A task of the app's life: if it ever ends on its own, the log says so at once."""
    task = asyncio.create_task(coro, name=name)
    task.add_done_callback(_report_task_end)
    return task


def _report_task_end(task: asyncio.Task[None]) -> None:
    if task.cancelled():
        return
    exc = task.exception()
    if exc is not None:
        log.error("task %s died", task.get_name(), exc_info=exc)
    else:
        log.error("task %s ended early", task.get_name())


async def _stop(st: AppState) -> None:
    """Each step runs even when one before it fails: recordings are closed whatever else
    went wrong (their headers get their frame counts only here)."""

    async def cancel_tasks() -> None:
        for task in st.tasks:
            task.cancel()
        for task in st.tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):  # logged when it died
                await task

    async def close_recorder() -> None:
        if st.recorder is not None:
            await asyncio.to_thread(st.recorder.close)

    async def close_upload_children() -> None:
        # First: a child computing a big face's weights would otherwise outlive the server.
        if st.weights_processes is not None:
            await asyncio.to_thread(st.weights_processes.close)

    steps: list[tuple[str, Callable[[], Awaitable[None]]]] = [
        ("stopping upload processes", close_upload_children),
        ("stopping the app's tasks", cancel_tasks),
        ("closing the sessions", st.hub.close),
        ("closing the recordings", close_recorder),
    ]
    for what, step in steps:
        try:
            await step()
        except Exception:
            log.exception("shutdown: %s failed; going on", what)
    if st._own_upload_dir:
        shutil.rmtree(st.upload_dir, ignore_errors=True)


def _routes(app: FastAPI, config: ServerConfig) -> None:
    @app.exception_handler(AuthError)
    async def auth_error(request: Request, exc: AuthError) -> JSONResponse:
        return JSONResponse(
            {"detail": str(exc)}, status_code=401, headers={"WWW-Authenticate": "Bearer"}
        )

    @app.exception_handler(UploadError)
    async def upload_error(request: Request, exc: UploadError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=exc.status)

    @app.api_route("/healthz", methods=["GET", "HEAD"], tags=["ops"])
    async def healthz(request: Request) -> dict[str, Any]:
        st = _state(request)
        backend = st.hub.backend
        return {
            # Still 200 and serving its own sessions when Redis is away: "degraded".
            "status": "ok" if backend.up else "degraded",
            **backend.health(),
            "uptime": round(time.time() - st.started, 3),
            "faces": len(st.faces),
            "faces_ready": len(st.faces.ready_ids()),
            "sessions": len(st.hub.sessions),
            "connections": st.hub.connections(),
            "loop_lag_max_ms": round(st.loop_lag_max * 1e3, 3),
            # the folder's name only: /healthz is open to anyone, this machine's paths are not
            "recording": None if st.recorder is None else st.recorder.directory.name,
        }

    @app.api_route("/metrics", methods=["GET", "HEAD"], tags=["ops"], response_class=Response)
    async def metrics(request: Request) -> Response:
        st = _state(request)
        st.hub.refresh_gauges()
        body = await st.metrics.scrape(time.monotonic())
        return Response(body, media_type=st.metrics.content_type)

    @app.api_route("/api/meshes", methods=["GET", "HEAD"], tags=["meshes"])
    async def list_meshes(request: Request) -> list[dict[str, Any]]:
        _check_reader(request)
        return [entry.summary() for entry in _state(request).faces]

    @app.api_route("/api/meshes/{mesh_id}", methods=["GET", "HEAD"], tags=["meshes"])
    async def mesh_details(request: Request, mesh_id: str) -> dict[str, Any]:
        _check_reader(request)
        return _entry(_state(request), mesh_id).details()

    @app.api_route(
        "/api/meshes/{mesh_id}/geometry",
        methods=["GET", "HEAD"],
        tags=["meshes"],
        response_class=Response,
    )
    async def geometry(request: Request, mesh_id: str) -> Response:
        """Neutral geometry as one msgpack map (see ``server.loading.registry.geometry_bytes``)."""
        _check_reader(request)
        entry = _entry(_state(request), mesh_id)
        _ready(entry)
        data, etag = await asyncio.to_thread(entry.cached, "geometry", geometry_bytes)
        headers = {"ETag": etag, "Cache-Control": "public, max-age=60, must-revalidate"}
        if etag in (request.headers.get("if-none-match") or ""):
            return Response(status_code=304, headers=headers)
        return Response(data, media_type="application/msgpack", headers=headers)

    @app.api_route(
        "/api/meshes/{mesh_id}/weights/{label}",
        methods=["GET", "HEAD"],
        tags=["meshes"],
        response_class=Response,
    )
    async def weights(request: Request, mesh_id: str, label: str) -> Response:
        """The heat-map of one feature point: (V,) float32 little-endian, one per vertex."""
        _check_reader(request)
        face = _ready(_entry(_state(request), mesh_id))
        try:
            fp = FeaturePoint.parse(label)
        except TableError as exc:
            raise HTTPException(404, str(exc)) from None
        try:
            values = await asyncio.to_thread(face.fp_weights, fp)
        except (ServerError, KeyError, ValueError) as exc:
            raise HTTPException(
                404, f"feature point {label} has no weights on this mesh: {exc}"
            ) from None
        data = values.astype("<f4").tobytes()
        return Response(
            data,
            media_type="application/octet-stream",
            headers={"X-Vertex-Count": str(len(values)), "X-Dtype": "float32"},
        )

    @app.api_route("/api/meshes/{mesh_id}/check", methods=["GET", "HEAD"], tags=["meshes"])
    async def check(request: Request, mesh_id: str) -> dict[str, Any]:
        """FDP check findings for a loaded face (see ``facecast fdp check``)."""
        _check_reader(request)
        face = _ready(_entry(_state(request), mesh_id))
        findings = await asyncio.to_thread(_check_findings, face)
        return {"mesh": mesh_id, "findings": findings}

    @app.post("/api/meshes", tags=["meshes"], status_code=202)
    async def upload(request: Request) -> JSONResponse:
        """Multipart ``mesh`` + ``fdp`` files (optional ``id``); needs the admin token."""
        st = _state(request)
        st.auth.check_admin(bearer(request.headers.get("authorization")), _host(request))
        return await _upload(st, request)

    @app.api_route("/api/sessions", methods=["GET", "HEAD"], tags=["sessions"])
    async def list_sessions(request: Request) -> list[dict[str, Any]]:
        """Every session of this node; with ``--redis``, of every node (``nodes`` per node)."""
        st = _state(request)
        cluster = await cluster_sessions(st)
        out = []
        for session in st.hub.sessions.values():
            snap = session.snapshot()
            snap["viewers"] = len(session.viewers)
            entry = cluster.pop(session.name, None)
            if entry is not None:
                snap["viewers"] = entry["viewers"]
                snap["source_present"] = snap["source_present"] or entry["source_present"]
                snap["nodes"] = entry["nodes"]
            out.append(snap)
        out.extend(_cluster_view(name, entry) for name, entry in sorted(cluster.items()))
        return out

    @app.api_route("/api/sessions/{session_id}", methods=["GET", "HEAD"], tags=["sessions"])
    async def session_details(request: Request, session_id: str) -> dict[str, Any]:
        st = _state(request)
        session = st.hub.session(session_id, create=False)
        cluster = await cluster_sessions(st)
        entry = cluster.get(session_id)
        if session is None:
            if entry is None:
                raise HTTPException(404, f"no session {session_id!r}")
            return _cluster_view(session_id, entry)
        snap = session.snapshot()
        if entry is not None:
            snap["nodes"] = entry["nodes"]
            snap["source_present"] = snap["source_present"] or entry["source_present"]
        return snap

    @app.post("/api/sessions/{session_id}/token", tags=["sessions"])
    async def issue_token(request: Request, session_id: str) -> dict[str, str]:
        """A new source token for one session (admin); it replaces the session's old one."""
        st = _state(request)
        st.auth.check_admin(bearer(request.headers.get("authorization")), _host(request))
        if not SESSION_NAME.fullmatch(session_id):
            raise HTTPException(400, "session ids are 1..64 of [A-Za-z0-9_.-]")
        return {"session": session_id, "token": st.auth.issue_source_token(session_id)}


def _check_findings(face: ServedFace) -> list[dict[str, Any]]:
    from server.core.fdp.check import check_resolved
    from server.core.mesh import Mesh

    mesh = getattr(face, "mesh", None)
    if mesh is None:
        mesh = Mesh(face.neutral.astype("f8"), face.triangles.astype("i8"), face.uvs)
    return [finding.to_dict() for finding in check_resolved(mesh, face.fdp)]


async def _upload(st: AppState, request: Request) -> JSONResponse:
    limit = st.config.max_upload_bytes
    length = request.headers.get("content-length")
    if length is None:
        raise UploadError("uploads need a Content-Length header", 411)
    if not length.isdigit() or int(length) > limit:
        raise UploadError(f"upload larger than the limit of {limit} bytes", 413)
    async with request.form(max_files=2, max_fields=4, max_part_size=1024) as form:
        mesh, fdp = form.get("mesh"), form.get("fdp")
        if not isinstance(mesh, UploadFile) or not isinstance(fdp, UploadFile):
            raise UploadError("send multipart form files 'mesh' and 'fdp'")
        given = form.get("id")
        if isinstance(given, str) and given:
            # An id the client chose is used as given, or refused: made "safe" it could
            # collide with another (scan.1 and scan.2 would both become scan).
            if not SESSION_NAME.fullmatch(given):
                raise UploadError(
                    f"id {given[:80]!r}: use 1..64 of [A-Za-z0-9_.-], starting with a letter "
                    "or digit"
                )
            face_id = given
        else:
            face_id = safe_id(mesh.filename or "")
        mesh_suffix = suffix_of(mesh.filename or "", MESH_SUFFIXES, "mesh")
        fdp_suffix = suffix_of(fdp.filename or "", FDP_SUFFIXES, "fdp")
        existing = st.faces.get(face_id)
        if existing is not None and existing.state != "failed":
            raise UploadError(f"a face with id {face_id!r} already exists", 409)
        if existing is not None:
            st.faces.forget(face_id)  # a failed upload may be retried under its id
        # Reserved before the first await, so two uploads of one id cannot share its folder.
        entry = st.faces.reserve(face_id, "upload")
        folder = st.upload_dir / face_id
        entry.hide = f"{folder}{os.sep}"
        mesh_path = folder / f"mesh{mesh_suffix}"
        fdp_path = folder / f"fdp{fdp_suffix}"

        def save() -> int:
            folder.mkdir(parents=True, exist_ok=True)
            size = 0
            for upload, path in ((mesh, mesh_path), (fdp, fdp_path)):
                upload.file.seek(0)
                with path.open("wb") as out:
                    shutil.copyfileobj(upload.file, out)
                    size += out.tell()
            return size

        try:
            size = await asyncio.to_thread(save)
        except OSError as exc:
            entry.state, entry.error = "failed", f"cannot store the upload: {exc.strerror}"
            raise UploadError(entry.error, 507) from None
    job = FaceJob(mesh_path, fdp_path, st.config.weights_mode, st.config.cache_dir)

    def load(progress: Callable[[str, int, int], None]) -> ServedFace:
        # Parsing and weights run in a child process (they hold the GIL for ~1 s per 100k
        # vertices); this loading thread relays progress and builds the operator. With
        # weights_processes = 0 they run here, in this thread.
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

    st.faces.load_in_background(entry, loader)
    log.info("upload accepted id=%s bytes=%d", face_id, size)
    return JSONResponse(
        {"id": face_id, "state": entry.state, "status": f"/api/meshes/{face_id}"},
        status_code=202,
        headers={"Location": f"/api/meshes/{face_id}"},
    )


class RevalidatedStaticFiles(StaticFiles):
    """Static files the browser must revalidate on every load (``Cache-Control: no-cache``).

    Without a Cache-Control header browsers cache by heuristic (a fraction of the file's age
    since Last-Modified), so after an upgrade a page could run an old module against a newer
    server: e.g. a compact viewer that does not fold visemes in. Revalidation costs a 304 per
    module, by ETag, and the page is a handful of modules.
    """

    def file_response(self, *args: Any, **kwargs: Any) -> Response:
        response = super().file_response(*args, **kwargs)
        response.headers["Cache-Control"] = "no-cache"
        return response


def _static(app: FastAPI, web: Path) -> None:
    index = web / "index.html"

    @app.api_route("/", methods=["GET", "HEAD"], include_in_schema=False, response_model=None)
    async def root() -> Response:
        if index.is_file():
            return FileResponse(index, headers={"Cache-Control": "no-cache"})
        return HTMLResponse(
            "<!doctype html><title>facecast</title><h1>facecast</h1>"
            "<p>The web page is not built here; the API is at <a href='/docs'>/docs</a>.</p>"
        )

    if (web / "src").is_dir():
        app.mount("/src", RevalidatedStaticFiles(directory=web / "src"), name="web-src")
    for package in WEB_PACKAGES:
        folder = web / "node_modules" / package
        if folder.is_dir():
            app.mount(
                f"/node_modules/{package}",
                RevalidatedStaticFiles(directory=folder),
                name=f"npm-{package}",
            )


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
                await _stop(state.facecast)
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
            exc.errno, f"cannot listen on {config.host}:{config.port}: {exc.strerror}"
        ) from None
    sock.set_inheritable(True)
    return sock


def uvicorn_config(app: FastAPI, config: ServerConfig) -> uvicorn.Config:
    """uvicorn settings facecast relies on: no per-message deflate, bounded message size."""
    return uvicorn.Config(
        app,
        host=config.host,
        port=config.port,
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
    )
