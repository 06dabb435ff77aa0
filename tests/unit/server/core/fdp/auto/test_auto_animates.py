"""After ``fdp auto`` a head animates with no hand edit: tagged, loaded, its jaw opened with the
lower lip (the mouth-opening frame of tests/support/lips.py), its mouth opens and the upper lip
stays still. The canonical face (closed: lids and lips joined by faces) and the menpo3d "james"
scan (its lips one surface: cut open), never seen while tuning; skipped without the vision
extra, and james without its PyPI download."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from server.core.face import Face
from server.core.mesh import Mesh
from server.errors import BenchError
from tests.support.lips import (
    FRAME,
    Lips,
    assert_upper_lip_still,
    inner_lips,
    lower_lip_motion,
    upper_lip_band,
)


def _head(name: str) -> Mesh:
    from server.bench.fdp_auto import heads

    if name == "canonical":
        return heads.canonical().mesh
    try:
        return heads.james(heads.default_cache()).mesh
    except BenchError as exc:
        pytest.skip(f"the james scan cannot be fetched: {exc}")


def _tagged_face(mesh: Mesh, detect, folder: Path) -> Face:  # type: ignore[no-untyped-def]
    """``fdp auto``'s files (the FDP and the opened copy), loaded as a server would."""
    from server.core.fdp.auto.output import auto_fdp
    from server.core.fdp.auto.pipeline import auto_tag
    from server.core.fdp.facecast_json import dump_json
    from server.core.mesh import write_obj

    out = auto_fdp(mesh, auto_tag(mesh, detect), "head.obj")
    mesh_path = folder / "head.obj"
    write_obj(out.mesh if out.mesh is not None else mesh, mesh_path, material=True)
    fdp_path = folder / "head.fdp.json"
    fdp_path.write_text(dump_json(out.raw), encoding="utf-8")
    return Face.load(mesh_path, fdp_path, use_cache=False)


@pytest.mark.parametrize("name", ["canonical", "james"])
def test_an_auto_tagged_head_opens_its_mouth_with_the_upper_lip_still(  # type: ignore[no-untyped-def]
    detect, name: str, tmp_path: Path
) -> None:
    face = _tagged_face(_head(name), detect, tmp_path)
    d = face.deform(FRAME)
    lips = inner_lips(face)  # the mouth has a boundary loop now: it is open
    assert np.linalg.norm(d[lips.lower], axis=1).min() >= 0.5 * lower_lip_motion(face, d)
    assert_upper_lip_still(face, lips, d)
    assert_upper_lip_still(face, Lips(upper_lip_band(face), []), d)
