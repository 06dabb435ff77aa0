"""Uploads load in child processes on a real server: progress, errors, the bound, shutdown.

One server with a standby child, three uploads: a broken mesh (fails with the in-process
message, in the standby, which is then replaced), then two big faces back to back with
``weights_processes = 1``: the second waits (stage ``queued``) while
the first computes, and is still computing when the server is stopped, which must take its
child process with it.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil
import pytest

from server.bench.deform import subdivided
from server.core.demo.face import demo_fdp, demo_mesh
from server.core.fdp.model import save_fdp
from server.core.mesh import Mesh, load_mesh
from server.errors import MeshError
from tests.support.live_server import ServerProcess

WAIT = 60.0


def _write(folder: Path, name: str, mesh: Mesh) -> Path:
    path = folder / f"{name}.obj"
    with path.open("w") as fh:
        np.savetxt(fh, mesh.vertices, fmt="v %.9f %.9f %.9f")
        np.savetxt(fh, mesh.faces + 1, fmt="f %d %d %d")
    return path


@pytest.fixture(scope="module")
def faces(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A junk mesh, the demo FDP, and the demo face subdivided to ~30k and ~100k vertices
    (subdivision keeps the FDP's vertex indices valid)."""
    folder = tmp_path_factory.mktemp("faces")
    base = demo_mesh()
    fdp = folder / "demo.json"
    save_fdp(demo_fdp(base), fdp)
    junk = folder / "junk.obj"
    junk.write_text("this is not a mesh\n")
    return {
        "fdp": fdp,
        "junk": junk,
        "medium": _write(folder, "medium", subdivided(base, 30_000)),
        "big": _write(folder, "big", subdivided(base, 100_000)),
    }


def _upload(http: httpx.Client, mesh: Path, fdp: Path, face_id: str) -> None:
    with mesh.open("rb") as m, fdp.open("rb") as f:
        response = http.post(
            "/api/meshes",
            files={"mesh": (mesh.name, m), "fdp": (fdp.name, f)},
            data={"id": face_id},
        )
    assert response.status_code == 202, response.text


def _details(http: httpx.Client, face_id: str) -> dict[str, Any]:
    details: dict[str, Any] = http.get(f"/api/meshes/{face_id}").json()
    return details


def _weights_children(server: ServerProcess) -> list[psutil.Process]:
    assert server.proc is not None
    out = []
    for child in psutil.Process(server.proc.pid).children(recursive=True):
        try:
            if "server.loading.child" in " ".join(child.cmdline()):
                out.append(child)
        except psutil.NoSuchProcess:
            pass
    return out


def _gone(proc: psutil.Process) -> bool:
    try:
        return bool(proc.status() == psutil.STATUS_ZOMBIE)
    except psutil.NoSuchProcess:
        return True


def test_uploads_load_in_child_processes(spawn: Any, faces: dict[str, Path]) -> None:
    server: ServerProcess = spawn(
        env={
            "FACECAST_MAX_UPLOAD_BYTES": str(32 * 2**20),
            "FACECAST_WEIGHTS_PROCESSES": "1",
            "FACECAST_WEIGHTS_STANDBY": "1",
        }
    )
    assert server.proc is not None
    pause = threading.Event()
    # The standby child, started with the server, waits for the first upload.
    (standby,) = _weights_children(server)
    with httpx.Client(base_url=server.base, trust_env=False, timeout=30) as http:
        # A broken mesh fails with the message the in-process loader gives (its path aside).
        with pytest.raises(MeshError) as local:
            load_mesh(faces["junk"])
        _upload(http, faces["junk"], faces["fdp"], "junk")
        deadline = time.monotonic() + WAIT
        while (failed := _details(http, "junk"))["state"] == "loading":
            assert time.monotonic() < deadline, failed
            pause.wait(0.05)
        assert failed["state"] == "failed"
        assert failed["error"].endswith(str(local.value).replace(str(faces["junk"]), "", 1))
        assert "mesh.obj" in failed["error"]
        # The standby took that job and ended with it; a new standby waits for the next.
        deadline = time.monotonic() + WAIT
        while not ((now := _weights_children(server)) and now[0].pid != standby.pid):
            assert time.monotonic() < deadline, now
            pause.wait(0.02)
        assert _gone(standby)
        assert len(now) == 1

        # Two faces back to back: one child at a time, the second queued meanwhile.
        _upload(http, faces["medium"], faces["fdp"], "medium")
        _upload(http, faces["big"], faces["fdp"], "big")
        medium_seen: list[tuple[str, int, int]] = []
        big_stages: set[str] = set()
        most_children = 0
        deadline = time.monotonic() + WAIT
        while (medium := _details(http, "medium"))["state"] == "loading":
            assert time.monotonic() < deadline, medium
            w = medium["weights"]
            medium_seen.append((w["stage"], w["done"], w["total"]))
            big_stages.add(_details(http, "big")["weights"]["stage"])
            most_children = max(most_children, len(_weights_children(server)))
            pause.wait(0.02)
        assert medium["state"] == "ready", medium
        assert medium["vertex_count"] > 20_000
        assert http.get("/api/meshes/medium/geometry").status_code == 200
        # The progress moved while the child ran: parsing, then weights part way.
        assert {"parse", "weights"} <= {stage for stage, _, _ in medium_seen}
        assert any(stage == "weights" and 0 < done < total for stage, done, total in medium_seen)
        assert "queued" in big_stages
        assert most_children == 1

        # Stop the server while the big face's child computes.
        deadline = time.monotonic() + WAIT
        while not (children := _weights_children(server)):
            assert _details(http, "big")["state"] == "loading", "big finished too early"
            assert time.monotonic() < deadline
            pause.wait(0.01)
        assert _details(http, "big")["state"] == "loading"
    everything = psutil.Process(server.proc.pid).children(recursive=True)
    assert server.stop() == 0
    assert server.logged("stopping 1 weights process(es)")
    assert server.logged("face failed id=big error=the server is shutting down")
    deadline = time.monotonic() + 10.0
    while not all(_gone(p) for p in everything):
        assert time.monotonic() < deadline, [p for p in everything if not _gone(p)]
        pause.wait(0.05)
    assert all(_gone(p) for p in children)


def test_with_no_weights_processes_uploads_load_in_a_thread(
    spawn: Any, faces: dict[str, Path], tmp_path: Path
) -> None:
    """``weights_processes = 0``: the old path, in the server's loading thread, with progress."""
    server: ServerProcess = spawn(
        # Its own cache: weights the other test cached would load without progress.
        "--cache-dir",
        str(tmp_path / "cache"),
        env={"FACECAST_MAX_UPLOAD_BYTES": str(32 * 2**20), "FACECAST_WEIGHTS_PROCESSES": "0"},
    )
    pause = threading.Event()
    stages: set[str] = set()
    most_children = 0
    with httpx.Client(base_url=server.base, trust_env=False, timeout=30) as http:
        _upload(http, faces["medium"], faces["fdp"], "medium")
        deadline = time.monotonic() + WAIT
        while (medium := _details(http, "medium"))["state"] == "loading":
            assert time.monotonic() < deadline, medium
            stages.add(medium["weights"]["stage"])
            most_children = max(most_children, len(_weights_children(server)))
            pause.wait(0.02)
        assert medium["state"] == "ready", medium
        assert medium["vertex_count"] > 20_000
        assert http.get("/api/meshes/medium/geometry").status_code == 200
        # Progress reached the entry, from Face.load's weights (no child's "parse" stage).
        w = medium["weights"]
        assert w["stage"] == "weights"
        assert w["done"] == w["total"] > 0
        assert "parse" not in stages
        assert most_children == 0
        # One load at a time in the server's threads too: the second upload waits, queued.
        _upload(http, faces["big"], faces["fdp"], "big")
        _upload(http, faces["medium"], faces["fdp"], "again")
        again = _details(http, "again")
        assert _details(http, "big")["state"] == "loading"
        assert again["state"] == "loading"
        assert again["weights"]["stage"] == "queued", again
        deadline = time.monotonic() + WAIT
        while "loading" in {_details(http, i)["state"] for i in ("big", "again")}:
            assert time.monotonic() < deadline
            pause.wait(0.05)
        assert _details(http, "big")["state"] == _details(http, "again")["state"] == "ready"
    assert server.logged("face built in-thread id=medium")
    assert server.stop() == 0
