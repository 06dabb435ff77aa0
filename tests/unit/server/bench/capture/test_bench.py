"""``facecast bench capture`` on takes with ground truth (the demo face deformed by FAPs)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from server.bench.capture.bench import run
from server.cli.main import main
from server.core.face import Face
from server.errors import BenchError
from tests.support.demo_takes import expression_frames, write_demo_track


@pytest.fixture(scope="module")
def tracks(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("capture")
    face = Face.demo()
    return [
        write_demo_track(folder / f"demo{i}.npz", face, expression_frames(30, seed=i))
        for i in range(3)
    ]


def _args(**given: object) -> argparse.Namespace:
    base: dict[str, object] = {"track": [], "check_track": [], "takes": None, "plot": None}
    return argparse.Namespace(**{**base, **given})


def test_every_take_gets_every_column_and_the_goal(tracks: list[Path], tmp_path: Path) -> None:
    plot = tmp_path / "capture.png"
    report = run(
        _args(track=[str(t) for t in tracks[:2]], check_track=[str(tracks[2])], plot=str(plot))
    )
    assert plot.stat().st_size > 1000
    rows = {r["take"]: r for r in report["takes"]}
    assert set(rows) == {"demo0", "demo1", "demo2"}
    assert rows["demo2"]["role"] == "check"
    for r in rows.values():
        columns = r["columns"]
        assert {"default", "standard", "today", "full_fp_motion", "fap_vertex_map_today"} <= set(
            columns
        )
        assert set(columns["default"]["regions"]) >= {"lips", "eyes"}
        # the takes were made by the default face: its tracker reproduces them
        assert columns["default"]["motion_captured"] > 0.6
        assert columns["default"]["motion_captured"] > columns["today"]["motion_captured"]
    assert "loto" in rows["demo0"]["columns"]  # another fit take to calibrate on
    assert "loto" in rows["demo2"]["columns"]  # check takes are scored on both fit takes' fit
    goal = report["goal"]
    assert goal["check_takes_default"] == [rows["demo2"]["columns"]["default"]["motion_captured"]]
    assert report["default_semantics"]["name"] == "calibrated"
    json.dumps(report)


def test_without_takes_the_bench_says_what_to_pass() -> None:
    with pytest.raises(BenchError, match="--takes all"):
        run(_args())


def test_the_command_writes_its_json(
    tracks: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "capture.json"
    assert main(["bench", "capture", "--track", str(tracks[0]), "--json", str(out)]) == 0
    report = json.loads(out.read_text(encoding="utf-8"))
    assert [r["take"] for r in report["takes"]] == ["demo0"]
    assert "loto" not in report["takes"][0]["columns"]  # one take: nothing to leave out
    assert "default" in capsys.readouterr().err
