"""A friend's browser on another address: watching over HTTP or HTTPS, and capturing its
webcam only over HTTPS (browsers allow the camera only in a secure context).

The servers listen on 127.0.0.1 only. Chromium maps the name ``friend.test`` to 127.0.0.1
(``--host-resolver-rules``), so the page's origin is not localhost: over ``http://`` it is not
a secure context, exactly as ``http://<lan-ip>:8765`` on a friend's machine. Over ``https://``
the server uses ``--tls-self-signed`` and the browser context accepts the certificate, as a
friend who clicked through the warning.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

from protocol.faps import Fapu
from tests.support.browser import (
    Browser,
    Page,
    Server,
    demo_face,
    launch,
    start_server,
    stop_server,
)
from tests.support.camera import camera_args

pytestmark = [pytest.mark.browser]

FRIEND = "friend.test"
FRIEND_HOSTS = {"FACECAST_ALLOWED_HOSTS": f"{FRIEND},127.0.0.1,localhost"}


def _port(server: Server) -> int:
    port = urlsplit(server.base).port
    assert port is not None
    return port


@pytest.fixture(scope="module")
def http_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(tmp_path_factory.mktemp("http-cache"), env=FRIEND_HOSTS)
    try:
        yield srv
    finally:
        stop_server(srv)


@pytest.fixture(scope="module")
def https_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    env = {**FRIEND_HOSTS, "FACECAST_TLS_DIR": str(tmp_path_factory.mktemp("tls"))}
    srv = start_server(tmp_path_factory.mktemp("https-cache"), "--tls-self-signed", env=env)
    try:
        assert srv.base.startswith("https://127.0.0.1:")
        yield srv
    finally:
        stop_server(srv)


@pytest.fixture(scope="module")
def friend(playwright: Any, chromium: Path, face_y4m: Path) -> Iterator[Browser]:
    """A Chromium that reaches 127.0.0.1 as friend.test, with a camera playing a face."""
    b = launch(
        playwright,
        chromium,
        [*camera_args(face_y4m), f"--host-resolver-rules=MAP {FRIEND} 127.0.0.1"],
    )
    try:
        yield b
    finally:
        b.close_pages()
        b.browser.close()


def test_over_http_the_page_says_why_the_camera_is_blocked_and_what_to_do(
    http_server: Server, friend: Browser
) -> None:
    port = _port(http_server)
    page = friend.open(f"http://{FRIEND}:{port}/?session=demo", permissions=["camera"])
    page.wait_for("s.ready && s.lastFrame !== null && s.capture !== null", timeout=60)
    assert page.page.evaluate("window.isSecureContext") is False  # as on a LAN address
    status = page.page.locator("#capture-status")
    said = status.inner_text()
    assert said.startswith("Camera blocked"), said  # said before anyone presses the button
    assert f"Open https://{FRIEND}:{port}/?session=demo" in said
    assert "facecast serve --tls-self-signed" in said
    page.page.locator("#capture-start").click()
    page.wait_for("s.capture.state === 'blocked'")
    assert status.inner_text() == said
    assert "getUserMedia" not in said  # not the browser's error of old
    page.assert_clean()


def _lips_apart(page: Page, samples: int = 40) -> list[float]:
    """How far apart the watched face's lips are (FP 2.2 - 2.3, beyond neutral), in MNS0."""
    face = demo_face()
    top, bottom = face.feature_point_vertex("2.2"), face.feature_point_vertex("2.3")
    neutral_gap = float(face.neutral[top, 1] - face.neutral[bottom, 1])
    mns0 = face.fapu[Fapu.MNS] * 1024
    out = []
    for _ in range(samples):
        a, b = page.page.evaluate(
            "([a, b]) => { const p = window.__facecast.positions(); return [p[a], p[b]]; }",
            [top * 3 + 1, bottom * 3 + 1],
        )
        out.append((a - b - neutral_gap) / mns0)
        page.page.wait_for_timeout(150)
    return out


@pytest.mark.timeout(480)
def test_over_https_a_friend_captures_and_another_watches_the_face_move(
    https_server: Server, friend: Browser
) -> None:
    base = f"https://{FRIEND}:{_port(https_server)}"
    session = "friends"
    watcher = friend.open(f"{base}/?session={session}", ignore_https_errors=True)
    watcher.wait_for("s.ready", timeout=60)
    capturer = friend.open(
        f"{base}/?session={session}", permissions=["camera"], ignore_https_errors=True
    )
    capturer.wait_for("s.ready && s.capture !== null", timeout=60)
    assert capturer.page.evaluate("window.isSecureContext") is True
    assert capturer.state()["capture"]["state"] == "off"  # not blocked
    capturer.page.locator("#capture-start").click()
    # Tracking in SwiftShader is slow (a frame every few seconds when the cores are busy):
    # wait for the clip's open and closed mouth to have been sent.
    capturer.wait_for(
        "s.capture && s.capture.counts.sent >= 10 && "
        "s.capture.history.some(h => h.opening > 300) && "
        "s.capture.history.some(h => h.opening < 100)",
        timeout=300,
    )
    # The watcher (another page, another context) sees the captured face move: the lips the
    # server deformed from the friend's FAPs open and close with the video.
    watcher.wait_for("s.lastFrame !== null && s.connection === 'live'", timeout=30)
    apart = _lips_apart(watcher)
    print(f"\nwatched lips apart over HTTPS: {min(apart):.2f}..{max(apart):.2f} MNS0")
    assert max(apart) - min(apart) > 0.2, apart
    assert watcher.state()["source"] is None  # it only watches
    capturer.page.locator("#capture-stop").click()
    capturer.wait_for("s.capture.state === 'off'")
    capturer.assert_clean()
    watcher.assert_clean()
