"""Importers on real files written by other tools: Xface .fdp XML and old-Greta *_FDPs.txt."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocol.faps import Fapu, fap
from protocol.feature_points import fp
from server.core.fdp.formats import parse_fdp_file, parse_greta, parse_xface, sniff_format
from server.core.fdp.model import load_fdp, resolve_fdp
from server.core.mesh import Mesh, load_mesh
from server.errors import FdpError


@pytest.fixture(scope="module")
def greta_head(realdata: Path) -> Mesh:
    return load_mesh(realdata / "meshes/greta_head/greta_head.obj")


# -- Xface -----------------------------------------------------------------------------------------


def test_xface_alice_parses_without_mesh(realdata: Path) -> None:
    raw = parse_fdp_file(realdata / "fdp/xface/alice.fdp")
    assert raw.format == "xface"
    assert raw.mesh == "alice.wrl"
    assert raw.fapu0 == {
        Fapu.ENS: 51.0,
        Fapu.ES: 69.0,
        Fapu.IRISD: 16.0,
        Fapu.MNS: 30.0,
        Fapu.MW: 50.0,
    }
    assert len(raw.influences) == 35
    # 32 items on the face submesh; 3.5 and a second 3.1 on the eyeball, 2.1 on the teeth
    assert len(raw.points) == 32
    assert {p.submesh for p in raw.points} == {"alice.wrl_3"}
    by_fp = {p.fp: p for p in raw.points}
    assert by_fp[fp("2.1")].vertex == 2395
    assert by_fp[fp("3.1")].vertex == 2585
    assert fp("3.5") not in by_fp
    assert len(raw.warnings) == 3


def test_xface_fap_attribute_is_zero_based(realdata: Path) -> None:
    raw = parse_fdp_file(realdata / "fdp/xface/alice.fdp")
    chin = next(i for i in raw.influences if i.fp == fp("2.1") and i.submesh == "alice.wrl_3")
    numbers = [n for n, _, _ in chin.faps]
    assert numbers[0] == fap("open_jaw").number == 3  # written as fap="2"
    lid = next(i for i in raw.influences if i.fp == fp("3.1") and i.submesh == "alice.wrl_3")
    assert fap("close_t_l_eyelid").number in [n for n, _, _ in lid.faps]  # fap="18"


def test_xface_pivots_are_negated_back(realdata: Path) -> None:
    raw = parse_fdp_file(realdata / "fdp/xface/alice.fdp")
    parts = {p.name: p for p in raw.rigid_parts}
    assert set(parts) == {"left_eye", "right_eye", "lower_teeth", "upper_teeth", "tongue"}
    assert parts["left_eye"].pivot == (33.8, 33.2, 28.8)  # face's left eye at +x
    assert parts["right_eye"].pivot == (-33.8, 33.2, 28.8)
    assert parts["left_eye"].submesh == "alice.wrl_1"


def test_xface_resolves_through_submeshes() -> None:
    text = """<?xml version="1.0"?><xfdp><head><fapu ES0="2" ENS0="1" IRISD0="0.5" MNS0="1"
      MW0="1.5"/></head><source><entity alias="Rest" category="Expression">
      <mesh file="f.wrl" format="wrl"/><bind item="LeftEye" submesh="eye" pivotX="-1" pivotY="0"
      pivotZ="0"/></entity></source>
      <fdp affects="face" index="1" name="2.1"><indices>0 1</indices>
        <influence fap="2" type="RaisedCosInfluenceSph" weight="0.3"/></fdp>
      <fdp affects="face" index="0" name="2.2"/></xfdp>"""
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [6, 0, 0], [5, 1, 0]], float)
    mesh = Mesh(
        vertices=verts,
        faces=np.array([[0, 1, 2], [3, 4, 5]]),
        submeshes={"eye": np.array([0, 1, 2]), "face": np.array([3, 4, 5])},
        source="f.glb",
    )
    fdp = resolve_fdp(parse_xface(text, "f.fdp"), mesh)
    assert fdp.points[fp("2.1")].vertex == 4  # index 1 of submesh "face"
    assert fdp.points[fp("2.2")].vertex == 3
    eye = fdp.rigid_part("left_eye")
    assert eye is not None
    assert eye.vertices.tolist() == [0, 1, 2]
    assert eye.pivot.tolist() == [1.0, 0.0, 0.0]
    with pytest.raises(FdpError, match=r"f\.fdp: <fdp name='2\.1'> #1: vertex 7 is out of range"):
        resolve_fdp(parse_xface(text.replace('index="1"', 'index="7"'), "f.fdp"), mesh)


def test_xface_bad_documents() -> None:
    with pytest.raises(FdpError, match=r"x\.fdp:1: not valid XML"):
        parse_xface("<xfdp><fdp", "x.fdp")
    with pytest.raises(FdpError, match=r"root element is not <xfdp>"):
        parse_xface("<other/>", "x.fdp")
    with pytest.raises(FdpError, match=r"<fdp name='2\.99'> #1: .*not one of the 84"):
        parse_xface('<xfdp><fdp affects="a" index="1" name="2.99"/></xfdp>', "x.fdp")


# -- old Greta -------------------------------------------------------------------------------------


def test_greta_head_resolves_through_refs(realdata: Path, greta_head: Mesh) -> None:
    fdp = load_fdp(realdata / "meshes/greta_head/greta_FDPs.txt", greta_head)
    v = greta_head.vertices
    # 0-based refs = trimesh indices with maintain_order
    assert fdp.points[fp("2.1")].vertex == 2147
    assert fdp.points[fp("2.4")].vertex == 11
    assert v[11][0] == pytest.approx(5.09, abs=0.01)  # left at +x
    # from group 8 on the written coordinates are two rows off: the refs win
    assert fdp.points[fp("8.1")].vertex == 2123
    assert v[2123][0] == pytest.approx(0.0, abs=1e-6)  # 8.1 is on the midline...
    assert v[2123][1] > v[fdp.points[fp("8.2")].vertex][1]  # ...and above 8.2
    assert fdp.points[fp("8.3")].vertex == 9
    assert v[9][0] > 6.0
    assert fdp.points[fp("9.3")].vertex == 2159
    assert v[2159][2] == pytest.approx(v[greta_head.used_vertices()][:, 2].max(), abs=0.5)
    # 9.4-9.15 repeat vertex 2159: placeholders, skipped with warnings
    assert not any(k.group == 9 and k.index > 3 for k in fdp.points)
    assert sum("placeholder skipped" in w for w in fdp.warnings) == 12
    # #-1 rows (eyebrows, tongue) are snapped, with the distance kept
    brow = fdp.points[fp("4.1")]
    assert brow.snapped_distance is not None
    assert 0 < brow.snapped_distance < 0.5
    tongue = fdp.points[fp("6.2")].snapped_distance
    assert tongue is not None
    assert tongue > 5  # no tongue in this head
    # every left point at +x, mirrored twin at -x
    for key, p in fdp.points.items():
        if key.side:
            assert np.sign(v[p.vertex][0]) == key.side, key
    assert fdp.head_pivot_estimated  # no 7.1 in the file


def test_greta_girl_all_groups(realdata: Path) -> None:
    raw = parse_fdp_file(realdata / "fdp/greta_cpp/girl_FDPs.txt")
    assert raw.format == "greta"
    labels = {p.fp for p in raw.points}
    assert fp("11.6") not in labels  # placeholder vertex 0
    assert fp("3.5") not in labels  # repeats 3.3's vertex
    assert fp("10.10") in labels
    assert len(raw.points) + sum("skipped" in w for w in raw.warnings) == 84
    left = next(p for p in raw.points if p.fp == fp("2.4"))
    assert left.vertex == 4723


def test_greta_syntax_quirks() -> None:
    text = (
        "#START\nGROUP 2 2\nGROUP 4 2\nEND\n#GROUP 2\n0.0 -1.0 0.0 #5\n0 0 0 #0\n"
        "#GROUP 4\n0.3, 1.0, 0.1 #-1\n0 0 0 #-1\n"
    )
    raw = parse_greta(text, "g.txt")
    assert [(p.fp.label, p.vertex, p.position) for p in raw.points] == [
        ("2.1", 5, None),
        ("4.1", None, (0.3, 1.0, 0.1)),
    ]
    assert len(raw.warnings) == 2


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("GROUP 2 1\n", r"g\.txt:1: expected '#START'"),
        ("#START\nGROUP 2 1\n", r"missing 'END'"),
        ("#START\nGROUPS 2\nEND\n", r"g\.txt:2: expected 'GROUP <g> <count>'"),
        ("#START\nGROUP 2 1\nEND\n#GROUP 2\n1 2 #3\n", r"g\.txt:5: expected 'x y z #vertex'"),
        ("#START\nGROUP 2 1\nEND\n#GROUP 2\n1 2 3 #3\n1 2 3 #4\n", r"g\.txt:6: group 2 has more"),
        ("#START\nGROUP 2 1\nEND\n#GROUP 3\n1 2 3 #3\n", r"g\.txt:4: section #GROUP 3 is not"),
        ("#START\nGROUP 2 1\nEND\n#GROUP 2\nnan 2 3 #-1\n", r"g\.txt:5: non-finite coordinate"),
    ],
)
def test_greta_errors(text: str, pattern: str) -> None:
    with pytest.raises(FdpError, match=pattern):
        parse_greta(text, "g.txt")


def test_greta_vertex_out_of_range_names_line(greta_head: Mesh, tmp_path: Path) -> None:
    path = tmp_path / "bad_FDPs.txt"
    path.write_text("#START\nGROUP 2 1\nEND\n#GROUP 2\n0 0 0 #99999\n")
    with pytest.raises(FdpError, match=r"bad_FDPs\.txt: line 5 \(FP 2\.1\): vertex 99999 is out"):
        load_fdp(path, greta_head)


def test_sniff() -> None:
    assert sniff_format('  {"format": 1}') == "json"
    assert sniff_format('<?xml version="1.0"?>\n<xfdp>') == "xface"
    assert sniff_format("#START\n") == "greta"
    with pytest.raises(FdpError):
        sniff_format("1.0 candide3.fdp 0 0 0 0 0 0")
