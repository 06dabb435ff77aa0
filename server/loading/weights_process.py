"""Load an uploaded face in a child process, so the server's event loop keeps running.

Parsing a mesh and computing its weights is Python, numpy and scipy holding the GIL for
about a second per 100k vertices. In a thread of the server it stalls every live session
for tens of milliseconds at a time. :class:`WeightsProcesses` runs such a job in a fresh
interpreter (``python -c "...child_main()"``: started by exec, as multiprocessing's
``spawn`` does, never a bare ``fork`` of a server that runs threads and an event loop), at
most ``max_processes`` at once. Callers beyond that wait for a slot in their own thread.

Why not multiprocessing: its spawn children import the parent's ``__main__`` again (a
script without a ``__main__`` guard that starts a server would start one per upload), it
adds a resource-tracker process, and it pickles what the child returns. Here nothing is
pickled either way: the job is named ``"module:qualname"`` and its arguments and every
message are msgpack.

Each job gets its own child: a crash or a leak ends with the job, and the memory of a big
face goes back to the system. The price is start-up (imports, first-call warm-up): a
100k-vertex upload is ready ~0.8 s later than in a thread, while the loop's worst stall
during it falls ~10-fold (``facecast bench upload``; BENCHMARKS.md). The child writes
length-prefixed msgpack messages to a pipe that the waiting thread (never the loop) reads:

* ``progress(stage, done, total)`` calls: at most one every ``PROGRESS_INTERVAL`` seconds
  per stage, plus the last one of each stage;
* the child's log records, which the parent's loggers emit again;
* the result: bytes, which the job function encodes (:func:`pack_arrays`: metadata and raw
  arrays), or the exception it raised. A server error (``MeshError``, ``FdpError``,
  ``WeightsError``, ...) comes back as the same type with the same message; any other
  exception comes back as a :class:`RemoteError` that names its type. A child that dies
  without answering (killed, segfault, out of memory) gives a
  :class:`WeightsProcessError` with its exit code.

The child's stdin is its lifeline: after the job, the parent writes nothing more to it, and
when the parent closes it or dies the child exits, so no child outlives its server.
:meth:`WeightsProcesses.close` (at server shutdown) terminates the running children and
fails the jobs still waiting.

An upload runs :func:`face_job` in the child: it parses the mesh and the FDP and computes the
weights (or reads them from the cache). :func:`load_face` then parses the small FDP file
again in the parent (an ``Fdp`` has no encoding but pickle) and builds the operator: tens
of milliseconds for 100k vertices. Without a pool (``weights_processes = 0``: where child
processes are not allowed, and the baseline of ``facecast bench upload``) :func:`load_face`
does all of it in the calling thread, as :meth:`server.core.face.Face.load` does.
"""

from __future__ import annotations

import contextlib
import faulthandler
import importlib
import logging
import os
import signal
import struct
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import msgpack
import numpy as np
from numpy.typing import NDArray

from protocol.errors import TableError
from server import errors as server_errors
from server.errors import ServerError

if TYPE_CHECKING:
    from server.core.face import Face
    from server.core.fdp.model import Fdp
    from server.core.mesh import Mesh
    from server.core.weights.tables import Weights

log = logging.getLogger(__name__)

ProgressFn = Callable[[str, int, int], None]

PROGRESS_INTERVAL = 0.05
"""Seconds between two progress messages of one stage (the page polls a few times a second)."""
CHILD_NICENESS = 5
"""Added to a child's nice value: on a busy machine the live sessions get the CPU first."""
EXIT_WAIT = 5.0
"""Seconds a child has to exit after it answered (or was told to stop) before it is killed."""
FORMAT = "facecast-weights-process/1"
"""Tag of the :func:`pack_arrays` payload."""
_HEADER = struct.Struct("<Q")
"""Length prefix of each message on the pipes."""

_RETURNED_TYPES: dict[str, type[Exception]] = {
    f"{cls.__module__}.{cls.__qualname__}": cls
    for cls in (
        server_errors.ServerError,
        server_errors.MeshError,
        server_errors.FdpError,
        server_errors.WeightsError,
        server_errors.ConfigError,
        TableError,
    )
}
"""Exceptions a child's error comes back as: their constructor takes the message alone."""


class WeightsProcessError(ServerError):
    """A child process ended without a result (it died, was killed, or the server stopped)."""


class RemoteError(ServerError):
    """An exception raised in a child, of a type that is not sent back as itself.

    ``type_name`` is its class (``module.Name``); ``str()`` is its message;
    ``child_traceback`` is the traceback formatted in the child.
    """

    def __init__(self, type_name: str, message: str, child_traceback: str = "") -> None:
        super().__init__(message)
        self.type_name = type_name
        self.child_traceback = child_traceback


def _kill_quietly(proc: subprocess.Popen[bytes]) -> None:
    with contextlib.suppress(OSError):
        proc.kill()


def exit_description(code: int | None) -> str:
    """``weights process exited with code N`` (and the signal's name when N < 0)."""
    text = f"weights process exited with code {code}"
    if code is not None and code < 0:
        with contextlib.suppress(ValueError):
            text += f" ({signal.Signals(-code).name})"
    return text


def error_message(exc: BaseException) -> list[str]:
    """``["error", type name, message, traceback]`` for the pipe."""
    cls = type(exc)
    tb = "".join(traceback.format_exception(exc))
    return ["error", f"{cls.__module__}.{cls.__qualname__}", str(exc), tb]


def rebuild_error(type_name: str, message: str, child_traceback: str = "") -> Exception:
    """The child's exception in the parent: its own type when that is a server error (the
    message alone rebuilds it), else a :class:`RemoteError` naming the type."""
    cls = _RETURNED_TYPES.get(type_name)
    if cls is not None:
        return cls(message)
    return RemoteError(type_name, message, child_traceback)


# -- arrays without pickle -----------------------------------------------------------------------


def pack_arrays(meta: Mapping[str, Any], arrays: Mapping[str, NDArray[Any]]) -> bytes:
    """One msgpack map: ``meta`` (msgpack types) and each array as dtype, shape, raw bytes."""
    packed = {}
    for name, arr in arrays.items():
        a = np.asarray(arr)  # not ascontiguousarray: it makes 0-d arrays 1-d
        if a.dtype.hasobject:
            raise TypeError(f"array {name!r} holds Python objects; it cannot be packed")
        packed[name] = [a.dtype.str, list(a.shape), a.tobytes()]
    data: bytes = msgpack.packb(
        {"format": FORMAT, "meta": dict(meta), "arrays": packed}, use_bin_type=True
    )
    return data


def unpack_arrays(data: bytes) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """The inverse of :func:`pack_arrays`; the arrays are writable copies."""
    doc = msgpack.unpackb(data, raw=False)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"not a {FORMAT} payload")
    arrays: dict[str, NDArray[Any]] = {}
    for name, (dtype, shape, raw) in doc["arrays"].items():
        kind = np.dtype(dtype)
        if kind.hasobject:
            raise ValueError(f"array {name!r} has an object dtype")
        arrays[name] = np.frombuffer(raw, dtype=kind).reshape(shape).copy()
    return doc["meta"], arrays


# -- framing -------------------------------------------------------------------------------------


def _write_frame(out: IO[bytes], message: object) -> None:
    data = msgpack.packb(message, use_bin_type=True)
    out.write(_HEADER.pack(len(data)))
    out.write(data)
    out.flush()


def _read_frame(stream: IO[bytes]) -> Any:
    """The next message, or None at the end of the stream (a short frame is an end too)."""
    header = stream.read(_HEADER.size)
    if len(header) < _HEADER.size:
        return None
    (size,) = _HEADER.unpack(header)
    data = stream.read(size)
    if len(data) < size:
        return None
    return msgpack.unpackb(data, raw=False)


# -- the child side ------------------------------------------------------------------------------


class _Sender:
    """The child's message pipe, shared by the job and the log handler."""

    def __init__(self, out: IO[bytes]) -> None:
        self._out = out
        self._lock = threading.Lock()

    def send(self, message: list[Any]) -> None:
        with self._lock:
            _write_frame(self._out, message)


class _PipeLogHandler(logging.Handler):
    """Sends the child's log records to the parent (formatted: their args may not pack)."""

    def __init__(self, sender: _Sender) -> None:
        super().__init__()
        self._sender = sender

    def emit(self, record: logging.LogRecord) -> None:
        try:
            fields: dict[str, Any] = {
                "name": record.name,
                "levelno": record.levelno,
                "levelname": record.levelname,
                "msg": record.getMessage(),
                "pathname": record.pathname,
                "lineno": record.lineno,
                "funcName": record.funcName,
                "created": record.created,
                "process": record.process,
                "processName": "weights-process",
            }
            if record.exc_info:
                fields["exc_text"] = logging.Formatter().formatException(record.exc_info)
            self._sender.send(["log", fields])
        except Exception:
            self.handleError(record)


def _throttled(sender: _Sender) -> ProgressFn:
    last: dict[str, float] = {}

    def progress(stage: str, done: int, total: int) -> None:
        now = time.monotonic()
        if done >= total or now - last.get(stage, -1e9) >= PROGRESS_INTERVAL:
            last[stage] = now
            sender.send(["progress", str(stage), int(done), int(total)])

    return progress


def _watch_lifeline(fd: int, answered: threading.Event) -> None:
    """Exit when the parent closes the lifeline (our stdin) or dies: the read sees EOF.

    Reads the raw descriptor: a thread blocked in ``sys.stdin.buffer.read`` holds the buffer's
    lock, and interpreter shutdown then aborts on it (SIGABRT, a second after every job).
    Once the answer is out, the parent closes the lifeline at once and this thread may win the
    race to exit against the main thread: the status is then 0 as well.
    """
    with contextlib.suppress(OSError):
        while os.read(fd, 4096):
            pass
    os._exit(0 if answered.is_set() else 3)


def _resolve(target: str) -> Callable[..., bytes]:
    module_name, _, qualname = target.partition(":")
    obj: Any = importlib.import_module(module_name)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    if not callable(obj):
        raise TypeError(f"{target} is not callable")
    fn: Callable[..., bytes] = obj
    return fn


def _warm_up(target: str) -> str | None:
    """Run the warm-up ``target()`` quietly (nobody hears this child's logs yet): None, or
    what went wrong. A failed warm-up only means the job starts cold."""
    logging.disable(logging.CRITICAL)
    try:
        _resolve(target)()
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}"
    finally:
        logging.disable(logging.NOTSET)
    return None


def child_main() -> None:
    """The child process: ``python -c "...child_main()" FD NICENESS [WARM_UP]``; the job
    comes on stdin, the messages go to FD. A standby child runs ``WARM_UP`` (a
    ``"module:qualname"``) first, then waits for its job. Started by
    :class:`WeightsProcesses`, not by hand."""
    faulthandler.enable()  # a segfault leaves its traceback in the server's stderr
    # The server decides when a child stops: a Ctrl-C in its terminal reaches the whole
    # process group, and the server's graceful shutdown then terminates the child.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    out = os.fdopen(int(sys.argv[1]), "wb")
    niceness = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    if niceness:
        with contextlib.suppress(OSError):
            os.nice(niceness)
    warm_up = sys.argv[3] if len(sys.argv) > 3 else None
    warm_up_failure = _warm_up(warm_up) if warm_up else None
    stdin = sys.stdin.buffer
    spec = _read_frame(stdin)  # a standby waits here; EOF (server gone or closing): exit
    if spec is None:
        return
    answered = threading.Event()
    threading.Thread(target=_watch_lifeline, args=(stdin.fileno(), answered), daemon=True).start()
    sys.path.extend(p for p in spec["sys_path"] if p not in sys.path)
    sender = _Sender(out)
    root = logging.getLogger()
    root.handlers[:] = [_PipeLogHandler(sender)]
    root.setLevel(spec["log_level"])
    if warm_up_failure:
        log.warning("weights process warm-up %s failed: %s", warm_up, warm_up_failure)
    kwargs = dict(spec["kwargs"])
    if spec["progress"]:
        kwargs["progress"] = _throttled(sender)
    message: list[Any]
    try:
        message = ["result", bytes(_resolve(spec["target"])(*spec["args"], **kwargs))]
    except BaseException as exc:
        message = list(error_message(exc))
    answered.set()
    sender.send(message)
    out.flush()
    # Done: the answer is on its way. Skip interpreter teardown (module finalisers, the
    # lifeline thread still blocked in its read); the parent reaps this exit at once.
    os._exit(0)


# -- the parent side -----------------------------------------------------------------------------


Job = str | Callable[..., bytes]
"""A job function, or its ``"module:qualname"``: importable in a fresh interpreter."""


def _target(fn: str | Callable[..., object]) -> str:
    if isinstance(fn, str):
        return fn
    module, qualname = getattr(fn, "__module__", None), getattr(fn, "__qualname__", "")
    if not module or "<" in qualname:
        raise ValueError(f"{fn!r} is not a module-level function a child can import")
    return f"{module}:{qualname}"


def _child_env() -> dict[str, str]:
    """The server's environment, with the folder holding ``server`` first on the path (the
    child must import it before it learns the parent's ``sys.path``)."""
    env = dict(os.environ)
    here = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (here, env.get("PYTHONPATH")) if p)
    return env


@dataclass(slots=True)
class _Child:
    proc: subprocess.Popen[bytes]
    messages: IO[bytes]
    """The read end of the child's message pipe."""


class WeightsProcesses:
    """Runs jobs in child processes, at most ``max_processes`` at once.

    With ``standby`` (a warm-up job's ``"module:qualname"``, or the function), one more
    child is kept started and warmed up (imports done, first calls compiled) while no job
    needs it; the next job runs in it instead of a fresh interpreter. It costs that idle
    child's memory (~190 MB for :func:`warm_face_job`) and saves the job the start-up
    (~0.8 s of a 100k-vertex upload here). A new standby is started when a job ends.

    Owned by the app (``AppState``) and closed at its shutdown. Thread-safe. :meth:`run`
    blocks its calling thread: never call it on the event loop.
    """

    def __init__(
        self,
        max_processes: int = 1,
        *,
        niceness: int = CHILD_NICENESS,
        timeout: float | None = None,
        standby: str | Callable[[], object] | None = None,
    ) -> None:
        if max_processes < 1:
            raise ValueError(f"max_processes must be >= 1, got {max_processes}")
        if timeout is not None and not timeout > 0:
            raise ValueError(f"timeout must be > 0 seconds, got {timeout}")
        self.max_processes = max_processes
        self.niceness = niceness
        self.timeout = timeout
        """Seconds a job may run before its child is killed (None: no limit). One stuck
        upload would otherwise hold a slot, and every later upload would wait behind it."""
        self._cond = threading.Condition()
        self._slots = 0
        """Jobs past their wait for a slot (starting, running or being reaped)."""
        self._running: dict[int, subprocess.Popen[bytes]] = {}
        """id(Popen) -> the child (not the pid: a reaped pid may be reused before removal)."""
        self._waiting = 0
        self._closed = False
        self.last_exit_code: int | None = None
        """Exit status of the most recently reaped job's child (0 when it finished cleanly)."""
        self.warm_up = None if standby is None else _target(standby)
        self._standby: _Child | None = None
        with self._cond:
            self._refill_standby()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def waiting(self) -> int:
        """Jobs waiting for a free slot."""
        return self._waiting

    def pids(self) -> list[int]:
        """Process ids of the children running jobs."""
        with self._cond:
            return [p.pid for p in self._running.values()]

    @property
    def standby_pid(self) -> int | None:
        """Process id of the standby child, if one is waiting for a job."""
        with self._cond:
            return None if self._standby is None else self._standby.proc.pid

    def run(
        self,
        fn: Job,
        *args: Any,
        progress: ProgressFn | None = None,
        on_queued: Callable[[], None] | None = None,
        **kwargs: Any,
    ) -> bytes:
        """``fn(*args, **kwargs)`` in a child process: the bytes it returns, or its exception.

        ``fn`` is a module-level function (or its ``"module:qualname"``) and the arguments are
        msgpack types: nothing is pickled either way. With ``progress``, ``fn`` also gets
        ``progress=``, and its calls reach ``progress`` in this thread. ``on_queued()`` is
        called when the job has to wait for a slot. Raises what ``fn`` raised (see
        :func:`rebuild_error`), or :class:`WeightsProcessError` when the child dies without
        answering or the pool is closed first.
        """
        spec = {
            "target": _target(fn),
            "args": list(args),
            "kwargs": kwargs,
            "progress": progress is not None,
            "log_level": logging.getLogger().getEffectiveLevel(),
            "sys_path": [p for p in sys.path if isinstance(p, str)],
        }
        with self._cond:
            if not self._closed and self._slots >= self.max_processes and on_queued:
                on_queued()
            self._waiting += 1
            try:
                while not self._closed and self._slots >= self.max_processes:
                    self._cond.wait()
            finally:
                self._waiting -= 1
            if self._closed:
                raise WeightsProcessError("the server is shutting down; the job did not run")
            self._slots += 1
        try:
            return self._run(spec, progress)
        finally:
            with self._cond:
                self._slots -= 1
                self._cond.notify_all()

    def _spawn(self, warm_up: str | None) -> _Child:
        """A new child (caller holds ``_cond``); with ``warm_up`` it warms up, then waits."""
        read_fd, write_fd = os.pipe()
        messages = os.fdopen(read_fd, "rb")
        # -P: the server's working directory is not on the child's path (a folder named
        # "server" or a stray numpy.py there would shadow ours)
        argv = [sys.executable, "-P", "-c", _CHILD_COMMAND, str(write_fd), str(self.niceness)]
        try:
            proc = subprocess.Popen(
                argv if warm_up is None else [*argv, warm_up],
                stdin=subprocess.PIPE,
                pass_fds=(write_fd,),
                env=_child_env(),
            )
        except BaseException:
            messages.close()
            raise
        finally:
            os.close(write_fd)  # only the child holds it now: its exit shows as EOF
        return _Child(proc, messages)

    def _take_standby(self) -> _Child | None:
        """The standby child for a job (caller holds ``_cond``), unless it has died."""
        child, self._standby = self._standby, None
        if child is None or child.proc.poll() is None:
            return child
        log.warning(
            "standby weights process %s had exited (%s); starting a new one",
            child.proc.pid,
            exit_description(child.proc.returncode),
        )
        _discard(child)
        return None

    def _refill_standby(self) -> None:
        """Start a standby child if one is wanted and missing (caller holds ``_cond``)."""
        if self.warm_up is None or self._closed or self._standby is not None:
            return
        try:
            self._standby = self._spawn(self.warm_up)
        except OSError as exc:  # out of processes or memory: jobs still start their own
            log.warning("cannot start a standby weights process: %s", exc)

    def _run(self, spec: dict[str, Any], progress: ProgressFn | None) -> bytes:
        with self._cond:
            if self._closed:  # close() ran while this job took its slot
                raise WeightsProcessError("the server is shutting down; the job did not run")
            child = self._take_standby() or self._spawn(None)
            proc, messages = child.proc, child.messages
            self._running[id(proc)] = proc
        timer = None
        if self.timeout is not None:
            timer = threading.Timer(self.timeout, _kill_quietly, args=(proc,))
            timer.daemon = True
            timer.start()
        try:
            assert proc.stdin is not None
            with contextlib.suppress(OSError):  # it died at once: its exit code says more
                _write_frame(proc.stdin, spec)  # stdin then stays open: the lifeline
            try:
                return self._collect(proc, messages, progress)
            except WeightsProcessError as exc:
                if timer is not None and timer.finished.is_set() and not self._closed:
                    raise WeightsProcessError(
                        f"weights process stopped after {self.timeout:g} s (weights_timeout): "
                        "the face is too large or degenerate to finish; check the mesh, or "
                        "raise weights_timeout"
                    ) from exc
                raise
        finally:
            if timer is not None:
                timer.cancel()
            messages.close()
            self._reap(proc)
            self.last_exit_code = proc.returncode
            with self._cond:
                del self._running[id(proc)]
                self._cond.notify_all()
                self._refill_standby()

    def _collect(
        self, proc: subprocess.Popen[bytes], messages: IO[bytes], progress: ProgressFn | None
    ) -> bytes:
        while (message := _read_frame(messages)) is not None:
            kind = message[0]
            if kind == "progress":
                if progress is not None:
                    progress(message[1], message[2], message[3])
            elif kind == "log":
                _emit_child_record(message[1])
            elif kind == "result":
                data: bytes = message[1]
                return data
            elif kind == "error":
                _, type_name, text, child_traceback = message
                error = rebuild_error(type_name, text, child_traceback)
                # A server error is the user's to fix and says so; anything else is ours,
                # and its traceback is what a bug report needs.
                level = logging.WARNING if isinstance(error, RemoteError) else logging.DEBUG
                log.log(level, "weights process %s raised:\n%s", proc.pid, child_traceback)
                raise error
        try:
            code: int | None = proc.wait(EXIT_WAIT)
        except subprocess.TimeoutExpired:
            code = None
        if self._closed:
            raise WeightsProcessError(f"the server is shutting down; {exit_description(code)}")
        raise WeightsProcessError(exit_description(code))

    def _reap(self, proc: subprocess.Popen[bytes]) -> None:
        """Close the lifeline (a child still running exits) and wait for the child."""
        if proc.stdin is not None:
            with contextlib.suppress(OSError):
                proc.stdin.close()
        try:
            proc.wait(EXIT_WAIT)
        except subprocess.TimeoutExpired:
            log.warning("weights process %s did not exit; killing it", proc.pid)
            proc.kill()
            proc.wait()

    def close(self, timeout: float = EXIT_WAIT) -> None:
        """Fail the waiting jobs, SIGTERM the running children, and wait (SIGKILL after
        ``timeout`` s) until their jobs' threads have reaped every one."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
            running = list(self._running.values())
            standby, self._standby = self._standby, None
        if standby is not None:
            _signal(standby.proc, signal.SIGTERM)
            _discard(standby)
        if running:
            log.info("stopping %d weights process(es)", len(running))
        for proc in running:
            _signal(proc, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._running and self._cond.wait(max(0.0, deadline - time.monotonic())):
                pass
            stubborn = list(self._running.values())
        for proc in stubborn:
            _signal(proc, signal.SIGKILL)
        with self._cond:
            self._cond.wait_for(lambda: not self._running, EXIT_WAIT)

    def __enter__(self) -> WeightsProcesses:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_CHILD_COMMAND = "from server.loading.weights_process import child_main; child_main()"


def _discard(child: _Child) -> None:
    """Close an idle child's pipes and reap it (it exits on its lifeline's EOF)."""
    child.messages.close()
    if child.proc.stdin is not None:
        with contextlib.suppress(OSError):
            child.proc.stdin.close()
    try:
        child.proc.wait(EXIT_WAIT)
    except subprocess.TimeoutExpired:
        child.proc.kill()
        child.proc.wait()


def _signal(proc: subprocess.Popen[bytes], sig: int) -> None:
    # Popen.send_signal polls under its own lock first, so a child its job's thread has
    # already reaped (pid possibly reused) is never signalled.
    with contextlib.suppress(OSError):
        proc.send_signal(sig)


def _emit_child_record(fields: dict[str, Any]) -> None:
    record = logging.makeLogRecord(fields)
    logger = logging.getLogger(record.name)
    if logger.isEnabledFor(record.levelno):
        logger.handle(record)


# -- jobs ----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FaceJob:
    """The files of a face and how to compute its weights."""

    mesh_path: Path
    fdp_path: Path
    mode: str = "robust"
    cache_dir: Path | None = None
    use_cache: bool = True

    def args(self) -> tuple[str, str, str, str | None, bool]:
        """The job as :func:`face_job`'s arguments (msgpack types)."""
        cache = None if self.cache_dir is None else str(self.cache_dir)
        return (str(self.mesh_path), str(self.fdp_path), self.mode, cache, self.use_cache)


@dataclass(slots=True)
class PreparedFace:
    """The heavy part of loading a face: the parsed mesh and FDP, and their weights."""

    mesh: Mesh
    fdp: Fdp
    weights: Weights
    weights_cached: bool
    seconds: dict[str, float]
    """``parse`` (mesh + FDP) and ``weights`` (computed or read from the cache)."""


def prepare_face(job: FaceJob, progress: ProgressFn | None = None) -> PreparedFace:
    """Parse the face's files and compute (or read from the cache) its weights.

    Raises :class:`~server.errors.MeshError`, :class:`~server.errors.FdpError` or
    :class:`~server.errors.WeightsError` as :meth:`server.core.face.Face.load` does.
    """
    from server.core.face import face_weights
    from server.core.fdp.model import load_fdp
    from server.core.mesh import load_mesh
    from server.core.weights.params import Mode, WeightParams

    report = progress or _no_progress
    t0 = time.perf_counter()
    report("parse", 0, 2)
    mesh = load_mesh(job.mesh_path)
    report("parse", 1, 2)
    fdp = load_fdp(job.fdp_path, mesh)
    report("parse", 2, 2)
    t1 = time.perf_counter()
    weights, cached = face_weights(
        mesh,
        fdp,
        WeightParams(Mode.parse(job.mode)),
        cache_dir=job.cache_dir,
        use_cache=job.use_cache,
        progress=progress,
    )
    seconds = {"parse": t1 - t0, "weights": time.perf_counter() - t1}
    return PreparedFace(mesh, fdp, weights, cached, seconds)


def _no_progress(stage: str, done: int, total: int) -> None:
    pass


@contextlib.contextmanager
def quiet_logger(name: str, level: int = logging.ERROR) -> Iterator[None]:
    """Records of logger ``name`` below ``level`` dropped for a while (this process only)."""
    logger = logging.getLogger(name)
    before = logger.level
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(before)


_TINY_OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"


def warm_face_job() -> None:
    """A standby child's warm-up for :func:`face_job`: the imports, trimesh's OBJ reader, and
    the weights of the demo face, so numba's compiled functions are loaded and scipy's
    graph code has run once. ~0.8 s of one core, while no upload is waiting."""
    import io

    import trimesh

    from server.core import cache  # noqa: F401 (face_job encodes with it)
    from server.core.demo.face import demo_fdp, demo_mesh
    from server.core.face import face_weights
    from server.core.weights.params import Mode, WeightParams

    trimesh.load(io.BytesIO(_TINY_OBJ), file_type="obj", process=False, maintain_order=True)
    mesh = demo_mesh()
    face_weights(mesh, demo_fdp(mesh), WeightParams(Mode.ROBUST), cache_dir=None, use_cache=False)


def face_job(
    mesh_path: str,
    fdp_path: str,
    mode: str,
    cache_dir: str | None,
    use_cache: bool,
    progress: ProgressFn | None = None,
) -> bytes:
    """:func:`prepare_face` of a :class:`FaceJob`, encoded: mesh and weights arrays. Runs in
    the child. The FDP's notes are not logged here: the parent parses the FDP again and logs
    them.
    """
    job = FaceJob(
        Path(mesh_path),
        Path(fdp_path),
        mode,
        None if cache_dir is None else Path(cache_dir),
        use_cache,
    )
    from server.core.cache import weights_arrays

    with quiet_logger("server.core.fdp.model"):
        prepared = prepare_face(job, progress)
    mesh = prepared.mesh
    arrays: dict[str, NDArray[Any]] = {
        f"w.{name}": arr for name, arr in weights_arrays(prepared.weights).items()
    }
    arrays["mesh.vertices"] = mesh.vertices
    arrays["mesh.faces"] = mesh.faces
    if mesh.uvs is not None:
        arrays["mesh.uvs"] = mesh.uvs
    names = list(mesh.submeshes)
    for i, name in enumerate(names):
        arrays[f"mesh.submesh.{i}"] = mesh.submeshes[name]
    meta = {
        "source": mesh.source,
        "submeshes": names,
        "weights_cached": prepared.weights_cached,
        "seconds": prepared.seconds,
    }
    return pack_arrays(meta, arrays)


def decode_face_job(data: bytes) -> tuple[Mesh, Weights, bool, dict[str, float]]:
    """(mesh, weights, weights_cached, child seconds) from :func:`face_job`'s bytes."""
    from server.core.cache import weights_from_arrays
    from server.core.mesh import Mesh

    meta, arrays = unpack_arrays(data)
    mesh = Mesh(
        arrays["mesh.vertices"],
        arrays["mesh.faces"],
        arrays.get("mesh.uvs"),
        {name: arrays[f"mesh.submesh.{i}"] for i, name in enumerate(meta["submeshes"])},
        str(meta["source"]),
    )
    weights = weights_from_arrays({k[2:]: v for k, v in arrays.items() if k.startswith("w.")})
    seconds = {str(k): float(v) for k, v in meta["seconds"].items()}
    return mesh, weights, bool(meta["weights_cached"]), seconds


def load_face(
    processes: WeightsProcesses | None,
    job: FaceJob,
    *,
    face_id: str,
    progress: ProgressFn | None = None,
) -> Face:
    """The face of ``job``: :func:`face_job` in a child, then the FDP and operator here.

    Blocks the calling thread (a loading thread, never the event loop). While the job waits
    for a slot, progress reports the stage ``queued``. With ``processes`` None everything
    runs in the calling thread (:meth:`Face.load <server.core.face.Face.load>`), holding the GIL
    the server's event loop needs: its progress has the stage ``weights`` only.
    """
    from server.core.face import Face
    from server.core.fdp.model import load_fdp

    if processes is None:
        t = time.perf_counter()
        face = Face.load(
            job.mesh_path,
            job.fdp_path,
            job.mode,
            job.cache_dir,
            use_cache=job.use_cache,
            face_id=face_id,
            progress=progress,
        )
        log.info(
            "face built in-thread id=%s seconds=%.2f cached=%s",
            face_id,
            time.perf_counter() - t,
            face.weights_cached,
        )
        return face

    def queued() -> None:
        if progress is not None:
            progress("queued", 0, 0)

    data = processes.run(face_job, *job.args(), progress=progress, on_queued=queued)
    t = time.perf_counter()
    mesh, weights, cached, seconds = decode_face_job(data)
    del data
    face = Face.from_parts(
        mesh,
        load_fdp(job.fdp_path, mesh),
        mode=job.mode,
        face_id=face_id,
        weights=weights,
        weights_cached=cached,
    )
    here = time.perf_counter() - t
    face.init_seconds = seconds["weights"] + here
    log.info(
        "face built id=%s parse_s=%.2f weights_s=%.2f cached=%s parent_s=%.3f",
        face_id,
        seconds["parse"],
        seconds["weights"],
        cached,
        here,
    )
    return face
