"""docker/: what can be checked without a Docker engine.

The compose file parses; every file the compose file, the Dockerfile and nginx.conf refer to
exists; ports agree between them; the image installs with the same ``make`` target CI runs; the
runtime stage is unprivileged and has a health check; the nodes share one Redis and have
distinct node ids; the replayer's .fap is a valid file.
"""

from __future__ import annotations

import re
import shlex
from typing import Any

import pytest

from tests.support.paths import ROOT

yaml = pytest.importorskip("yaml", reason="PyYAML (dev extra) parses compose.yaml")

DOCKER = ROOT / "docker"


def compose() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((DOCKER / "compose.yaml").read_text(encoding="utf-8"))
    return data


def dockerfile_stages() -> list[list[tuple[str, str]]]:
    """(instruction, arguments) per stage, continuation lines joined, comments dropped."""
    text = (DOCKER / "Dockerfile").read_text(encoding="utf-8")
    text = re.sub(r"\\\n", " ", text)
    stages: list[list[tuple[str, str]]] = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        word, _, rest = line.partition(" ")
        word = word.upper()
        if word == "FROM":
            stages.append([])
        stages[-1].append((word, rest.strip()))
    return stages


def instructions(stage: list[tuple[str, str]], word: str) -> list[str]:
    return [rest for w, rest in stage if w == word]


def node_services(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {
        name: svc
        for name, svc in data["services"].items()
        if "serve" in (svc.get("command") or [])[:1]
    }


def option(command: list[str], flag: str) -> str:
    return command[command.index(flag) + 1]


def test_compose_parses_with_redis_two_nodes_proxy_and_replayer() -> None:
    data = compose()
    services = data["services"]
    assert {"redis", "proxy", "replayer"} <= set(services)
    nodes = node_services(data)
    assert len(nodes) == 2
    ids = {svc["environment"]["FACECAST_NODE_ID"] for svc in nodes.values()}
    assert len(ids) == 2  # distinct node identities
    for svc in nodes.values():
        url = option(svc["command"], "--redis")
        assert url.startswith("redis://redis:")  # the compose service, not a host address
        assert svc["depends_on"]["redis"]["condition"] == "service_healthy"
        # Behind the proxy every connection comes from one address.
        assert svc["environment"]["FACECAST_MAX_CONNECTIONS_PER_HOST"] == "0"
    redis_cmd = services["redis"]["command"]
    assert "--appendonly" in redis_cmd
    assert option(redis_cmd, "--appendonly") == "no"


def test_no_secret_is_written_in_the_compose_file() -> None:
    for svc in compose()["services"].values():
        for key, value in (svc.get("environment") or {}).items():
            if "TOKEN" in key:
                assert str(value).startswith("${"), f"{key} must come from the environment"


def test_every_referenced_file_exists() -> None:
    data = compose()
    for name, svc in data["services"].items():
        build = svc.get("build")
        if build is not None:
            context = (DOCKER / build["context"]).resolve()
            assert context.is_dir(), name
            assert (context / build["dockerfile"]).is_file(), name
        for volume in svc.get("volumes") or []:
            source = volume.split(":", 1)[0]
            if source.startswith((".", "/")):
                assert (DOCKER / source).resolve().exists(), f"{name}: {source}"
    # Every COPY source of the Dockerfile (context = repository root), except stage copies.
    for stage in dockerfile_stages():
        for rest in instructions(stage, "COPY"):
            words = [w for w in shlex.split(rest) if not w.startswith("--")]
            if "--from=" in rest:
                continue
            for source in words[:-1]:
                assert (ROOT / source).exists(), f"COPY {source}"
    # The replayer streams the .fap baked into the image.
    replay = data["services"]["replayer"]["command"]
    fap = next(arg for arg in replay if arg.endswith(".fap"))
    assert fap == "/app/docker/animation.fap"
    assert (DOCKER / "animation.fap").is_file()
    assert (DOCKER / "Dockerfile.dockerignore").is_file()


def test_ports_agree_between_compose_nginx_and_the_image() -> None:
    data = compose()
    stages = dockerfile_stages()
    runtime = stages[-1]
    (expose,) = instructions(runtime, "EXPOSE")
    port = int(expose.split()[0])
    (health,) = instructions(runtime, "HEALTHCHECK")
    assert f"127.0.0.1:{port}/healthz" in health
    env = " ".join(instructions(runtime, "ENV"))
    assert f"FACECAST_PORT={port}" in env
    nginx = (DOCKER / "nginx.conf").read_text(encoding="utf-8")
    upstream = re.findall(r"^\s*server\s+([\w.-]+):(\d+)", nginx, flags=re.MULTILINE)
    nodes = node_services(data)
    assert {host for host, _ in upstream} == set(nodes)
    assert {int(p) for _, p in upstream} == {port}
    for svc in nodes.values():
        assert int(option(svc["command"], "--port")) == port
        assert [int(p) for p in svc["expose"]] == [port]
    (listen,) = re.findall(r"^\s*listen\s+(\d+);", nginx, flags=re.MULTILINE)
    proxy_ports = data["services"]["proxy"]["ports"]
    assert any(str(p).split(":")[-1] == listen for p in proxy_ports)
    replay = data["services"]["replayer"]["command"]
    assert option(replay, "--url") == f"ws://proxy:{listen}"
    # WebSocket upgrade headers are forwarded on the /ws/ location.
    assert "proxy_set_header Upgrade $http_upgrade" in nginx
    assert "proxy_http_version 1.1" in nginx


def test_the_image_is_built_from_the_wheel_with_the_runtime_extras_only() -> None:
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    (wheel_rule,) = re.findall(r"^wheel:(.*)$", makefile, flags=re.MULTILINE)
    assert "node_modules" in wheel_rule  # the page's npm files are fetched before the build
    builder, runtime = dockerfile_stages()[0], dockerfile_stages()[-1]
    assert "make wheel PYTHON=python3" in instructions(builder, "RUN")
    copied = " ".join(instructions(builder, "COPY"))
    for needed in ("requirements.lock", "pyproject.toml", "Makefile", "package-lock.json"):
        assert needed in copied
    # The runtime takes the wheel from the builder and nothing else of it.
    stage_copies = [r for r in instructions(runtime, "COPY") if "--from=" in r]
    assert stage_copies == ["--from=builder /src/dist /tmp/dist"]
    (install,) = [r for r in instructions(runtime, "RUN") if "pip install" in r]
    assert "--constraint /tmp/requirements.lock" in install
    assert "[server,client]" in install
    assert "dev" not in install.replace("/dev/", "")


DEV_TOOLS = {"pytest", "mypy", "ruff", "playwright", "hypothesis", "pytest-asyncio", "httpx"}


def _closure(requirement: str, seen: set[str]) -> None:
    """Add the installed distributions ``requirement`` pulls in (with its extras) to ``seen``."""
    from importlib import metadata

    from packaging.requirements import Requirement

    req = Requirement(requirement)
    name = req.name.lower().replace("_", "-")
    if name in seen:
        return
    seen.add(name)
    try:
        requires = metadata.requires(req.name) or []
    except metadata.PackageNotFoundError:
        return
    for line in requires:
        dep = Requirement(line)
        if dep.marker is None or any(
            dep.marker.evaluate({"extra": extra}) for extra in (req.extras or {""})
        ):
            _closure(str(dep).split(";")[0], seen)


def test_the_runtime_extras_pull_in_no_dev_tool() -> None:
    pytest.importorskip("packaging", reason="packaging reads the installed metadata")
    seen: set[str] = set()
    _closure("facecast[server,client]", seen)
    assert {"fastapi", "uvicorn", "numpy", "websockets"} <= seen  # the walk did walk
    assert not seen & DEV_TOOLS, seen & DEV_TOOLS


def test_runtime_stage_is_unprivileged_with_a_healthcheck() -> None:
    runtime = dockerfile_stages()[-1]
    (user,) = instructions(runtime, "USER")
    assert user not in ("root", "0")
    words = [w for w, _ in runtime]
    assert "HEALTHCHECK" in words
    assert words.index("USER") < words.index("ENTRYPOINT")
    (entry,) = instructions(runtime, "ENTRYPOINT")
    assert "facecast" in entry


def test_animation_fap_is_a_standard_file() -> None:
    from client.replay import load_fap

    fap = load_fap(DOCKER / "animation.fap")
    assert fap.warnings == []
    assert fap.fps == 30.0
    assert len(fap.frames) == 360  # one 12-second loop of the demo
