"""Security: the authentication matrix, path traversal and odd names, oversized
uploads — all refused (or neutralised to a safe id inside the upload folder) — and a server log
(stdout + stderr, at debug level) that never contains a token, right or wrong.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import httpx
import msgpack
import pytest
from websockets.exceptions import ConnectionClosed

from protocol.messages import Codec, ErrorMessage, MeshInfo, SourceHello, ViewerHello, Welcome
from protocol.wire import encode
from tests.support.faults import alive, http, start_server
from tests.support.live_server import ServerProcess, recv_until, ws_connect

FALLBACK = "fallback-src-Qw9x7Tz"
ALPHA = "alpha-only-Lm3v8Rk"
VIEWER = "viewer-tok-Hp2s6Nd"
ADMIN = "admin-tok-Zc4b1Yw"
WRONG = "wrong-tok-Ee5r0Gu"
LIMIT = 200_000
SAFE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")

TETRA_OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n"
TETRA_FDP = b'{"format": "facecast-fdp/1", "points": {"2.1": {"vertex": 0}}}'


@pytest.fixture(scope="module")
def secure_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("secure")


@pytest.fixture(scope="module")
def secure(secure_dir: Path) -> Iterator[tuple[ServerProcess, Path]]:
    """A server with every kind of token, a small upload limit and its own upload folder."""
    cache = secure_dir / "cache"
    server = start_server(
        cache,
        "--source-token",
        FALLBACK,
        "--viewer-token",
        VIEWER,
        "--admin-token",
        ADMIN,
        "--log-level",
        "debug",
        env={"FACECAST_SESSION_ALPHA_TOKEN": ALPHA, "FACECAST_MAX_UPLOAD_BYTES": str(LIMIT)},
    )
    yield server, cache / "uploads"
    server.stop()


async def _source_outcome(server: ServerProcess, session: str, token: str | None) -> Any:
    """'welcome', or the close code (after checking the error message that precedes it)."""
    async with ws_connect(f"{server.ws}/ws/source") as ws:
        await ws.send(encode(SourceHello(session, 30.0, token)))
        return await _outcome(ws, Welcome, token)


async def _viewer_outcome(server: ServerProcess, session: str, token: str | None) -> Any:
    async with ws_connect(f"{server.ws}/ws/viewer") as ws:
        await ws.send(encode(ViewerHello(session, None, Codec.Q16Z, token)))
        return await _outcome(ws, MeshInfo, token)


async def _outcome(ws: Any, ok: type[Any], token: str | None) -> Any:
    errors: list[dict[str, Any]] = []
    try:
        async with asyncio.timeout(10):
            while True:
                data = await ws.recv()
                obj = msgpack.unpackb(data, strict_map_key=False)
                if obj.get("type") == "error":
                    errors.append(obj)
                elif obj.get("type") in ("welcome", "mesh_info"):
                    return ok.__name__.lower()
    except ConnectionClosed as exc:
        code = exc.rcvd.code if exc.rcvd is not None else None
        assert [e["code"] for e in errors] == [code], errors
        if token:
            assert token not in errors[0]["message"], "a token was echoed in an error message"
        return code


@pytest.mark.timeout(90)
async def test_websocket_tokens_open_only_their_role_and_session(
    secure: tuple[ServerProcess, Path],
) -> None:
    server, _ = secure
    source_cases = [
        ("beta", None, 1008),
        ("beta", "", 1008),
        ("beta", WRONG, 1008),
        ("beta", VIEWER, 1008),  # a viewer token used to publish
        ("beta", ADMIN, 1008),
        ("beta", ALPHA, 1008),  # a source token for another session
        ("alpha", FALLBACK, 1008),  # alpha has its own token: the fallback does not open it
        ("alpha", ALPHA.upper(), 1008),
        ("alpha", ALPHA + " ", 1008),
        ("beta", FALLBACK, "welcome"),
        ("alpha", ALPHA, "welcome"),
    ]
    for session, token, want in source_cases:
        got = await _source_outcome(server, session, token)
        assert got == want, f"source {session} with {token!r}: {got}, expected {want}"
    viewer_cases = [
        ("beta", None, 1008),
        ("beta", WRONG, 1008),
        ("beta", FALLBACK, 1008),
        ("beta", ADMIN, 1008),
        ("beta", VIEWER, "meshinfo"),
    ]
    for session, token, want in viewer_cases:
        got = await _viewer_outcome(server, session, token)
        assert got == want, f"viewer {session} with {token!r}: {got}, expected {want}"
    _assert_no_secrets(server, [FALLBACK, ALPHA, VIEWER, ADMIN, WRONG])


def test_http_admin_routes_and_face_reads_need_their_tokens(
    secure: tuple[ServerProcess, Path],
) -> None:
    server, _ = secure
    with http(server) as client:
        for header in (
            None,
            f"Bearer {WRONG}",
            f"Bearer {VIEWER}",
            f"Bearer {FALLBACK}",
            f"Basic {ADMIN}",
            "Bearer",
            f"bearer{ADMIN}",
        ):
            headers = {} if header is None else {"Authorization": header}
            response = client.post("/api/sessions/gamma/token", headers=headers)
            assert response.status_code == 401, (header, response.status_code)
            assert ADMIN not in response.text
            upload = client.post(
                "/api/meshes",
                headers=headers,
                files={"mesh": ("t.obj", TETRA_OBJ), "fdp": ("t.json", TETRA_FDP)},
            )
            assert upload.status_code == 401, (header, upload.status_code)
        # The faces (geometry, heat-maps, FDP checks) are the viewers' (and the admin's) to read.
        readings = [
            "/api/meshes",
            "/api/meshes/demo",
            "/api/meshes/demo/geometry",
            "/api/meshes/demo/weights/2.1",
            "/api/meshes/demo/check",
        ]
        for path in readings:
            for header, want in (
                (None, 401),
                (f"Bearer {WRONG}", 401),
                (f"Bearer {FALLBACK}", 401),
                (f"Bearer {ALPHA}", 401),
                (f"Bearer {VIEWER}", 200),
                (f"Bearer {ADMIN}", 200),
            ):
                headers = {} if header is None else {"Authorization": header}
                got = client.get(path, headers=headers).status_code
                assert got == want, (path, header, got)
            assert (
                client.head(path, headers={"Authorization": f"Bearer {VIEWER}"}).status_code == 200
            )


@pytest.mark.timeout(90)
async def test_an_issued_token_opens_its_session_until_it_is_replaced(
    secure: tuple[ServerProcess, Path],
) -> None:
    server, _ = secure
    with http(server) as client:
        issued = client.post(
            "/api/sessions/gamma/token", headers={"Authorization": f"Bearer {ADMIN}"}
        )
        assert issued.status_code == 200
        token = issued.json()["token"]
    assert await _source_outcome(server, "gamma", token) == "welcome"
    assert await _source_outcome(server, "beta", token) == 1008  # issued for gamma only
    assert await _source_outcome(server, "gamma", FALLBACK) == 1008  # gamma now has its own
    with http(server) as client:
        again = client.post(
            "/api/sessions/gamma/token", headers={"Authorization": f"Bearer {ADMIN}"}
        )
        newer = again.json()["token"]
    assert await _source_outcome(server, "gamma", token) == 1008  # the old token is revoked
    assert await _source_outcome(server, "gamma", newer) == "welcome"
    _assert_no_secrets(server, [FALLBACK, ALPHA, VIEWER, ADMIN, WRONG, token, newer])


@pytest.mark.timeout(60)
async def test_a_replaced_token_disconnects_the_source_using_it(
    secure: tuple[ServerProcess, Path],
) -> None:
    server, _ = secure
    admin = {"Authorization": f"Bearer {ADMIN}"}
    with http(server) as client:
        token = client.post("/api/sessions/delta/token", headers=admin).json()["token"]
    async with ws_connect(f"{server.ws}/ws/source") as ws:
        await ws.send(encode(SourceHello("delta", 30.0, token)))
        await recv_until(ws, Welcome)
        with http(server) as client:
            assert client.post("/api/sessions/delta/token", headers=admin).status_code == 200
        error = await recv_until(ws, ErrorMessage)
        assert error.code == 1008
        assert "token was replaced" in error.message
        with pytest.raises(ConnectionClosed) as closed:
            await asyncio.wait_for(ws.recv(), 5)
        assert closed.value.rcvd is not None
        assert closed.value.rcvd.code == 1008


def _assert_no_secrets(server: ServerProcess, secrets: list[str]) -> None:
    text = "\n".join(server.log)
    assert "session=" in text  # the log did record the refusals (it is not just empty)
    for secret in secrets:
        assert secret not in text, f"a token ({secret[:6]}...) appears in the server log"
        assert secret.upper() not in text


ODD_NAMES = [
    "../../etc/passwd",
    "..%2F..%2Fetc%2Fpasswd",
    "%2e%2e%2f%2e%2e%2fsecret",
    "a\x00b",
    "x" * 5000,
    "\u00fcn\u00ef\u00e7\u00f6d\u00e9",
    "C:\\Windows\\system32\\evil",
    "/absolute/path",
    "..",
    ".hidden",
]
WIRE_INVALID = ODD_NAMES[:-2]
"""Names the protocol's id rule refuses (1007); '..' and '.hidden' match it (tested apart)."""


@pytest.mark.timeout(60)
def test_path_traversal_in_http_paths_is_refused(secure: tuple[ServerProcess, Path]) -> None:
    server, _ = secure
    paths = [
        "/api/meshes/..%2F..%2Fpyproject.toml",
        "/api/meshes/%2e%2e/geometry",
        "/api/meshes/%2e%2e%2f%2e%2e%2fserver/geometry",
        "/api/meshes/demo%00/geometry",
        "/api/meshes/" + "x" * 5000,
        "/api/meshes/%C3%BCn%C3%AF/geometry",
        "/api/meshes/demo/weights/..%2F..%2Fpyproject.toml",
        "/src/..%2F..%2F..%2Fserver%2Fauth.py",
        "/src/%2e%2e/%2e%2e/pyproject.toml",
        "/node_modules/three/..%2F..%2F..%2F..%2Fpyproject.toml",
        "/node_modules/..%2F..%2Fpyproject.toml",
        "/api/sessions/..%2F..%2Fx",
    ]
    reader = {"Authorization": f"Bearer {VIEWER}"}  # past the token check: the path is refused
    with http(server) as client:
        for path in paths:
            response = client.get(path, headers=reader)
            assert response.status_code in (400, 404, 405), (path, response.status_code)
            assert "[project]" not in response.text
            assert "compare_digest" not in response.text
        for name in ODD_NAMES:
            response = client.post(
                f"/api/sessions/{quote(name, safe='')}/token",
                headers={"Authorization": f"Bearer {ADMIN}"},
            )
            assert response.status_code in (400, 404, 405, 422), (name, response.status_code)
    assert alive(server)


@pytest.mark.timeout(60)
async def test_odd_names_in_websocket_ids_are_refused(secure: tuple[ServerProcess, Path]) -> None:
    server, _ = secure
    for name in WIRE_INVALID:
        for endpoint, hello in (
            (
                "viewer",
                {
                    "type": "hello",
                    "role": "viewer",
                    "v": 1,
                    "session": "beta",
                    "codec": "q16z",
                    "mesh": name,
                    "token": VIEWER,
                },
            ),
            (
                "viewer",
                {
                    "type": "hello",
                    "role": "viewer",
                    "v": 1,
                    "session": name,
                    "codec": "q16z",
                    "token": VIEWER,
                },
            ),
            (
                "source",
                {
                    "type": "hello",
                    "role": "source",
                    "v": 1,
                    "session": name,
                    "fps": 30,
                    "token": FALLBACK,
                },
            ),
        ):
            async with ws_connect(f"{server.ws}/ws/{endpoint}") as ws:
                await ws.send(msgpack.packb(hello))
                code = await _outcome(ws, Welcome, None)
            assert code == 1007, (endpoint, name[:20], code)


@pytest.mark.timeout(60)
async def test_dot_names_are_refused_as_session_ids(secure: tuple[ServerProcess, Path]) -> None:
    """'.', '..', '.hidden' match the protocol's id rule but name files and URLs: refused."""
    server, _ = secure
    for name in (".", "..", ".hidden", "-x", "_x"):
        assert await _source_outcome(server, name, FALLBACK) == 1007, name
        assert await _viewer_outcome(server, name, VIEWER) == 1007, name


def _tree(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*")} if folder.exists() else set()


@pytest.mark.timeout(60)
def test_upload_names_cannot_escape_the_upload_folder(
    secure: tuple[ServerProcess, Path], secure_dir: Path
) -> None:
    server, uploads = secure
    before = _tree(secure_dir) - _tree(uploads)
    outcomes: dict[str, Any] = {}
    with http(server) as client:
        auth = {"Authorization": f"Bearer {ADMIN}"}
        for name in ODD_NAMES:
            for field in ("filename", "id"):
                files: dict[str, Any] = {
                    "mesh": ((name + ".obj") if field == "filename" else "m.obj", TETRA_OBJ),
                    "fdp": ((name + ".json") if field == "filename" else "f.json", TETRA_FDP),
                }
                data = {"id": name} if field == "id" else {}
                response = client.post("/api/meshes", headers=auth, files=files, data=data)
                outcomes[f"{field}:{name[:24]!r}"] = response.status_code
                if response.status_code == 202:
                    face_id = response.json()["id"]
                    assert SAFE_ID.fullmatch(face_id), face_id
                    # the server's own folder under uploads/, one folder per face id
                    (own,) = uploads.glob("server-*")
                    assert (own / face_id).is_dir() or _details_failed(client, face_id)
                else:
                    assert 400 <= response.status_code < 500, (name, response.status_code)
    after = _tree(secure_dir) - _tree(uploads)
    assert after == before, f"files written outside the upload folder: {sorted(after - before)}"
    for path in _tree(uploads):
        rel = path.relative_to(uploads)
        assert rel.parts[0].startswith("server-"), rel
        if len(rel.parts) > 1:
            assert SAFE_ID.fullmatch(rel.parts[1]), rel
    print(f"\nupload names: {outcomes}")
    assert alive(server)


def _details_failed(client: Any, face_id: str) -> bool:
    """True once the upload ``face_id`` failed (its folder is then removed: nothing to keep)."""
    details = client.get(f"/api/meshes/{face_id}", headers={"Authorization": f"Bearer {VIEWER}"})
    return bool(details.json()["state"] == "failed")


def _raw_post(port: int, headers: list[str], body: bytes = b"", read: float = 5.0) -> str:
    with socket.create_connection(("127.0.0.1", port), timeout=read) as sock:
        head = "\r\n".join(["POST /api/meshes HTTP/1.1", f"Host: 127.0.0.1:{port}", *headers])
        # refused unread, the server may close while the body is still going: its answer waits
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            sock.sendall(head.encode() + b"\r\n\r\n" + body)
        return _read_response(sock)


def _read_response(sock: socket.socket) -> str:
    """One HTTP response's head and body (by its content-length), or what came before a stall.

    The head and the body may come in separate segments, so one recv is not enough.
    """
    data = b""
    try:
        while b"\r\n\r\n" not in data:
            part = sock.recv(4096)
            if not part:
                return data.decode("latin-1")
            data += part
        head, _, rest = data.partition(b"\r\n\r\n")
        match = re.search(rb"(?im)^content-length:\s*(\d+)", head)
        wanted = int(match.group(1)) if match else 0
        while len(rest) < wanted:
            part = sock.recv(4096)
            if not part:
                break
            rest += part
        return (head + b"\r\n\r\n" + rest).decode("latin-1")
    except (TimeoutError, ConnectionResetError):
        return data.decode("latin-1")


@pytest.mark.timeout(60)
def test_oversized_uploads_are_refused_before_the_body_is_read(
    secure: tuple[ServerProcess, Path],
) -> None:
    server, uploads = secure
    auth = f"Authorization: Bearer {ADMIN}"
    multipart = "Content-Type: multipart/form-data; boundary=xx"
    # 1 GB announced, nothing sent: refused at once (neither waits for nor buffers the body)
    status = _raw_post(server.port, [auth, multipart, "Content-Length: 1000000000"])
    assert status.startswith("HTTP/1.1 413"), status[:60]
    # the same without the admin token: 401 before anything else
    status = _raw_post(server.port, [multipart, "Content-Length: 1000000000"])
    assert status.startswith("HTTP/1.1 401"), status[:60]
    # no Content-Length (chunked): refused, the size cannot be checked up front
    status = _raw_post(
        server.port, [auth, multipart, "Transfer-Encoding: chunked"], b"5\r\nhello\r\n"
    )
    assert status.startswith("HTTP/1.1 411"), status[:60]
    # a real multipart body just over the limit
    big = {"mesh": ("big.obj", b"v 0 0 0\n" * (LIMIT // 8 + 10)), "fdp": ("f.json", TETRA_FDP)}
    with http(server) as client:
        response = client.post(
            "/api/meshes", headers={"Authorization": f"Bearer {ADMIN}"}, files=big
        )
    assert response.status_code == 413
    assert not _tree(uploads) or not any(p.name == "big" for p in uploads.iterdir())
    assert alive(server)
    with httpx.Client(base_url=server.base, trust_env=False) as client:
        assert client.get("/healthz").status_code == 200


@pytest.mark.timeout(60)
def test_an_upload_with_both_length_headers_is_refused(
    secure: tuple[ServerProcess, Path],
) -> None:
    # Content-Length: 1000 passed the size check while the chunked body went on: 81 MB were
    # stored past a 64 MiB limit. Both headers at once is refused (RFC 9112 6.3), unread.
    server, uploads = secure
    headers = [
        f"Authorization: Bearer {ADMIN}",
        "Content-Type: multipart/form-data; boundary=xx",
        "Content-Length: 1000",
        "Transfer-Encoding: chunked",
    ]
    chunk = b"v 0 0 0\n" * 8192
    body = b"".join(b"%x\r\n%s\r\n" % (len(chunk), chunk) for _ in range(LIMIT // len(chunk) + 4))
    status = _raw_post(server.port, headers, body + b"0\r\n\r\n")
    assert status.startswith("HTTP/1.1 400"), status[:60]
    assert "Content-Length and Transfer-Encoding" in status
    stored = sum(p.stat().st_size for p in uploads.rglob("*") if p.is_file())
    assert stored < LIMIT
    assert alive(server)
