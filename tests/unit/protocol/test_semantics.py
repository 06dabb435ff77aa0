"""FAP semantics: the standard one, the file format, folding into a face's FAP rows."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from protocol.faps import FAPS, NUM_FAPS, Fapu, fap
from protocol.feature_points import FeaturePoint
from protocol.semantics import (
    TRANSLATION_FAPS,
    FapSemantics,
    SemanticsError,
    fap_rows,
    fap_units,
    load_semantics,
    resolve_semantics,
    semantics_from_json,
    semantics_to_json,
    shipped_semantics,
    standard_semantics,
)

FP = FeaturePoint.parse
UNITS = {Fapu.MNS: 0.002, Fapu.MW: 0.005, Fapu.ES: 0.006, Fapu.ENS: 0.0045, Fapu.IRISD: 0.0007}


def test_standard_semantics_moves_each_faps_own_point_along_its_axis() -> None:
    std = standard_semantics()
    assert std.is_standard
    assert not std.complete_rows
    for n in TRANSLATION_FAPS:
        f = fap(n)
        assert f.feature_point is not None
        assert f.axis is not None
        row = std.row_of(f.feature_point)
        assert row is not None
        column = np.zeros(3)
        column[int(f.axis)] = f.sign
        np.testing.assert_array_equal(row[:, n - 1], column)
        others = [p for p in std.points if p != f.feature_point]
        assert all(not np.any(std.row_of(p)[:, n - 1]) for p in others)  # type: ignore[index]


def test_rotations_and_high_level_faps_have_no_coefficients() -> None:
    assert not {1, 2, 23, 24, 25, 26, 29, 30, 47, 48, 49, 50} & set(TRANSLATION_FAPS)
    assert np.all(standard_semantics().coefficients[:, :, [47, 48, 49]] == 0)


def test_fap_units_follow_each_faps_fapu() -> None:
    units = fap_units({Fapu.MNS: 0.002})
    assert units[2] == 0.002  # FAP 3 open_jaw is in MNS
    assert np.isnan(units[5])  # FAP 6 is in MW, not given
    assert np.isnan(units[47])  # head pitch: a rotation


def _semantics(complete: bool = True) -> FapSemantics:
    """FAP 3 moves 2.1 down and 2.10 down and forward; 2.10 is also a link follower."""
    coef = np.zeros((2, 3, NUM_FAPS))
    coef[0, 1, 2] = -0.5
    coef[1, :, 2] = (0.0, -0.25, 0.125)
    return FapSemantics("test-1", (FP("2.1"), FP("2.10")), coef, complete_rows=complete)


def test_listed_points_take_the_semantics_rows_times_the_faps_unit() -> None:
    points = (FP("2.1"), FP("2.10"), FP("8.3"))
    rows = fap_rows(_semantics(), points, UNITS).reshape(3, 3, NUM_FAPS)
    np.testing.assert_allclose(rows[0, :, 2], [0.0, -0.5 * 0.002, 0.0])
    np.testing.assert_allclose(rows[1, :, 2], [0.0, -0.25 * 0.002, 0.125 * 0.002])
    # 8.3 is not listed: the standard row (FAP 53 moves it along +x in MW)
    assert rows[2, 0, 52] == pytest.approx(0.005)
    assert not np.any(rows[2, :, 2])


def test_links_add_only_to_points_a_complete_semantics_does_not_list() -> None:
    points = (FP("2.1"), FP("2.10"), FP("2.11"))
    links = {FP("2.10"): (FP("2.1"), (1.0, 1.0, 1.0)), FP("2.11"): (FP("2.1"), (0.5, 0.5, 1.0))}
    rows = fap_rows(_semantics(), points, UNITS, links=links).reshape(3, 3, NUM_FAPS)
    np.testing.assert_allclose(rows[1, :, 2], [0.0, -0.25 * 0.002, 0.125 * 0.002])
    np.testing.assert_allclose(rows[2, :, 2], [0.0, 0.5 * -0.5 * 0.002, 0.0])
    partial = fap_rows(_semantics(False), points, UNITS, links=links).reshape(3, 3, NUM_FAPS)
    np.testing.assert_allclose(partial[1, :, 2], [0.0, -0.75 * 0.002, 0.125 * 0.002])


def test_masks_keep_points_to_their_control_axes() -> None:
    points = (FP("2.1"), FP("2.10"))
    masks = np.array([[True, True, True], [True, True, False]])
    rows = fap_rows(_semantics(), points, UNITS, masks=masks).reshape(2, 3, NUM_FAPS)
    assert rows[1, 2, 2] == 0.0
    assert rows[1, 1, 2] == pytest.approx(-0.25 * 0.002)


def test_a_missing_unit_silences_its_faps() -> None:
    rows = fap_rows(standard_semantics(), (FP("2.1"),), {Fapu.MW: 0.005})
    assert not np.any(rows[:, 2])  # open_jaw needs MNS
    assert rows[0, 14] == pytest.approx(-0.005)  # shift_jaw is in MW


def test_the_file_format_round_trips() -> None:
    sem = _semantics()
    text = json.dumps(semantics_to_json(sem))
    back = semantics_from_json(json.loads(text))
    assert back.name == sem.name
    assert back.points == sem.points
    assert back.complete_rows
    np.testing.assert_array_equal(back.coefficients, sem.coefficients)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"format": "other/1"}, "facecast-semantics/1"),
        ({"name": "bad name!"}, "A-Za-z0-9"),
        ({"points": {"2.1": {"48": [0, 0, 1]}}}, "FAP 48 is not a translation"),
        ({"points": {"2.1": {"three": [0, 0, 1]}}}, "not a FAP number"),
        ({"points": {"2.1": {"3": [0, 1]}}}, r"expected \[x, y, z\]"),
        ({"points": {"2.1": {"3": [0, 1, 1e9]}}}, "FAPU per FAPU"),
        ({"points": {"2.1": {"3": [0, True, 0]}}}, "not a finite number"),
        ({"points": {"12.1": {"3": [0, 1, 0]}}}, r"points\['12.1'\]"),
        ({"points": []}, "'points' must map"),
    ],
)
def test_bad_files_say_what_to_fix(change: dict[str, object], match: str) -> None:
    obj = {**semantics_to_json(_semantics()), **change}
    with pytest.raises(SemanticsError, match=match):
        semantics_from_json(obj, "bad.json")


def test_load_semantics_reports_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(SemanticsError, match="cannot read"):
        load_semantics(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json", encoding="utf-8")
    with pytest.raises(SemanticsError, match=r"bad.json:1: not valid JSON"):
        load_semantics(bad)


def test_resolve_semantics_by_name_or_file(tmp_path: Path) -> None:
    assert resolve_semantics("standard").is_standard
    assert resolve_semantics(None).name == "calibrated"
    assert resolve_semantics("calibrated") is shipped_semantics()
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(semantics_to_json(_semantics())), encoding="utf-8")
    assert resolve_semantics(str(path)).name == "test-1"
    with pytest.raises(SemanticsError, match="not 'calibrated', 'standard' or an existing"):
        resolve_semantics(str(tmp_path / "nope.json"))


def test_the_shipped_semantics_says_how_it_was_fitted() -> None:
    sem = shipped_semantics()
    assert sem.complete_rows
    assert sem.provenance["base"] == "standard"
    names = {t["name"] for t in sem.provenance["takes"]}
    assert {"franck", "single_face"} <= names
    assert "wolfgang" not in names  # the independent check take is never fitted on
    assert set(sem.provenance["params"]) >= {"shrinkage", "iterations", "robust"}


def test_the_shipped_semantics_keeps_each_fap_on_its_own_point() -> None:
    """Shrinkage toward the standard: every FAP the takes move still moves its own point the
    standard way (same sign) more than anything else moves it."""
    sem = shipped_semantics()
    for f in FAPS:
        if f.number not in TRANSLATION_FAPS or f.feature_point not in sem.points:
            continue
        assert f.axis is not None
        row = sem.row_of(f.feature_point)
        assert row is not None
        own = row[int(f.axis), f.index] * f.sign
        assert own > 0, f"FAP {f.number} {f.name} moves its point backwards ({own})"
