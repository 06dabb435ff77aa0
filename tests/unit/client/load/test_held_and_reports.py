"""The load test's verdicts and reports: the held figure is a prefix of the ramp, reports hold
no tokens, an auth refusal names the load test's own token option, and a wall-clock step
changes neither the window nor the fps nor the held verdict.

The ramp and report tests stub :func:`client.load.runner.run_step` and the server probe, so they
run no viewer and no server. The clock test runs the real worker loop against a scripted viewer
and a scripted clock: every frame and every clock reading is the test's, so nothing depends on
this machine's speed.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

import client.load.runner as loadtest
import client.load.worker as worker_module
from client.errors import ClientError, ServerRefused
from client.load.config import LoadtestConfig
from client.load.records import WorkerResult
from client.load.report import write_json
from client.load.runner import run_loadtest
from client.load.summary import step_summary
from client.load.worker import STALL_SECONDS, WorkerConfig, _worker_main, refusal_text
from server.cli.main import main

SOURCE_TOKEN = "S3CRET-src-tok"
VIEWER_TOKEN = "V1EW-viewer-tok"


def stub_step(viewers: int, held: bool) -> dict[str, Any]:
    """The parts of a step summary that :func:`run_loadtest` and the CLI read."""
    return {
        "viewers": viewers,
        "held": held,
        "warnings": [],
        "connected": viewers,
        "ever_connected": viewers,
        "failed": 0,
        "ended_early": 0,
        "dropped_connections": 0,
        "stalled": 0,
        "frames": 30 * viewers,
        "fps_median": 30.0 if held else 20.0,
        "fps_p5": 30.0 if held else 20.0,
        "latency_ms": {"p50": 1.0, "p95": 1.0, "p99": 1.0},
        "latency_basis": "source",
        "gaps_per_viewer": 0.0,
        "bytes_per_frame": 100.0,
        "workers": [],
    }


class NoProbe:
    def __init__(self, *args: object) -> None:
        pass


def run_stubbed_ramp(
    monkeypatch: pytest.MonkeyPatch, verdicts: dict[int, bool], **cfg: Any
) -> dict[str, Any]:
    async def fake_step(
        cfg: LoadtestConfig, server: Any, viewers: int, *args: Any, **kwargs: Any
    ) -> dict[str, Any]:
        return stub_step(viewers, verdicts[viewers])

    monkeypatch.setattr(loadtest, "run_step", fake_step)
    monkeypatch.setattr(loadtest, "ServerProbe", NoProbe)
    config = LoadtestConfig(url="ws://127.0.0.1:1", steps=tuple(verdicts), processes=2, **cfg)
    return asyncio.run(run_loadtest(config, lambda line: None))


# -- the held figure is the ramp's held prefix ------------------------------------


def test_a_step_held_after_a_miss_is_not_the_headline(monkeypatch: pytest.MonkeyPatch) -> None:
    verdicts = {100: True, 500: False, 1000: True, 1500: False, 2000: False, 2500: True}
    report = run_stubbed_ramp(monkeypatch, verdicts)
    # Two misses in a row end the ramp.
    assert [s["viewers"] for s in report["steps"]] == [100, 500, 1000, 1500, 2000]
    assert report["max_viewers_held"] == 100
    assert report["max_viewers_held_any"] == 1000


@pytest.mark.parametrize("steps", [(1000, 100), (5, 5), (10, 5, 5), (100, 500, 200)])
def test_a_ramp_that_is_not_strictly_ascending_is_refused(steps: tuple[int, ...]) -> None:
    shown = ",".join(str(n) for n in steps)
    with pytest.raises(ClientError, match=f"--ramp must be strictly ascending .*; got {shown}$"):
        LoadtestConfig(url="ws://127.0.0.1:1", steps=steps)


def test_the_cli_refuses_a_descending_ramp_in_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code = main(["loadtest", "--url", "ws://127.0.0.1:1", "--ramp", "10,5,5", "--seconds", "1"])
    err = capsys.readouterr().err
    assert code == 1
    assert err.splitlines() == [
        "facecast loadtest: error: --ramp must be strictly ascending viewer counts such as "
        "100,500,1000; got 10,5,5"
    ]


def test_the_summary_line_tells_the_prefix_from_a_later_pass(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    verdicts = {100: True, 500: False, 1000: True, 1500: False}
    report = run_stubbed_ramp(monkeypatch, verdicts)

    async def fake_run(cfg: LoadtestConfig, progress: Any) -> dict[str, Any]:
        return report

    monkeypatch.setattr(loadtest, "run_loadtest", fake_run)
    code = main(["loadtest", "--url", "ws://127.0.0.1:1", "--ramp", "100,500,1000,1500"])
    assert code == 0
    last = capsys.readouterr().err.splitlines()[-1]
    assert last == (
        "ws://127.0.0.1:1: most viewers held at 30 fps: 100; 1000 also held, after a step that "
        "was not"
    )


# -- no token in the report -------------------------------------------------------


def test_the_json_report_holds_no_token(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    report = run_stubbed_ramp(monkeypatch, {3: True}, token=SOURCE_TOKEN, viewer_token=VIEWER_TOKEN)
    path = tmp_path / "report.json"
    write_json(report, path)
    text = path.read_text(encoding="utf-8")
    assert SOURCE_TOKEN not in text
    assert VIEWER_TOKEN not in text
    config = json.loads(text)["config"]
    assert config["token"] == config["viewer_token"] == "***"


def test_a_report_without_tokens_says_none(monkeypatch: pytest.MonkeyPatch) -> None:
    config = run_stubbed_ramp(monkeypatch, {3: True})["config"]
    assert config["token"] is None
    assert config["viewer_token"] is None


# -- a refusal names the load test's option ---------------------------------------


def test_an_auth_refusal_names_the_load_tests_own_option() -> None:
    url = "ws://127.0.0.1:1/ws/viewer"
    refused = ServerRefused(url, "watching session 'x' needs the viewer token", close_code=1008)
    missing = refusal_text(refused, "--viewer-token", given=False)
    assert missing.endswith("needs the viewer token (give the server's token with --viewer-token)")
    assert "check --token" not in missing
    wrong = refusal_text(refused, "--viewer-token", given=True)
    assert wrong.endswith("(--viewer-token is not the one the server expects)")
    no_mesh = ServerRefused(url, "no mesh 'nosuch' on this server", close_code=1008)
    assert refusal_text(no_mesh, "--viewer-token", given=False) == (
        f"{url}: server refused the connection (close code 1008): no mesh 'nosuch' on this server"
    )


def test_the_cli_carries_the_viewer_token_and_keeps_token_for_the_source(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    seen: list[LoadtestConfig] = []

    async def fake_run(cfg: LoadtestConfig, progress: Any) -> dict[str, Any]:
        seen.append(cfg)
        return {"config": {"urls": [cfg.url]}, "steps": [], "max_viewers_held": None}

    monkeypatch.setattr(loadtest, "run_loadtest", fake_run)
    url = ["--url", "ws://127.0.0.1:1"]
    assert main(["loadtest", *url, "--token", "a" * 8, "--viewer-token", "b" * 8]) == 0
    assert main(["loadtest", *url, "--source-token", "c" * 8]) == 0
    assert (seen[0].token, seen[0].viewer_token) == ("a" * 8, "b" * 8)
    assert (seen[1].token, seen[1].viewer_token) == ("c" * 8, None)
    capsys.readouterr()


# -- durations on the monotonic clock --------------------------------------------


class Clock:
    """Both clocks of the worker module, under the test's control.

    ``monotonic`` only moves when the test advances it; ``time`` (the wall clock) is
    ``monotonic`` plus an offset the test may step, as NTP does.
    """

    def __init__(self) -> None:
        self.mono = 5000.0
        self.offset = 1.7e9

    def monotonic(self) -> float:
        return self.mono

    def time(self) -> float:
        return self.mono + self.offset


@dataclass(frozen=True)
class Update:
    """The fields of :class:`client.viewer.ViewerUpdate` the worker reads."""

    number: int
    latency: float | None
    server_latency: float | None
    received_at: float
    received_mono: float
    nbytes: int


class ScriptedViewer:
    """Stands in for :class:`client.viewer.ViewerClient`: yields what the test queues."""

    feed: asyncio.Queue[Update | None]

    def __init__(self, *args: object, **kwargs: object) -> None:
        pass

    async def connect(self) -> None:
        pass

    async def close(self) -> None:
        pass

    async def __aiter__(self) -> AsyncIterator[Update]:
        while (update := await self.feed.get()) is not None:
            yield update
            self.feed.task_done()


class Flag:
    def __init__(self) -> None:
        self.value = False

    def is_set(self) -> bool:
        return self.value


class Sink:
    def put(self, obj: Any, block: bool = True, timeout: float | None = None) -> None:
        pass


FPS = 30
WINDOW_FRAMES = 300
"""Ten seconds of frames at 30 fps, by the scripted clock."""


async def run_window(clock: Clock, steps: Sequence[tuple[int, float]]) -> WorkerResult:
    """One viewer through a 10 s window of 30 fps frames; ``steps``: (frame index, wall-clock
    step in seconds) applied just before that frame."""
    feed: asyncio.Queue[Update | None] = asyncio.Queue()
    ScriptedViewer.feed = feed
    cfg = WorkerConfig(worker=0, url="ws://127.0.0.1:1", sessions=("s",), viewers=1)
    measure, stop = Flag(), Flag()
    task = asyncio.create_task(_worker_main(cfg, Sink(), measure, stop))
    measure.value = True
    # The worker polls its events every 0.1 s of the event loop's own clock (not the scripted
    # one): after 0.3 s of it, it has seen ``measure`` and opened the window at ``clock.mono``.
    await asyncio.sleep(0.3)
    jumps = dict(steps)
    for i in range(WINDOW_FRAMES):
        clock.offset += jumps.get(i, 0.0)
        clock.mono += 1.0 / FPS
        wall = clock.time()
        await feed.put(Update(i, 0.004, None, wall, clock.mono, 1000))
        await feed.join()  # the worker counted it (and stamped it) at this clock reading
    stop.value = True
    result = await asyncio.wait_for(task, 10.0)
    return result


@pytest.mark.timeout(30)
@pytest.mark.parametrize("step_s", [0.0, -5.0, 5.0, -3600.0])
def test_a_wall_clock_step_changes_neither_fps_nor_the_verdict(
    monkeypatch: pytest.MonkeyPatch, step_s: float
) -> None:
    clock = Clock()
    monkeypatch.setattr(
        worker_module, "time", SimpleNamespace(monotonic=clock.monotonic, time=clock.time)
    )
    monkeypatch.setattr(worker_module, "ViewerClient", ScriptedViewer)
    result = asyncio.run(run_window(clock, [(WINDOW_FRAMES // 2, step_s)]))

    assert result.window_s == pytest.approx(10.0)
    assert result.fps == [pytest.approx(30.0)]
    assert result.frames == [WINDOW_FRAMES]
    # The last frame came at the window's end by the monotonic clock: not stalled.
    assert result.connected == 1
    assert result.stalled == 0
    step = step_summary(
        1, [result], LoadtestConfig(url="ws://127.0.0.1:1", steps=(1,)), {"errors": []}
    )
    assert step["held"] is True
    assert step["fps_median"] == pytest.approx(30.0)


@pytest.mark.timeout(30)
def test_a_viewer_silent_for_longer_than_the_stall_time_is_stalled_whatever_the_wall_clock(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The other side: frames stop, the wall clock steps back by as much; still a stall."""
    clock = Clock()
    monkeypatch.setattr(
        worker_module, "time", SimpleNamespace(monotonic=clock.monotonic, time=clock.time)
    )
    monkeypatch.setattr(worker_module, "ViewerClient", ScriptedViewer)

    async def scenario() -> WorkerResult:
        feed: asyncio.Queue[Update | None] = asyncio.Queue()
        ScriptedViewer.feed = feed
        cfg = WorkerConfig(worker=0, url="ws://127.0.0.1:1", sessions=("s",), viewers=1)
        measure, stop = Flag(), Flag()
        task = asyncio.create_task(_worker_main(cfg, Sink(), measure, stop))
        measure.value = True
        await asyncio.sleep(0.3)
        for i in range(FPS):
            clock.mono += 1.0 / FPS
            await feed.put(Update(i, 0.004, None, clock.time(), clock.mono, 1000))
            await feed.join()
        silence = STALL_SECONDS + 1.0
        clock.mono += silence
        clock.offset -= silence
        stop.value = True
        return await asyncio.wait_for(task, 10.0)

    result = asyncio.run(scenario())
    assert result.stalled == 1
    assert result.connected == 0
    assert result.window_s == pytest.approx(1.0 + STALL_SECONDS + 1.0)
