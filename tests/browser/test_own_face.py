"""Bring your own face, in Chromium: drop a head on the page (with the admin token), see it with
its feature points, drag a wrong point over the surface, see its heat-map under the draft,
save the FDP, and animate the rebuilt head at once (the sliders, then a .fap replay); and a GLB
dropped without an FDP, tagged by the server, with its points coloured by confidence."""

from __future__ import annotations

import base64
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.fapfile.writer import write_fap
from protocol.frame import FapFrame
from server.core.demo.face import demo_fdp, demo_mesh
from tests.support.browser import Browser, Page, Server, start_server, stop_server
from tests.support.paths import ROOT
from tests.support.textured import (
    TexturedFace,
    textured_demo_glb,
    write_textured_demo,
)

pytestmark = pytest.mark.browser

ADMIN = "admin-secret-own-face"
SOURCE = "source-secret-own-face"
MOVED = "4.1"
"""The point dragged: the left inner brow (FAP 31 raises it)."""


@pytest.fixture(scope="module")
def textured(tmp_path_factory: pytest.TempPathFactory) -> TexturedFace:
    return write_textured_demo(tmp_path_factory.mktemp("own"), "myhead")


@pytest.fixture(scope="module")
def admin_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """A server that wants the admin token for uploads and a source token for sources."""
    srv = start_server(
        tmp_path_factory.mktemp("own-cache"),
        "--admin-token",
        ADMIN,
        "--source-token",
        SOURCE,
    )
    try:
        yield srv
    finally:
        stop_server(srv)


def drop_files(page: Page, files: list[Path]) -> None:
    """Drop ``files`` on the page's drop zone as a person drags them from a file manager."""
    payload = [[f.name, base64.b64encode(f.read_bytes()).decode()] for f in files]
    page.page.evaluate(
        """(files) => {
          const dt = new DataTransfer();
          for (const [name, b64] of files) {
            const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
            dt.items.add(new File([bytes], name));
          }
          const drop = document.getElementById('drop');
          const init = { dataTransfer: dt, bubbles: true, cancelable: true };
          drop.dispatchEvent(new DragEvent('dragover', init));
          drop.dispatchEvent(new DragEvent('drop', init));
        }""",
        payload,
    )


def _point(page: Page, label: str) -> dict[str, Any]:
    points: list[dict[str, Any]] = page.page.evaluate("window.__facecast.points()")
    return next(p for p in points if p["label"] == label)


def _target(vertex: int) -> int:
    """A vertex two edges from ``vertex`` that no feature point uses (a visible move)."""
    mesh = demo_mesh()
    taken = {p.vertex for p in demo_fdp(mesh).points.values()}
    faces = mesh.faces

    def ring(vs: set[int]) -> set[int]:
        return set(faces[np.isin(faces, list(vs)).any(axis=1)].ravel().tolist())

    first = ring({vertex})
    second = ring(first) - first - taken
    above = [v for v in second if mesh.vertices[v, 1] > mesh.vertices[vertex, 1]]
    return int(min(above or second))


def drag(page: Page, start: list[float], end: list[float]) -> None:
    mouse = page.page.mouse
    mouse.move(*start)
    mouse.down()
    mouse.move((start[0] + end[0]) / 2, (start[1] + end[1]) / 2, steps=4)
    mouse.move(*end, steps=4)
    mouse.up()


def _replay(server: Server, session: str, folder: Path) -> subprocess.CompletedProcess[str]:
    """``facecast replay`` of a two-second jaw opening into ``session``."""
    frames = [FapFrame.from_mapping({3: 20.0 * n}) for n in range(60)]
    fap = folder / "jaw.fap"
    fap.write_text(write_fap(frames, 30, "jaw"), encoding="utf-8")
    code = "import sys; from server.cli.main import main; sys.exit(main(sys.argv[1:]))"
    args = ["replay", str(fap), "--url", server.ws, "--session", session, "--token", SOURCE]
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_drop_drag_preview_save_and_animate(
    admin_server: Server, pages: Browser, textured: TexturedFace, tmp_path: Path
) -> None:
    page = pages.open(f"{admin_server.base}/?session=own&token={SOURCE}")
    page.wait_for("s.ready && s.source && s.source.ready", timeout=30)
    page.page.fill("#admin-token", ADMIN)
    drop_files(page, [textured.obj, textured.mtl, textured.image, textured.fdp])
    page.wait_for("s.mesh === 'myhead' && s.ready && s.texture !== null && s.pointsShown > 0", 60)
    state = page.state()
    assert state["own"]["upload"]["state"] == "ready"
    assert state["own"]["editable"] is True
    assert page.page.is_checked("#edit-points")

    # Drag the inner brow two edges up: the camera stays put, the point follows the surface.
    moved = _point(page, MOVED)
    target = _target(moved["vertex"])
    camera = page.state()["camera"]
    drag(page, moved["screen"], page.page.evaluate(f"window.__facecast.screenOf({target})"))
    page.wait_for(f"s.own.preview && s.own.preview.label === '{MOVED}'", 60)
    state = page.state()
    assert state["camera"] == camera
    assert state["own"]["edits"] == {MOVED: target}
    assert state["own"]["preview"]["peakVertex"] == target  # the heat-map moved with it
    assert state["heatmap"]["draft"] is True
    assert state["texture"]["shown"] is False
    assert _point(page, MOVED)["edited"] is True

    # Save: the server rebuilds the face with the draft, and the page shows the new FDP.
    page.page.click("#save-fdp")
    page.wait_for("s.own.saving.state === 'ready' && s.ready && s.mesh === 'myhead'", 60)
    saved = f"p.label === '{MOVED}' && p.vertex === {target} && !p.edited"
    page.wait_for(f"window.__facecast.points().some(p => {saved})", 30)
    details = page.page.evaluate("fetch('/api/meshes/myhead').then(r => r.json())")
    assert {p["label"]: p["vertex"] for p in details["feature_points"]}[MOVED] == target
    assert details["fdp_revision"] == 1

    # Animate at once: the page's sliders raise the inner brow on its new vertex...
    page.wait_for("s.source && s.source.ready", 30)
    y0 = page.page.evaluate(f"window.__facecast.positions()[{3 * target + 1}]")
    page.page.evaluate("window.__facecast.setFap(31, 300)")
    page.wait_for(f"window.__facecast.positions()[{3 * target + 1}] > {y0} + 1e-4", 20)
    # ...and, control released, a .fap replay opens the jaw.
    page.page.click("#become-source")
    page.wait_for("!s.source", 10)
    chin = (
        demo_fdp(demo_mesh())
        .points[next(p for p in demo_fdp(demo_mesh()).points if p.label == "2.1")]
        .vertex
    )
    y_chin = page.page.evaluate(f"window.__facecast.positions()[{3 * chin + 1}]")
    done = _replay(admin_server, "own", tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    page.wait_for(f"window.__facecast.positions()[{3 * chin + 1}] < {y_chin} - 1e-3", 20)
    page.assert_clean()


def test_a_glb_dropped_without_an_fdp_is_tagged_and_shown_by_confidence(
    admin_server: Server, pages: Browser, textured: TexturedFace, tmp_path: Path
) -> None:
    pytest.importorskip("mediapipe")
    glb = textured_demo_glb(textured.image)
    path = tmp_path / "scan.glb"
    path.write_bytes(glb)
    page = pages.open(f"{admin_server.base}/?session=own-glb")
    page.wait_for("s.ready", timeout=30)
    page.page.fill("#admin-token", ADMIN)
    page.page.set_input_files("#face-files", [str(path)])
    texts: set[str] = set()
    for _ in range(600):
        state = page.state()
        texts.add(state["own"]["upload"]["text"])
        if state["own"]["upload"]["state"] in ("ready", "failed") and state["mesh"] == "scan":
            break
        page.page.wait_for_timeout(100)
    assert state["own"]["upload"]["state"] == "ready", texts
    assert any(t.startswith(("finding the face", "reading feature points")) for t in texts), texts
    page.wait_for("s.mesh === 'scan' && s.ready && s.pointsShown > 50 && s.texture !== null", 30)
    points = page.page.evaluate("window.__facecast.points()")
    confidences = [p["confidence"] for p in points]
    assert all(c is not None and 0 <= c <= 1 for c in confidences)
    assert page.page.locator("#edit-status").inner_text().endswith("drag one to fix it")
    page.assert_clean()
