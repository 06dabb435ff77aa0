"""FDP values a face cannot have are refused when the file is read, with the file and the field
named: huge numbers at parse time (any mesh), and values far beyond the mesh's own size when
the FDP is tied to its mesh. Served, such a face would deform by infinite amounts every frame."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from server.core.demo.face import demo_fdp_text, demo_mesh
from server.core.fdp.formats import parse_fdp_file
from server.core.fdp.model import resolve_fdp
from server.errors import FdpError

HUGE = 1e308


def _demo_doc() -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(demo_fdp_text())
    return doc


def _write(tmp_path: Path, doc: dict[str, Any]) -> Path:
    path = tmp_path / "face.fdp.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d.setdefault("fapu0", {}).update(MNS=HUGE), "fapu0.MNS"),
        (lambda d: d.update(head_pivot=[HUGE] * 3), "head_pivot"),
        (lambda d: d.setdefault("visemes", {}).update({"3": {"3": HUGE}}), "visemes.3.3"),
        (lambda d: d["points"].update({"9.3": {"position": [HUGE] * 3}}), "points.9.3"),
    ],
    ids=["fapu0", "head_pivot", "viseme", "position"],
)
def test_huge_values_are_refused_when_the_file_is_read(
    tmp_path: Path, edit: Any, field: str
) -> None:
    doc = _demo_doc()
    edit(doc)
    path = _write(tmp_path, doc)
    with pytest.raises(FdpError) as info:
        parse_fdp_file(path)
    message = str(info.value)
    assert str(path) in message
    assert field in message
    assert "index" not in message  # not the KD-tree's "index 468 is out of bounds"


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d.setdefault("fapu0", {}).update(MNS=5e6), "fapu0.MNS"),
        (lambda d: d.update(head_pivot=[0.0, 4e6, 0.0]), "head_pivot"),
        (lambda d: d["points"].update({"9.3": {"position": [0.0, 0.0, 4e6]}}), "9.3"),
    ],
    ids=["fapu0", "head_pivot", "position"],
)
def test_values_far_beyond_the_mesh_are_refused_when_it_is_resolved(
    tmp_path: Path, edit: Any, field: str
) -> None:
    doc = _demo_doc()
    edit(doc)
    raw = parse_fdp_file(_write(tmp_path, doc))  # plausible numbers for some mesh ...
    with pytest.raises(FdpError, match="mesh's own units") as info:
        resolve_fdp(raw, demo_mesh())  # ... but not for this 20 cm face
    assert field in str(info.value)


def test_the_demo_fdp_itself_passes() -> None:
    from server.core.fdp.facecast_json import parse_json

    resolve_fdp(parse_json(demo_fdp_text(), "demo"), demo_mesh())
