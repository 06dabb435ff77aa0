"""The page's default slider ranges (client/web/src/slider_ranges.json): one per low-level
FAP, inside the FAP's standard range, with 0 on the slider's grid, twins alike, and open_jaw
far short of the standard range's chin-off-the-screen end."""

from __future__ import annotations

import json
from typing import Any

import pytest

from protocol.faps import FAPS, fap
from tests.support.paths import ROOT

RANGES = ROOT / "client" / "web" / "src" / "slider_ranges.json"


@pytest.fixture(scope="module")
def ranges() -> dict[str, Any]:
    table: dict[str, Any] = json.loads(RANGES.read_text(encoding="utf-8"))
    assert table["format"] == "facecast-slider-ranges/1"
    ranges: dict[str, Any] = table["ranges"]
    return ranges


def test_every_low_level_fap_has_a_range_inside_its_standard_range(ranges: dict[str, Any]) -> None:
    assert sorted(map(int, ranges)) == list(range(3, 69))
    for f in FAPS[2:]:
        lo, hi = ranges[str(f.number)]
        standard_lo = 0 if f.unidirectional else f.value_range[0]
        assert standard_lo <= lo <= 0 < hi <= f.value_range[1], f.name
        assert lo == (0 if f.unidirectional else -hi), f"{f.name}: neutral mid-slider"
        assert lo % f.quant_step == 0, f"{f.name}: 0 must be on the slider's grid"


def test_left_and_right_twins_share_their_range(ranges: dict[str, Any]) -> None:
    for left, right in [
        ("yaw_l_eyeball", "yaw_r_eyeball"),
        ("stretch_l_cornerlip", "stretch_r_cornerlip"),
        ("lower_t_lip_lm", "lower_t_lip_rm"),
        ("raise_l_i_eyebrow", "raise_r_i_eyebrow"),
    ]:
        assert ranges[str(fap(left).number)] == ranges[str(fap(right).number)]


def test_open_jaw_no_longer_reaches_past_the_chin(ranges: dict[str, Any]) -> None:
    lo, hi = ranges[str(fap("open_jaw").number)]
    assert lo == 0
    assert 600 <= hi < 1200, "about the widest jaw real takes show, not 3544 MNS"
    assert hi < fap("open_jaw").value_range[1] / 4
