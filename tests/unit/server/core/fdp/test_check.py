"""server.core.fdp.check (the lint) and server.cli.fdp (`facecast fdp check / import`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.cli import fdp as cli_fdp
from server.core.demo import face as demo
from server.core.fdp.check import Finding, Severity, check_fdp, format_table
from server.core.fdp.facecast_json import parse_json
from server.core.fdp.model import load_fdp
from server.core.fdp.raw import RawFdp
from server.core.mesh import Mesh, load_mesh
from tests.support.paths import SAMPLES


@pytest.fixture(scope="module")
def demo_raw() -> RawFdp:
    return parse_json(demo.demo_fdp_text(), "demo_face.fdp.json")


def codes(findings: list[Finding], severity: Severity | None = None) -> dict[str, list[str | None]]:
    out: dict[str, list[str | None]] = {}
    for f in findings:
        if severity is None or f.severity is severity:
            out.setdefault(f.code, []).append(f.point)
    return out


def test_closed_canonical_face_is_reported(demo_raw: RawFdp) -> None:
    findings = check_fdp(demo.canonical_mesh(), demo_raw)
    closed = [f for f in findings if f.code == "closed"]
    assert {f.point for f in closed} == {"2.2", "3.1", "3.2"}  # mouth, left eye, right eye
    assert all(f.severity is Severity.ERROR for f in closed)
    assert "mouth" in closed[0].message or "eye" in closed[0].message


def test_opened_demo_face_is_clean(demo_raw: RawFdp) -> None:
    findings = check_fdp(demo.demo_mesh(), demo_raw)
    assert [f for f in findings if f.severity is Severity.ERROR] == []
    found = codes(findings)
    assert "closed" not in found
    assert "side" not in found
    assert "unpaired" not in found
    assert "far" not in found
    assert "ratio" not in found
    # a face mask: no tongue, no ears; pupils off the mesh; eyeball FAPs ignored
    assert set(found["missing"]) >= {"6.1", "6.2", "10.1", "10.4", "3.5", "3.6"}
    assert len(found["rigid"]) == 2


def test_greta_head() -> None:
    mesh = load_mesh(SAMPLES / "greta/greta_head.obj")
    findings = check_fdp(mesh, SAMPLES / "greta/greta_FDPs.txt")
    # 9.15 is a placeholder there: ENS0 and MNS0 come from the estimated subnasale instead
    assert not codes(findings, Severity.ERROR)
    warnings = codes(findings, Severity.WARNING)
    assert set(warnings["far"]) == {"6.1", "6.2", "6.3", "6.4"}  # tongue points, no tongue
    assert "closed" not in codes(findings)  # the head's mouth and eyes are open


def _toy() -> tuple[Mesh, dict[str, Any]]:
    """A flat 'face' with an open mouth: a ring of quads around a slit."""
    # two rows of vertices above and below a mouth slit, joined at the corners
    xs = np.linspace(-2.0, 2.0, 9)
    top = [(x, 0.2 + 0.0 * x, 0.0) for x in xs]
    bottom = [(x, -0.2, 0.0) for x in xs[1:-1]]
    outer_top = [(x, 1.0, 0.0) for x in xs]
    outer_bottom = [(x, -1.0, 0.0) for x in xs]
    verts = np.array(top + bottom + outer_top + outer_bottom, dtype=np.float64)
    # inner ring: top[0..8] then bottom reversed back to the left corner
    n = 9
    ring_bottom = [0] + [n + i for i in range(7)] + [8]  # left corner, bottom row, right corner
    faces = []
    ot, ob = 2 * n - 2, 3 * n - 2
    for i in range(8):
        faces += [[i, i + 1, ot + i + 1], [i, ot + i + 1, ot + i]]
        a, b = ring_bottom[i], ring_bottom[i + 1]
        faces += [[a, ob + i + 1, b], [a, ob + i, ob + i + 1]]
    mesh = Mesh(vertices=verts, faces=np.array(faces), source="toy.obj")
    points = {
        "2.2": {"vertex": 4},
        "2.3": {"vertex": n + 3},
        "2.4": {"vertex": 8},
        "2.5": {"vertex": 0},
        "8.1": {"vertex": ot + 4},
        "8.2": {"vertex": ob + 4},
        "8.3": {"position": [2.0, 1.0, 0.0]},
        "8.4": {"vertex": ot},
    }
    return mesh, {"format": "facecast-fdp/1", "points": points}


def _lint(mesh: Mesh, content: dict[str, Any]) -> list[Finding]:
    return check_fdp(mesh, parse_json(json.dumps(content), "toy.json"))


def test_toy_open_mouth_not_closed() -> None:
    mesh, content = _toy()
    assert "closed" not in codes(_lint(mesh, content))


def test_toy_closed_mouth_found() -> None:
    mesh, content = _toy()
    bridged = Mesh(
        vertices=mesh.vertices,
        faces=np.vstack([mesh.faces, [[4, 9 + 3, 5]]]),  # one face across the slit
        source="bridged.obj",
    )
    found = codes(_lint(bridged, content), Severity.ERROR)
    assert found["closed"] == ["2.2"]


def test_toy_side_unpaired_duplicate_far() -> None:
    mesh, content = _toy()
    pts = content["points"]
    pts["2.4"], pts["2.5"] = pts["2.5"], pts["2.4"]  # left corner at -x
    pts["2.6"] = {"vertex": 6}  # no 2.7
    pts["2.8"] = {"vertex": 4}  # same vertex as 2.2
    pts["2.10"] = {"position": [1.0, -1.0, 3.0]}  # far in front of the mesh
    findings = _lint(mesh, content)
    found = codes(findings)
    assert {"2.4", "2.5"} <= set(found["side"])
    assert "2.6" in found["unpaired"]
    assert found["duplicate"] == ["2.8"]
    assert found["far"] == ["2.10"]
    dup = next(f for f in findings if f.code == "duplicate")
    assert dup.severity is Severity.ERROR
    assert dup.vertex == 4
    assert "own vertex" in dup.fix


def test_toy_implausible_ratio() -> None:
    mesh, content = _toy()
    content["fapu0"] = {"ES": 1.0, "IRISD": 0.1, "ENS": 1.0, "MNS": 1.0}  # MW0 = 4 from points
    found = codes(_lint(mesh, content), Severity.WARNING)
    assert "ratio" in found
    content["fapu0"] = {"ES": 4.0, "IRISD": 0.5, "ENS": 2.5, "MNS": 1.0}
    assert "ratio" not in codes(_lint(mesh, content))


def test_disconnected_piece_reported() -> None:
    mesh, content = _toy()
    extra = np.array([[5, 5, 5], [6, 5, 5], [5, 6, 5]], dtype=np.float64)
    k = mesh.vertex_count
    two = Mesh(
        vertices=np.vstack([mesh.vertices, extra]),
        faces=np.vstack([mesh.faces, [[k, k + 1, k + 2]]]),
        source="two.obj",
    )
    found = codes(_lint(two, content))
    assert "components" in found
    content["rigid_parts"] = [{"name": "tongue", "vertices": [k, k + 1, k + 2]}]
    assert "components" not in codes(_lint(two, content))


def test_findings_serialise_and_table() -> None:
    mesh, content = _toy()
    findings = _lint(mesh, content)
    rows = [f.to_dict() for f in findings]
    assert json.loads(json.dumps(rows)) == rows
    assert {r["severity"] for r in rows} <= {"error", "warning", "info"}
    table = format_table(findings)
    assert "fix:" in table
    assert table.rstrip().endswith("note(s)")
    order = [f.severity for f in findings]
    rank = {Severity.ERROR: 0, Severity.WARNING: 1, Severity.INFO: 2}
    assert order == sorted(order, key=rank.__getitem__)


# -- CLI -------------------------------------------------------------------------------------------


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="facecast")
    sub = parser.add_subparsers(dest="command")
    cli_fdp.register(sub)
    args = parser.parse_args(argv)
    result: int = args.func(args)
    return result


def test_cli_check_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mesh, content = _toy()
    import trimesh

    mesh_path = tmp_path / "toy.obj"
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(mesh_path)
    fdp_path = tmp_path / "toy.json"
    fdp_path.write_text(json.dumps(content))
    rc = run_cli(["fdp", "check", str(mesh_path), str(fdp_path), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert doc["vertex_count"] == mesh.vertex_count
    assert rc == (1 if any(f["severity"] == "error" for f in doc["findings"]) else 0)
    assert rc == 1  # the toy has no eyes: FAPU IRISD/ES/ENS cannot be measured


def test_cli_check_demo(capsys: pytest.CaptureFixture[str]) -> None:
    assert run_cli(["fdp", "check", "demo"]) == 0
    assert "0 error(s)" in capsys.readouterr().out


def test_cli_import_greta(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mesh_path = SAMPLES / "greta/greta_head.obj"
    out = tmp_path / "greta.fdp.json"
    rc = run_cli(
        ["fdp", "import", str(SAMPLES / "greta/greta_FDPs.txt"),
         "--mesh", str(mesh_path), "--out", str(out)]
    )  # fmt: skip
    assert rc == 0
    captured = capsys.readouterr()
    assert "placeholder skipped" in captured.err
    assert "kept off the mesh" in captured.err
    doc = json.loads(out.read_text())
    assert doc["format"] == "facecast-fdp/1"
    assert doc["mesh"] == "greta_head.obj"
    assert doc["points"]["8.1"] == {"vertex": 2123}
    assert doc["points"]["6.2"]["snap"] is False  # no tongue in the head: off the mesh
    # the output loads strictly and keeps every point
    fdp = load_fdp(out, load_mesh(mesh_path))
    assert len(fdp.points) == 39
    assert len(fdp.reference_points) == 4
    assert fdp.head_pivot is not None
    assert not fdp.head_pivot_estimated


def test_cli_import_xface_needs_matching_mesh(realdata: Path, tmp_path: Path) -> None:
    from server.errors import FdpError

    with pytest.raises(
        FdpError, match=r"alice\.fdp: <fdp name='4\.4'> #17: vertex 4885 is out of range"
    ):
        run_cli(
            ["fdp", "import", str(realdata / "fdp/xface/alice.fdp"),
             "--mesh", str(SAMPLES / "greta/greta_head.obj"),
             "--out", str(tmp_path / "x.json")]
        )  # fmt: skip


def test_cli_import_point_option_completes_greta(tmp_path: Path) -> None:
    from protocol.faps import DISTANCE_FAPUS
    from server.core.fdp.model import compute_fapu0

    mesh_path = SAMPLES / "greta/greta_head.obj"
    out = tmp_path / "greta.fdp.json"
    argv = ["fdp", "import", str(SAMPLES / "greta/greta_FDPs.txt"),
            "--mesh", str(mesh_path), "--out", str(out), "--point", "9.15=2151"]  # fmt: skip
    assert run_cli(argv) == 0
    mesh = load_mesh(mesh_path)
    fdp = load_fdp(out, mesh)
    assert fdp.vertex("9.15") == 2151
    assert set(compute_fapu0(fdp, mesh.vertices)) == set(DISTANCE_FAPUS)
    assert not [f for f in check_fdp(mesh, out) if f.severity is Severity.ERROR]


def test_cli_import_bad_point_option(tmp_path: Path) -> None:
    from server.errors import FdpError

    argv = ["fdp", "import", str(SAMPLES / "greta/greta_FDPs.txt"),
            "--mesh", str(SAMPLES / "greta/greta_head.obj"),
            "--out", str(tmp_path / "x.json"), "--point", "9.16=3"]  # fmt: skip
    # the syntax is right: the message must say 9.16 is no MPEG-4 feature point
    with pytest.raises(FdpError, match=r"--point '9\.16=3': feature point 9\.16 is not one of"):
        run_cli(argv)


def test_mirrored_mesh_reported(demo_raw: RawFdp) -> None:
    mesh = demo.demo_mesh()
    mirrored = Mesh(mesh.vertices * [-1, 1, 1], mesh.faces[:, ::-1], source="mirrored.obj")
    findings = check_fdp(mirrored, demo_raw)
    side = [f for f in findings if f.code == "side"]
    assert any("mesh is mirrored" in f.message for f in side)
    assert {f.point for f in side if f.point} >= {"2.4", "3.7", "8.10"}
    assert any(f.code == "fapu" and f.severity is Severity.ERROR for f in findings)  # ES0 < 0


def test_upper_below_lower_reported() -> None:
    mesh, content = _toy()
    pts = content["points"]
    pts["2.2"], pts["2.3"] = pts["2.3"], pts["2.2"]
    assert codes(_lint(mesh, content))["order"] == ["2.2"]
