"""The web page recovering from awkward server answers: a compact viewer whose ``?mesh=`` names
a face the server does not have (the operator arrives while the page still fetches the face
mesh_info names), and a full server that accepts the hello and then refuses (the page must
back off instead of retrying at the initial delay)."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

import pytest

from protocol.messages import Codec, ViewerHello
from protocol.wire import encode
from tests.support.browser import (
    JAW,
    Browser,
    FapSource,
    Server,
    expected_positions,
    start_server,
    stop_server,
    wait_positions,
)
from tests.support.faults import raw_ws, ws_frame

pytestmark = pytest.mark.browser


def test_compact_page_with_a_stale_mesh_parameter_animates(
    server: Server, pages: Browser, fap_source: Callable[..., FapSource]
) -> None:
    session = "recovery-compact"
    source = fap_source(session)
    source.set(JAW)
    page = pages.open(f"{server.base}/?session={session}&compact=1&mesh=gone")
    page.wait_for("s.ready && s.mode === 'compact' && s.stats.framesIn >= 5", timeout=20)
    state = page.state()
    assert state["mesh"] == "demo", "the page loaded the face the server streams"
    assert state["lastFrame"] is not None, "fap frames reached the face"
    # the page's own deformation over the operator matches the server's
    wait_positions(page, expected_positions(JAW), 1e-4, timeout=10)
    page.assert_clean()


def test_page_backs_off_from_a_full_server(
    pages: Browser, tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    """max_sessions=1: the demo holds the one place of a session with a source, and 4 viewers
    hold the 4 places of sessions with only viewers: every hello for another session gets
    mesh_info, then error 1013 and a close."""
    monkeypatch.setenv("FACECAST_MAX_SESSIONS", "1")
    srv = start_server(tmp_path_factory.mktemp("full-cache"))
    squatters = ExitStack()
    try:
        for n in range(4):
            sock, head = squatters.enter_context(
                raw_ws(int(srv.base.rsplit(":", 1)[1]), "/ws/viewer")
            )
            assert b" 101 " in head.split(b"\r\n", 1)[0], head[:80]
            sock.sendall(ws_frame(encode(ViewerHello(f"full-{n}", None, Codec.Q16Z))))
        context = pages.browser.new_context()
        pages.contexts.append(context)
        raw = context.new_page()
        opened: list[str] = []

        def on_websocket(ws: Any) -> None:
            if "/ws/viewer" in ws.url:
                opened.append(ws.url)

        raw.on("websocket", on_websocket)
        raw.goto(f"{srv.base}/?session=no-room")
        # the first refusal has arrived: from here on the page is retrying
        raw.wait_for_function("() => window.__facecast?.state().errors.length > 0")
        raw.wait_for_timeout(6000)
        attempt = raw.evaluate("window.__facecast.app.stream.backoff.attempt")
        state = raw.evaluate("window.__facecast.state()")
        # back-off 0.25 s doubling, jitter 0.5: at most 6 attempts fit in 6 s (the old page,
        # resetting at every mesh_info, made ~30)
        assert len(opened) <= 8, f"{len(opened)} viewer connections in ~7 s"
        assert attempt >= 3, f"back-off attempt {attempt}: reset by each refused connection"
        assert state["connection"] in ("retrying", "connecting", "live"), state["connection"]
        assert all("1013" in e for e in state["errors"]), state["errors"]
    finally:
        squatters.close()
        stop_server(srv)
