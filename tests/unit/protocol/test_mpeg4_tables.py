"""The MPEG-4 tables in protocol/ checked against independent tables of the 68 FAPs and 84
feature points (the optional reference data, through the ``spec_dir`` fixture; skipped without
it). The conventions the tables follow are in docs/ALGORITHM.md §10."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from protocol.errors import TableError
from protocol.faps import (
    EXPRESSIONS,
    FAP_GROUPS,
    FAPS,
    LOW_LEVEL_FAPS,
    NUM_FAPS,
    VISEMES,
    Axis,
    Fapu,
    Motion,
    fap,
    fap_index,
)
from protocol.feature_points import FEATURE_POINTS, FeaturePoint, fp
from protocol.frame import Expression, FapFrame, Viseme


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh, delimiter="\t"))


def test_every_fap_matches_the_spec_table(spec_dir: Path) -> None:
    rows = _rows(spec_dir / "fap_table.tsv")
    assert len(rows) == NUM_FAPS == len(FAPS)
    for row, f in zip(rows, FAPS, strict=True):
        assert f.number == int(row["fap"])
        assert f.name == row["name"]
        assert f.fapu.value == row["fapu"]
        assert f.group == int(row["group"])
        assert f.quant_step == int(row["quant_step"])
        if f.number <= 2:
            assert f.motion is Motion.HIGH_LEVEL
            continue
        assert f.unidirectional == (row["direction"] == "uni")
        assert f.positive_motion == row["positive_motion"]
        expected_fps = [] if row["fp"] == "na" else [fp(x) for x in row["fp"].split(",")]
        assert list(f.feature_points) == expected_fps
        lo, hi = (int(x) for x in row["i_range_quantized"].split(".."))
        assert f.i_range == (lo, hi)
        lo, hi = (int(x) for x in row["p_range_quantized"].split(".."))
        assert f.p_range == (lo, hi)


@pytest.mark.parametrize(
    ("motion", "axis", "sign"),
    [
        ("down", Axis.Y, -1),
        ("up", Axis.Y, 1),
        ("left", Axis.X, 1),
        ("right", Axis.X, -1),
        ("forward", Axis.Z, 1),
    ],
)
def test_translation_directions_follow_the_face_axes(motion: str, axis: Axis, sign: int) -> None:
    translations = [
        f for f in FAPS if f.motion is Motion.TRANSLATION and f.positive_motion == motion
    ]
    assert translations
    assert all((f.axis, f.sign) == (axis, sign) for f in translations)


def test_rotations_units_and_axes() -> None:
    rotations = {f.number for f in FAPS if f.motion is Motion.ROTATION}
    assert rotations == {23, 24, 25, 26, 47, 48, 49, 50}
    assert all(fap(n).fapu is Fapu.AU for n in rotations)
    assert (fap("head_pitch").axis, fap("head_yaw").axis, fap("head_roll").axis) == (
        Axis.X,
        Axis.Y,
        Axis.Z,
    )
    # yaw is "left" for both eyes (not mirrored)
    assert fap(23).sign == fap(24).sign == 1
    assert {f.number for f in FAPS if f.motion is Motion.SCALE} == {29, 30}


def test_fapu_of_each_group_of_faps() -> None:
    by_unit: dict[Fapu, set[int]] = {}
    for f in FAPS:
        by_unit.setdefault(f.fapu, set()).add(f.number)
    assert by_unit[Fapu.IRISD] == {19, 20, 21, 22, 29, 30}
    assert by_unit[Fapu.MW] == {6, 7, 15, 43, 45, 53, 54}
    assert by_unit[Fapu.ES] == {27, 28, 37, 38, 39, 40}
    assert by_unit[Fapu.AU] == {23, 24, 25, 26, 47, 48, 49, 50}
    assert Fapu.NA not in {f.fapu for f in FAPS if f.number > 2}


def test_groups_partition_the_faps() -> None:
    numbers = [n for _, members in FAP_GROUPS.values() for n in members]
    assert sorted(numbers) == list(range(1, NUM_FAPS + 1))
    for group, (_, members) in FAP_GROUPS.items():
        assert all(fap(n).group == group for n in members)
    assert tuple(range(3, 69)) == LOW_LEVEL_FAPS


def test_fap_numbers_are_one_based_and_checked() -> None:
    assert fap_index(1) == 0
    assert fap_index(68) == 67
    assert fap("open_jaw").number == 3
    assert fap("3") is fap(3)
    for bad in (0, 69, -1, True):
        with pytest.raises(TableError, match=r"1\.\.68"):
            fap_index(bad)
    with pytest.raises(TableError, match="unknown FAP name"):
        fap("open_mouth")


def test_every_feature_point_matches_the_spec(spec_dir: Path) -> None:
    rows = _rows(spec_dir / "feature_points.tsv")
    assert len(rows) == len(FEATURE_POINTS) == 84
    for row, point in zip(rows, FEATURE_POINTS, strict=True):
        assert point == FeaturePoint.parse(row["id"])
        assert point.group == int(row["group"])
        assert point.description == row["description"]


def test_feature_points_order_numerically_not_as_strings() -> None:
    labels = [p.label for p in FEATURE_POINTS[:10]]
    assert labels == ["2.1", "2.2", "2.3", "2.4", "2.5", "2.6", "2.7", "2.8", "2.9", "2.10"]
    assert fp("2.10") > fp("2.9")
    assert sorted([fp("11.1"), fp("2.10"), fp("9.3")]) == [fp("2.10"), fp("9.3"), fp("11.1")]
    for bad in ("2", "2.x", "1.1", "2.15", "12.1"):
        with pytest.raises(TableError):
            FeaturePoint.parse(bad)


def test_left_right_pairs_agree_with_the_descriptions() -> None:
    for point in FEATURE_POINTS:
        mirror = point.mirror
        assert mirror.mirror == point
        if point.side == 0:
            assert mirror == point
            continue
        assert mirror.side == -point.side
        text = point.description.lower()
        own = "left" if point.side > 0 else "right"
        if "left" in text or "right" in text:
            assert own in text, point
        else:  # "Midpoint between FP 2.2 and 2.4 …": the sided points it names
            named = [fp(label) for label in re.findall(r"\d+\.\d+", text)]
            assert {n.side for n in named} - {0} == {point.side}, point
    # midline points: on the mirror plane of the face (docs/ALGORITHM.md §10.1)
    assert all(fp(x).side == 0 for x in ("2.1", "2.2", "2.3", "2.10", "8.1", "8.2", "9.3", "9.15"))


def test_visemes_and_expressions() -> None:
    assert len(VISEMES) == 15
    assert [v.number for v in VISEMES] == list(range(15))
    assert (VISEMES[0].name, VISEMES[1].name, VISEMES[14].name) == ("sil", "PP", "ou")
    assert EXPRESSIONS == ("neutral", "joy", "sadness", "anger", "fear", "disgust", "surprise")


def test_frame_carries_high_level_faps_as_fields() -> None:
    frame = FapFrame.from_mapping(
        {3: 512, 48: -2000}, viseme=Viseme(10, 1, 40), expression=Expression(1, 63)
    )
    assert frame.mask[[0, 1, 2, 47]].all()
    assert frame.as_mapping() == {3: 512.0, 48: -2000.0}
    assert frame.viseme is not None
    assert frame.viseme.fields() == (10, 1, 40, 0)
    with pytest.raises(TableError, match="high-level"):
        FapFrame.from_mapping({1: 3})
    with pytest.raises(TableError, match="viseme_blend"):
        Viseme(1, 2, 64)
    with pytest.raises(TableError, match="finite"):
        FapFrame.from_mapping({3: float("nan")})
