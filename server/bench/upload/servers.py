"""The servers ``facecast bench upload`` measures: ``facecast serve`` with a lag probe.

Each bench server is a child process (:class:`BenchServer`) running :func:`serve_main`: the
demo face and session, the given ``weights_processes`` and ``weights_standby`` and an empty
cache, plus :func:`lag_probe`, a ``PROBE_TICK`` timer on the server's own event loop that writes
how late it fired.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.bench.child import spawn_logged, stop_gracefully
from server.errors import BenchError

HOST = "127.0.0.1"
PROBE_TICK = 0.005
"""Period of the bench's lag probe in the servers (s)."""
PROBE_FLUSH = 0.1
"""The probe writes its samples to its file this often (s)."""
SERVER_START_TIMEOUT = 90.0
STOP_TIMEOUT = 15.0
MAX_UPLOAD_BYTES = 256 * 2**20

_SERVE_COMMAND = (
    "from server.bench.upload.servers import serve_main; raise SystemExit(serve_main())"
)
SERVING = "facecast serving: "


def serve_main(argv: Sequence[str] | None = None) -> int:
    """A bench server: ``python -c "...serve_main()" PROCESSES STANDBY CACHE_DIR LAG_FILE``.

    ``facecast serve`` on 127.0.0.1, port 0, with the demo face and session, the given
    ``weights_processes`` and ``weights_standby`` (0/1) and an empty cache, configured from
    nothing else (no environment, no ``facecast.toml``), plus the lag probe on its event
    loop. Prints the ``facecast serving: URL`` line once it listens; SIGINT stops it as it
    stops ``facecast serve``.
    """
    import logging

    from server.cli.serve import loop_factory
    from server.config import load_config
    from server.web.app import create_app
    from server.web.serve import FacecastServer, bind_socket, uvicorn_config
    from server.web.urls import base_url, local_host

    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 4:
        print("usage: serve_main PROCESSES STANDBY CACHE_DIR LAG_FILE", file=sys.stderr)
        return 2
    processes, standby = int(args[0]), bool(int(args[1]))
    cache_dir, lag_path = Path(args[2]), Path(args[3])
    config = load_config(
        None,
        env={},
        overrides={
            "host": HOST,
            "port": 0,
            "cache_dir": cache_dir,
            "weights_processes": processes,
            "weights_standby": standby,
            "max_upload_bytes": MAX_UPLOAD_BYTES,
            "log_level": "warning",
        },
    )
    logging.basicConfig(
        level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    app = create_app(config)

    def started(port: int) -> None:
        print(f"{SERVING}{base_url(config, local_host(config), port)}/?session=demo", flush=True)

    server = FacecastServer(uvicorn_config(app, config), app, on_started=started)
    sock = bind_socket(config)
    try:
        with asyncio.Runner(loop_factory=loop_factory(config.event_loop)) as runner:
            runner.run(_serve_probed(server, sock, lag_path))
    except KeyboardInterrupt:  # uvicorn re-raises the SIGINT it handled
        pass
    finally:
        sock.close()
    return 0 if server.started else 1


async def _serve_probed(server: Any, sock: Any, lag_path: Path) -> None:
    probe = asyncio.create_task(lag_probe(lag_path), name="bench-lag-probe")
    try:
        await server.serve(sockets=[sock])
    finally:
        probe.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await probe


async def lag_probe(path: Path, tick: float = PROBE_TICK, flush: float = PROBE_FLUSH) -> None:
    """Append ``monotonic lag`` lines (seconds) to ``path``: how late a ``tick`` timer fired.

    The stamp is when the late timer ran, on ``time.monotonic()``, which every process of
    the machine shares (Linux, macOS). Rows are written in batches every ``flush`` s: a few
    hundred bytes, buffered, which costs the loop microseconds.
    """
    rows: list[str] = []
    with path.open("w", encoding="ascii") as out:
        last = time.monotonic()
        try:
            while True:
                before = time.monotonic()
                await asyncio.sleep(tick)
                now = time.monotonic()
                rows.append(f"{now:.6f} {max(0.0, now - before - tick):.6f}\n")
                if now - last >= flush:
                    out.writelines(rows)
                    out.flush()
                    rows.clear()
                    last = now
        finally:
            out.writelines(rows)


def _child_env() -> dict[str, str]:
    """This environment with the folder holding ``server`` first on the path."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("FACECAST_")}
    here = str(Path(__file__).resolve().parents[3])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@dataclass
class BenchServer:
    """One bench server (:func:`serve_main`) as a child process."""

    mode: str
    weights_processes: int
    standby: bool
    directory: Path
    proc: subprocess.Popen[str] | None = None
    base: str = ""
    log: list[str] = field(default_factory=list)

    @property
    def lag_path(self) -> Path:
        return self.directory / "lag.txt"

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def start(self, timeout: float = SERVER_START_TIMEOUT) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        args = [
            str(self.weights_processes),
            str(int(self.standby)),
            str(self.directory / "cache"),
            str(self.lag_path),
        ]

        def serving(line: str) -> bool:
            if line.startswith(SERVING):
                self.base = line[len(SERVING) :].strip().split("/?")[0]
                return True
            return False

        self.proc = spawn_logged(
            [sys.executable, "-P", "-c", _SERVE_COMMAND, *args],  # -P: not the cwd first
            _child_env(),
            log=self.log,
            ready=serving,
            timeout=timeout,
            name=f"bench-upload-{self.mode}",
            log_limit=2000,
        )
        if not self.base:
            self.stop()
            tail = "\n".join(self.log[-20:])
            raise BenchError(f"the {self.mode} server did not start within {timeout:g} s:\n{tail}")

    def stop(self) -> int | None:
        """SIGINT (graceful), SIGKILL after ``STOP_TIMEOUT`` s; the exit code."""
        return stop_gracefully(self.proc, STOP_TIMEOUT)

    def lags(self, start: float, end: float) -> list[tuple[float, float]]:
        """(stamp, lag) of the probe's samples stamped in ``[start, end]`` (s)."""
        out = []
        with contextlib.suppress(FileNotFoundError), self.lag_path.open(encoding="ascii") as fh:
            for line in fh:
                parts = line.split()
                if len(parts) == 2:
                    stamp, lag = float(parts[0]), float(parts[1])
                    if start <= stamp <= end:
                        out.append((stamp, lag))
        return out
