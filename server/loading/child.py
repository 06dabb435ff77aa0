"""The weights child process: it runs one job and answers on its pipe (:mod:`server.loading.pipe`).

Started by :class:`server.loading.processes.WeightsProcesses` as ``python -c "...child_main()"``;
never by hand. It sends the job's progress (throttled), its log records and its result or
error, and it exits when its lifeline (stdin) closes, so no child outlives its server.
"""

from __future__ import annotations

import contextlib
import faulthandler
import importlib
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import IO, Any

from server.loading.pipe import ProgressFn, error_message, read_frame, write_frame

log = logging.getLogger(__name__)

PROGRESS_INTERVAL = 0.05
"""Seconds between two progress messages of one stage (the page polls a few times a second)."""


class _Sender:
    """The child's message pipe, shared by the job and the log handler."""

    def __init__(self, out: IO[bytes]) -> None:
        self._out = out
        self._lock = threading.Lock()

    def send(self, message: list[Any]) -> None:
        with self._lock:
            write_frame(self._out, message)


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
    spec = read_frame(stdin)  # a standby waits here; EOF (server gone or closing): exit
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
