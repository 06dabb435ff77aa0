"""compute_fapu0 without FP 9.15: the nose-bottom substitute (the old Greta head has none)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from protocol.faps import DISTANCE_FAPUS, Fapu
from protocol.feature_points import fp
from server.core.fdp.check import PLAUSIBLE_RATIOS
from server.core.fdp.model import compute_fapu0, estimate_nose_bottom, load_fdp
from server.core.mesh import Mesh, load_mesh
from tests.support.paths import SAMPLES


@pytest.fixture(scope="module")
def greta() -> tuple[Mesh, Path]:
    folder = SAMPLES / "greta"
    mesh = load_mesh(folder / "greta_head.obj")
    return mesh, folder / "greta_FDPs.txt"


def test_greta_head_gets_every_fapu_from_the_substitute(
    greta: tuple[Mesh, Path],
    caplog: pytest.LogCaptureFixture,
) -> None:
    mesh, path = greta
    fdp = load_fdp(path, mesh)
    assert fp("9.15") not in fdp.points  # its row repeats the nose tip's vertex: skipped
    with caplog.at_level(logging.WARNING, logger="server.core.fdp.model"):
        fapu = compute_fapu0(fdp, mesh.vertices)  # no FdpError any more
    assert set(fapu) == set(DISTANCE_FAPUS)
    for (num, den), (lo, hi) in PLAUSIBLE_RATIOS.items():
        assert lo <= fapu[num] / fapu[den] <= hi, (num, den)
    # Reported, once, in the FDP's warnings and the log.
    notes = [w for w in fdp.warnings if "no FP 9.15" in w]
    assert len(notes) == 1
    assert "substitute" in notes[0]
    assert any("no FP 9.15" in r.getMessage() for r in caplog.records)
    compute_fapu0(fdp, mesh.vertices)
    assert len([w for w in fdp.warnings if "no FP 9.15" in w]) == 1


def test_greta_substitute_is_the_nose_lip_corner_of_the_profile(greta: tuple[Mesh, Path]) -> None:
    mesh, path = greta
    fdp = load_fdp(path, mesh)
    found = estimate_nose_bottom(fdp, mesh.vertices)
    assert found is not None
    pos, vertex = found
    tip, lip = fdp.position("9.3", mesh.vertices), fdp.position("8.1", mesh.vertices)
    assert tip is not None
    assert lip is not None
    assert pos[0] == pytest.approx(0.0, abs=1e-6)  # on the midline
    assert lip[1] < pos[1] < tip[1]
    # Behind both the tip and the lip (a concave corner), on the face, not the back of the head.
    assert pos[2] < min(tip[2], lip[2])
    assert pos[2] > lip[2] - (tip[1] - lip[1])
    # The nostril borders are not used: they sit near the height of the nose tip.
    nostril = fdp.position("9.1", mesh.vertices)
    assert nostril is not None
    assert pos[1] < nostril[1] - 1.0
    assert mesh.vertices[vertex].tolist() == pos.tolist()


def test_demo_face_substitute_finds_the_mapped_9_15() -> None:
    from server.core.demo.face import demo_fdp, demo_mesh
    from server.errors import MeshError

    try:
        mesh = demo_mesh()
    except MeshError as exc:
        pytest.skip(str(exc))
    fdp = demo_fdp(mesh)
    found = estimate_nose_bottom(fdp, mesh.vertices)
    assert found is not None
    assert found[1] == fdp.vertex("9.15")


def test_file_values_win_over_the_substitute(greta: tuple[Mesh, Path]) -> None:
    mesh, path = greta
    fdp = load_fdp(path, mesh)
    fdp.fapu0 = {Fapu.ENS: 9.0, Fapu.MNS: 4.0}
    fapu = compute_fapu0(fdp, mesh.vertices)
    assert (fapu[Fapu.ENS], fapu[Fapu.MNS]) == (9.0, 4.0)
    assert not [w for w in fdp.warnings if "no FP 9.15" in w]
