"""The web viewer against a real server: frames arrive, the page deforms exactly as the server,
the puppeteer panel drives a second viewer, the heat-map colours the mesh, and the per-frame
update cost of a 10k-vertex face is measured in the page."""

from __future__ import annotations

import io
import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from tests.support.browser import (
    JAW,
    Browser,
    FapSource,
    Page,
    Server,
    demo_face,
    expected_positions,
    page_positions,
    wait_positions,
)

pytestmark = pytest.mark.browser

MIX = {3: 600.0, 6: 200.0, 12: 150.0, 19: 300.0, 31: 250.0, 49: 20000.0}


def screenshot(page: Page) -> NDArray[np.uint8]:
    from PIL import Image

    page.page.evaluate("window.__facecast.renderNow()")
    png = page.page.locator("#view canvas").screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def test_demo_session_streams_frames(server: Server, pages: Browser) -> None:
    page = pages.open(f"{server.base}/?session=demo")
    page.wait_for("s.ready && s.stats.framesIn >= 30", timeout=30)
    s = page.state()
    assert s["mesh"] == "demo"
    assert s["info"]["vertices"] == demo_face().vertex_count
    assert s["stats"]["codec"] == "q16z"
    assert s["stats"]["bytesPerFrame"] > 0
    assert s["status"] is not None
    assert s["status"]["source"] is True
    hud = page.page.locator("#hud").inner_text()
    for field in ("frames in", "rendered", "latency", "drops", "bytes/frame", "codec"):
        assert field in hud
    # the demo animation moves the face: positions are not the neutral ones
    moved = np.abs(page_positions(page) - demo_face().neutral).max()
    assert moved > 0
    # OrbitControls: dragging across the canvas turns the camera about the face
    box = page.page.locator("#view canvas").bounding_box()
    assert box is not None
    before = page.state()["camera"]
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.page.mouse.move(x, y)
    page.page.mouse.down()
    page.page.mouse.move(x + 150, y, steps=5)
    page.page.mouse.up()
    after = page.state()["camera"]
    assert np.linalg.norm(np.subtract(after, before)) > 1e-3, (before, after)
    page.assert_clean()


@pytest.mark.parametrize("codec", ["q16z", "f32", "compact"])
def test_page_deforms_like_the_server(
    server: Server, pages: Browser, fap_source: Callable[..., FapSource], codec: str
) -> None:
    session = f"jaw-{codec}"
    source = fap_source(session)
    query = "codec=f32&compact=1" if codec == "compact" else f"codec={codec}"
    page = pages.open(f"{server.base}/?session={session}&{query}")
    page.wait_for("s.ready && s.lastFrame !== null", timeout=30)
    neutral = expected_positions({})
    wait_positions(page, neutral, 1e-6)
    closed = screenshot(page)

    source.set(JAW)
    state = page.state()
    step = state["info"]["step"]
    # q16z: each component within step/2 (+ float32 rounding); f32 exact up to rounding;
    # compact: the page's own float32 arithmetic over the sparse operator
    tolerance = {"q16z": step / 2 + 1e-5, "f32": 1e-5, "compact": 1e-4}[codec]
    expected = expected_positions(JAW)
    error = wait_positions(page, expected, tolerance)
    print(f"\n{codec}: max |page - server| = {error:.3g} mesh units (bound {tolerance:.3g})")
    assert page.state()["mode"] == ("compact" if codec == "compact" else "deltas")
    jaw = demo_face().feature_point_vertex("2.1")
    assert page_positions(page)[jaw, 1] < neutral[jaw, 1], "the chin went down"

    opened = screenshot(page)
    changed = np.abs(opened.astype(int) - closed.astype(int)).sum(axis=2) > 30
    assert changed.mean() > 0.002, f"only {changed.mean():.4%} of the pixels changed"

    # lips, eyelid, brow and a head turn (a rigid rotation in compact mode) together
    source.set(MIX)
    error = wait_positions(page, expected_positions(MIX), tolerance)
    print(f"{codec}: mixed FAPs, max |page - server| = {error:.3g}")
    page.assert_clean()


def test_slider_drives_a_second_viewer(server: Server, pages: Browser) -> None:
    session = "puppet"
    puppeteer = pages.open(f"{server.base}/?session={session}&source=1")
    puppeteer.wait_for("s.ready && s.source && s.source.ready", timeout=30)
    watcher = pages.open(f"{server.base}/?session={session}")
    watcher.wait_for("s.ready && s.status && s.status.source", timeout=30)
    neutral = expected_positions({})
    wait_positions(watcher, neutral, 1e-3)

    puppeteer.page.locator("#fap-3").fill("800")  # a person dragging open_jaw
    assert puppeteer.page.locator('output[for="fap-3"]').inner_text() == "800"
    tolerance = watcher.state()["info"]["step"] / 2 + 1e-5
    wait_positions(watcher, expected_positions({3: 800.0}), tolerance)

    puppeteer.page.locator("#neutral").click()
    wait_positions(watcher, neutral, tolerance)

    # the viseme picker sends FAP 1; the server's high-level tables move the lips
    puppeteer.page.select_option("#viseme", "10")  # "aa", as in "car"
    watcher.page.wait_for_function(
        "(n) => window.__facecast.positions().some((v, i) => Math.abs(v - n[i]) > 1e-3)",
        arg=neutral.ravel().tolist(),
        timeout=15000,
    )
    puppeteer.page.locator("#neutral").click()
    wait_positions(watcher, neutral, tolerance)
    puppeteer.assert_clean()
    watcher.assert_clean()


def test_heatmap_colours_the_mesh(server: Server, pages: Browser) -> None:
    page = pages.open(f"{server.base}/?session=demo")
    page.wait_for("s.ready", timeout=30)
    page.page.wait_for_function("document.querySelectorAll('#feature-point option').length > 10")
    plain = screenshot(page)
    page.page.select_option("#feature-point", "8.3")  # the left lip corner: a wide region
    page.wait_for("s.heatmap.fp === '8.3' && s.heatmap.nonZero > 0")
    colors = np.asarray(page.page.evaluate("window.__facecast.colors()")).reshape(-1, 3)
    weights = demo_face().fp_weights("8.3")
    assert page.state()["heatmap"]["nonZero"] == int(np.count_nonzero(weights > 0))
    distinct = np.unique(np.round(colors, 3), axis=0)
    assert len(distinct) > 10, "the heat-map is not a ramp of colours"
    # the hottest vertex is the feature point's own (weight 1)
    hottest = int(np.argmax(colors[:, 0] + colors[:, 1] - colors[:, 2]))
    assert weights[hottest] == pytest.approx(weights.max())
    heat = screenshot(page)
    assert np.abs(heat.astype(int) - plain.astype(int)).sum(axis=2).mean() > 1
    assert page.state()["findings"] is not None
    assert page.page.locator("#findings li").count() == page.state()["findings"]
    page.assert_clean()


def test_update_cost_of_a_10k_vertex_face(server: Server, pages: Browser) -> None:
    """Decode (q16) + positions + normals per frame in the page; reported, loosely bounded."""
    page = pages.open(f"{server.base}/?session=demo")
    page.wait_for("s.ready", timeout=30)
    result = page.page.evaluate("window.__facecast.bench({vertices: 10000, frames: 300})")
    template = (
        "\nper-frame update of a {vertices}-vertex face ({triangles} triangles): "
        "mean {meanMs:.3f} ms, median {medianMs:.3f} ms, p90 {p90Ms:.3f} ms; alone: decode "
        "{decodeMeanMs:.3f}, apply {applyMeanMs:.3f}, normals {normalsMeanMs:.3f} ms"
    )
    print(template.format(**result))
    out = os.environ.get("FACECAST_BENCH_JSON")
    if out:
        Path(out).write_text(json.dumps({"browser_update": result}, indent=1))
    assert result["vertices"] >= 10000
    assert result["meanMs"] < 5.0, result  # generous: the target is < 1 ms
    page.assert_clean()


def test_viewer_reconnects_after_a_server_restart(
    pages: Browser, tmp_path_factory: pytest.TempPathFactory
) -> None:
    from tests.support.browser import start_server, stop_server

    cache = tmp_path_factory.mktemp("restart-cache")
    first = start_server(cache)
    second = None
    try:
        page = pages.open(f"{first.base}/?session=demo")
        page.wait_for("s.ready && s.stats.framesIn >= 5", timeout=30)
        port = first.base.rsplit(":", 1)[1]
        stop_server(first)
        page.wait_for("s.connection === 'retrying'", timeout=15)
        assert "retry" in page.page.locator("#banner").inner_text()
        frames_before = page.state()["stats"]["framesIn"]
        second = start_server(cache, "--port", port)
        page.wait_for(f"s.connection === 'live' && s.stats.framesIn > {frames_before + 5}", 30)
        assert page.page.locator("#banner").is_hidden()
        # Chromium itself logs each refused attempt while the server is down: expected here
        page.assert_clean(allow=("net::ERR_CONNECTION_REFUSED",))
    finally:
        stop_server(first)
        if second is not None:
            stop_server(second)


def test_source_token_is_required_when_configured(
    pages: Browser, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """With a source token configured (no dev mode), the panel is a source only with it."""
    from tests.support.browser import start_server, stop_server

    cache = tmp_path_factory.mktemp("token-cache")
    srv = start_server(cache, "--source-token", "browser-test-token")
    try:
        refused = pages.open(f"{srv.base}/?session=guarded&source=1")
        refused.wait_for("s.source && s.source.state === 'failed'", timeout=30)
        assert refused.page.locator("#control-status").inner_text().startswith("refused")
        assert refused.page.locator("#fap-3").is_disabled()
        refused.assert_clean()
        allowed = pages.open(f"{srv.base}/?session=guarded&token=browser-test-token")
        allowed.wait_for("s.ready && s.source && s.source.ready", timeout=30)
        assert allowed.page.locator("#fap-3").is_enabled()
        allowed.assert_clean()
    finally:
        stop_server(srv)
