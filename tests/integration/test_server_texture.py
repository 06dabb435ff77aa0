"""Textured faces on a real server with tokens: the geometry says a texture exists and carries
UVs per corner, ``/api/meshes/{id}/texture`` serves the image (ETag, the viewer-token rule of
the geometry), and an uploaded OBJ's material, or a GLB's own, comes through the upload child."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import msgpack
import numpy as np
import pytest

from server.core.demo.face import demo_mesh
from tests.support.live_server import ServerProcess, http_client
from tests.support.textured import (
    TexturedFace,
    demo_vertex_uvs,
    seam_corner_uvs,
    textured_demo_glb,
    write_textured_demo,
)

ADMIN = "admin-secret-texture"
VIEWER = "viewer-secret-texture"
WAIT = 60.0


@pytest.fixture(scope="module")
def textured(tmp_path_factory: pytest.TempPathFactory) -> TexturedFace:
    return write_textured_demo(tmp_path_factory.mktemp("textured"))


@pytest.fixture(scope="module")
def secure(textured: TexturedFace, weights_cache: Path) -> Iterator[ServerProcess]:
    server = ServerProcess(
        [
            "--cache-dir",
            str(weights_cache),
            "--mesh",
            str(textured.obj),
            "--fdp",
            str(textured.fdp),
            "--viewer-token",
            VIEWER,
            "--admin-token",
            ADMIN,
        ],
        env={"FACECAST_WEIGHTS_STANDBY": "0"},
    ).start()
    yield server
    server.stop()


def _geometry(http: httpx.Client, face_id: str) -> dict[str, Any]:
    response = http.get(f"/api/meshes/{face_id}/geometry")
    assert response.status_code == 200, response.text
    doc: dict[str, Any] = msgpack.unpackb(response.content, raw=False)
    return doc


def test_the_geometry_says_a_texture_exists_and_carries_uvs_per_corner(
    secure: ServerProcess, textured: TexturedFace
) -> None:
    with http_client(secure, VIEWER) as http:
        doc = _geometry(http, "textured")
        demo = _geometry(http, "demo")
    png = textured.image.read_bytes()
    assert doc["texture"] == {
        "media_type": "image/png",
        "width": 64,
        "height": 64,
        "bytes": len(png),
    }
    corners = np.frombuffer(doc["corner_uvs"], dtype="<f4").reshape(doc["face_count"], 3, 2)
    base = demo_mesh()
    np.testing.assert_allclose(corners, seam_corner_uvs(base.vertices, base.faces), atol=1e-6)
    # The demo face keeps its flat skin: no texture, no UVs per corner.
    assert demo["texture"] is None
    assert demo["corner_uvs"] is None


def test_the_texture_is_cacheable_and_read_with_the_viewer_token(
    secure: ServerProcess, textured: TexturedFace
) -> None:
    png = textured.image.read_bytes()
    with http_client(secure, None) as anonymous:
        refused = anonymous.get("/api/meshes/textured/texture")
        assert refused.status_code == 401
        assert png not in refused.content
    with http_client(secure, "wrong-token") as wrong:
        assert wrong.get("/api/meshes/textured/texture").status_code == 401
    with http_client(secure, VIEWER) as http:
        first = http.get("/api/meshes/textured/texture")
        assert first.status_code == 200
        assert first.headers["content-type"] == "image/png"
        assert first.content == png
        etag = first.headers["etag"]
        assert "must-revalidate" in first.headers["cache-control"]
        again = http.get("/api/meshes/textured/texture", headers={"If-None-Match": etag})
        assert again.status_code == 304
        assert again.content == b""
        head = http.head("/api/meshes/textured/texture")
        assert head.status_code == 200
        assert head.headers["etag"] == etag
        none = http.get("/api/meshes/demo/texture")
        assert none.status_code == 404
        assert "no texture" in none.json()["detail"]
        assert http.get("/api/meshes/nobody/texture").status_code == 404
    with http_client(secure, ADMIN) as admin:
        assert admin.get("/api/meshes/textured/texture").content == png


def _wait_ready(http: httpx.Client, face_id: str) -> dict[str, Any]:
    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        details: dict[str, Any] = http.get(f"/api/meshes/{face_id}").json()
        if details["state"] != "loading":
            assert details["state"] == "ready", details
            return details
        time.sleep(0.05)  # noqa: TID251 - a sync test polling another process
    raise AssertionError(f"{face_id} still loading after {WAIT} s")


def test_an_uploaded_obj_brings_its_material_through_the_upload_child(
    secure: ServerProcess, textured: TexturedFace
) -> None:
    files = [
        ("mesh", (textured.obj.name, textured.obj.read_bytes())),
        ("fdp", (textured.fdp.name, textured.fdp.read_bytes())),
        ("material", (textured.mtl.name, textured.mtl.read_bytes())),
        ("material", (textured.image.name, textured.image.read_bytes())),
    ]
    with http_client(secure, ADMIN) as admin:
        response = admin.post("/api/meshes", files=files, data={"id": "up-textured"})
        assert response.status_code == 202, response.text
        details = _wait_ready(admin, "up-textured")
        assert details["texture"]["media_type"] == "image/png"
        assert admin.get("/api/meshes/up-textured/texture").content == textured.image.read_bytes()
        uploaded = _geometry(admin, "up-textured")
        original = _geometry(admin, "textured")
        assert uploaded["corner_uvs"] == original["corner_uvs"]
        # A material that would replace the stored mesh is refused at once.
        bad = [*files[:2], ("material", ("mesh.mtl", b"x"))]
        refused = admin.post("/api/meshes", files=bad, data={"id": "up-bad"})
        assert refused.status_code == 400
        assert "material file" in refused.json()["detail"]
        # Without its material the OBJ is a plain face.
        plain = admin.post("/api/meshes", files=files[:2], data={"id": "up-plain"})
        assert plain.status_code == 202
        assert _wait_ready(admin, "up-plain")["texture"] is None


def test_an_uploaded_glb_keeps_its_base_colour_texture(
    secure: ServerProcess, textured: TexturedFace, tmp_path: Path
) -> None:
    base = demo_mesh()
    glb = textured_demo_glb(textured.image)
    uv = demo_vertex_uvs()
    files = [("mesh", ("head.glb", glb)), ("fdp", (textured.fdp.name, textured.fdp.read_bytes()))]
    with http_client(secure, ADMIN) as admin:
        response = admin.post("/api/meshes", files=files, data={"id": "up-glb"})
        assert response.status_code == 202, response.text
        details = _wait_ready(admin, "up-glb")
        assert details["vertex_count"] == base.vertex_count
        assert details["texture"]["width"] == 64
        texture = admin.get("/api/meshes/up-glb/texture")
        assert texture.headers["content-type"] == "image/png"
        doc = _geometry(admin, "up-glb")
    got = np.frombuffer(doc["corner_uvs"], dtype="<f4").reshape(-1, 3, 2)
    np.testing.assert_allclose(got, uv[base.faces], atol=1e-6)
