"""Browser capture with Chromium's fake camera: MediaPipe Face Mesh runs in the page, the page
computes FAPs and streams them as the session's source.

The face video is py-feat's ``single_face.mp4`` (PyPI ``py-feat==2.1.5``, MIT; the same clip
the real MediaPipe track in ``realdata/tracks`` was made from): the mouth is closed for its
first 0.6 s, open for the next 1.7 s, and closes again at the end; Chromium loops it. It is
fetched once with ``pip download`` into ``.facecast-cache/`` (or taken from
``$FACECAST_FACE_VIDEO``) and turned into the y4m Chromium wants with ffmpeg; the test skips
with the reason when either is unavailable.
"""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support.browser import Browser, Server, launch
from tests.support.paths import ROOT

pytestmark = [pytest.mark.browser]

VIDEO_PACKAGE = "py-feat==2.1.5"
VIDEO_MEMBER = "feat/tests/data/single_face.mp4"
CACHE = ROOT / ".facecast-cache" / "py-feat"
FAKE_CAMERA = [
    "--use-fake-device-for-media-stream",
    "--use-fake-ui-for-media-stream",
]


def _face_video() -> Path:
    given = os.environ.get("FACECAST_FACE_VIDEO")
    if given:
        return Path(given)
    video = CACHE / "single_face.mp4"
    if video.exists():
        return video
    CACHE.mkdir(parents=True, exist_ok=True)
    try:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "download",
                "--no-deps",
                "-q",
                "-d",
                str(CACHE),
                VIDEO_PACKAGE,
            ],
            check=True,
            timeout=180,
            capture_output=True,
        )
    except (subprocess.SubprocessError, OSError) as exc:
        pytest.skip(f"cannot fetch the face video ({VIDEO_PACKAGE} from PyPI): {exc}")
    wheel = next(CACHE.glob("py_feat-*.whl"))
    with zipfile.ZipFile(wheel) as zf:
        video.write_bytes(zf.read(VIDEO_MEMBER))
    wheel.unlink()
    return video


@pytest.fixture(scope="module")
def face_y4m(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        pytest.skip("ffmpeg is absent: apt-get install ffmpeg (make system-packages)")
    video = _face_video()
    out = tmp_path_factory.mktemp("camera") / "single_face.y4m"
    subprocess.run(
        [
            ffmpeg,
            "-loglevel",
            "error",
            "-y",
            "-i",
            str(video),
            "-an",
            "-pix_fmt",
            "yuv420p",
            "-r",
            "30",
            "-f",
            "yuv4mpegpipe",
            str(out),
        ],
        check=True,
        timeout=120,
    )
    return out


@pytest.fixture(scope="module")
def face_camera(playwright: Any, chromium: Path, face_y4m: Path) -> Iterator[Browser]:
    """A Chromium whose camera plays the face video."""
    b = launch(
        playwright, chromium, [*FAKE_CAMERA, f"--use-file-for-fake-video-capture={face_y4m}"]
    )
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
