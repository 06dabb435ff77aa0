"""Installing facecast prints no warning: ``pip install -e .`` (what ``make install`` runs) and
``pip wheel .`` (``make wheel``, Docker's builder) on a copy of this checkout, offline.

Both run with this environment's pinned setuptools (``--no-build-isolation --no-index``): a
fresh venv without pip gets the test environment's packages through a path file, so nothing is
downloaded and the build backend is the lock's.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

from tests.support.paths import ROOT

pytestmark = pytest.mark.timeout(240)

# What setuptools and pip print when they have something to say about a build.
NOISE = ("warning", "deprecat", "!!")


def _copy(work: Path) -> Path:
    source = work / "source"
    top = {".git", ".venv", "tests", "build", "dist", ".mypy_cache", ".ruff_cache"}

    def skipped(folder: str, names: list[str]) -> set[str]:
        return top & set(names) if Path(folder) == ROOT else set()

    shutil.copytree(ROOT, source, ignore=skipped, symlinks=True)
    return source


def _noise(result: subprocess.CompletedProcess[str]) -> list[str]:
    assert result.returncode == 0, result.stderr[-3000:]
    lines = (result.stdout + result.stderr).splitlines()
    # pip's own complaint about index locations this machine's pip.conf names is not ours.
    return [ln for ln in lines if any(n in ln.lower() for n in NOISE) and "Location '" not in ln]


def _pip(python: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    cmd = [str(python), "-m", "pip", *args, "--no-deps", "--no-build-isolation", "--no-index"]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=200, check=False)


def test_an_editable_install_and_a_wheel_build_print_no_warning(tmp_path: Path) -> None:
    source = _copy(tmp_path)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    purelib = "import sysconfig; print(sysconfig.get_path('purelib'))"
    site = subprocess.run([python, "-c", purelib], capture_output=True, text=True, check=True)
    (Path(site.stdout.strip()) / "test-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")

    editable = _pip(python, "install", "-e", str(source), cwd=tmp_path)
    assert _noise(editable) == []
    wheel = _pip(python, "wheel", "-w", str(tmp_path / "dist"), str(source), cwd=tmp_path)
    assert _noise(wheel) == []
    assert len(list((tmp_path / "dist").glob("facecast-*.whl"))) == 1


def test_the_licence_is_an_spdx_string_with_its_file_and_a_setuptools_that_reads_it() -> None:
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    project = doc["project"]
    assert project["license"] == "MIT"
    assert all((ROOT / name).is_file() for name in project["license-files"])
    requires = doc["build-system"]["requires"]
    assert any(r.replace(" ", "").startswith("setuptools>=77") for r in requires), requires
    pinned = (ROOT / "requirements.lock").read_text(encoding="utf-8")
    version = next(ln.split("==")[1] for ln in pinned.splitlines() if ln.startswith("setuptools=="))
    assert tuple(int(x) for x in version.split(".")[:2]) >= (77, 0)
