"""``facecast track``: the command end to end, through the composition root."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from protocol.fapfile.reader import read_fap
from server.cli.main import main


def test_track_mediapipe_writes_a_readable_fap_file(
    realdata: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "take.fap"
    src = realdata / "tracks" / "single_face_mediapipe478.npz"
    assert main(["track", "mediapipe", str(src), "--out", str(out), "--method", "linear"]) == 0
    err = capsys.readouterr().err
    assert "tracking: 72/72 frames" in err
    assert "neutral frame" in err
    assert "head motion: linear" in err
    fap = read_fap(out.read_text(), str(out), strict=True)
    assert len(fap.frames) == 72
    assert fap.fps == 30.0
    assert fap.header.name == "single_face_mediapipe478"
    values = np.array([f.values for f in fap.frames])
    assert np.array_equal(values, np.rint(values))  # integers in the file
    assert values[:, 18].max() > 400  # the blink is in the file


def test_track_neutral_option_and_stdout(
    realdata: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = realdata / "tracks" / "OpenFace_Test.csv"
    assert main(["track", "openface", str(src), "--neutral", "3", "--out", "-", "--fps", "25"]) == 0
    captured = capsys.readouterr()
    fap = read_fap(captured.out, "<stdout>", strict=True)
    assert fap.fps == 25.0
    assert not fap.frames[3].values.any()
    assert "neutral frame 3 (given)" in captured.err


def test_track_errors_are_one_clear_line(
    realdata: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    c3d = realdata / "c3d" / "LeftFoot-marche01.c3d"
    mapping = tmp_path / "map.json"
    mapping.write_text('{"markers": {"LIPL": "8.3"}, "head": ["A", "B", "C"]}')
    assert (
        main(["track", "c3d", str(c3d), "--map", str(mapping), "--out", str(tmp_path / "x")]) == 1
    )
    assert "no marker points" in capsys.readouterr().err
    src = realdata / "tracks" / "OpenFace_Test.csv"
    assert main(["track", "openface", str(src), "--url", "ws://127.0.0.1:9"]) == 1
    assert "--session" in capsys.readouterr().err
    assert main(["track", "openface", str(src), "--neutral", "500", "--out", "-"]) == 1
    assert "outside the track's frames 0..99" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


class _FakeSource:
    """Stands in for client.source.SourceClient: records what would go on the wire."""

    instances: ClassVar[list[_FakeSource]] = []

    def __init__(self, url: str, session: str, token: str | None = None, fps: float = 30.0):
        self.url, self.session, self.token, self.fps = url, session, token, fps
        self.frames: list[object] = []
        _FakeSource.instances.append(self)

    async def __aenter__(self) -> _FakeSource:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    async def send(self, frame: object) -> bool:
        self.frames.append(frame)
        return True


def test_track_streams_live_at_capture_timing(
    realdata: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import client.sessions
    import client.source

    monkeypatch.setattr(client.source, "SourceClient", _FakeSource)
    monkeypatch.setattr(client.sessions, "fetch_sessions", lambda *args: [])  # the server is up
    _FakeSource.instances.clear()
    src = realdata / "tracks" / "OpenFace_Test.csv"  # 100 frames 1 ms apart: a 0.1 s stream
    argv = ["track", "openface", str(src), "--url", "ws://h:1", "--session", "s1", "--token", "t"]
    assert main(argv) == 0
    (fake,) = _FakeSource.instances
    assert (fake.url, fake.session, fake.token) == ("ws://h:1", "s1", "t")
    assert fake.fps == 240.0  # 1000 fps announced as the protocol's maximum
    assert len(fake.frames) == 100
    numbers = [f.number for f in fake.frames]  # type: ignore[attr-defined]
    assert numbers == list(range(100))
    assert all(f.timestamp is None for f in fake.frames)  # type: ignore[attr-defined]
    assert "sent 100 of 100 frames" in capsys.readouterr().err
