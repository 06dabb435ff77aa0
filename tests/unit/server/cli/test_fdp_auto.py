"""``facecast fdp auto``: the FDP it writes loads strictly, with a confidence per point."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.cli.fdp_auto import mesh_copy_path

facemesh = pytest.importorskip("client.tracking.facemesh")


def test_the_mesh_copy_goes_beside_the_fdp() -> None:
    assert mesh_copy_path(Path("out/head.fdp.json"), None) == Path("out/head.fdp.mesh.obj")
    assert mesh_copy_path(Path("out/head.json"), "x.obj") == Path("x.obj")


def test_fdp_auto_writes_an_fdp_that_loads_strictly_with_confidences(tmp_path: Path) -> None:
    try:
        facemesh.mediapipe()
    except facemesh.VisionUnavailable as exc:
        pytest.skip(str(exc))
    from server.cli.main import main
    from server.core.demo.face import canonical_mesh
    from server.core.fdp.model import load_fdp
    from server.core.mesh import load_mesh, write_obj

    obj = tmp_path / "head.obj"
    write_obj(canonical_mesh(), obj)
    out = tmp_path / "head.fdp.json"
    assert main(["fdp", "auto", str(obj), "--out", str(out), "--quiet"]) == 0
    copy = tmp_path / "head.fdp.mesh.obj"
    fdp = load_fdp(out, load_mesh(copy if copy.is_file() else obj))
    assert len(fdp.points) >= 50
    assert fdp.auto is not None
    assert all(p.confidence is not None for p in fdp.points.values())
