"""Measured frame rates: the tracker rounds them sensibly, and the .fap header gets an integer."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from client.errors import TrackingError
from client.tracking.sources import measured_fps, nominal_fps, read_openface
from server.cli.main import main

NTSC = 30000 / 1001


@pytest.mark.parametrize(
    ("rate", "nominal"),
    [
        (999.9999999999991, 1000.0),  # 1 / 0.001 as numpy computes it
        (30.0, 30.0),
        (30.012, 30.0),  # within 0.05 %
        (29.96, NTSC),
        (29.97, NTSC),  # NTSC is a real rate, not 30
        (59.94, 2 * NTSC),
        (23.976, 24000 / 1001),
        (29.9, 29.9),  # neither: kept to 3 decimals
        (12.34567, 12.346),
        (0.5, 0.5),
    ],
)
def test_nominal_fps(rate: float, nominal: float) -> None:
    assert nominal_fps(rate) == pytest.approx(nominal, rel=1e-12)


@pytest.mark.parametrize("rate", [0.0, -30.0, float("nan"), float("inf")])
def test_nominal_fps_refuses_non_rates(rate: float) -> None:
    with pytest.raises(TrackingError, match="frame rate"):
        nominal_fps(rate)


@pytest.mark.parametrize("rate", [30.0, NTSC, 25.0, 60.0])
def test_millisecond_timestamps_give_the_nominal_rate(rate: float) -> None:
    # OpenFace prints times to the ms: single intervals are 33 or 34 ms at 30 fps.
    times = np.round(np.arange(90) / rate, 3)
    assert measured_fps(times) == pytest.approx(rate, rel=1e-12)


def test_dropped_frames_fall_back_to_the_median_interval() -> None:
    times = np.delete(np.arange(60) / 30.0, [10, 11, 12, 40])
    assert measured_fps(times) == 30.0
    assert measured_fps(np.array([0.0])) is None
    assert measured_fps(np.array([0.0, 0.0, np.nan])) is None


def test_openface_track_rate_is_nominal(realdata: Path) -> None:
    track = read_openface(realdata / "tracks" / "OpenFace_Test.csv")
    assert track.fps == 1000.0  # its timestamps step by 1 ms; 1/median gave 999.9999999999991


def _greta_ints(header: str) -> tuple[int, int]:
    """fps and frame count as old Greta's ``fscanf("%s %d %d")`` after the version reads them."""
    m = re.match(r"\s*\S+\s+\S+\s+([+-]?\d+)(\s+([+-]?\d+))?", header)
    assert m is not None, header
    return int(m.group(1)), int(m.group(3) or 0)


def test_track_command_writes_an_integer_rate_old_greta_reads(
    realdata: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = realdata / "tracks" / "OpenFace_Test.csv"
    out = tmp_path / "of.fap"
    assert main(["track", "openface", str(src), "--out", str(out)]) == 0
    header = out.read_text().splitlines()[0]
    assert header == "2.1 OpenFace_Test 1000 100"
    assert _greta_ints(header) == (1000, 100)
    assert "note:" not in capsys.readouterr().err  # 1000 needed no rounding

    assert main(["track", "openface", str(src), "--out", str(out), "--fps", "29.97"]) == 0
    header = out.read_text().splitlines()[0]
    assert _greta_ints(header) == (30, 100)
    err = capsys.readouterr().err
    assert "note: frame rate 29.97 written as 30" in err
