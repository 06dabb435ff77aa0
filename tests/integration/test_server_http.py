"""HTTP endpoints of a real server: health, meshes, geometry, heat-maps, sessions, uploads."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

import httpx
import msgpack
import numpy as np
import pytest

from protocol.messages import Codec, DeltaFrame
from tests.support.live_server import (
    ServerProcess,
    demo_face,
    recv_until,
    send_frames,
    source,
    viewer,
)
from tests.support.paths import ROOT, SAMPLES

THREE = ROOT / "client" / "web" / "node_modules" / "three" / "package.json"


@pytest.fixture
async def http(dev_server: ServerProcess) -> Any:
    async with httpx.AsyncClient(base_url=dev_server.base, trust_env=False, timeout=10) as client:
        yield client


async def test_health_and_openapi(http: httpx.AsyncClient) -> None:
    health = (await http.get("/healthz")).json()
    assert health["status"] == "ok"
    assert health["faces"] >= health["faces_ready"] >= 1
    # probes that ask with HEAD (load balancers) see the server up, on every GET route
    for path in ("/healthz", "/metrics", "/api/meshes", "/api/meshes/demo/geometry"):
        head = await http.head(path)
        assert head.status_code == 200, path
        assert head.content == b""
    spec = (await http.get("/openapi.json")).json()
    assert "/api/meshes/{mesh_id}/geometry" in spec["paths"]
    assert (await http.get("/docs")).status_code == 200


async def test_mesh_list_and_details(http: httpx.AsyncClient) -> None:
    meshes = (await http.get("/api/meshes")).json()
    demo = next(m for m in meshes if m["id"] == "demo")
    assert demo["state"] == "ready"
    assert demo["weights"]["progress"] == 1.0
    details = (await http.get("/api/meshes/demo")).json()
    face = demo_face()
    assert details["vertex_count"] == face.vertex_count
    assert details["face_count"] == len(face.triangles)
    points = {p["label"]: p["vertex"] for p in details["feature_points"]}
    assert points["2.1"] == face.feature_point_vertex("2.1")
    labels = [p["label"] for p in details["feature_points"]]
    assert labels.index("2.2") < labels.index("2.10")  # numeric order, not string order
    assert details["fapu"]["MNS"] > 0
    assert (await http.get("/api/meshes/nope")).status_code == 404


async def test_an_unknown_face_id_lists_the_ids_that_exist(http: httpx.AsyncClient) -> None:
    response = await http.get("/api/meshes/demo.obj/geometry")
    assert response.status_code == 404
    detail = response.json()["detail"]
    assert detail.startswith("no mesh 'demo.obj' on this server")
    assert "its faces: demo" in detail
    assert "did you mean 'demo'?" in detail
    assert "without the extension" in detail  # how ids are formed


async def test_geometry_is_msgpack_with_an_etag(http: httpx.AsyncClient) -> None:
    response = await http.get("/api/meshes/demo/geometry")
    assert response.status_code == 200
    doc = msgpack.unpackb(response.content, raw=False)
    face = demo_face()
    positions = np.frombuffer(doc["positions"], "<f4").reshape(-1, 3)
    indices = np.frombuffer(doc["indices"], "<u4").reshape(-1, 3)
    normals = np.frombuffer(doc["normals"], "<f4").reshape(-1, 3)
    np.testing.assert_array_equal(positions, face.neutral)
    np.testing.assert_array_equal(indices, face.triangles)
    assert np.allclose(np.linalg.norm(normals, axis=1)[np.linalg.norm(normals, axis=1) > 0], 1)
    assert doc["feature_points"]["2.1"] == face.feature_point_vertex("2.1")
    etag = response.headers["etag"]
    again = await http.get("/api/meshes/demo/geometry", headers={"If-None-Match": etag})
    assert again.status_code == 304
    assert not again.content


async def test_weights_heat_map(http: httpx.AsyncClient) -> None:
    response = await http.get("/api/meshes/demo/weights/2.1")
    assert response.status_code == 200
    values = np.frombuffer(response.content, "<f4")
    face = demo_face()
    np.testing.assert_allclose(values, face.fp_weights("2.1"), rtol=1e-6)
    assert values.max() > 0
    assert values[face.feature_point_vertex("2.1")] == values.max()
    assert (await http.get("/api/meshes/demo/weights/99.9")).status_code == 404


async def test_fdp_check_findings(http: httpx.AsyncClient) -> None:
    response = await http.get("/api/meshes/demo/check")
    assert response.status_code == 200
    body = response.json()
    assert body["mesh"] == "demo"
    assert isinstance(body["findings"], list)
    for finding in body["findings"]:
        assert {"severity", "code", "message"} <= set(finding)


async def test_sessions_and_metrics(dev_server: ServerProcess, http: httpx.AsyncClient) -> None:
    session = "http-stats"
    async with (
        viewer(dev_server, session, Codec.Q16Z) as (ws, _),
        source(dev_server, session, fps=30) as src,
    ):
        await send_frames(src, range(1, 31), fps=30)
        await recv_until(ws, DeltaFrame)
        await asyncio.sleep(0.1)
        snap = (await http.get(f"/api/sessions/{session}")).json()
        listed = (await http.get("/api/sessions")).json()
        metrics = (await http.get("/metrics")).text
    assert snap["source_present"] is True
    assert snap["frames_in"] == 30
    assert snap["frames_out"] >= 1
    assert len(snap["viewers"]) == 1
    assert snap["viewers"][0]["codec"] == "q16z"
    assert snap["fps_in"] > 0
    assert any(s["id"] == session for s in listed)
    assert f'facecast_frames_in_total{{session="{session}"}} 30.0' in metrics
    assert 'facecast_deform_seconds_count{face="demo"}' in metrics
    assert 'facecast_encode_seconds_count{codec="q16z"}' in metrics
    assert f'facecast_latency_seconds_count{{session="{session}"}}' in metrics
    assert (await http.get("/api/sessions/never-seen")).status_code == 404


async def test_static_page_and_restricted_node_modules(
    dev_server: ServerProcess, http: httpx.AsyncClient
) -> None:
    root = await http.get("/?session=demo")
    assert root.status_code == 200
    assert "<" in root.text
    if await asyncio.to_thread(THREE.is_file):
        assert (await http.get("/node_modules/three/package.json")).status_code == 200
    assert (await http.get("/node_modules/.package-lock.json")).status_code == 404
    assert (await http.get("/src/../../../server/web/app.py")).status_code == 404
    assert (await http.get("/node_modules/three/../../package.json")).status_code == 404


async def test_page_modules_are_revalidated_on_every_load(
    dev_server: ServerProcess, http: httpx.AsyncClient
) -> None:
    # A module cached by heuristic would outlive an upgrade of the server it talks to.
    root = await http.get("/")
    module = await http.get("/src/compact.js")
    assert root.headers["cache-control"] == "no-cache"
    assert module.status_code == 200
    assert module.headers["cache-control"] == "no-cache"
    etag = module.headers["etag"]
    again = await http.get("/src/compact.js", headers={"If-None-Match": etag})
    assert again.status_code == 304
    assert again.headers["cache-control"] == "no-cache"
    if await asyncio.to_thread(THREE.is_file):
        npm = await http.get("/node_modules/three/package.json")
        assert npm.headers["cache-control"] == "no-cache"


def _upload(http: httpx.Client, mesh: Path, fdp: Path, **data: str) -> httpx.Response:
    with mesh.open("rb") as m, fdp.open("rb") as f:
        return http.post(
            "/api/meshes", files={"mesh": (mesh.name, m), "fdp": (fdp.name, f)}, data=data
        )


def _wait_state(http: httpx.Client, face_id: str, timeout: float = 30.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        details: dict[str, Any] = http.get(f"/api/meshes/{face_id}").json()
        if details["state"] != "loading":
            return details
        time.sleep(0.05)  # noqa: TID251 - a sync test polling another process
    raise AssertionError(f"{face_id} still loading after {timeout} s")


def test_upload_computes_weights_in_the_background(
    dev_server: ServerProcess, tmp_path: Path, weights_cache: Path
) -> None:
    mesh = SAMPLES / "greta" / "greta_head.obj"
    fdp = SAMPLES / "greta" / "greta_FDPs.txt"
    with httpx.Client(base_url=dev_server.base, trust_env=False, timeout=30) as http:
        # An id the client chose is used as it is, or refused: never quietly rewritten (two
        # ids could then become one).
        refused = _upload(http, mesh, fdp, id="../../etc/greta up")
        assert refused.status_code == 400
        assert "use 1..64 of [A-Za-z0-9_.-]" in refused.json()["detail"]
        response = _upload(http, mesh, fdp, id="greta.1")
        assert response.status_code == 202, response.text
        face_id = response.json()["id"]
        assert face_id == "greta.1"  # its dot kept
        details = _wait_state(http, face_id)
        assert details["state"] == "ready", details
        assert details["vertex_count"] == 4631
        assert details["weights"]["progress"] == 1.0
        assert http.get(f"/api/meshes/{face_id}/geometry").status_code == 200
        # The same id again is a conflict.
        assert _upload(http, mesh, fdp, id=face_id).status_code == 409

        # An invalid mesh is accepted for processing, then reported as failed.
        junk = tmp_path / "junk.obj"
        junk.write_text("this is not a mesh\n")
        bad = _upload(http, junk, fdp)
        assert bad.status_code == 202
        failed_id = bad.json()["id"]
        failed = _wait_state(http, failed_id)
        assert failed["state"] == "failed"
        # The error names the uploaded file, not where this machine keeps it...
        assert failed["error"].startswith("mesh.obj: "), failed["error"]
        assert str(weights_cache) not in failed["error"]
        # ...its files are gone, and /healthz counts it among the faces but not the ready ones.
        assert not list((weights_cache / "uploads").glob(f"server-*/{failed_id}"))
        health = http.get("/healthz").json()
        assert health["faces_ready"] < health["faces"]
        # Wrong file kinds are refused at once, and so is anything over the size limit.
        assert _upload(http, fdp, fdp).status_code == 400
        huge = tmp_path / "huge.obj"
        huge.write_bytes(b"v 0 0 0\n" * 150_000)  # 1.2 MB; the dev server allows 1 MB
        assert _upload(http, huge, fdp).status_code == 413


async def test_uploaded_face_can_be_watched(dev_server: ServerProcess) -> None:
    mesh = SAMPLES / "greta" / "greta_head.obj"
    fdp = SAMPLES / "greta" / "greta_FDPs.txt"
    with httpx.Client(base_url=dev_server.base, trust_env=False, timeout=30) as http:
        face_id = _upload(http, mesh, fdp, id="greta-watch").json()["id"]
        assert _wait_state(http, face_id)["state"] == "ready"
    session = "two-faces"
    async with (
        viewer(dev_server, session, Codec.F32) as (demo_ws, demo_info),
        viewer(dev_server, session, Codec.Q16Z, mesh=face_id) as (greta_ws, greta_info),
        source(dev_server, session) as src,
    ):
        assert greta_info.mesh == face_id
        assert greta_info.vertices == 4631
        assert demo_info.mesh == "demo"
        await send_frames(src, range(1, 4), fps=30)
        a = await recv_until(demo_ws, DeltaFrame)
        b = await recv_until(greta_ws, DeltaFrame)
    assert len(a.payload) == 12 * demo_info.vertices
    assert b.codec == Codec.Q16Z
    assert a.number == b.number == 1


async def test_the_event_loop_never_stalled(http: httpx.AsyncClient) -> None:
    """After the fan-out, upload and watch tests on this server (the file order runs it last):
    weights computations (~0.5 s for the uploaded head) and mesh parsing stay off the loop.
    On the loop they would show as a lag of half a second or more; the bound leaves room for a
    busy shared 2-core machine (measured alone: < 15 ms during an upload).
    """
    health = (await http.get("/healthz")).json()
    assert health["loop_lag_max_ms"] < 400
    metrics = (await http.get("/metrics")).text
    assert "facecast_loop_lag_seconds_count" in metrics
