"""Browser capture with Chromium's fake camera: MediaPipe Face Mesh runs in the page, the page
computes FAPs and streams them as the session's source. The camera plays a real face video
(:mod:`tests.support.camera`; the ``face_y4m`` fixture of ``tests/browser/conftest.py``).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support.browser import Browser, Server, launch
from tests.support.camera import FAKE_CAMERA, camera_args

pytestmark = [pytest.mark.browser]


@pytest.fixture(scope="module")
def face_camera(playwright: Any, chromium: Path, face_y4m: Path) -> Iterator[Browser]:
    """A Chromium whose camera plays the face video."""
    b = launch(playwright, chromium, camera_args(face_y4m))
    try:
        yield b
    finally:
        b.close_pages()
        b.browser.close()


@pytest.fixture(scope="module")
def no_face_camera(playwright: Any, chromium: Path) -> Iterator[Browser]:
    """A Chromium whose camera is the built-in test pattern (no face in it)."""
    b = launch(playwright, chromium, FAKE_CAMERA)
    try:
        yield b
    finally:
        b.close_pages()
        b.browser.close()


@pytest.mark.timeout(420)
def test_capture_opens_and_closes_the_mouth_with_the_video(
    server: Server, face_camera: Browser
) -> None:
    session = "capture"
    page = face_camera.open(f"{server.base}/?session={session}", permissions=["camera"])
    page.wait_for("s.ready", timeout=30)
    page.page.locator("#capture-start").click()
    # One loop of the clip is 2.4 s; tracking in SwiftShader is slow (a frame every few
    # seconds when the 2 cores are busy with the rest of the suite), so allow many loops.
    page.wait_for(
        "s.capture && s.capture.counts.sent >= 20 && "
        "s.capture.history.some(h => h.opening > 300) && "
        "s.capture.history.some(h => h.opening < 100)",
        timeout=240,
    )
    snap = page.state()["capture"]
    opening = [h["opening"] for h in snap["history"]]
    print(
        f"\ncapture: {snap['counts']} frames; lips apart (−FAP4−FAP5) from "
        f"{min(opening):.0f} to {max(opening):.0f}; FAPU0 {snap['fapu0']}"
    )
    assert snap["neutralSet"]
    # The clip alternates: closed -> open -> closed, so the opening must cross the middle
    # both ways at least once (not a single jump).
    high = [o > 300 for o in opening]
    flips = sum(1 for a, b in itertools.pairwise(high) if a != b)
    assert flips >= 2, opening
    # The page is also a viewer of its own session: the face the server deformed from the
    # streamed FAPs opens and closes its lips (FP 2.2 / 2.3) with the video.
    from protocol.faps import Fapu
    from server.core.face import Face

    face = Face.demo()
    top, bottom = face.feature_point_vertex("2.2"), face.feature_point_vertex("2.3")
    gaps = []
    for _ in range(30):
        p = page.page.evaluate(
            "([a, b]) => { const p = window.__facecast.positions(); return [p[a], p[b]]; }",
            [top * 3 + 1, bottom * 3 + 1],
        )
        gaps.append(p[0] - p[1])
        page.page.wait_for_timeout(150)
    neutral_gap = float(face.neutral[top, 1] - face.neutral[bottom, 1])
    mns0 = face.fapu[Fapu.MNS] * 1024  # mouth-nose separation, mesh units
    opening = [(g - neutral_gap) / mns0 for g in gaps]
    print(f"served lips apart: {min(opening):.2f}..{max(opening):.2f} MNS0")
    assert min(opening) < 0.1 < 0.3 < max(opening), opening
    page.page.locator("#capture-stop").click()
    page.wait_for("s.capture.state === 'off'")
    page.assert_clean()


def test_no_face_in_view_sends_nothing(server: Server, no_face_camera: Browser) -> None:
    page = no_face_camera.open(f"{server.base}/?session=capture-empty", permissions=["camera"])
    page.wait_for("s.ready", timeout=30)
    page.page.locator("#capture-start").click()
    page.wait_for("s.capture && s.capture.counts.noFace >= 5", timeout=90)
    snap = page.state()["capture"]
    assert snap["counts"]["sent"] == 0
    assert snap["counts"]["faces"] == 0
    assert "No face in view" in page.page.locator("#capture-status").inner_text()
    page.assert_clean()


@pytest.mark.timeout(180)
def test_a_capture_the_server_refuses_as_source_says_why_and_tracks_nothing(
    server: Server, no_face_camera: Browser, fap_source: Any
) -> None:
    session = "capture-taken"
    fap_source(session)  # a live source already holds the session
    page = no_face_camera.open(f"{server.base}/?session={session}", permissions=["camera"])
    page.wait_for("s.ready", timeout=30)
    page.page.locator("#capture-start").click()
    page.wait_for("s.capture && s.capture.state === 'failed'", timeout=120)
    said = page.page.locator("#capture-status").inner_text()
    assert "did not take this page as the source" in said, said
    assert "looking for a face" not in said
    assert page.state()["capture"]["counts"]["sent"] == 0
