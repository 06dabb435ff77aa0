"""server.core.fdp.model: facecast-fdp/1 JSON, resolution against a mesh, FAPU0, head pivot."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint, fp
from server.core.fdp.facecast_json import parse_json
from server.core.fdp.model import (
    compute_fapu0,
    detach_far_points,
    estimate_head_pivot,
    fdp_to_json,
    load_fdp,
    resolve_fdp,
    save_fdp,
)
from server.core.mesh import Mesh
from server.errors import FdpError
from tests.support.paths import ROOT

# A toy "face" in mesh units: one vertex per landmark, laid out like a human face
# (+x = face's left, +y up), joined in a fan so every vertex is used.
LANDMARKS: dict[str, tuple[float, float, float]] = {
    "3.1": (3.0, 3.3, 4.0),
    "3.3": (3.0, 2.1, 4.0),
    "3.2": (-3.0, 3.3, 4.0),
    "3.4": (-3.0, 2.1, 4.0),
    "3.7": (4.3, 2.7, 3.5),
    "3.11": (1.7, 2.7, 3.9),
    "3.12": (-4.3, 2.7, 3.5),
    "3.8": (-1.7, 2.7, 3.9),
    "9.15": (0.0, -2.0, 6.0),
    "9.3": (0.0, -0.5, 7.5),
    "2.2": (0.0, -4.0, 5.2),
    "2.3": (0.0, -4.5, 5.3),
    "8.3": (2.5, -4.3, 4.3),
    "8.4": (-2.5, -4.3, 4.3),
    "2.1": (0.0, -9.4, 4.3),
}
LABELS = list(LANDMARKS)


def toy_mesh() -> Mesh:
    pts = np.array([LANDMARKS[k] for k in LABELS] + [(0.0, 0.0, 0.0)], dtype=np.float64)
    centre = len(pts) - 1
    faces = [[centre, i, (i + 1) % centre] for i in range(centre)]
    return Mesh(vertices=pts, faces=np.array(faces), source="toy.obj")


def doc(points: dict[str, Any] | None = None, **extra: Any) -> dict[str, Any]:
    if points is None:
        points = {k: {"vertex": i} for i, k in enumerate(LABELS)}
    return {"format": "facecast-fdp/1", "points": points, **extra}


def write(tmp_path: Path, content: dict[str, Any] | str, name: str = "face.fdp.json") -> Path:
    path = tmp_path / name
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


def test_load_json_points_sorted_and_masks(tmp_path: Path) -> None:
    points: dict[str, dict[str, Any]] = {k: {"vertex": i} for i, k in enumerate(LABELS)}
    points["2.2"]["mask"] = "y"
    fdp = load_fdp(write(tmp_path, doc(points)), toy_mesh())
    assert list(fdp.points) == sorted(FeaturePoint.parse(k) for k in LABELS)
    assert list(fdp.points)[:2] == [fp("2.1"), fp("2.2")]  # 2.10 would not sort before 2.2
    assert fdp.points[fp("2.2")].mask == (False, True, False)
    assert fdp.points[fp("3.1")].mask == (True, True, True)
    assert fdp.vertex("8.3") == LABELS.index("8.3")
    assert fdp.points[fp("3.1")].snapped_distance is None


def test_position_snaps_and_reports_distance(tmp_path: Path) -> None:
    points = {"2.1": {"position": [0.1, -9.4, 4.3]}}
    fdp = load_fdp(write(tmp_path, doc(points)), toy_mesh())
    assert fdp.points[fp("2.1")].vertex == LABELS.index("2.1")
    assert fdp.points[fp("2.1")].snapped_distance == pytest.approx(0.1)


def test_snap_false_keeps_reference_point(tmp_path: Path) -> None:
    points = {"3.5": {"position": [3.0, 2.7, 3.0], "snap": False}, "2.1": {"vertex": 14}}
    fdp = load_fdp(write(tmp_path, doc(points)), toy_mesh())
    assert fp("3.5") not in fdp.points
    assert fdp.reference_points[fp("3.5")].tolist() == [3.0, 2.7, 3.0]
    assert fdp.position("3.5", toy_mesh().vertices) is not None


@pytest.mark.parametrize(
    ("points", "pattern"),
    [
        ({"2.1": {"vertex": 99}}, r"face\.fdp\.json: points\.2\.1: vertex 99 is out of range"),
        ({"2.1": {"vertex": 3}, "2.2": {"vertex": 3}}, r"points\.2\.2: feature points 2\.1 and"),
        ({"2.15": {"vertex": 1}}, r"points\.2\.15: .*not one of the 84 MPEG-4"),
        ({"two": {"vertex": 1}}, r"points\.two: .*GROUP\.INDEX"),
        ({"2.1": {"vertex": 1, "mask": "xw"}}, r"points\.2\.1\.mask: bad mask 'xw'.*x, y, z"),
        ({"2.1": {"position": [0, math.nan, 0]}}, r"points\.2\.1\.position: non-finite"),
        ({"2.1": {"vertex": 1, "position": [0, 0, 0]}}, r"points\.2\.1: needs exactly one"),
        ({"2.1": {"vertex": 1.5}}, r"points\.2\.1\.vertex: 1\.5 is not an integer"),
    ],
)
def test_errors_name_file_item_and_fix(
    tmp_path: Path, points: dict[str, Any], pattern: str
) -> None:
    # json.dumps writes NaN as a bare token, which Python's json (like many tools) accepts
    with pytest.raises(FdpError, match=pattern):
        load_fdp(write(tmp_path, doc(points)), toy_mesh())


def test_two_points_on_one_vertex_dropped_when_not_strict(tmp_path: Path) -> None:
    path = write(tmp_path, doc({"2.1": {"vertex": 3}, "2.2": {"vertex": 3}}))
    fdp = load_fdp(path, toy_mesh(), strict=False)
    assert list(fdp.points) == [fp("2.1")]
    assert any("2.2 is dropped" in w for w in fdp.warnings)


@pytest.mark.parametrize(
    ("content", "pattern"),
    [
        ({"format": "facecast-fdp/2", "points": {}}, r"format: is 'facecast-fdp/2'"),
        ({"format": "facecast-fdp/1", "pints": {}}, r"pints: unknown field"),
        (doc(fapu0={"MNS": -1}), r"fapu0\.MNS: -1\.0 is not positive"),
        (doc(fapu0={"XX": 1}), r"fapu0\.XX: unknown FAPU"),
        (doc(visemes={"10": {"99": 1}}), r"visemes\.10\.99: FAP '99' is not a low-level FAP"),
        (doc(rigid_parts=[{"name": "left_ear", "vertices": [1]}]), r"unknown rigid part"),
        (doc(rigid_parts=[{"name": "tongue", "vertices": [99]}]), r"tongue.*vertex 99 is out"),
        (doc(rigid_parts=[{"name": "tongue", "submesh": "T"}]), r"submesh 'T' is not in toy"),
        (doc(head_pivot=[0, 0]), r"head_pivot: expected \[x, y, z\]"),
        ("{not json", r":1: not valid JSON"),
    ],
)
def test_document_errors(tmp_path: Path, content: dict[str, Any] | str, pattern: str) -> None:
    with pytest.raises(FdpError, match=pattern):
        load_fdp(write(tmp_path, content), toy_mesh())


def test_unrecognised_file(tmp_path: Path) -> None:
    with pytest.raises(FdpError, match=r"weird\.txt: not a recognised FDP file"):
        load_fdp(write(tmp_path, "hello", "weird.txt"), toy_mesh())
    with pytest.raises(FdpError, match="no such FDP file"):
        load_fdp(tmp_path / "absent.json", toy_mesh())


def test_profiles_rigid_parts_and_round_trip(tmp_path: Path) -> None:
    content = doc(
        fapu0={"MNS0": 2.0},
        rigid_parts=[{"name": "left_eye", "vertices": [0, 2], "pivot": [3, 2.7, 3]}],
        head_pivot=[0, -2, -3],
        visemes={"10": {"3": 400, "5": -20}},
        expressions={"1": {"6": 120}},
        mesh="toy.obj",
    )
    fdp = load_fdp(write(tmp_path, content), toy_mesh())
    assert fdp.fapu0 == {Fapu.MNS: 2.0}
    assert fdp.viseme_profiles == {10: {3: 400.0, 5: -20.0}}
    assert fdp.expression_profiles == {1: {6: 120.0}}
    eye = fdp.rigid_part("left_eye")
    assert eye is not None
    assert eye.vertices.tolist() == [0, 2]
    assert eye.pivot.tolist() == [3, 2.7, 3]
    assert fdp.head_pivot is not None
    assert fdp.head_pivot.tolist() == [0, -2, -3]
    assert not fdp.head_pivot_estimated
    out = tmp_path / "again.json"
    save_fdp(fdp, out)
    again = load_fdp(out, toy_mesh())
    assert {k: p.vertex for k, p in again.points.items()} == {
        k: p.vertex for k, p in fdp.points.items()
    }
    assert again.viseme_profiles == fdp.viseme_profiles
    assert again.fapu0 == fdp.fapu0
    assert json.loads(fdp_to_json(again))["mesh"] == "toy.obj"


def test_compute_fapu0_from_points() -> None:
    mesh = toy_mesh()
    fdp = resolve_fdp(parse_json(json.dumps(doc()), "toy.json"), mesh)
    fapu = compute_fapu0(fdp, mesh.vertices)
    assert fapu[Fapu.IRISD] == pytest.approx(1.2)  # 3.1.y - 3.3.y, both eyes
    assert fapu[Fapu.ES] == pytest.approx(6.0)  # eye-corner midpoints (no pupils)
    assert fapu[Fapu.ENS] == pytest.approx(2.7 + 2.0)
    assert fapu[Fapu.MNS] == pytest.approx(2.0)  # 9.15.y - 2.2.y
    assert fapu[Fapu.MW] == pytest.approx(5.0)
    assert list(fapu) == [Fapu.IRISD, Fapu.ES, Fapu.ENS, Fapu.MNS, Fapu.MW]


def test_compute_fapu0_pupils_and_overrides() -> None:
    mesh = toy_mesh()
    points: dict[str, Any] = {k: {"vertex": i} for i, k in enumerate(LABELS)}
    points["3.5"] = {"position": [3.2, 2.8, 3.0], "snap": False}
    points["3.6"] = {"position": [-3.2, 2.8, 3.0], "snap": False}
    fdp = resolve_fdp(parse_json(json.dumps(doc(points, fapu0={"MW": 9.0})), "t"), mesh)
    fapu = compute_fapu0(fdp, mesh.vertices)
    assert fapu[Fapu.ES] == pytest.approx(6.4)
    assert fapu[Fapu.ENS] == pytest.approx(4.8)
    assert fapu[Fapu.MW] == 9.0  # the file wins


def test_compute_fapu0_missing_points_named() -> None:
    mesh = toy_mesh()
    # without 9.15 *and* the nose tip 9.3 no subnasale substitute can be estimated
    points = {k: {"vertex": i} for i, k in enumerate(LABELS) if k not in ("9.15", "9.3", "8.4")}
    fdp = resolve_fdp(parse_json(json.dumps(doc(points)), "t.json"), mesh)
    with pytest.raises(FdpError, match=r"t\.json: cannot measure FAPU: ENS0 needs .*9\.15") as e:
        compute_fapu0(fdp, mesh.vertices)
    assert "MNS0 needs feature points 9.15 and 2.2" in str(e.value)
    assert "MW0 needs feature points 8.3 and 8.4" in str(e.value)
    partial = compute_fapu0(fdp, mesh.vertices, partial=True)
    assert set(partial) == {Fapu.IRISD, Fapu.ES}
    # overriding the missing ones makes it complete
    fdp.fapu0 = {Fapu.ENS: 4.0, Fapu.MNS: 2.0, Fapu.MW: 5.0}
    assert len(compute_fapu0(fdp, mesh.vertices)) == 5


def test_compute_fapu0_rejects_mirrored_face() -> None:
    mesh = toy_mesh()
    mirrored = Mesh(mesh.vertices * [-1, 1, 1], mesh.faces, source="mirror.obj")
    fdp = resolve_fdp(parse_json(json.dumps(doc()), "m.json"), mirrored)
    with pytest.raises(FdpError, match=r"ES0 = -6 is not positive .*left points are at \+x"):
        compute_fapu0(fdp, mirrored.vertices)


def test_head_pivot_estimated_when_absent() -> None:
    mesh = toy_mesh()
    fdp = resolve_fdp(parse_json(json.dumps(doc()), "t"), mesh)
    assert fdp.head_pivot_estimated
    assert fdp.head_pivot is not None
    x, y, z = fdp.head_pivot
    assert x == pytest.approx(0.0)
    assert y == pytest.approx(-2.0)  # height of 9.15
    assert z == pytest.approx(7.5 - 1.6 * 6.0)  # behind the nose tip by 1.6 ES
    assert any("estimated" in w for w in fdp.warnings)
    assert np.allclose(estimate_head_pivot(fdp, mesh), fdp.head_pivot)


def test_head_pivot_from_fp_7_1() -> None:
    points: dict[str, Any] = {
        "2.1": {"vertex": 14},
        "7.1": {"position": [0, -3, -4], "snap": False},
    }
    fdp = resolve_fdp(parse_json(json.dumps(doc(points)), "t"), toy_mesh())
    assert fdp.head_pivot is not None
    assert fdp.head_pivot.tolist() == [0, -3, -4]
    assert not fdp.head_pivot_estimated


def test_detach_far_points() -> None:
    mesh = toy_mesh()
    points = {"2.1": {"vertex": 14}, "6.1": {"position": [0.0, -4.2, 12.0]}}
    fdp = resolve_fdp(parse_json(json.dumps(doc(points)), "t"), mesh)
    assert fp("6.1") in fdp.points
    notes = detach_far_points(fdp, mesh)
    assert fp("6.1") not in fdp.points
    assert fp("6.1") in fdp.reference_points
    assert fdp.reference_points[fp("6.1")].tolist() == [0.0, -4.2, 12.0]
    assert len(notes) == 1
    assert "6.1" in notes[0]


def test_documented_example_parses() -> None:
    docs = ROOT / "docs" / "FDP.md"
    text = docs.read_text(encoding="utf-8")
    example = text.split("```json\n", 1)[1].split("```", 1)[0]
    raw = parse_json(example, "docs/FDP.md")
    assert raw.mesh == "head.glb"
    assert {p.fp.label for p in raw.points} == {"2.1", "2.2", "4.1", "3.5", "8.3"}
    assert raw.fapu0 == {Fapu.MNS: 1.9, Fapu.ES: 6.3}
    assert [r.name for r in raw.rigid_parts] == ["left_eye", "right_eye", "lower_teeth"]
    assert raw.visemes[10] == {3: 400.0, 5: -20.0}


def test_mesh_name_mismatch_is_a_warning(tmp_path: Path) -> None:
    fdp = load_fdp(write(tmp_path, doc(mesh="other.obj")), toy_mesh())
    assert any("made for mesh 'other.obj'" in w for w in fdp.warnings)
