"""Server processes the benchmarks start: output drained into a log, ready on a line, stopped
gracefully. Shared by ``bench fanout`` and ``bench upload``."""

from __future__ import annotations

import signal
import subprocess
import threading
from collections.abc import Callable, Mapping, Sequence


def spawn_logged(
    cmd: Sequence[str],
    env: Mapping[str, str],
    *,
    log: list[str],
    ready: Callable[[str], bool],
    timeout: float,
    name: str,
    log_limit: int = 5000,
) -> subprocess.Popen[str]:
    """Start ``cmd`` with stdout and stderr merged into ``log`` (at most ``log_limit`` lines)
    and wait up to ``timeout`` s for a line that ``ready`` accepts (or for the output to end).

    A thread keeps draining the output for the process's whole life, so the child never
    blocks on a full pipe. The caller checks what ``ready`` recorded to know if it started.
    """
    proc = subprocess.Popen(
        list(cmd),
        env=dict(env),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
    )
    started = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        with proc.stdout:  # closed at the end of the output: the pipe is this thread's
            for line in proc.stdout:
                if len(log) < log_limit:
                    log.append(line.rstrip())
                if not started.is_set() and ready(line):
                    started.set()
        started.set()

    threading.Thread(target=pump, name=name, daemon=True).start()
    started.wait(timeout)
    return proc


def stop_gracefully(proc: subprocess.Popen[str] | None, grace: float) -> int | None:
    """SIGINT, then SIGKILL after ``grace`` s; the exit code (None: never started)."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    return proc.returncode
