"""The Xface .fdp importer on Xface's own alice.fdp and on minimal documents: 0-based FAPs,
negated pivots, submeshes, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocol.faps import Fapu, fap
from protocol.feature_points import fp
from server.core.fdp.formats import parse_fdp_file
from server.core.fdp.model import resolve_fdp
from server.core.fdp.xface import parse_xface
from server.core.mesh import Mesh
from server.errors import FdpError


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


def test_xface_indices_that_are_not_integers_name_the_item(tmp_path: Path) -> None:
    path = tmp_path / "a.fdp"
    path.write_text(
        '<xfdp><fdp name="2.1" index="3" affects="face"><indices>1 2 x</indices></fdp></xfdp>',
        encoding="utf-8",
    )
    with pytest.raises(FdpError) as info:
        parse_fdp_file(path)
    message = str(info.value)
    assert str(path) in message
    assert "<fdp name='2.1'> #1 <indices>" in message
    assert "not integers" in message
