"""Child processes for a face's heavy loading, so the server's event loop keeps running.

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
* the result: bytes, which the job function encodes (``pack_arrays``: metadata and raw
  arrays), or the exception it raised. A server error (``MeshError``, ``FdpError``,
  ``WeightsError``, ...) comes back as the same type with the same message; any other
  exception comes back as a :class:`RemoteError` that names its type. A child that dies
  without answering (killed, segfault, out of memory) gives a
  :class:`WeightsProcessError` with its exit code.

The child's stdin is its lifeline: after the job, the parent writes nothing more to it, and
when the parent closes it or dies the child exits, so no child outlives its server.
:meth:`WeightsProcesses.close` (at server shutdown) terminates the running children and
fails the jobs still waiting.

An upload's job and its parent half are :mod:`server.loading.face_jobs`; the messages on the
pipe are :mod:`server.loading.pipe`; the child is :mod:`server.loading.child`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from server.loading.pipe import (
    ProgressFn,
    RemoteError,
    WeightsProcessError,
    exit_description,
    read_frame,
    rebuild_error,
    write_frame,
)

log = logging.getLogger(__name__)

CHILD_NICENESS = 5
"""Added to a child's nice value: on a busy machine the live sessions get the CPU first."""
EXIT_WAIT = 5.0
"""Seconds a child has to exit after it answered (or was told to stop) before it is killed."""


def _kill_quietly(proc: subprocess.Popen[bytes]) -> None:
    with contextlib.suppress(OSError):
        proc.kill()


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
                write_frame(proc.stdin, spec)  # stdin then stays open: the lifeline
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
        while (message := read_frame(messages)) is not None:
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


_CHILD_COMMAND = "from server.loading.child import child_main; child_main()"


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
