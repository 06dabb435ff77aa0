"""What a newcomer meets on the page: the disabled sliders say how to move them, the HUD's drop
counter does not count a change of source, a face whose file carries far unused vertices fills
the view, and the sliders open on a range a face does, the standard one a click away."""

from __future__ import annotations

import io
import json
from collections.abc import Iterator

import numpy as np
import pytest
from numpy.typing import NDArray

from tests.support.browser import Browser, Page, Server, start_server, stop_server
from tests.support.cornered import write_cornered_demo
from tests.support.paths import ROOT, SAMPLES

pytestmark = pytest.mark.browser

RANGES = json.loads((ROOT / "client/web/src/slider_ranges.json").read_text(encoding="utf-8"))


def hint(page: Page) -> str | None:
    text: str | None = page.state()["sliderHint"]
    return text


def test_the_sliders_say_how_to_move_them_until_the_page_has_control(
    server: Server, pages: Browser
) -> None:
    page = pages.open(f"{server.base}/?session=demo")
    page.wait_for("s.ready && s.status && s.status.source", timeout=30)
    page.wait_for("s.sliderHint && s.sliderHint.includes('demo')", timeout=10)
    shown = page.page.locator("#slider-hint")
    assert shown.is_visible()
    text = shown.inner_text()
    assert text.startswith("Take control to move them.")
    assert "pauses the demo for everyone watching" in text
    assert page.page.locator("#fap-3").is_disabled()

    page.page.locator("#become-source").click()
    page.wait_for("s.slidersEnabled", timeout=15)
    assert hint(page) is None
    assert not shown.is_visible()
    assert page.page.locator("#fap-3").is_enabled()

    page.page.locator("#become-source").click()  # "Release control"
    page.wait_for("!s.slidersEnabled && s.sliderHint", timeout=15)
    assert shown.inner_text().startswith("Take control to move them.")
    page.assert_clean()


def test_taking_and_releasing_control_counts_no_drops(server: Server, pages: Browser) -> None:
    page = pages.open(f"{server.base}/?session=demo")
    # the demo numbers its frames by its clock: far from the page's own numbers, from 0
    page.wait_for("s.ready && s.lastFrame !== null && s.lastFrame >= 200", timeout=40)
    page.wait_for("s.stats.framesIn >= 20", timeout=20)
    before = page.state()["stats"]["drops"]

    page.page.locator("#become-source").click()
    page.wait_for("s.slidersEnabled", timeout=15)
    for value in (200, 400, 600):
        page.page.locator("#fap-3").fill(str(value))
        page.page.wait_for_timeout(150)
    page.wait_for("s.lastFrame !== null && s.lastFrame < 100", timeout=15)  # the page's frames
    own = page.page.evaluate("window.__facecast.app.panel.state.number")

    page.page.locator("#become-source").click()  # release: the demo resumes
    page.wait_for(f"s.lastFrame > {own + 150}", timeout=20)
    frames = page.state()["stats"]["framesIn"]
    page.wait_for(f"s.stats.framesIn >= {frames + 15}", timeout=20)
    after = page.state()
    jump = after["lastFrame"] - own
    assert jump > 150, "the demo's numbering is far from the page's: the test means something"
    drops = after["stats"]["drops"] - before
    print(f"take + release: {drops} drops counted across a numbering jump of {jump}")
    assert drops < 20, f"{drops} drops across a take and a release of control"
    assert f"drops       {after['stats']['drops']}" in page.page.locator("#hud").inner_text()
    page.assert_clean()


# --- framing ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cornered_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    face = write_cornered_demo(tmp_path_factory.mktemp("cornered"))
    srv = start_server(
        tmp_path_factory.mktemp("cornered-cache"), "--mesh", str(face.obj), "--fdp", str(face.fdp)
    )
    try:
        yield srv
    finally:
        stop_server(srv)


def face_box(page: Page) -> tuple[float, float]:
    """The face's share of the canvas's width and height (its non-background pixels' box)."""
    from PIL import Image

    page.page.evaluate("document.getElementById('hud').hidden = true")
    page.page.evaluate("window.__facecast.renderNow()")
    png = page.page.locator("#view canvas").screenshot()
    rgb: NDArray[np.int64] = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.int64)
    face = np.abs(rgb - rgb[0, 0]).sum(axis=2) > 30
    ys, xs = np.nonzero(face)
    assert len(xs), "nothing drawn"
    height, width = face.shape
    return (xs.max() - xs.min() + 1) / width, (ys.max() - ys.min() + 1) / height


def test_a_face_with_far_unused_vertices_fills_the_view_as_the_face_alone(
    cornered_server: Server, pages: Browser
) -> None:
    alone = pages.open(f"{cornered_server.base}/?session=frame-a&mesh=demo")
    cornered = pages.open(f"{cornered_server.base}/?session=frame-b&mesh=cornered")
    for page in (alone, cornered):
        page.wait_for("s.ready", timeout=30)
    assert cornered.state()["info"]["vertices"] == alone.state()["info"]["vertices"] + 8
    shares_alone = face_box(alone)
    shares = face_box(cornered)
    print(
        f"cornered demo: {shares[0]:.2f} x {shares[1]:.2f} of the view; "
        f"alone {shares_alone[0]:.2f} x {shares_alone[1]:.2f}"
    )
    assert max(shares) > 0.6, f"the face spans {shares} of the view"
    assert shares == pytest.approx(shares_alone, abs=0.02)
    alone.assert_clean()
    cornered.assert_clean()


def test_the_greta_head_fills_the_view(
    tmp_path_factory: pytest.TempPathFactory, pages: Browser
) -> None:
    # Its file carries its bounding-box corners, unused: framed, they left it 29 % of the
    # view's height (the issue saw 40 % on a wider window).
    head = SAMPLES / "greta"
    srv = start_server(
        tmp_path_factory.mktemp("greta-cache"),
        "--mesh",
        str(head / "greta_head.obj"),
        "--fdp",
        str(head / "greta_FDPs.txt"),
    )
    try:
        page = pages.open(f"{srv.base}/?session=greta-frame&mesh=greta_head")
        page.wait_for("s.ready", timeout=60)
        width, height = face_box(page)
        print(f"greta_head: {width:.2f} of the view's width, {height:.2f} of its height")
        assert height > 0.7
        page.assert_clean()
    finally:
        stop_server(srv)


# --- slider ranges ---------------------------------------------------------------------------
def slider_range(page: Page, fap: int) -> tuple[float, float]:
    box = page.page.locator(f"#fap-{fap}")
    return float(box.get_attribute("min") or "nan"), float(box.get_attribute("max") or "nan")


def test_the_sliders_open_on_a_sane_range_and_the_standard_one_is_a_click_away(
    server: Server, pages: Browser
) -> None:
    page = pages.open(f"{server.base}/?session=ranges&source=1")
    page.wait_for("s.ready && s.slidersEnabled", timeout=30)
    jaw_lo, jaw_hi = RANGES["ranges"]["3"]
    assert slider_range(page, 3) == (jaw_lo, jaw_hi)
    assert slider_range(page, 49) == tuple(RANGES["ranges"]["49"])
    page.page.locator("#fap-3").fill("3544")  # as far as a person can drag it
    assert float(page.page.locator('output[for="fap-3"]').inner_text()) <= jaw_hi < 3544

    page.page.locator("#full-range").check()
    assert slider_range(page, 3) == (0, 4320)
    assert page.page.locator('output[for="fap-3"]').inner_text() == str(jaw_hi), "kept"
    page.page.locator("#fap-3").fill("3544")
    assert page.page.locator('output[for="fap-3"]').inner_text() == "3544"

    page.page.locator("#full-range").uncheck()  # back: the jaw comes back to the range's end
    assert slider_range(page, 3) == (jaw_lo, jaw_hi)
    assert page.page.locator('output[for="fap-3"]').inner_text() == str(jaw_hi)
    assert page.page.evaluate("window.__facecast.app.panel.state.get(3)") == jaw_hi
    page.assert_clean()
