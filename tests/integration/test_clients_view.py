"""The Python viewer: the software rasteriser, headless snapshots, and the window under Xvfb."""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from client.source import SourceClient
from client.view.headless import run_headless
from protocol.frame import FapFrame
from tests.support.live_server import ServerProcess

BACKGROUND = (24, 26, 32)


async def _hold_jaw_open(url: str, session: str, stop: asyncio.Event) -> None:
    async with SourceClient(url, session, fps=30) as source:
        n = 1
        while not stop.is_set():
            await source.send(FapFrame.from_mapping({3: 600.0}, number=n))
            n += 1
            await asyncio.sleep(1 / 30)


async def test_snapshot_differs_when_the_jaw_opens(
    dev_server: ServerProcess, tmp_path: Path
) -> None:
    session = "clients-jaw"
    neutral_a, neutral_b, jaw = (tmp_path / f"{n}.png" for n in ("a", "b", "jaw"))
    for path in (neutral_a, neutral_b):
        result = await run_headless(dev_server.ws, session, frames=0, snapshot=path, size=160)
        assert result.frames == 0
    assert neutral_a.read_bytes() == neutral_b.read_bytes()  # deterministic pixels

    stop = asyncio.Event()
    source = asyncio.create_task(_hold_jaw_open(dev_server.ws, session, stop))
    try:
        result = await run_headless(
            dev_server.ws, session, frames=5, snapshot=jaw, size=160, wait=15.0
        )
    finally:
        stop.set()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(source, 5.0)
    assert result.frames == 5
    assert result.latency_p50_ms < 2000

    a = np.asarray(Image.open(neutral_a).convert("RGB"))
    b = np.asarray(Image.open(jaw).convert("RGB"))
    changed = np.any(a != b, axis=2)
    assert changed.sum() > 50
    rows = np.flatnonzero(changed.any(axis=1))
    # An open jaw changes the lower face, not the forehead.
    assert rows.mean() > a.shape[0] / 2


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run is not installed")
@pytest.mark.skipif(importlib.util.find_spec("pyglet") is None, reason="pyglet is not installed")
def test_window_runs_under_xvfb(dev_server: ServerProcess, tmp_path: Path) -> None:
    out = tmp_path / "window.png"
    code = "import sys; from server.cli.main import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run(
        [
            "xvfb-run",
            "-a",
            sys.executable,
            "-c",
            code,
            "view",
            "--url",
            dev_server.ws,
            "--session",
            "demo",
            "--frames",
            "10",
            "--size",
            "200",
            "--snapshot",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "10 frames" in proc.stderr or "frames," in proc.stderr
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape == (200, 200, 3)
    assert np.any(image != BACKGROUND, axis=2).mean() > 0.2  # a face, not an empty window


def _sides(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The face's lit pixels left and right of its centre, (N, 3) int."""
    image = np.asarray(Image.open(path).convert("RGB")).astype(int)
    face = np.any(image != BACKGROUND, axis=2) & (image.max(axis=2) > 80)
    cols = np.flatnonzero(face.any(axis=0))
    mid = (cols.min() + cols.max()) // 2
    ys, xs = np.nonzero(face)
    return image[ys, xs][xs < mid - 3], image[ys, xs][xs > mid + 3]


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run is not installed")
@pytest.mark.skipif(importlib.util.find_spec("pyglet") is None, reason="pyglet is not installed")
async def test_a_textured_face_is_drawn_with_its_texture_in_snapshots_and_the_window(
    spawn: Any, tmp_path: Path
) -> None:
    from tests.support.textured import write_textured_demo

    textured = write_textured_demo(tmp_path)
    server = spawn("--mesh", str(textured.obj), "--fdp", str(textured.fdp))
    snapshot = tmp_path / "snapshot.png"
    await run_headless(server.ws, "tex", mesh="textured", frames=0, snapshot=snapshot, size=200)
    window = tmp_path / "window.png"
    code = "import sys; from server.cli.main import main; sys.exit(main(sys.argv[1:]))"
    args = ["view", "--url", server.ws, "--session", "tex", "--mesh", "textured"]
    proc = await asyncio.to_thread(
        subprocess.run,
        [
            "xvfb-run",
            "-a",
            sys.executable,
            "-c",
            code,
            *args,
            "--seconds",
            "2",
            "--size",
            "200",
            "--snapshot",
            str(window),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    for path in (snapshot, window):
        # seen from the front the face's right (red) is on the left, its left (blue) on the right
        left, right = _sides(path)
        assert (left[:, 0] > left[:, 2] + 20).mean() > 0.9, path.name
        assert (right[:, 2] > right[:, 0] + 20).mean() > 0.9, path.name
