"""Benchmark outputs: paths checked before any work, stdout first, goals evaluated in JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.bench import codec as bench_codec
from server.bench.deform import GOALS, deform_goals
from server.cli.main import main


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "codec", "--quick", "--json", "{missing}/x.json"],
        ["bench", "all", "--quick", "--only", "codec", "--json", "{missing}/x.json"],
        ["bench", "fanout", "--quick", "--json", "{missing}/x.json"],
        ["bench", "upload", "--quick", "--json", "{tmp}"],
        ["bench", "fidelity", "--plot", "{missing}/f.png"],
    ],
)
def test_an_unwritable_output_fails_before_the_run(
    argv: list[str],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def must_not_run(*_args: object) -> dict[str, object]:
        raise AssertionError("the benchmark ran although its output cannot be written")

    monkeypatch.setattr(bench_codec, "run", must_not_run)
    args = [a.format(missing=tmp_path / "no-such-folder", tmp=tmp_path) for a in argv]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "does not exist" in err or "is a directory" in err
    assert err.count("\n") == 1  # one line, no traceback


def test_skip_and_only_take_benchmark_names(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["bench", "all", "--skip", "fanuot"])  # a typo must not run the 8-minute one
    assert "invalid choice: 'fanuot'" in capsys.readouterr().err


def test_the_report_reaches_stdout_even_when_its_file_cannot_be_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from server.cli import bench as cli_bench

    out = tmp_path / "report.json"

    def disk_full(*_args: object, **_kwargs: object) -> int:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Path, "write_text", disk_full)
    with pytest.raises(OSError, match="No space"):
        cli_bench.write_report({"figure": 1}, str(out))
    assert json.loads(capsys.readouterr().out) == {"figure": 1}


def test_deform_goals_are_judged_from_the_rows() -> None:
    rows = [
        {"mesh": "demo", "init_ms": 12.0, "cached_load_ms": 3.0, "ratio": 7.0},
        {"mesh": "demo_100k", "init_ms": 2500.0, "cached_load_ms": 20.0, "ratio": 2.9},
    ]
    goals = {(g["mesh"], g["key"]): g for g in deform_goals(rows)}
    assert len(goals) == len(GOALS)
    assert goals[("demo", "init_ms")]["met"] is True
    assert goals[("demo_100k", "init_ms")]["met"] is False
    assert goals[("demo_100k", "ratio")]["met"] is True
    assert goals[("demo_1000k", "ratio")]["met"] is None  # not run (--quick)
