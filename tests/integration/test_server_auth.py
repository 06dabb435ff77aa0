"""Every authentication refusal, on a real server with tokens configured."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from protocol.messages import Codec, DeltaFrame, ErrorMessage, SourceHello, ViewerHello
from protocol.wire import encode
from tests.support.live_server import (
    ServerProcess,
    close_code,
    recv_message,
    recv_until,
    send_frames,
    source,
    viewer,
    ws_connect,
)
from tests.support.paths import ROOT

ADMIN = "admin-secret-0123"
VIEWER = "viewer-secret-0123"
ALPHA = "alpha-source-0123"
FALLBACK = "fallback-source-0123"


@pytest.fixture(scope="module")
def secure(
    tmp_path_factory: pytest.TempPathFactory, weights_cache: Path
) -> Iterator[ServerProcess]:
    config = tmp_path_factory.mktemp("secure") / "facecast.toml"
    config.write_text(
        f'admin_token = "{ADMIN}"\nviewer_token = "{VIEWER}"\n'
        f'[sessions.alpha]\nsource_token = "{ALPHA}"\n',
        encoding="utf-8",
    )
    server = ServerProcess(
        ["--config", str(config), "--cache-dir", str(weights_cache)],
        env={"FACECAST_SOURCE_TOKEN": FALLBACK},
    ).start()
    yield server
    server.stop()
    secrets = (ADMIN, VIEWER, ALPHA, FALLBACK)
    leaked = [line for line in server.log if any(s in line for s in secrets)]
    assert not leaked, f"tokens appear in the server log: {leaked}"


async def _source_refused(server: ServerProcess, session: str, token: str | None) -> None:
    async with ws_connect(f"{server.ws}/ws/source") as ws:
        await ws.send(encode(SourceHello(session, 30.0, token)))
        error = await recv_message(ws)
        assert isinstance(error, ErrorMessage)
        assert error.code == 1008
        assert (token or "-") not in error.message
        assert await close_code(ws) == 1008


async def test_source_without_token_is_refused(secure: ServerProcess) -> None:
    await _source_refused(secure, "alpha", None)


async def test_source_with_a_wrong_token_is_refused(secure: ServerProcess) -> None:
    await _source_refused(secure, "alpha", "not-the-token-123")


async def test_viewer_token_cannot_publish(secure: ServerProcess) -> None:
    await _source_refused(secure, "alpha", VIEWER)


async def test_a_session_token_cannot_write_another_session(secure: ServerProcess) -> None:
    await _source_refused(secure, "beta", ALPHA)
    # beta has no token of its own: the fallback token opens it, alpha's does not.
    async with source(secure, "beta", token=FALLBACK):
        pass


async def test_viewer_without_the_viewer_token_is_refused(secure: ServerProcess) -> None:
    async with ws_connect(f"{secure.ws}/ws/viewer") as ws:
        await ws.send(encode(ViewerHello("alpha", None, Codec.F32, None)))
        error = await recv_message(ws)
        assert isinstance(error, ErrorMessage)
        assert error.code == 1008
        assert await close_code(ws) == 1008


async def test_right_tokens_publish_and_watch(secure: ServerProcess) -> None:
    async with (
        viewer(secure, "alpha", Codec.F32, token=VIEWER) as (ws, _),
        source(secure, "alpha", token=ALPHA) as src,
    ):
        await send_frames(src, range(1, 4), fps=30)
        got = await recv_until(ws, DeltaFrame)
        assert got.number >= 1


async def test_admin_endpoints_need_the_admin_token(secure: ServerProcess) -> None:
    async with httpx.AsyncClient(base_url=secure.base, trust_env=False) as http:
        assert (await http.post("/api/sessions/gamma/token")).status_code == 401
        wrong = {"Authorization": "Bearer nope-nope-nope"}
        assert (await http.post("/api/sessions/gamma/token", headers=wrong)).status_code == 401
        files = {"mesh": ("x.obj", b"v 0 0 0\n"), "fdp": ("x.json", b"{}")}
        assert (await http.post("/api/meshes", files=files)).status_code == 401
        assert (await http.post("/api/meshes", files=files, headers=wrong)).status_code == 401
        ok = {"Authorization": f"Bearer {ADMIN}"}
        issued = await http.post("/api/sessions/gamma/token", headers=ok)
        assert issued.status_code == 200
        token = issued.json()["token"]
    # The issued token opens gamma, and only gamma.
    async with source(secure, "gamma", token=token):
        pass
    await _source_refused(secure, "alpha", token)


def test_refuses_to_run_open_on_a_public_address() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "server.cli.serve", "--host", "0.0.0.0", "--port", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "", "HOME": str(ROOT)},
    )
    assert result.returncode == 1
    assert "not a loopback address" in result.stderr
