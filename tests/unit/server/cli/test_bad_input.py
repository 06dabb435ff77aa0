"""Server-side commands given bad input: one clear error line (exit 1), never a traceback,
never a silent success, never an input overwritten by an output.

Each test runs the real console entry point (:func:`server.cli.main.main`) where that is fast, and
the argument check itself where the command would otherwise run for minutes.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from server.errors import BenchError, FdpError, MeshError, ServerError

TOY_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n"


def _fail(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``facecast ARGV``; assert exit 1 with exactly one ``error:`` line; return it."""
    from server.cli.main import main

    assert main(argv) == 1
    lines = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(lines) == 1, lines
    return lines[0]


def _demo_fdp_file(path: Path) -> Path:
    from server.core.demo.face import demo_fdp_text

    path.write_text(demo_fdp_text(), encoding="utf-8")
    return path


def _parse(register: object, argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="bench"))  # type: ignore[operator]
    return parser.parse_args(argv)


# -- bench messages ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--repeat", "0", "--quick"], "--repeat 0: must be at least 1"),
        (["--frames", "0", "--quick"], "--frames 0: must be at least 1"),
        (["--frames", "-5", "--quick"], "--frames -5: must be at least 1"),
        (["--iterations", "0"], "--iterations 0: must be at least 1"),
    ],
)
def test_bench_messages_refuses_counts_below_one(
    argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    line = _fail(["bench", "messages", *argv], capsys)
    assert line == f"facecast bench messages: error: {expected}"


# -- bench codec ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["--quick", "--max-frames", "0"],
        ["--quick", "--synthetic", "--max-frames", "0"],
        ["--synthetic", "--repeat", "0"],
    ],
)
def test_bench_codec_refuses_counts_below_one(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    line = _fail(["bench", "codec", *argv], capsys)
    assert line.startswith("facecast bench codec: error: --")
    assert "must be at least 1" in line


def test_bench_codec_without_fap_files_is_a_bench_error(tmp_path: Path) -> None:
    from server.bench import codec as bench_codec

    args = _parse(bench_codec.register_bench, ["codec", "--fap-dir", str(tmp_path)])
    with pytest.raises(BenchError, match=r"no \.fap files under .*--synthetic"):
        bench_codec.run(args)


def test_bench_codec_json_never_overwrites_a_fap_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fap = tmp_path / "in.fap"
    fap.write_text("2.1 x 25 1\n", encoding="utf-8")
    line = _fail(["bench", "codec", "--fap-dir", str(tmp_path), "--json", str(fap)], capsys)
    assert f"--json {fap} is an input file" in line
    assert fap.read_text(encoding="utf-8") == "2.1 x 25 1\n"


# -- bench fidelity ------------------------------------------------------------------------------


def _track(path: Path, frames: int, valid: int | None = None) -> Path:
    rng = np.random.default_rng(frames)
    landmarks = rng.uniform(0.3, 0.7, size=(frames, 478, 3))
    if valid is not None:
        landmarks[valid:] = np.nan
    with path.open("wb") as fh:  # a file object: np.savez adds ".npz" to a bare name
        np.savez(fh, landmarks=landmarks, width=640, height=480, fps=30.0)
    return path


def test_bench_fidelity_without_a_track_says_what_it_needs(
    capsys: pytest.CaptureFixture[str],
) -> None:
    line = _fail(["bench", "fidelity"], capsys)
    assert line.startswith("facecast bench fidelity: error: ")
    assert "pass --track FILE.npz, a MediaPipe FaceMesh track" in line


def test_bench_all_without_a_track_skips_fidelity_and_says_so(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from server.cli.main import main

    assert main(["bench", "all", "--only", "fidelity"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["benchmarks"]["fidelity"] == {"skipped": "no --track FILE.npz given"}
    assert "bench fidelity skipped: it needs --track FILE.npz" in out.err


def test_bench_fidelity_refuses_a_track_too_short_to_fit_and_score(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    one = _track(tmp_path / "one.npz", 1)
    line = _fail(["bench", "fidelity", "--track", str(one)], capsys)
    assert line.startswith(f"facecast bench fidelity: error: --track {one}: 0 usable frame(s)")
    assert "need at least 4" in line
    # three faces in five frames: 2 usable besides the neutral, still too few to split
    short = _track(tmp_path / "short.npz", 5, valid=3)
    assert "2 usable frame(s)" in _fail(["bench", "fidelity", "--track", str(short)], capsys)


def test_bench_fidelity_refuses_a_fit_track_without_frames(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scored = _track(tmp_path / "scored.npz", 6)
    fit = _track(tmp_path / "fit.npz", 1)
    argv = ["bench", "fidelity", "--track", str(scored), "--fit-track", str(fit)]
    line = _fail(argv, capsys)
    assert f"error: --fit-track {fit}: 0 usable frame(s)" in line
    assert "need at least 2 to fit on" in line


def test_bench_fidelity_plot_path_is_the_file_really_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from server.bench.fidelity.bench import _plot, plot_path

    assert plot_path(tmp_path / "chart") == tmp_path / "chart.png"
    assert plot_path(tmp_path / "chart.svg") == tmp_path / "chart.svg"
    with pytest.raises(BenchError, match="is a directory"):
        plot_path(tmp_path)
    with pytest.raises(BenchError, match=r"'\.foo' is not an image format"):
        plot_path(tmp_path / "chart.foo")
    rows = [{"deformer": "none", "mean_ipd": 0.1, "p95_ipd": 0.2}]
    out = plot_path(tmp_path / "chart")
    _plot(rows, out)
    assert out.is_file()
    assert f"wrote {out}" in capsys.readouterr().err


def test_bench_fidelity_outputs_never_overwrite_the_track(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the track is found by content, so even a track named like an image is one
    for option, name in (("--json", "t.npz"), ("--plot", "t.png")):
        track = _track(tmp_path / name, 6)
        before = track.read_bytes()
        argv = ["bench", "fidelity", "--track", str(track), option, str(track)]
        line = _fail(argv, capsys)
        assert f"{option} {track} is an input file (the track {track})" in line
        assert track.read_bytes() == before


# -- bench fanout (the argument check only: a run takes minutes) -----------------------------------


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--seconds", "-1"], "--seconds -1: must be in 0.5..120"),
        (["--seconds", "0"], "--seconds 0: must be in 0.5..120"),
        (["--seconds", "nan"], "--seconds nan: must be in 0.5..120"),
        (["--latency-viewers", "-1"], "--latency-viewers -1: must be in 1..4000"),
        (["--warmup", "-1"], "--warmup -1: must be in 0..60 seconds"),
        (["--processes", "0"], "--processes 0: must be in 1..64"),
        (["--processes", "-1"], "--processes -1: must be in 1..64"),
        (["--steps", "5000"], "--steps 5000: at most 4000 per step"),
    ],
)
def test_bench_fanout_checks_its_arguments(argv: list[str], expected: str) -> None:
    from server.bench.fanout.bench import register_bench
    from server.bench.fanout.plan import check_args

    args = _parse(register_bench, ["fanout", "--quick", *argv])
    with pytest.raises(BenchError) as caught:
        check_args(args)
    assert str(caught.value) == expected


def test_bench_fanout_plan_keeps_given_values() -> None:
    from server.bench.fanout.bench import register_bench
    from server.bench.fanout.plan import FULL_SESSIONS, Plan, check_args

    args = _parse(register_bench, ["fanout", "--quick"])
    assert check_args(args) == Plan((100, 300), (4, 8), 3.0)
    args = _parse(register_bench, ["fanout", "--seconds", "0.5", "--steps", "7"])
    assert check_args(args) == Plan((7,), FULL_SESSIONS, 0.5)


def test_bench_fanout_cli_fails_before_starting_anything(
    capsys: pytest.CaptureFixture[str],
) -> None:
    line = _fail(["bench", "fanout", "--seconds", "-1", "--quick"], capsys)
    assert line == "facecast bench fanout: error: --seconds -1: must be in 0.5..120"


# -- morph ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "reason"),
    [("m.fap", "'.fap' is not a mesh format"), ("m", "no file extension")],
)
def test_morph_refuses_an_output_format_it_cannot_write(
    name: str, reason: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = _demo_fdp_file(tmp_path / "target.fdp.json")
    out = tmp_path / name
    line = _fail(["morph", "demo", "--target", str(target), "--out", str(out)], capsys)
    assert line == (
        f"facecast morph: error: --out {out}: {reason}; write .obj, .ply, .glb, .gltf, .stl or .off"
    )
    assert not out.exists()


def test_morph_refuses_a_directory_as_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = _demo_fdp_file(tmp_path / "target.fdp.json")
    line = _fail(["morph", "demo", "--target", str(target), "--out", str(tmp_path)], capsys)
    assert f"--out {tmp_path} is a directory" in line


def test_morph_blames_the_empty_target_not_the_generic(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "empty.fdp.json"
    target.write_text(json.dumps({"format": "facecast-fdp/1", "points": {}}), encoding="utf-8")
    argv = ["morph", "demo", "--target", str(target), "--out", str(tmp_path / "m.obj")]
    line = _fail(argv, capsys)
    if "demo face" in line and "node_modules" in line:  # pragma: no cover - assets absent
        pytest.skip(line)
    assert line.startswith(f"facecast morph: error: --target {target}: gives 0 feature point(s)")
    assert "demo_face" not in line
    assert not (tmp_path / "m.obj").exists()


def test_morph_reports_the_target_file_when_too_few_are_shared() -> None:
    from protocol.feature_points import FeaturePoint
    from server.core.demo.face import demo_fdp, demo_mesh
    from server.core.morph import morph

    try:
        mesh = demo_mesh()
    except MeshError as exc:  # pragma: no cover - assets absent
        pytest.skip(str(exc))
    targets = {FeaturePoint(2, 1): np.zeros(3), FeaturePoint(2, 2): np.ones(3)}
    with pytest.raises(FdpError, match=r"^t\.json: only 2 of its 2 feature points are also in"):
        morph(mesh, demo_fdp(mesh), targets, target_source="t.json")


def test_morph_accepts_demo_as_target_mesh(tmp_path: Path) -> None:
    from server.cli.main import main
    from server.core.demo.face import demo_fdp, demo_mesh
    from server.core.fdp.model import fdp_to_json
    from server.core.mesh import load_mesh

    try:
        mesh = demo_mesh()
    except MeshError as exc:  # pragma: no cover - assets absent
        pytest.skip(str(exc))
    doc = json.loads(fdp_to_json(demo_fdp(mesh)))
    assert any("vertex" in p for p in doc["points"].values())  # references need the mesh
    target = tmp_path / "target.fdp.json"
    target.write_text(json.dumps(doc), encoding="utf-8")
    out = tmp_path / "m.ply"
    argv = ["morph", "demo", "--target", str(target), "--target-mesh", "demo", "--out", str(out)]
    assert main(argv) == 0
    np.testing.assert_allclose(load_mesh(out).vertices, mesh.vertices, atol=1e-6)


def test_morph_never_overwrites_its_inputs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mesh = tmp_path / "v.obj"
    mesh.write_text(TOY_OBJ, encoding="utf-8")
    fdp = tmp_path / "v.fdp.json"
    fdp.write_text("{}", encoding="utf-8")
    base = ["morph", str(mesh), "--fdp", str(fdp), "--target", str(fdp)]
    line = _fail([*base, "--target-mesh", str(mesh), "--out", str(mesh)], capsys)
    assert line == (
        f"facecast morph: error: --out {mesh} is an input file (the generic mesh {mesh}); "
        "choose another output"
    )
    alias = tmp_path / "alias.obj"
    alias.symlink_to(mesh)
    assert "is an input file" in _fail([*base, "--out", str(alias)], capsys)
    assert mesh.read_text(encoding="utf-8") == TOY_OBJ


# -- weights -------------------------------------------------------------------------------------


@pytest.mark.parametrize("degrees", ["-10", "0", "91", "nan"])
def test_weights_angle_limit_is_reported_in_degrees(
    degrees: str, capsys: pytest.CaptureFixture[str]
) -> None:
    line = _fail(["weights", "demo", "--no-cache", "--angle-limit", degrees], capsys)
    shown = f"{float(degrees):g}"
    assert line == (
        f"facecast weights: error: --angle-limit {shown}°: must be in (0, 90] degrees "
        "(eq. 2 needs positive cosines)"
    )
    assert "rad" not in line


def test_weights_angle_limit_in_range_is_converted_to_radians() -> None:
    from server.cli.weights import _angle_limit

    assert _angle_limit(None) == pytest.approx(math.pi / 2)
    assert _angle_limit(90.0) == pytest.approx(math.pi / 2)
    assert _angle_limit(45.0) == pytest.approx(math.pi / 4)


def test_weights_cache_dir_that_is_a_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    not_a_dir = tmp_path / "cache"
    not_a_dir.write_text("x", encoding="utf-8")
    line = _fail(["weights", "demo", "--cache-dir", str(not_a_dir)], capsys)
    assert line == (
        f"facecast weights: error: --cache-dir {not_a_dir} is a file, not a directory; "
        "point it at a directory (or use --no-cache)"
    )
    assert not_a_dir.read_text(encoding="utf-8") == "x"


def test_weights_out_never_overwrites_the_mesh_or_fdp(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mesh = tmp_path / "v.obj"
    mesh.write_text(TOY_OBJ, encoding="utf-8")
    fdp = tmp_path / "v.fdp.json"
    fdp.write_text("{}", encoding="utf-8")
    for victim, role in ((mesh, "the mesh"), (fdp, "the FDP")):
        argv = ["weights", str(mesh), "--fdp", str(fdp), "--no-cache", "--out", str(victim)]
        line = _fail(argv, capsys)
        assert f"--out {victim} is an input file ({role} {victim})" in line
    assert mesh.read_text(encoding="utf-8") == TOY_OBJ
    assert fdp.read_text(encoding="utf-8") == "{}"


def test_a_directory_is_not_a_mesh(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from server.core.mesh import load_mesh

    with pytest.raises(MeshError, match="is a directory, not a mesh file"):
        load_mesh(tmp_path)
    line = _fail(["weights", str(tmp_path), "--fdp", str(tmp_path)], capsys)
    assert line == (
        f"facecast weights: error: {tmp_path}: is a directory, not a mesh file; "
        "give the mesh file inside it"
    )


# -- fdp -----------------------------------------------------------------------------------------


def test_fdp_check_names_a_directory_and_its_action(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = _fail(["fdp", "check", str(tmp_path)], capsys)
    assert line == (
        f"facecast fdp check: error: {tmp_path}: is a directory, not a mesh file; "
        "give the mesh file inside it"
    )
    line = _fail(["fdp", "check", "demo", str(tmp_path)], capsys)
    if "node_modules" in line:  # pragma: no cover - demo assets absent
        pytest.skip(line)
    assert line == (
        f"facecast fdp check: error: {tmp_path}: is a directory, not an FDP file; "
        "give the FDP file inside it"
    )


def test_fdp_import_point_that_is_not_a_feature_point(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fdp = _demo_fdp_file(tmp_path / "in.fdp.json")
    base = ["fdp", "import", str(fdp), "--mesh", "demo", "--out", str(tmp_path / "o.json")]
    line = _fail([*base, "--point", "99.1=5"], capsys)
    if "node_modules" in line:  # pragma: no cover - demo assets absent
        pytest.skip(line)
    assert line.startswith("facecast fdp import: error: --point '99.1=5': feature point 99.1")
    assert "is not one of the 84 MPEG-4 feature points" in line
    assert "expected FP=VERTEX" not in line
    line = _fail([*base, "--point", "9.15=abc"], capsys)
    assert "vertex 'abc' is not a whole number" in line
    for bad in ("garbage", "=5", "9.15="):
        assert "expected FP=VERTEX" in _fail([*base, "--point", bad], capsys)
    assert not (tmp_path / "o.json").exists()


def test_fdp_import_never_overwrites_its_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fdp = tmp_path / "v_FDPs.txt"
    fdp.write_text("#START\n", encoding="utf-8")
    mesh = tmp_path / "v.obj"
    mesh.write_text(TOY_OBJ, encoding="utf-8")
    for victim, role in ((fdp, "the FDP"), (mesh, "the mesh")):
        argv = ["fdp", "import", str(fdp), "--mesh", str(mesh), "--out", str(victim)]
        line = _fail(argv, capsys)
        assert line == (
            f"facecast fdp import: error: --out {victim} is an input file ({role} {victim}); "
            "choose another output"
        )
    assert fdp.read_text(encoding="utf-8") == "#START\n"
    assert mesh.read_text(encoding="utf-8") == TOY_OBJ


def test_check_output_allows_new_and_unrelated_files(tmp_path: Path) -> None:
    from server.cli.paths import check_output

    src = tmp_path / "in.txt"
    src.write_text("x", encoding="utf-8")
    other = tmp_path / "other.txt"
    other.write_text("y", encoding="utf-8")
    inputs = [("the input", src), ("a built-in", None), ("a missing one", tmp_path / "nope")]
    assert check_output("--out", tmp_path / "new.txt", inputs) == tmp_path / "new.txt"
    assert check_output("--out", other, inputs) == other
    with pytest.raises(ServerError, match="is an input file"):
        check_output("--out", src, inputs)


def test_cli_error_prefix_names_the_action() -> None:
    from server.cli.main import command_label

    assert command_label(argparse.Namespace(command="fdp", fdp_command="import")) == "fdp import"
    assert command_label(argparse.Namespace(command="bench", bench="codec")) == "bench codec"
    assert command_label(argparse.Namespace(command="bench", bench=None)) == "bench"
    assert command_label(argparse.Namespace(command="fap info")) == "fap info"
    assert command_label(argparse.Namespace(command="weights")) == "weights"
