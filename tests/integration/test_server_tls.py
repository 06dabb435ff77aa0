"""``facecast serve`` over HTTPS: the self-signed certificate a real client verifies, WSS
viewers and sources, plain HTTP refused, and one-line errors for files that cannot work."""

from __future__ import annotations

import asyncio
import datetime as dt
import ssl
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.exceptions import InvalidMessage

from protocol.messages import Codec, DeltaFrame, FapMessage
from protocol.wire import encode
from server.web.tls import PUBLIC_FILE, SELF_SIGNED_FILE
from tests.support.live_server import frame, recv_until, source, viewer, ws_connect
from tests.support.paths import ROOT


@pytest.fixture
def tls_server(spawn: Any, tmp_path: Path) -> Any:
    return spawn("--tls-self-signed", env={"FACECAST_TLS_DIR": str(tmp_path / "tls")})


def trusting(pem: Path) -> ssl.SSLContext:
    """A client context that trusts only the server's self-signed certificate (and checks
    the host name against its names, as a browser does once the user accepted it)."""
    context = ssl.create_default_context(cafile=str(pem))
    assert context.check_hostname
    return context


def test_self_signed_https_is_verified_by_a_real_client(tls_server: Any, tmp_path: Path) -> None:
    pem = tmp_path / "tls" / SELF_SIGNED_FILE
    assert tls_server.url.startswith("https://127.0.0.1:")
    # the warning friends will see is said at start, after the URL lines; the file to give
    # them is named last
    deadline = time.monotonic() + 10
    while not tls_server.logged(PUBLIC_FILE) and time.monotonic() < deadline:
        threading.Event().wait(0.05)
    assert tls_server.logged("not private")
    assert tls_server.logged("Proceed to")
    context = trusting(tmp_path / "tls" / PUBLIC_FILE)  # the file a friend is given
    assert pem.is_file()
    for host in ("127.0.0.1", "localhost"):  # both names are in the certificate
        with httpx.Client(verify=context) as client:
            health = client.get(f"https://{host}:{tls_server.port}/healthz").json()
        assert health["status"] == "ok"
    with httpx.Client() as plain, pytest.raises(httpx.HTTPError):
        plain.get(f"https://127.0.0.1:{tls_server.port}/healthz")  # unknown issuer: refused
    with httpx.Client() as plain, pytest.raises(httpx.HTTPError):
        plain.get(f"http://127.0.0.1:{tls_server.port}/healthz")  # not HTTP any more


async def test_wss_viewer_sees_the_frames_a_wss_source_sends(
    tls_server: Any, tmp_path: Path
) -> None:
    context = trusting(tmp_path / "tls" / SELF_SIGNED_FILE)
    assert tls_server.ws.startswith("wss://")
    async with (
        viewer(tls_server, "tls-room", Codec.F32, ssl=context) as (ws, info),
        source(tls_server, "tls-room", ssl=context) as src,
    ):
        assert info.vertices > 0
        for n in range(5):
            await src.send(encode(FapMessage(frame(n, jaw=400.0))))
            await asyncio.sleep(0.05)
        delta = await recv_until(ws, DeltaFrame, 10)
        assert delta.number >= 0
    async with viewer(tls_server, "demo", Codec.Q16Z, ssl=context) as (ws, _):
        await recv_until(ws, DeltaFrame, 10)  # the demo animation over WSS too


async def test_plain_ws_to_an_https_server_fails(tls_server: Any) -> None:
    plain_ws = tls_server.ws.replace("wss://", "ws://")
    with pytest.raises((InvalidMessage, OSError, EOFError)):
        async with ws_connect(f"{plain_ws}/ws/viewer"):
            pass


def serve_error(*args: str) -> str:
    """The server's stderr for ``args`` it refuses: exit status 1, one line."""
    done = subprocess.run(
        [sys.executable, "-m", "server.cli.serve", "--host", "127.0.0.1", "--port", "0", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 1, done
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    return lines[0]


def test_unusable_certificate_files_stop_the_server_with_one_line(tmp_path: Path) -> None:
    from server.web.tls import make_self_signed

    names = ["localhost", "127.0.0.1"]
    pem = make_self_signed(names, dt.datetime.now(dt.UTC))
    marker = b"-----BEGIN CERTIFICATE-----"
    key, cert = tmp_path / "site.key", tmp_path / "site.crt"
    key.write_bytes(pem[: pem.index(marker)])
    cert.write_bytes(pem[pem.index(marker) :])
    other = make_self_signed(names, dt.datetime.now(dt.UTC))
    other_key = tmp_path / "other.key"
    other_key.write_bytes(other[: other.index(marker)])
    line = serve_error("--tls-cert", str(tmp_path / "missing.crt"), "--tls-key", str(key))
    assert "missing.crt: no such file; did you mean" in line
    assert line.endswith("site.crt?")  # the near name beside it
    assert "is not the key of" in serve_error("--tls-cert", str(cert), "--tls-key", str(other_key))
    assert "--tls-key FILE" in serve_error("--tls-cert", str(cert))
