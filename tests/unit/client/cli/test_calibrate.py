"""``facecast calibrate``: tracks in, a ``facecast-semantics/1`` file with its provenance out."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from protocol.semantics import load_semantics
from server.cli.main import main
from server.core.face import Face
from tests.support.demo_takes import expression_frames, write_demo_track


@pytest.fixture(scope="module")
def tracks(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("calibrate")
    face = Face.demo(semantics="standard")
    return [
        write_demo_track(folder / f"take{i}.npz", face, expression_frames(40, seed=i))
        for i in range(2)
    ]


def test_calibrate_writes_a_semantics_with_its_provenance(
    tracks: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mine.json"
    argv = ["calibrate", "--out", str(out), "--name", "mine-1", "--iterations", "2"]
    for t in tracks:
        argv += ["--track", str(t)]
    assert main(argv) == 0
    assert "wrote the semantics 'mine-1'" in capsys.readouterr().err
    sem = load_semantics(out)
    assert sem.name == "mine-1"
    assert sem.complete_rows
    inputs = sem.provenance["inputs"]
    assert [i["name"] for i in inputs] == ["take0", "take1"]
    assert all(len(i["landmarks_sha256"]) == 64 for i in inputs)
    assert sem.provenance["params"]["iterations"] == 2
    assert "mediapipe" in sem.provenance["tracker"]
    json.loads(out.read_text(encoding="utf-8"))  # plain JSON, readable by anything


def test_calibrate_needs_takes_and_never_writes_over_them(
    tracks: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["calibrate", "--out", "x.json"]) == 1
    assert "give --track" in capsys.readouterr().err
    assert main(["calibrate", "--track", str(tracks[0]), "--out", str(tracks[0])]) == 1
    assert "choose another output" in capsys.readouterr().err
