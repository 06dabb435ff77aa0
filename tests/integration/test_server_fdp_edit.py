"""An uploaded face's FDP over HTTP on a real server with tokens: tagged automatically in the
upload child when none is sent, read back, previewed under a draft (the heat-map of one point),
replaced with ``PUT`` and served, rebuilt, in place of the old face."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import msgpack
import numpy as np
import pytest

from protocol.frame import FapFrame
from protocol.messages import Codec, DeltaFrame, FapMessage
from protocol.wire import encode
from server.core.demo.face import canonical_mesh, demo_fdp, demo_mesh
from server.core.mesh import write_obj
from tests.support.live_server import ServerProcess, http_client, recv_until, source, viewer
from tests.support.textured import TexturedFace, write_textured_demo

ADMIN = "admin-secret-fdp-edit"
VIEWER = "viewer-secret-fdp-edit"
WAIT = 120.0
MOVED = "4.1"
"""The point the tests move: the left inner brow (FAP 31 raises it)."""


@pytest.fixture(scope="module")
def textured(tmp_path_factory: pytest.TempPathFactory) -> TexturedFace:
    return write_textured_demo(tmp_path_factory.mktemp("textured"))


@pytest.fixture(scope="module")
def secure(weights_cache: Path) -> Iterator[ServerProcess]:
    server = ServerProcess(
        ["--cache-dir", str(weights_cache), "--viewer-token", VIEWER, "--admin-token", ADMIN],
        env={"FACECAST_WEIGHTS_STANDBY": "0"},
    ).start()
    yield server
    server.stop()


def _wait(http: httpx.Client, face_id: str, done: Any) -> tuple[dict[str, Any], set[str]]:
    """Poll the face's details until ``done(details)``; the progress stages seen on the way."""
    stages: set[str] = set()
    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        details: dict[str, Any] = http.get(f"/api/meshes/{face_id}").json()
        stages.add(details["weights"]["stage"])
        if "fdp_update" in details:
            stages.add(details["fdp_update"]["stage"])
        if done(details):
            return details, stages
        time.sleep(0.02)  # noqa: TID251 - a sync test polling another process
    raise AssertionError(f"{face_id}: not done after {WAIT} s")


def _upload(http: httpx.Client, face_id: str, files: list[Any]) -> None:
    response = http.post("/api/meshes", files=files, data={"id": face_id})
    assert response.status_code == 202, response.text


def test_an_upload_without_an_fdp_is_tagged_in_the_upload_child(
    secure: ServerProcess, tmp_path: Path
) -> None:
    pytest.importorskip("mediapipe")
    obj = tmp_path / "canonical.obj"
    write_obj(canonical_mesh(), obj)
    with http_client(secure, ADMIN) as admin:
        _upload(admin, "auto", [("mesh", (obj.name, obj.read_bytes()))])
        details, stages = _wait(admin, "auto", lambda d: d["state"] != "loading")
        assert details["state"] == "ready", details
        # the tagging's stages, then the weights', as the page shows them
        assert {"orient", "views", "place", "weights"} <= stages, stages
        points = {p["label"]: p for p in details["feature_points"]}
        assert len(points) > 50
        assert all(0.0 <= p["confidence"] <= 1.0 for p in points.values())
        doc = admin.get("/api/meshes/auto/fdp").json()
    assert doc["format"] == "facecast-fdp/1"
    assert doc["auto"]["eyeballs"] == "none"
    assert doc["points"]["2.1"]["confidence"] == points["2.1"]["confidence"]


def _neighbour(face_vertex: int, taken: set[int]) -> int:
    """A vertex one edge from ``face_vertex`` on the demo face that no point uses."""
    faces = demo_mesh().faces
    ring = set(faces[(faces == face_vertex).any(axis=1)].ravel().tolist()) - taken
    return int(min(ring))


def test_the_fdp_is_previewed_replaced_and_served_in_place(
    secure: ServerProcess, textured: TexturedFace
) -> None:
    files = [
        ("mesh", (textured.obj.name, textured.obj.read_bytes())),
        ("fdp", (textured.fdp.name, textured.fdp.read_bytes())),
        ("material", (textured.mtl.name, textured.mtl.read_bytes())),
        ("material", (textured.image.name, textured.image.read_bytes())),
    ]
    taken = {p.vertex for p in demo_fdp(demo_mesh()).points.values()}
    with http_client(secure, ADMIN) as admin, http_client(secure, VIEWER) as reader:
        _upload(admin, "edit", files)
        _wait(admin, "edit", lambda d: d["state"] == "ready")
        draft = reader.get("/api/meshes/edit/fdp").json()
        old_vertex = draft["points"][MOVED]["vertex"]
        new_vertex = _neighbour(old_vertex, taken)
        draft["points"][MOVED] = {"vertex": new_vertex}
        body = json.dumps(draft)
        saved = np.frombuffer(reader.get(f"/api/meshes/edit/weights/{MOVED}").content, "<f4")
        before = reader.get("/api/meshes/edit/geometry").headers["etag"]

        # the preview: the moved point's heat-map under the draft, peaking at its new vertex
        path = f"/api/meshes/edit/fdp/weights/{MOVED}"
        preview = admin.post(path, content=body)
        assert preview.status_code == 200, preview.text
        heat = np.frombuffer(preview.content, "<f4")
        assert heat.shape == saved.shape
        assert heat[new_vertex] == heat.max() > 0
        assert not np.array_equal(heat, saved)
        assert reader.post(path, content=body).status_code == 401  # the admin's work only
        bad = admin.post(path, content=body.replace('"format"', '"formt"'))
        assert bad.status_code == 422
        assert 'set "format": "facecast-fdp/1"' in bad.json()["detail"]
        assert admin.post("/api/meshes/edit/fdp/weights/10.1", content=body).status_code == 404
        assert admin.put("/api/meshes/demo/fdp", content=body).status_code == 409

        # the save: the face is rebuilt with the draft and served in place of the old one
        assert reader.put("/api/meshes/edit/fdp", content=body).status_code == 401
        put = admin.put("/api/meshes/edit/fdp", content=body)
        assert put.status_code == 202, put.text
        assert put.json()["revision"] == 1
        details, _ = _wait(
            admin, "edit", lambda d: d["fdp_update"]["state"] != "loading" and d["fdp_revision"]
        )
        assert details["fdp_update"]["state"] == "ready", details
        points = {p["label"]: p["vertex"] for p in details["feature_points"]}
        assert points[MOVED] == new_vertex
        now = np.frombuffer(reader.get(f"/api/meshes/edit/weights/{MOVED}").content, "<f4")
        np.testing.assert_array_equal(now, heat)
        geometry = reader.get("/api/meshes/edit/geometry")
        assert geometry.headers["etag"] != before
        assert msgpack.unpackb(geometry.content)["feature_points"][MOVED] == new_vertex
        assert details["texture"]["media_type"] == "image/png"  # the material stays
        token = admin.post("/api/sessions/edited/token").json()["token"]
    asyncio.run(_animates_at_once(secure, token, new_vertex, old_vertex))


async def _animates_at_once(
    server: ServerProcess, token: str, new_vertex: int, old_vertex: int
) -> None:
    """A viewer of the rebuilt face: raising the inner brow moves the moved point's vertex."""
    async with (
        viewer(server, "edited", Codec.F32, mesh="edit", token=VIEWER) as (ws, info),
        source(server, "edited", token=token) as src,
    ):
        await src.send(encode(FapMessage(FapFrame.from_mapping({31: 400.0}, number=1))))
        delta = await recv_until(ws, DeltaFrame, 10.0)
    moved = np.frombuffer(delta.payload, "<f4").reshape(info.vertices, 3)
    assert moved[new_vertex, 1] > 0
    assert moved[new_vertex, 1] > moved[old_vertex, 1]
