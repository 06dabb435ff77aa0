"""server.loading (processes, pipe, face_jobs): a face's heavy loading in a child process,
errors, kills, shutdown.

Each spawned child costs ~0.3-1 s, so the tests share spawns where one job can show several
things (the face test checks the result, the progress, the pid and the log relay at once).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

from protocol.errors import TableError
from protocol.frame import FapFrame
from server.core.demo.face import demo_fdp, demo_mesh
from server.core.face import Face
from server.core.fdp.model import save_fdp
from server.errors import FdpError, MeshError, ServerError, WeightsError
from server.loading.face_jobs import FaceJob, decode_face_job, face_job, load_face, warm_face_job
from server.loading.pipe import (
    RemoteError,
    WeightsProcessError,
    exit_description,
    pack_arrays,
    rebuild_error,
    unpack_arrays,
)
from server.loading.processes import WeightsProcesses
from tests.support.paths import ROOT

WAIT = 30.0


def _write_face(folder: Path) -> tuple[Path, Path]:
    """The demo face as OBJ + facecast-fdp/1 JSON (468 vertices: weights take ~20 ms)."""
    mesh = demo_mesh()
    obj = folder / "demo.obj"
    with obj.open("w") as fh:
        np.savetxt(fh, mesh.vertices, fmt="v %.9f %.9f %.9f")
        np.savetxt(fh, mesh.faces + 1, fmt="f %d %d %d")
    fdp = folder / "demo.json"
    save_fdp(demo_fdp(mesh), fdp)
    return obj, fdp


def _wait_for(predicate: Any, what: str) -> None:
    done = threading.Event()
    for _ in range(int(WAIT / 0.01)):
        if predicate():
            return
        done.wait(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def _gone(pid: int) -> bool:
    try:
        return bool(psutil.Process(pid).status() == psutil.STATUS_ZOMBIE)
    except psutil.NoSuchProcess:
        return True


def running_then_pause(progress: Any) -> bytes:
    """A job that says it runs, then waits for a signal (for the kill and shutdown tests)."""
    progress("running", 1, 1)
    signal.pause()
    return b""


def parse_int(text: str) -> bytes:
    return str(int(text)).encode()


def _start_running(processes: WeightsProcesses, pool: ThreadPoolExecutor) -> Future[bytes]:
    """``running_then_pause`` submitted, once it runs in its child (past the start-up)."""
    running = threading.Event()
    job = pool.submit(processes.run, running_then_pause, progress=lambda *_: running.set())
    assert running.wait(WAIT), "the child did not start"
    return job


def _tables(face: Face) -> list[tuple[np.ndarray[Any, Any], ...]]:
    return [
        (t.control, t.indptr, t.columns, t.coef, t.weight, t.distance) for t in face.weights.tables
    ]


def test_a_face_loads_in_a_child_as_it_does_in_process(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    obj, fdp = _write_face(tmp_path)
    # A cache "directory" under a file cannot be created: the face must still arrive.
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    job = FaceJob(obj, fdp, "robust", blocker / "cache")
    events: list[tuple[str, int, int]] = []
    child_pids: set[int] = set()

    with WeightsProcesses(1) as processes:

        def progress(stage: str, done: int, total: int) -> None:
            events.append((stage, done, total))
            child_pids.update(processes.pids())

        with caplog.at_level("WARNING"):
            face = load_face(processes, job, face_id="up", progress=progress)
        assert processes.pids() == []

    reference = Face.load(obj, fdp, mode="robust", use_cache=False)
    assert face.id == "up"
    assert face.vertex_count == reference.vertex_count
    assert not face.weights_cached
    for got, want in zip(_tables(face), _tables(reference), strict=True):
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
    frame = FapFrame.from_mapping({3: 400.0, 19: 300.0, 48: 2000.0})
    np.testing.assert_array_equal(face.deform(frame), reference.deform(frame))

    # Progress came from the child, while it ran, in another process whose parent is us.
    assert ("parse", 2, 2) in events
    weights = [e for e in events if e[0] == "weights"]
    assert weights
    assert weights[-1][1] == weights[-1][2] > 0
    assert len(child_pids) == 1
    (pid,) = child_pids
    assert pid != os.getpid()
    assert _gone(pid)
    # The child's log records are re-emitted here.
    assert any("cannot write the weights cache" in r.getMessage() for r in caplog.records)


def test_without_a_pool_a_face_loads_in_the_calling_thread(tmp_path: Path) -> None:
    """``weights_processes = 0``: ``load_face(None, ...)`` is ``Face.load`` in this thread."""
    obj, fdp = _write_face(tmp_path)
    cache = tmp_path / "cache"
    events: list[tuple[str, int, int, int]] = []
    children: set[int] = set()
    me = psutil.Process()

    def weights_children() -> set[int]:
        # Only children running this module count: other tests of the session may leave
        # unrelated ones (multiprocessing's resource tracker lives as long as pytest).
        found = set()
        for child in me.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                if "server.loading.child" in " ".join(child.cmdline()):
                    found.add(child.pid)
        return found

    def progress(stage: str, done: int, total: int) -> None:
        events.append((stage, done, total, threading.get_ident()))
        children.update(weights_children())

    face = load_face(None, FaceJob(obj, fdp, "robust", cache), face_id="here", progress=progress)
    reference = Face.load(obj, fdp, mode="robust", use_cache=False)
    assert face.id == "here"
    assert not face.weights_cached
    for got, want in zip(_tables(face), _tables(reference), strict=True):
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
    weights = [e for e in events if e[0] == "weights"]
    assert weights
    assert weights[-1][1] == weights[-1][2] > 0
    assert {e[3] for e in events} == {threading.get_ident()}
    assert children == set()
    # The job's cache settings hold: a second load reads what the first one wrote.
    again = load_face(None, FaceJob(obj, fdp, "robust", cache), face_id="again")
    assert again.weights_cached


def test_errors_in_the_child_keep_their_type_and_message(tmp_path: Path) -> None:
    _, fdp = _write_face(tmp_path)
    junk = tmp_path / "junk.obj"
    junk.write_text("this is not a mesh\n")
    with pytest.raises(MeshError) as local:
        Face.load(junk, fdp, use_cache=False)
    with WeightsProcesses(1) as processes:
        with pytest.raises(MeshError) as remote:
            load_face(processes, FaceJob(junk, fdp, use_cache=False), face_id="junk")
        assert str(remote.value) == str(local.value)
        assert str(junk) in str(remote.value)
        # A type that is not a server error comes back named, with its message and traceback.
        with pytest.raises(RemoteError) as other:
            processes.run(parse_int, "not a number")
    assert other.value.type_name == "builtins.ValueError"
    assert str(other.value) == "invalid literal for int() with base 10: 'not a number'"
    assert "ValueError" in other.value.child_traceback


def test_a_child_that_answered_exits_cleanly_at_once() -> None:
    # A child used to abort (SIGABRT) in interpreter teardown a second after every job: its
    # lifeline thread held stdin's buffer lock. It now exits 0 right after its answer.
    # (Several rounds: the parent closes the lifeline as soon as the answer arrives, so the
    # child's lifeline thread and its main thread race to exit; both must say 0.)
    with WeightsProcesses(1) as processes:
        for _ in range(3):
            assert processes.run(parse_int, "7") == b"7"
            assert processes.last_exit_code == 0
            with pytest.raises(RemoteError):
                processes.run(parse_int, "seven")
            assert processes.last_exit_code == 0


def test_a_job_past_its_timeout_is_stopped_and_says_why() -> None:
    with WeightsProcesses(1, timeout=1.0) as processes:
        with pytest.raises(WeightsProcessError, match=r"stopped after 1 s \(weights_timeout\)"):
            processes.run(running_then_pause, progress=lambda *_: None)
        assert processes.pids() == []
        # The slot is free again; a fresh child's start-up alone may pass 1 s on a busy machine.
        processes.timeout = WAIT
        assert processes.run(parse_int, "3") == b"3"
    with pytest.raises(ValueError, match="timeout"):
        WeightsProcesses(1, timeout=0.0)


def test_a_killed_child_is_a_clear_failure() -> None:
    with WeightsProcesses(1) as processes, ThreadPoolExecutor(1) as pool:
        job = _start_running(processes, pool)
        (pid,) = processes.pids()
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(WeightsProcessError) as exc:
            job.result(WAIT)
    assert str(exc.value) == "weights process exited with code -9 (SIGKILL)"
    assert _gone(pid)


def test_jobs_wait_for_a_slot_and_close_stops_every_one() -> None:
    processes = WeightsProcesses(1)
    queued = threading.Event()
    with ThreadPoolExecutor(2) as pool:
        first = _start_running(processes, pool)
        second = pool.submit(processes.run, parse_int, "2", on_queued=queued.set)
        assert queued.wait(WAIT)
        _wait_for(lambda: processes.waiting == 1, "the second job to wait")
        assert len(processes.pids()) == 1  # the bound holds
        (pid,) = processes.pids()
        processes.close(timeout=5.0)
        with pytest.raises(WeightsProcessError, match=r"shutting down; .* code -15 \(SIGTERM\)"):
            first.result(WAIT)
        with pytest.raises(WeightsProcessError, match="did not run"):
            second.result(WAIT)
    assert processes.pids() == []
    assert _gone(pid)
    with pytest.raises(WeightsProcessError, match="shutting down"):
        processes.run(parse_int, "1")


WARMED = "FACECAST_TEST_WARMED_UP"


def mark_warm() -> None:
    """A warm-up that leaves a mark in its process for :func:`pid_and_warmth` to see."""
    os.environ[WARMED] = "yes"


def failing_warm_up() -> None:
    raise RuntimeError("no demo face here")


def pid_and_warmth() -> bytes:
    return f"{os.getpid()} {os.environ.get(WARMED, 'no')}".encode()


def _standby(processes: WeightsProcesses) -> int:
    pid = processes.standby_pid
    assert pid is not None, "no standby child"
    return pid


def test_a_standby_child_takes_the_next_job_and_is_replaced() -> None:
    with WeightsProcesses(1, standby=mark_warm) as processes:
        first = _standby(processes)
        assert processes.run(pid_and_warmth) == f"{first} yes".encode()
        assert processes.last_exit_code == 0
        second = _standby(processes)  # a new one, started when the job ended
        assert second != first
        assert _gone(first)
        assert processes.run(pid_and_warmth) == f"{second} yes".encode()
        third = _standby(processes)
    assert processes.standby_pid is None
    _wait_for(lambda: _gone(third), "close() to stop the standby child")
    with WeightsProcesses(1) as plain:  # no standby: each job in a fresh, cold child
        assert plain.standby_pid is None
        assert plain.run(pid_and_warmth).endswith(b" no")


def test_a_dead_standby_is_replaced_by_a_fresh_child(caplog: pytest.LogCaptureFixture) -> None:
    with WeightsProcesses(1, standby=mark_warm) as processes:
        dead = _standby(processes)
        os.kill(dead, signal.SIGKILL)
        _wait_for(lambda: psutil.Process(dead).status() == psutil.STATUS_ZOMBIE, "the kill")
        pid, warmth = processes.run(pid_and_warmth).split()
        assert int(pid) != dead
        assert warmth == b"no"
        assert "standby weights process" in caplog.text
        assert "SIGKILL" in caplog.text
        assert _standby(processes) not in (dead, int(pid))


def test_a_failed_warm_up_only_means_a_cold_start(caplog: pytest.LogCaptureFixture) -> None:
    with WeightsProcesses(1, standby=failing_warm_up) as processes:
        assert processes.run(parse_int, "5") == b"5"
    here = "tests.unit.server.loading.test_processes"
    assert f"warm-up {here}:failing_warm_up failed" in caplog.text
    assert "RuntimeError: no demo face here" in caplog.text


def test_the_upload_warm_up_runs() -> None:
    warm_face_job()  # the standby's real warm-up: no exception, nothing to return


CHILD_OF_A_DYING_PARENT = """
import os, threading
from server.loading.processes import WeightsProcesses
from tests.unit.server.loading.test_processes import running_then_pause
processes = WeightsProcesses(1)
running = threading.Event()
threading.Thread(
    target=processes.run,
    args=(running_then_pause,),
    kwargs={"progress": lambda *_: running.set()},
    daemon=True,
).start()
assert running.wait(30)
print(processes.pids()[0], flush=True)
os._exit(0)  # no close(): as if the server were killed
"""


STANDBY_OF_A_DYING_PARENT = """
import os
from server.loading.processes import WeightsProcesses
from tests.unit.server.loading.test_processes import mark_warm
from tests.support.paths import ROOT
print(WeightsProcesses(1, standby=mark_warm).standby_pid, flush=True)
os._exit(0)
"""


@pytest.mark.parametrize("script", [CHILD_OF_A_DYING_PARENT, STANDBY_OF_A_DYING_PARENT])
def test_a_child_exits_when_its_parent_dies(script: str) -> None:
    out = subprocess.run(
        [sys.executable, "-c", script],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=WAIT,
        check=True,
    )
    pid = int(out.stdout.strip())
    _wait_for(lambda: _gone(pid), f"the orphaned child {pid} to exit")


# -- in-process pieces ---------------------------------------------------------------------------


def test_arrays_round_trip_without_pickle() -> None:
    arrays = {
        "scalar": np.array("robust"),
        "count": np.array(7),
        "grid": np.arange(12, dtype=np.float32).reshape(3, 4)[:, ::2],  # not contiguous
        "empty": np.empty((0, 3), dtype=np.int64),
    }
    meta, back = unpack_arrays(pack_arrays({"source": "x.obj"}, arrays))
    assert meta == {"source": "x.obj"}
    for name, arr in arrays.items():
        assert back[name].shape == arr.shape
        assert back[name].dtype == arr.dtype
        np.testing.assert_array_equal(back[name], arr)
        assert back[name].flags.writeable
    with pytest.raises(TypeError, match="Python objects"):
        pack_arrays({}, {"bad": np.array([object()])})
    with pytest.raises(ValueError, match="payload"):
        unpack_arrays(b"\x90")


def test_the_face_payload_round_trips(tmp_path: Path) -> None:
    obj, fdp = _write_face(tmp_path)
    mesh, weights, cached, seconds = decode_face_job(
        face_job(*FaceJob(obj, fdp, use_cache=False).args())
    )
    reference = Face.load(obj, fdp, use_cache=False)
    np.testing.assert_array_equal(mesh.vertices, reference.mesh.vertices)
    np.testing.assert_array_equal(mesh.faces, reference.mesh.faces)
    assert mesh.source == str(obj)
    assert weights.params == reference.params
    assert not cached
    assert set(seconds) == {"parse", "weights"}


def test_rebuilt_errors() -> None:
    for cls in (ServerError, MeshError, FdpError, WeightsError, TableError):
        exc = rebuild_error(f"{cls.__module__}.{cls.__qualname__}", "what and where")
        assert type(exc) is cls
        assert str(exc) == "what and where"
    other = rebuild_error("trimesh.exceptions.Odd", "odd", "Traceback ...")
    assert isinstance(other, RemoteError)
    assert isinstance(other, ServerError)
    assert (other.type_name, str(other), other.child_traceback) == (
        "trimesh.exceptions.Odd",
        "odd",
        "Traceback ...",
    )
    assert exit_description(1) == "weights process exited with code 1"
    assert exit_description(-11) == "weights process exited with code -11 (SIGSEGV)"


def test_given_weights_must_fit_the_face() -> None:
    mesh = demo_mesh()
    fdp = demo_fdp(mesh)
    face = Face.from_parts(mesh, fdp)
    again = Face.from_parts(mesh, fdp, weights=face.weights, weights_cached=True)
    assert again.weights_cached
    with pytest.raises(WeightsError, match="computed with"):
        Face.from_parts(mesh, fdp, mode="faithful", weights=face.weights)
    fewer = demo_fdp(mesh)
    linked = set(fewer.links) | {link.leader for link in fewer.links.values()}
    fewer.points.pop(next(fp for fp in fewer.points if fp not in linked))
    with pytest.raises(WeightsError, match="other feature points"):
        Face.from_parts(mesh, fewer, weights=face.weights)
