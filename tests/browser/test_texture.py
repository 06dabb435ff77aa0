"""A textured face in the page: the texture is drawn with its UVs across the seam, the vertices
split for their UVs move with their vertex, and the demo face keeps its skin tone."""

from __future__ import annotations

import io
from collections.abc import Iterator

import numpy as np
import pytest
from numpy.typing import NDArray

from tests.support.browser import (
    JAW,
    Browser,
    FapSource,
    Page,
    Server,
    expected_positions,
    start_server,
    stop_server,
    wait_positions,
)
from tests.support.textured import TexturedFace, write_textured_demo

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def textured(tmp_path_factory: pytest.TempPathFactory) -> TexturedFace:
    return write_textured_demo(tmp_path_factory.mktemp("textured"))


@pytest.fixture(scope="module")
def tex_server(
    tmp_path_factory: pytest.TempPathFactory, textured: TexturedFace
) -> Iterator[Server]:
    srv = start_server(
        tmp_path_factory.mktemp("tex-cache"),
        "--mesh",
        str(textured.obj),
        "--fdp",
        str(textured.fdp),
    )
    try:
        yield srv
    finally:
        stop_server(srv)


def _canvas(page: Page) -> NDArray[np.uint8]:
    from PIL import Image

    # the HUD is drawn over the canvas: out of the way of the pixels counted
    page.page.evaluate("document.getElementById('hud').hidden = true")
    page.page.evaluate("window.__facecast.renderNow()")
    png = page.page.locator("#view canvas").screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _halves(image: NDArray[np.uint8]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The face's lit pixels (not the background, not in shadow) left and right of its centre,
    (N, 3) int64."""
    rgb = image.astype(np.int64)
    background = rgb[0, 0]
    face = (np.abs(rgb - background).sum(axis=2) > 40) & (rgb.max(axis=2) > 90)
    cols = np.flatnonzero(face.any(axis=0))
    mid = (cols.min() + cols.max()) // 2
    ys, xs = np.nonzero(face)
    pixels = rgb[ys, xs]
    return pixels[xs < mid - 4], pixels[xs > mid + 4]


def test_a_textured_face_is_drawn_with_its_texture_across_the_seam(
    tex_server: Server,
    pages: Browser,
    textured: TexturedFace,
) -> None:
    page = pages.open(f"{tex_server.base}/?session=tex&mesh=textured")
    page.wait_for("s.ready && s.texture !== null", timeout=30)
    state = page.state()
    assert state["texture"] == {"width": 64, "height": 64, "shown": True}
    seams = page.page.evaluate("window.__facecast.seams()")
    assert seams["splits"] == textured.seam_vertices > 0
    assert seams["drawVertices"] == 468 + textured.seam_vertices
    # Seen from the front, the face's left (+x) is on the screen's right: blue there, red on
    # the other side, every pixel of each half (lit, so only the hue is compared).
    left_of_screen, right_of_screen = _halves(_canvas(page))
    red = (left_of_screen[:, 0] > left_of_screen[:, 2] + 20).mean()
    blue = (right_of_screen[:, 2] > right_of_screen[:, 0] + 20).mean()
    assert red > 0.95, red
    assert blue > 0.95, blue
    # The heat-map replaces the texture while it is on, and gives it back when off.
    page.page.evaluate("window.__facecast.showWeights('2.1')")
    assert page.state()["texture"]["shown"] is False
    left_heat, _ = _halves(_canvas(page))
    assert (left_heat[:, 0] > left_heat[:, 2] + 20).mean() < 0.5
    page.page.evaluate("window.__facecast.showWeights(null)")
    assert page.state()["texture"]["shown"] is True
    page.assert_clean()


def test_split_vertices_move_with_their_vertex(
    tex_server: Server, pages: Browser, textured: TexturedFace
) -> None:
    source = FapSource(tex_server.ws, "tex-jaw", 20.0)
    try:
        source.set(JAW)
        page = pages.open(f"{tex_server.base}/?session=tex-jaw&mesh=textured&codec=f32")
        page.wait_for("s.ready && s.lastFrame !== null && s.texture !== null", timeout=30)
        # the textured face is the demo face's geometry: the server deforms it the same way
        wait_positions(page, expected_positions(JAW), 1e-4)
        page.page.evaluate("window.__facecast.renderNow()")
        seams = page.page.evaluate("window.__facecast.seams()")
        assert seams["splits"] == textured.seam_vertices
        assert seams["gap"] == 0.0
        page.assert_clean()
    finally:
        source.close()


def test_the_demo_face_keeps_its_skin_tone(tex_server: Server, pages: Browser) -> None:
    page = pages.open(f"{tex_server.base}/?session=tex-demo&mesh=demo")
    page.wait_for("s.ready", timeout=30)
    assert page.state()["texture"] is None
    assert page.page.evaluate("window.__facecast.seams()")["splits"] == 0
    pixels = np.concatenate(_halves(_canvas(page)))
    # the skin tone: red over green over blue, no texture colours
    assert ((pixels[:, 0] > pixels[:, 1]) & (pixels[:, 1] > pixels[:, 2])).mean() > 0.9
    page.assert_clean()
