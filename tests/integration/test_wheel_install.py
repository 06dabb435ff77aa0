"""The wheel stands on its own: installed in a fresh venv, run from a folder away from the
checkout, it builds the demo face and ``facecast serve`` serves the page and the demo session.

The fresh venv gets facecast from the wheel only; its third-party packages come from this
test environment through a path file (the same pinned versions, nothing downloaded).
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import httpx
import pytest

from protocol.messages import Codec, DeltaFrame, MeshInfo
from tests.support.live_server import ServerProcess, recv_until, viewer
from tests.support.paths import ROOT

pytestmark = pytest.mark.timeout(300)


def _run(cmd: list[str], cwd: Path, **kwargs: object) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=240, **kwargs)  # type: ignore[call-overload]
    assert result.returncode == 0, f"{cmd[:3]}: {result.stdout[-2000:]}\n{result.stderr[-2000:]}"
    return result  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the wheel of this checkout installed (its ``bin`` folder)."""
    work = tmp_path_factory.mktemp("wheel")
    # Built from a copy: setuptools leaves a build/ folder in the tree it builds.
    source = work / "source"
    top = {".git", ".venv", "tests", "build", "dist", ".mypy_cache", ".ruff_cache"}

    def skipped(folder: str, names: list[str]) -> set[str]:
        return top & set(names) if Path(folder) == ROOT else set()

    shutil.copytree(ROOT, source, ignore=skipped, symlinks=True)
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(work / "dist"), str(source)],
        cwd=work,
    )  # fmt: skip
    (wheel,) = (work / "dist").glob("facecast-*.whl")
    venv = work / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], cwd=work)
    bin_dir = venv / "bin"
    _run([str(bin_dir / "pip"), "install", "-q", "--no-deps", "--no-index", str(wheel)], cwd=work)
    purelib = "import sysconfig; print(sysconfig.get_path('purelib'))"
    site = Path(_run([str(bin_dir / "python"), "-c", purelib], cwd=work).stdout.strip())
    (site / "test-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return bin_dir


def test_the_demo_face_builds_from_the_wheel_alone(installed: Path, tmp_path: Path) -> None:
    code = (
        "import server, json; from server.core.face import Face; f = Face.demo(use_cache=False); "
        "print(json.dumps([server.__file__, f.vertex_count]))"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("FACECAST_", "PYTHONPATH"))}
    out = _run([str(installed / "python"), "-c", code], cwd=tmp_path, env=env).stdout
    where, vertices = json.loads(out.strip().splitlines()[-1])
    assert vertices == 468
    assert str(installed.parent) in where, f"server imported from {where}, not the wheel"
    assert str(ROOT) not in where


def test_facecast_serve_from_the_wheel_serves_page_and_demo(
    installed: Path, tmp_path: Path
) -> None:
    server = ServerProcess(
        ["--cache-dir", str(tmp_path / "cache")],
        env={},
        command=[str(installed / "facecast"), "serve", "--port", "0"],
        cwd=tmp_path,
    ).start()
    try:
        page = httpx.get(f"{server.base}/", timeout=10)
        assert page.status_code == 200
        assert "importmap" in page.text  # the page itself, not the "not built here" stub
        three = httpx.get(f"{server.base}/node_modules/three/build/three.module.js", timeout=10)
        assert three.status_code == 200

        async def one_frame() -> None:
            async with viewer(server, "demo", Codec.Q16Z) as (ws, info):
                assert isinstance(info, MeshInfo)
                assert info.vertices == 468
                await recv_until(ws, DeltaFrame, seconds=10)

        asyncio.run(one_frame())
    finally:
        server.stop()
