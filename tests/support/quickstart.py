"""The README's quick start as a newcomer runs it: its steps, their commands and the addresses
they open, read from README.md itself, and a runner that executes the commands on loopback.

A step is a ``### N. Title`` heading under ``## Quick start``; its commands are the lines of its
``sh`` blocks, and the addresses it opens are the ``http://127.0.0.1:PORT/…`` it names. The
runner changes only what a test must: the ports the README uses become free ones, the repository's
own paths become absolute (commands run in a scratch folder, where their outputs land), the
weights cache is a scratch one, a generated token is a fixed one, and a server the README binds to
every address binds to 127.0.0.1. Everything else runs as printed, ``make demo`` included.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from tests.support.paths import ROOT

README = ROOT / "README.md"
SOURCE_TOKEN = "quickstart-source"
"""What the README's ``$(openssl rand -hex 16)`` becomes."""
DEFAULT_PORT = 8765
"""The port the README's commands use when they name none (``facecast serve``'s default)."""

_STEP = re.compile(r"^### (\d+)\. (.+)$", re.MULTILINE)
_BLOCK = re.compile(r"```sh\n(.*?)```", re.DOTALL)
_URL = re.compile(r"http://127\.0\.0\.1:(\d+)/[^\s`)]*")
_SECRET = re.compile(r"^([A-Z_]+)=\$\(openssl rand -hex 16\)")
_PORT = re.compile(r"(?<=:)\d{4,5}\b|(?<=--port )\d+|(?<=PORT=)\d+")


@dataclass(frozen=True)
class Step:
    """One numbered step of the quick start: its commands and the addresses it opens."""

    number: int
    title: str
    commands: tuple[str, ...]
    urls: tuple[str, ...]
    text: str


def quickstart_steps(readme: Path = README) -> dict[int, Step]:
    """The README's numbered quick-start steps, by number."""
    text = readme.read_text(encoding="utf-8")
    section = text.split("\n## Quick start\n", 1)[1].split("\n## ", 1)[0]
    steps: dict[int, Step] = {}
    for head in _STEP.finditer(section):
        rest = section[head.end() :]
        body = rest[: rest.find("\n### ")] if "\n### " in rest else rest
        commands = tuple(
            line.strip()
            for block in _BLOCK.findall(body)
            for line in block.splitlines()
            if line.strip() and not line.lstrip().startswith("#")
        )
        prose = _BLOCK.sub("", body)
        urls = tuple(m.group(0) for m in _URL.finditer(prose))
        steps[int(head.group(1))] = Step(int(head.group(1)), head.group(2), commands, urls, body)
    return steps


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def facecast_command() -> list[str]:
    """How the suite runs ``.venv/bin/facecast``: that script when it exists, else this
    interpreter on the same entry point (a venv made another way)."""
    script = ROOT / ".venv" / "bin" / "facecast"
    return [str(script)] if script.exists() else [sys.executable, "-m", "server.cli.main"]


@dataclass
class Job:
    """A command running in the background, its output collected line by line."""

    argv: list[str]
    proc: subprocess.Popen[str]
    log: list[str] = field(default_factory=list)
    url: str | None = None
    ready: threading.Event = field(default_factory=threading.Event)

    def tail(self, n: int = 30) -> str:
        return "\n".join(self.log[-n:])


@dataclass
class Newcomer:
    """Runs README commands the way a user in a terminal would, on loopback only."""

    workdir: Path
    cache: Path
    ports: dict[int, int] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)
    """Environment every command gets on top of this process's."""
    shell: dict[str, str] = field(default_factory=dict)
    """Shell variables earlier lines set (see :meth:`define`)."""
    jobs: list[Job] = field(default_factory=list)

    def port(self, readme_port: int) -> int:
        if readme_port not in self.ports:
            self.ports[readme_port] = free_port()
        return self.ports[readme_port]

    def localise(self, text: str) -> str:
        """``text`` with the README's ports replaced by this run's."""
        return _PORT.sub(lambda m: str(self.port(int(m.group(0)))), text)

    def define(self, line: str) -> None:
        """Take a README line that makes a secret into a shell variable (``TOKEN=$(openssl
        rand -hex 16); echo …``): later lines get :data:`SOURCE_TOKEN` for ``$TOKEN``."""
        match = _SECRET.match(line)
        if match is None:
            raise AssertionError(f"not a line that makes a secret: {line!r}")
        self.shell[match.group(1)] = SOURCE_TOKEN

    def argv(self, line: str) -> tuple[list[str], dict[str, str]]:
        """The argument list and extra environment of one README command line."""
        line = self.localise(line).replace("$(openssl rand -hex 16)", SOURCE_TOKEN)
        for name, value in self.shell.items():
            line = line.replace(f'"${name}"', value).replace(f"${name}", value)
        # Loopback only: "the network" is this machine's, which a browser reaches by a name
        # (tests/browser/test_remote_capture.py's friend.test).
        words = shlex.split(line.replace("--host 0.0.0.0", "--host 127.0.0.1"))
        env: dict[str, str] = {}
        while words and re.fullmatch(r"[A-Z_]+=\S*", words[0]):
            key, value = words.pop(0).split("=", 1)
            env[key] = value
        if words[:2] == ["make", "demo"]:
            port = env.pop("PORT", str(self.port(DEFAULT_PORT)))
            return ["make", "-C", str(ROOT), "demo", f"PORT={port}"], env
        if words and words[0] == ".venv/bin/facecast":
            words = [*facecast_command(), *words[1:]]
            words = [self._path(w) for w in words]
            if "serve" in words and "--port" not in words:
                words += ["--port", str(self.port(DEFAULT_PORT))]
            if "replay" in words and "--url" not in words:
                words += ["--url", f"ws://127.0.0.1:{self.port(DEFAULT_PORT)}"]
        return words, env

    def _path(self, word: str) -> str:
        if word.startswith("~/"):
            return os.path.expanduser(word)
        if word.startswith("docs/"):
            return str(ROOT / word)
        return word

    def environment(self, extra: dict[str, str]) -> dict[str, str]:
        env = {
            **os.environ,
            "PYTHONUNBUFFERED": "1",
            "FACECAST_CACHE_DIR": str(self.cache),
            "FACECAST_TLS_DIR": str(self.cache / "tls"),
            **self.env,
        }
        env.pop("FACECAST_CONFIG", None)
        return {**env, **extra}

    def run(self, line: str, timeout: float) -> str:
        """Run a command to its end; its output (stdout and stderr). Fails on a non-zero exit."""
        argv, extra = self.argv(line)
        done = subprocess.run(
            argv,
            cwd=self.workdir,
            env=self.environment(extra),
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        output = done.stdout + done.stderr
        if done.returncode != 0:
            raise AssertionError(f"README command failed ({done.returncode}): {line}\n{output}")
        return output

    def start(self, line: str) -> Job:
        """Start a long-running command (a server, a looping replay) in the background."""
        argv, extra = self.argv(line)
        proc = subprocess.Popen(
            argv,
            cwd=self.workdir,
            env=self.environment(extra),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,  # make's child server is stopped with it
        )
        job = Job(argv, proc)
        threading.Thread(target=self._read, args=(job,), daemon=True).start()
        self.jobs.append(job)
        return job

    @staticmethod
    def _read(job: Job) -> None:
        assert job.proc.stdout is not None
        with job.proc.stdout:
            for raw in job.proc.stdout:
                line = raw.rstrip("\n")
                job.log.append(line)
                if line.startswith("facecast serving: ") and job.url is None:
                    job.url = line.split(": ", 1)[1].strip()
                    job.ready.set()

    def serve(self, line: str, timeout: float = 120.0) -> Job:
        """Start a server command and wait until it prints its address."""
        job = self.start(line)
        deadline = time.monotonic() + timeout
        while not job.ready.wait(0.2):
            if job.proc.poll() is not None or time.monotonic() > deadline:
                self.stop(job)
                raise AssertionError(f"{line!r} never printed its address:\n{job.tail()}")
        return job

    def wait_said(self, job: Job, text: str, timeout: float = 20.0) -> str:
        """Wait until ``job`` has printed a line containing ``text``; all it printed so far."""
        deadline, pause = time.monotonic() + timeout, threading.Event()
        while not any(text in line for line in job.log):
            if job.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"{job.argv[:3]} never said {text!r}:\n{job.tail()}")
            pause.wait(0.1)
        return "\n".join(job.log)

    def stop(self, job: Job) -> None:
        if job.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(job.proc.pid, signal.SIGINT)
            try:
                job.proc.wait(20)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(job.proc.pid, signal.SIGKILL)
                job.proc.wait(5)

    def close(self) -> None:
        for job in reversed(self.jobs):
            self.stop(job)
        self.jobs.clear()


@contextlib.contextmanager
def newcomer(workdir: Path, cache: Path) -> Iterator[Newcomer]:
    """A :class:`Newcomer` whose background jobs are all stopped at the end."""
    user = Newcomer(workdir, cache)
    try:
        yield user
    finally:
        user.close()
