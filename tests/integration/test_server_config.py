"""Configuration: file < environment < command line, clear errors, and timeouts it controls."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest

from protocol.messages import FapMessage, SourceHello
from protocol.wire import encode
from server.config import FaceSpec, SessionConfig, load_config
from server.errors import ConfigError
from tests.support.live_server import close_code, frame, source, ws_connect
from tests.support.paths import ROOT, SAMPLES


def test_file_then_environment_then_command_line(tmp_path: Path) -> None:
    toml = tmp_path / "facecast.toml"
    toml.write_text(
        'port = 9000\nhost = "127.0.0.1"\nhello_timeout = 2.5\nadmin_token = "file-admin-token"\n'
        '[sessions.alpha]\nsource_token = "alpha-file-token"\n'
        '[[faces]]\nmesh = "a/head.obj"\nfdp = "a/head.fdp"\n',
        encoding="utf-8",
    )
    env = {
        "FACECAST_PORT": "9100",
        "FACECAST_HELLO_TIMEOUT": "3",
        "FACECAST_SESSION_BETA_TOKEN": "beta-env-token-1",
        "FACECAST_SHARED": "/elsewhere",  # another tool's variable: ignored
        "FACECAST_FACES": "c/env.obj=c/env.fdp",
    }
    cfg = load_config(
        toml,
        env=env,
        overrides={"port": 9200, "faces": [FaceSpec(Path("b.obj"), Path("b.fdp"))], "host": None},
    )
    assert cfg.port == 9200
    assert cfg.hello_timeout == 3.0
    assert cfg.host == "127.0.0.1"
    assert cfg.admin_token == "file-admin-token"
    assert cfg.sessions == {
        "alpha": SessionConfig("alpha", "alpha-file-token"),
        "beta": SessionConfig("beta", "beta-env-token-1"),
    }
    assert [f.face_id() for f in cfg.faces] == ["head", "env", "b"]
    assert cfg.any_token  # tokens are configured: no dev mode


@pytest.mark.parametrize(
    ("toml", "env", "overrides", "match"),
    [
        ("port = 70000\n", {}, {}, "port"),
        ("", {"FACECAST_PORT": "eighty"}, {}, "FACECAST_PORT"),
        ("prot = 1\n", {}, {}, "unknown setting 'prot'"),
        ("port = \n", {}, {}, "not valid TOML"),
        ("", {}, {"default_codec": "png"}, "default_codec"),
        ("", {}, {"rate_slack": 0.5}, "rate_slack"),
        ("", {"FACECAST_WEIGHTS_PROCESSES": "-1"}, {}, "weights_processes = -1: must be >= 0"),
        ('[sessions."../x"]\nsource_token = "long-enough-token"\n', {}, {}, "session name"),
        ('admin_token = "short"\n', {}, {}, "admin_token is too short"),
        ("", {"FACECAST_DEMO": "maybe"}, {}, "FACECAST_DEMO"),
        ("", {"FACECAST_FACES": "only-a-mesh.obj"}, {}, "FACECAST_FACES"),
        ("[[faces]]\nmesh = 5\nfdp = 'a.json'\n", {}, {}, r"faces\[0\]\.mesh must be a string"),
        # a boolean or a number is no folder (record_dir = false used to record into ./False)
        ("record_dir = false\n", {}, {}, "record_dir .*expected a folder path"),
        ("cache_dir = 0\n", {}, {}, "cache_dir .*expected a folder path"),
        # infinite or beyond what a timer can wait: the upload timeout silently stopped working
        ("weights_timeout = inf\n", {}, {}, "weights_timeout = inf: must be a positive, finite"),
        ("", {"FACECAST_HELLO_TIMEOUT": "1e12"}, {}, "hello_timeout"),
        ('semantics = "loose"\n', {}, {}, "semantics = 'loose': must be calibrated or standard"),
    ],
)
def test_bad_values_are_config_errors_naming_the_setting(
    tmp_path: Path, toml: str, env: dict[str, str], overrides: dict[str, Any], match: str
) -> None:
    path = tmp_path / "facecast.toml"
    path.write_text(toml, encoding="utf-8")
    with pytest.raises(ConfigError, match=match):
        load_config(path, env=env, overrides=overrides)


def test_the_fap_semantics_is_one_setting_away(tmp_path: Path) -> None:
    assert load_config(None, env={}).semantics == "calibrated"
    assert load_config(None, env={"FACECAST_SEMANTICS": "standard"}).semantics == "standard"
    mine = tmp_path / "mine.json"
    mine.write_text("{}", encoding="utf-8")
    cfg = load_config(None, env={}, overrides={"semantics": str(mine)})
    assert cfg.semantics == str(mine)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--port", "99999"], "port"),
        (["--mesh", "a.obj"], "--fdp"),
        (["--config", "missing.toml"], "cannot read config file"),
    ],
)
def test_serve_reports_bad_settings_in_one_line(args: list[str], message: str) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "server.cli.serve", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 1
    assert message in result.stderr
    assert "Traceback" not in result.stderr


async def test_idle_sources_are_closed_and_sessions_are_bounded(spawn: Any) -> None:
    server = spawn(
        "--no-demo", env={"FACECAST_SOURCE_IDLE_TIMEOUT": "0.5", "FACECAST_MAX_SESSIONS": "3"}
    )
    async with source(server, "idle") as src:
        assert await close_code(src, seconds=5) == 1001
    async with httpx.AsyncClient(base_url=server.base, trust_env=False) as http:
        snap = (await http.get("/api/sessions/idle")).json()
        health = (await http.get("/healthz")).json()
        assert snap["source_present"] is False
        assert health["faces"] == 0  # --no-demo
        # Idle sessions make room for new ones; live ones are never evicted.
        for name in ("s1", "s2", "s3", "s4"):
            async with source(server, name):
                pass
        assert len((await http.get("/api/sessions")).json()) == 3
        async with source(server, "a"), source(server, "b"), source(server, "c"):
            async with ws_connect(f"{server.ws}/ws/source") as extra:
                await extra.send(encode(SourceHello("d", 30.0)))
                assert await close_code(extra) == 1013
            names = {s["id"] for s in (await http.get("/api/sessions")).json()}
            assert names == {"a", "b", "c"}


async def test_idle_deadline_moves_with_every_frame(spawn: Any) -> None:
    """A source that keeps sending outlives the idle timeout many times over; once it stops,
    it is closed after idle..1.25 x idle (the deadline is moved lazily, not per frame)."""
    server = spawn("--no-demo", env={"FACECAST_SOURCE_IDLE_TIMEOUT": "0.5"})
    loop = asyncio.get_running_loop()
    async with source(server, "busy") as src:
        for n in range(1, 16):  # 3 s of frames, 0.2 s apart
            if n > 1:
                await asyncio.sleep(0.2)
            await src.send(encode(FapMessage(frame(n))))
        stopped = loop.time()
        assert await close_code(src, seconds=5) == 1001
        waited = loop.time() - stopped
    assert 0.45 <= waited <= 1.2, f"closed {waited:.2f} s after the last frame (idle 0.5 s)"


async def test_serve_loads_mesh_and_fdp_pairs_at_start_up(spawn: Any) -> None:
    mesh = SAMPLES / "greta" / "greta_head.obj"
    fdp = SAMPLES / "greta" / "greta_FDPs.txt"
    server = spawn("--mesh", str(mesh), "--fdp", str(fdp))
    async with httpx.AsyncClient(base_url=server.base, trust_env=False) as http:
        meshes = {m["id"]: m for m in (await http.get("/api/meshes")).json()}
    assert meshes["greta_head"]["state"] == "ready"
    assert meshes["greta_head"]["origin"] == "config"
    assert meshes["greta_head"]["vertex_count"] == 4631
    assert meshes["demo"]["state"] == "ready"
    assert server.logged("face ready id=greta_head")


async def test_connections_per_address_are_limited(spawn: Any) -> None:
    server = spawn("--no-demo", env={"FACECAST_MAX_CONNECTIONS_PER_HOST": "3"})
    async with (
        source(server, "a"),
        source(server, "b"),
        source(server, "c"),
        ws_connect(f"{server.ws}/ws/source") as extra,
    ):
        assert await close_code(extra) == 1013
    # Closed connections give their slot back.
    async with source(server, "d"):
        pass
    async with httpx.AsyncClient(base_url=server.base, trust_env=False) as http:
        text = (await http.get("/metrics")).text
    assert 'facecast_ws_closed_total{code="1013",role="source"} 1.0' in text


def _serve(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "server.cli.serve", "--port", "0", *args],
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_start_up_failures_are_one_line_not_a_traceback(tmp_path: Path) -> None:
    # Faces, folders and settings that fail while the server starts: before, uvicorn logged
    # the exception's traceback and exited with status 3.
    broken = tmp_path / "broken.obj"
    broken.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n", encoding="utf-8")
    fdp = tmp_path / "broken.fdp.json"
    fdp.write_text("{}", encoding="utf-8")
    binary = tmp_path / "motion.c3d"
    binary.write_bytes(b"\x02\x50\xa5\xff" + bytes(60))
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder", encoding="utf-8")
    cases = [
        (["--mesh", str(broken), "--fdp", str(fdp)], "broken.obj: line 4"),
        (["--config", str(binary)], "not a UTF-8 text file"),
        (["--record", str(a_file)], "record_dir"),
        (["--cache-dir", str(a_file)], "point cache_dir at a writable directory"),
        (["--web-dir", str(tmp_path / "nowhere")], "web_dir"),
    ]
    for args, message in cases:
        result = _serve(args, tmp_path)
        assert result.returncode == 1, (args, result.stderr[-500:])
        assert "facecast serve: error:" in result.stderr, args
        assert message in result.stderr.strip().splitlines()[-1], (args, result.stderr[-500:])
        assert "Traceback" not in result.stderr, (args, result.stderr[-2000:])
