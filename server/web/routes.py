"""The HTTP API: health, metrics, faces (geometry, weights, check) and sessions.

Every route reads the app's state (:func:`server.web.state.app_state`); faces' data is the
viewers' to read (the viewer token when one is set).
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from fastapi import FastAPI, HTTPException, Request, Response
from fastapi.responses import JSONResponse

from protocol.errors import TableError
from protocol.feature_points import FeaturePoint
from server.config import SESSION_NAME, ServerConfig
from server.errors import AuthError, ServerError
from server.loading.registry import FaceEntry, ServedFace, UploadError, geometry_bytes
from server.web.auth import bearer
from server.web.state import AppState, app_state


async def cluster_sessions(st: AppState) -> dict[str, dict[str, Any]]:
    """Session id -> {"viewers": total, "source_present": any, "nodes": [...]} over every node.

    Empty for a single node. Another node's entry comes from its last heartbeat.
    """
    backend = st.hub.backend
    if not backend.shared:
        return {}
    summaries = {backend.node_id: st.hub.cluster.node_summary()}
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


def client_host(request: Request) -> str | None:
    return request.client.host if request.client is not None else None


def _check_reader(request: Request) -> None:
    """The faces' data (a customer's face scan, possibly) is the viewers' to read."""
    token = bearer(request.headers.get("authorization"))
    app_state(request).auth.check_reader(token, client_host(request))


def _entry(st: AppState, mesh_id: str) -> FaceEntry:
    entry = st.faces.get(mesh_id)
    if entry is None:
        raise HTTPException(404, st.faces.unknown(mesh_id, "on this server (GET /api/meshes)"))
    return entry


def _ready(entry: FaceEntry) -> ServedFace:
    if entry.face is None or entry.state != "ready":
        raise HTTPException(409, f"mesh {entry.id!r} is {entry.state}")
    return entry.face


def api_routes(app: FastAPI, config: ServerConfig) -> None:
    """Every HTTP API route and the error handlers that turn the package's errors into
    responses (the upload route is :func:`server.web.uploads.upload_routes`)."""
    _error_handlers(app)
    _ops_routes(app)
    _mesh_routes(app)
    _session_routes(app)


def _error_handlers(app: FastAPI) -> None:
    @app.exception_handler(AuthError)
    async def auth_error(request: Request, exc: AuthError) -> JSONResponse:
        return JSONResponse(
            {"detail": str(exc)}, status_code=401, headers={"WWW-Authenticate": "Bearer"}
        )

    @app.exception_handler(UploadError)
    async def upload_error(request: Request, exc: UploadError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=exc.status)


def _ops_routes(app: FastAPI) -> None:
    @app.api_route("/healthz", methods=["GET", "HEAD"], tags=["ops"])
    async def healthz(request: Request) -> dict[str, Any]:
        st = app_state(request)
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
        st = app_state(request)
        st.hub.refresh_gauges()
        body = await st.metrics.scrape(time.monotonic())
        return Response(body, media_type=st.metrics.content_type)


def _mesh_routes(app: FastAPI) -> None:
    @app.api_route("/api/meshes", methods=["GET", "HEAD"], tags=["meshes"])
    async def list_meshes(request: Request) -> list[dict[str, Any]]:
        _check_reader(request)
        return [entry.summary() for entry in app_state(request).faces]

    @app.api_route("/api/meshes/{mesh_id}", methods=["GET", "HEAD"], tags=["meshes"])
    async def mesh_details(request: Request, mesh_id: str) -> dict[str, Any]:
        _check_reader(request)
        return _entry(app_state(request), mesh_id).details()

    @app.api_route(
        "/api/meshes/{mesh_id}/geometry",
        methods=["GET", "HEAD"],
        tags=["meshes"],
        response_class=Response,
    )
    async def geometry(request: Request, mesh_id: str) -> Response:
        """Neutral geometry as one msgpack map (see ``server.loading.registry.geometry_bytes``)."""
        _check_reader(request)
        entry = _entry(app_state(request), mesh_id)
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
        face = _ready(_entry(app_state(request), mesh_id))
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
        face = _ready(_entry(app_state(request), mesh_id))
        findings = await asyncio.to_thread(_check_findings, face)
        return {"mesh": mesh_id, "findings": findings}


def _session_routes(app: FastAPI) -> None:
    @app.api_route("/api/sessions", methods=["GET", "HEAD"], tags=["sessions"])
    async def list_sessions(request: Request) -> list[dict[str, Any]]:
        """Every session of this node; with ``--redis``, of every node (``nodes`` per node)."""
        st = app_state(request)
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
        st = app_state(request)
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
        st = app_state(request)
        st.auth.check_admin(bearer(request.headers.get("authorization")), client_host(request))
        if not SESSION_NAME.fullmatch(session_id):
            raise HTTPException(400, "session ids are 1..64 of [A-Za-z0-9_.-]")
        token = st.auth.issue_source_token(session_id)
        # A new token revokes the old one, and with it the source connected on it (a leaked
        # token is why one re-issues).
        session = st.hub.session(session_id, create=False)
        lease = None if session is None else session.source
        if lease is not None and not lease.preemptible:
            lease.end(1008, "the session's source token was replaced; connect with the new one")
        return {"session": session_id, "token": token}


def _check_findings(face: ServedFace) -> list[dict[str, Any]]:
    from server.core.fdp.check import check_resolved
    from server.core.mesh import Mesh

    mesh = getattr(face, "mesh", None)
    if mesh is None:
        mesh = Mesh(face.neutral.astype("f8"), face.triangles.astype("i8"), face.uvs)
    return [finding.to_dict() for finding in check_resolved(mesh, face.fdp)]
