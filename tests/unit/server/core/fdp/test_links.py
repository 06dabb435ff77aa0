"""FP links: a feature point follows another FP's FAP-driven displacement (the jaw is one bone).

Covers the ``links`` field of ``facecast-fdp/1`` (parsing, writing, errors), resolution against a
mesh, the rows links add to the FAP matrix, and the demo face: with open_jaw the chin and jaw
corners move with FP 2.1, so the chin is rounded instead of a spike, and the upper lip stays put.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from protocol.faps import FAPS, Fapu
from protocol.feature_points import FeaturePoint
from server.core.face import Face
from server.core.fdp.facecast_json import dump_json, parse_json
from server.core.fdp.greta import parse_greta
from server.core.fdp.model import Fdp, FdpPoint, detach_far_points, fdp_to_json, resolve_fdp
from server.core.fdp.raw import FdpLink
from server.core.fdp.xface import parse_xface
from server.core.mesh import Mesh
from server.core.operator import fap_matrix
from server.errors import FdpError, MeshError, WeightsError
from tests.support.lips import (
    Lips,
    assert_upper_lip_still,
    inner_lips,
    upper_lip_band,
)

FP = FeaturePoint.parse
JAW_OPEN = {3: 700.0, 5: -200.0, 10: -200.0, 11: -200.0, 52: -250.0, 57: -250.0, 58: -250.0}
"""open_jaw with the lower lip lagging behind the jaw: the frame that showed the chin spike."""


def doc(**extra: Any) -> dict[str, Any]:
    content: dict[str, Any] = {
        "format": "facecast-fdp/1",
        "points": {"2.1": {"vertex": 0}, "2.10": {"vertex": 1}, "2.11": {"vertex": 2}},
    }
    content.update(extra)
    return content


def parse(content: dict[str, Any]) -> Any:
    return parse_json(json.dumps(content), "face.fdp.json")


def toy_mesh() -> Mesh:
    vertices = np.array(
        [[0.0, -9.0, 4.0], [0.0, -8.0, 5.0], [2.0, -8.5, 3.5], [1.0, -7.0, 5.0], [0.0, 0.0, 0.0]]
    )
    faces = np.array([[0, 1, 2], [1, 2, 3], [0, 2, 3]], dtype=np.int64)
    return Mesh(vertices=vertices, faces=faces, source="toy.obj")


# -- parsing and writing -------------------------------------------------------------------------


def test_links_parse_a_number_a_triple_and_the_default() -> None:
    raw = parse(
        doc(
            links={
                "2.11": {"follow": "2.1", "factor": [0.9, 0.8, 1.0]},
                "2.10": {"follow": "2.1", "factor": 0.5},
                "2.13": {"follow": "2.1", "comment": "jaw corner"},
            }
        )
    )
    assert raw.links == {
        FP("2.10"): FdpLink(FP("2.1"), (0.5, 0.5, 0.5)),
        FP("2.11"): FdpLink(FP("2.1"), (0.9, 0.8, 1.0)),
        FP("2.13"): FdpLink(FP("2.1"), (1.0, 1.0, 1.0)),
    }
    # In feature-point order, not string order ("2.10" < "2.11" < "2.13", and 2.2 < 2.10).
    assert list(raw.links) == [FP("2.10"), FP("2.11"), FP("2.13")]


def test_links_round_trip_through_json() -> None:
    links = {
        "2.10": {"follow": "2.1", "factor": [1.0, 0.0, 1.0]},
        "2.11": {"follow": "2.1", "factor": 0.9},
    }
    raw = parse(doc(links=links))
    text = dump_json(raw)
    assert json.loads(text)["links"] == links  # a uniform factor is written as one number
    assert parse_json(text, "again.json").links == raw.links


def test_a_resolved_fdp_keeps_and_writes_its_links() -> None:
    fdp = resolve_fdp(parse(doc(links={"2.11": {"follow": "2.1", "factor": 0.9}})), toy_mesh())
    assert fdp.links == {FP("2.11"): FdpLink(FP("2.1"), (0.9, 0.9, 0.9))}
    assert json.loads(fdp_to_json(fdp))["links"] == {"2.11": {"follow": "2.1", "factor": 0.9}}


def test_no_links_is_an_empty_mapping_and_is_not_written() -> None:
    fdp = resolve_fdp(parse(doc()), toy_mesh())
    assert fdp.links == {}
    assert "links" not in json.loads(fdp_to_json(fdp))
    assert Fdp(points={}).links == {}  # every existing constructor call keeps working


def test_the_xface_and_greta_importers_make_no_links() -> None:
    xface = (
        '<xfdp><head><fapu ES0="69" IRISD0="16" ENS0="51" MNS0="30" MW0="50"/></head>'
        '<fdp affects="face" index="3" name="2.1"><indices>3 4</indices>'
        '<influence fap="2" type="RaisedCosInfluenceSph" weight="0.3"/></fdp></xfdp>'
    )
    greta = "#START\nGROUP 2 1\nEND\n#GROUP 2\n0 -9 4 #5\n"
    assert parse_xface(xface, "alice.fdp").links == {}
    assert parse_greta(greta, "greta_FDPs.txt").links == {}


@pytest.mark.parametrize(
    ("links", "message"),
    [
        ({"2.15": {"follow": "2.1"}}, r"links\.2\.15: .*not one of the 84"),
        ({"2.10": {"follow": "2.99"}}, r"links\.2\.10\.follow: .*not one of the 84"),
        ({"2.10": {"follow": "2.10"}}, r"links\.2\.10: feature point 2\.10 follows itself"),
        (
            {"2.10": {"follow": "2.1"}, "2.11": {"follow": "2.10"}},
            r"face\.fdp\.json: links\.2\.11: 2\.11 follows 2\.10, which itself follows 2\.1; "
            r"links are one level deep; make 2\.11 follow 2\.1 directly",
        ),
        ({"2.10": {"follow": "2.1", "factor": 2.5}}, r"links\.2\.10\.factor: .*outside \[-2, 2\]"),
        ({"2.10": {"follow": "2.1", "factor": [1, -2.01, 1]}}, r"outside \[-2, 2\]"),
        ({"2.10": {"follow": "2.1", "factor": math.nan}}, r"links\.2\.10\.factor: non-finite"),
        ({"2.10": {"follow": "2.1", "factor": [1, math.inf, 1]}}, r"non-finite"),
        ({"2.10": {"follow": "2.1", "factor": [1, 1]}}, r"expected \[fx, fy, fz\]"),
        ({"2.10": {"follow": "2.1", "factor": True}}, r"expected a number"),
        ({"2.10": {"follow": "2.1", "factor": "1"}}, r"expected a number"),
        ({"2.10": {"factor": 1.0}}, r"links\.2\.10\.follow: missing"),
        ({"2.10": {"follow": "2.1", "weight": 1}}, r"links\.2\.10\.weight: unknown field"),
        ({"2.10": "2.1"}, r"links\.2\.10: expected an object"),
        ([{"2.10": "2.1"}], r"links: expected an object"),
    ],
)
def test_bad_links_name_the_file_and_the_point(links: Any, message: str) -> None:
    with pytest.raises(FdpError, match=message) as info:
        parse(doc(links=links))
    assert str(info.value).startswith("face.fdp.json: links")


# -- resolution against a mesh --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("links", "message"),
    [
        (
            {"2.13": {"follow": "2.1"}},
            r"face\.fdp\.json: links\.2\.13: the following point 2\.13 is not defined in points",
        ),
        ({"2.10": {"follow": "2.2"}}, r"links\.2\.10: the leader 2\.2 is not defined in points"),
        ({"2.10": {"follow": "3.5"}}, r"links\.2\.10: the leader 3\.5 is kept off the mesh"),
    ],
)
def test_links_to_points_not_on_the_mesh_are_errors(links: Any, message: str) -> None:
    content = doc(links=links)
    content["points"]["3.5"] = {"position": [3.0, 2.0, 3.0], "snap": False}
    raw = parse(content)
    with pytest.raises(FdpError, match=message):
        resolve_fdp(raw, toy_mesh())
    lenient = resolve_fdp(raw, toy_mesh(), strict=False)  # the lint and the importers go on
    assert lenient.links == {}
    assert any("the link is dropped" in w for w in lenient.warnings)


def test_an_fdp_built_in_memory_checks_its_links() -> None:
    points = {FP(s): FdpPoint(FP(s), v) for s, v in (("2.1", 0), ("2.10", 1), ("2.11", 2))}
    chain = {FP("2.10"): FdpLink(FP("2.1")), FP("2.11"): FdpLink(FP("2.10"))}
    with pytest.raises(FdpError, match=r"links\.2\.11: 2\.11 follows 2\.10, which itself"):
        Fdp(points=points, links=chain, source="mem")
    with pytest.raises(FdpError, match=r"mem: links\.2\.13: the following point 2\.13"):
        Fdp(points=points, links={FP("2.13"): FdpLink(FP("2.1"))}, source="mem")


def test_detaching_a_far_point_drops_its_links() -> None:
    content = doc(links={"2.11": {"follow": "2.1"}, "2.10": {"follow": "2.1"}})
    content["points"]["2.11"] = {"position": [2.0, -8.5, 30.0]}  # snaps 26.5 units away
    fdp = resolve_fdp(parse(content), toy_mesh())
    notes = detach_far_points(fdp, toy_mesh(), tolerance=1.0)
    assert list(fdp.links) == [FP("2.10")]
    assert any("link 2.11 -> 2.1 is dropped" in n for n in notes)


# -- the FAP matrix -------------------------------------------------------------------------------

FPS = (FP("2.1"), FP("2.10"), FP("2.11"))
UNITS = {Fapu.MNS: 0.002, Fapu.MW: 0.005}


def rows(a: NDArray[np.float64], k: int) -> NDArray[np.float64]:
    return a[3 * k : 3 * k + 3]


def test_a_link_adds_the_leaders_rows_scaled_per_axis() -> None:
    base = fap_matrix(FPS, UNITS)
    links = {FP("2.11"): FdpLink(FP("2.1"), (0.5, 0.9, 1.0)), FP("2.10"): FdpLink(FP("2.1"))}
    a = fap_matrix(FPS, UNITS, links=links)
    np.testing.assert_array_equal(rows(a, 0), rows(base, 0))  # the leader is unchanged
    expected = rows(base, 2) + np.array([0.5, 0.9, 1.0])[:, None] * rows(base, 0)
    np.testing.assert_allclose(rows(a, 2), expected)
    # The follower's own FAP (depress_chin on 2.10) still adds to what the link gives.
    np.testing.assert_allclose(rows(a, 1), rows(base, 1) + rows(base, 0))
    assert a[3 * 1 + 1, 17] == pytest.approx(UNITS[Fapu.MNS])  # FAP 18, +y
    assert a[3 * 1 + 1, 2] == pytest.approx(-UNITS[Fapu.MNS])  # FAP 3, -y, from the jaw
    assert a[3 * 2 + 2, 13] == pytest.approx(UNITS[Fapu.MNS])  # thrust_jaw carries 2.11
    assert a[3 * 2 + 0, 14] == pytest.approx(-0.5 * UNITS[Fapu.MW])  # shift_jaw, at 0.5


def test_masks_stop_a_link_on_the_axes_a_point_is_no_control_point_on() -> None:
    links = {FP("2.11"): FdpLink(FP("2.1")), FP("2.10"): FdpLink(FP("2.1"))}
    masks = np.ones((3, 3), dtype=np.bool_)
    masks[0, 2] = False  # 2.1 is not a control point along z: thrust_jaw cannot move it
    masks[2, 1] = False  # 2.11 is not one along y
    a = fap_matrix(FPS, UNITS, links=links, masks=masks)
    assert not a[3 * 0 + 2].any()
    assert not a[3 * 2 + 2].any()
    assert not a[3 * 2 + 1].any()
    assert a[3 * 1 + 1, 2] == pytest.approx(-UNITS[Fapu.MNS])  # 2.10 still opens with the jaw
    with pytest.raises(WeightsError, match=r"masks must be \(3, 3\)"):
        fap_matrix(FPS, UNITS, masks=np.ones((2, 3), dtype=np.bool_))


def test_the_matrix_refuses_links_it_cannot_apply() -> None:
    with pytest.raises(FdpError, match=r"2\.13 is not on this face"):
        fap_matrix(FPS, UNITS, links={FP("2.13"): FdpLink(FP("2.1"))})
    chain = {FP("2.10"): FdpLink(FP("2.1")), FP("2.11"): FdpLink(FP("2.10"))}
    with pytest.raises(FdpError, match="one level deep"):
        fap_matrix(FPS, UNITS, links=chain)


# -- the demo face ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def faces() -> tuple[Face, Face]:
    """The demo face with its links, and the same face without them, under the standard
    semantics (a calibrated semantics gives the linked points their own rows)."""
    try:
        linked = Face.demo(semantics="standard")
    except MeshError as exc:
        pytest.skip(str(exc))
    bare = Face.from_parts(
        linked.mesh, dataclasses.replace(linked.fdp, links={}), semantics="standard"
    )
    return linked, bare


def chin_contour(face: Face) -> list[int]:
    """The face oval's lower arc from 2.12 through 2.1 to 2.11 (the bottom of the chin)."""
    oval = [int(v) for v in max(face.mesh.boundary_loops(), key=len)]
    a, b, jaw = (face.feature_point_vertex(s) for s in ("2.12", "2.11", "2.1"))
    i, j = sorted((oval.index(a), oval.index(b)))
    inner, outer = oval[i : j + 1], oval[j:] + oval[: i + 1]
    arc = inner if jaw in inner else outer
    assert len(arc) < len(oval) // 2
    assert jaw in arc
    return arc


def dy(face: Face, d: NDArray[np.float32], label: str) -> float:
    return float(d[face.feature_point_vertex(label), 1])


def test_open_jaw_moves_the_chin_points_by_their_factors(faces: tuple[Face, Face]) -> None:
    face, _ = faces
    d = face.deform({3: 700.0})
    jaw = dy(face, d, "2.1")
    assert jaw == pytest.approx(-700 * face.fapu[Fapu.MNS])
    for label, link in face.fdp.links.items():
        assert dy(face, d, label.label) == pytest.approx(link.factor[1] * jaw, rel=1e-5)
    assert dy(face, d, "2.11") == dy(face, d, "2.12") == pytest.approx(0.9 * jaw, rel=1e-5)
    assert dy(face, d, "2.13") == pytest.approx(0.3 * jaw, rel=1e-5)
    # depress_chin still moves the chin boss on top of the jaw.
    d18 = face.deform({3: 700.0, 18: 100.0})
    assert dy(face, d18, "2.10") == pytest.approx(100 * face.fapu[Fapu.MNS], rel=1e-5)


def test_thrust_and_shift_move_the_whole_jaw(faces: tuple[Face, Face]) -> None:
    face, _ = faces
    d = face.deform({14: 300.0, 15: 200.0})
    jaw = d[face.feature_point_vertex("2.1")]
    assert jaw[2] > 0
    assert jaw[0] < 0
    for label, link in face.fdp.links.items():
        got = d[face.feature_point_vertex(label)]
        np.testing.assert_allclose(got[[0, 2]], (np.array(link.factor) * jaw)[[0, 2]], rtol=1e-5)
        assert got[2] == pytest.approx(jaw[2], rel=1e-5)  # protrusion: every jaw point fully


def test_the_chin_is_rounded_not_a_spike(faces: tuple[Face, Face]) -> None:
    face, bare = faces
    arc = chin_contour(face)
    d = face.deform(JAW_OPEN)
    jaw, corners = dy(face, d, "2.1"), min(-dy(face, d, "2.11"), -dy(face, d, "2.12"))
    between = [v for v in arc if v not in {face.feature_point_vertex(s) for s in ("2.11", "2.12")}]
    drop = -d[between, 1]
    assert drop.max() <= -jaw * (1 + 1e-6)
    assert drop.min() >= 0.8 * corners
    # Without the links the same frame leaves the chin corners where they were: a spike.
    d0 = bare.deform(JAW_OPEN)
    assert dy(bare, d0, "2.1") == pytest.approx(jaw)
    assert dy(bare, d0, "2.11") == 0.0
    assert (-d0[between, 1]).min() < 0.5 * -jaw


def test_the_upper_lip_stays_still_with_the_links(faces: tuple[Face, Face]) -> None:
    face, _ = faces
    d = face.deform(JAW_OPEN)
    assert_upper_lip_still(face, inner_lips(face), d)
    band = upper_lip_band(face)
    assert len(band) >= 10
    assert_upper_lip_still(face, Lips(band, []), d)


def test_no_link_doubles_a_motion_a_fap_already_sets(faces: tuple[Face, Face]) -> None:
    """Sources send lip and chin FAPs as displacements from neutral (joy.fap, the tracker):
    a link on an axis one of the follower's own FAPs drives would move that point twice."""
    face, _ = faces
    for follower, link in face.fdp.links.items():
        for f in FAPS:
            if f.feature_point == follower and f.axis is not None:
                assert link.factor[int(f.axis)] == 0.0, (follower, f.name)
    lower_lip = {FP(s) for s in ("2.3", "2.8", "2.9", "8.2", "8.7", "8.8")}
    assert not lower_lip & set(face.fdp.links)


def test_the_compact_operator_carries_the_links(faces: tuple[Face, Face]) -> None:
    face, bare = faces
    a, a0 = face.compact_operator()["fap_matrix"], bare.compact_operator()["fap_matrix"]
    k = {fp: i for i, fp in enumerate(face.feature_points)}
    jaw_y, chin_y = 3 * k[FP("2.1")] + 1, 3 * k[FP("2.11")] + 1
    np.testing.assert_allclose(a[chin_y], 0.9 * a0[jaw_y], rtol=1e-6)
    assert not a0[chin_y].any()
    np.testing.assert_array_equal(
        face.compact_operator()["weights"], bare.compact_operator()["weights"]
    )
