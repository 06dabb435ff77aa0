"""Bad input to the client commands gets one clear error line, never a traceback or a hang.

Each case runs the command through the composition root (``server.cli.main.main``), which prints
``facecast <cmd>: error: <message>`` and returns 1 for the packages' errors and re-raises
anything else (so an unexpected exception fails the test with its traceback).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from client.cli.outputs import refuse_overwriting_inputs, same_file
from client.endpoints import check_url
from client.errors import ClientError, ConnectError, ServerRefused
from client.load.config import LoadtestConfig
from client.load.report import plot_path, write_plot
from client.load.summary import check_step
from server.cli.main import main

# A C3D file's first bytes: not UTF-8 (0xa5 at offset 8, as in the audited LeftFoot file).
BINARY = b"\x02P\x00\x00h\x01\x01\x00\xa5\x02\x00\x00" + bytes(range(256)) * 4


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    err = capsys.readouterr().err
    return code, err


def _error_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith(f"facecast {command}: error: ")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture
def fap_file(tmp_path: Path) -> Path:
    path = tmp_path / "in.fap"
    mask = " ".join(["0", "0", "1"] + ["0"] * 65)
    path.write_text(f"2.1 t 25 3\n{mask}\n0 100\n{mask}\n1 200\n{mask}\n2 300\n")
    return path


@pytest.fixture
def npz_file(tmp_path: Path) -> Path:
    path = tmp_path / "take.npz"
    np.savez(path, landmarks=np.zeros((2, 478, 3)), fps=30.0, width=640.0, height=360.0)
    return path


# -- 1. an out-of-range port is refused where the URL is checked ------------------------------


@pytest.mark.parametrize("port", ["99999", "65536", "0", "abc", "-1"])
def test_check_url_refuses_bad_ports(port: str) -> None:
    with pytest.raises(ConnectError, match=r"port must be 1\.\.65535"):
        check_url(f"ws://127.0.0.1:{port}")
    assert check_url("ws://127.0.0.1:65535").port == 65535
    assert check_url("http://[::1]:1/x").port == 1


@pytest.mark.parametrize("command", ["replay", "view", "track"])
def test_bad_port_is_one_error_line(
    capsys: pytest.CaptureFixture[str], fap_file: Path, npz_file: Path, command: str
) -> None:
    url = "ws://127.0.0.1:99999"
    argv = {
        "replay": ["replay", str(fap_file), "--url", url],
        "view": ["view", "--headless", "--url", url],
        "track": ["track", "mediapipe", str(npz_file), "--url", url, "--session", "s"],
    }[command]
    code, err = _run(capsys, *argv)
    assert code == 1
    line = _error_line(err, command)
    assert line.endswith(f"{url}: port must be 1..65535, got '99999'")
    assert "tracking:" not in err  # refused before the (slow) tracking starts


# -- 2. a binary --map file -------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["mediapipe", "openface", "c3d"])
def test_binary_map_file_is_one_error_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, kind: str
) -> None:
    bad_map = tmp_path / "markers.c3d"
    bad_map.write_bytes(BINARY)
    track = tmp_path / "take.bin"  # the map is read first, so the track is never opened
    track.write_bytes(b"")
    out = tmp_path / "t.fap"
    code, err = _run(capsys, "track", kind, str(track), "--out", str(out), "--map", str(bad_map))
    assert code == 1
    line = _error_line(err, "track")
    assert f"{bad_map}: not a text (UTF-8 JSON" in line
    assert "map file" in line
    assert not out.exists()


# -- 3. a file that is not an .npz at all -----------------------------------------------------


@pytest.mark.parametrize(
    ("name", "data", "hint"),
    [
        ("take.c3d", BINARY, "facecast track c3d"),
        ("random.bin", bytes(range(256)) * 8, None),
        ("OpenFace_Test.csv", b"frame, face_id, timestamp\n1, 0, 0.0\n", "facecast track openface"),
    ],
)
def test_not_an_npz_says_what_is_expected(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, name: str, data: bytes, hint: str | None
) -> None:
    path = tmp_path / name
    path.write_bytes(data)
    code, err = _run(capsys, "track", "mediapipe", str(path), "--out", str(tmp_path / "t.fap"))
    assert code == 1
    line = _error_line(err, "track")
    assert f"{path}: not an .npz archive; expected a MediaPipe FaceMesh track" in line
    assert "pickle" not in line
    if hint is not None:
        assert hint in line


# -- 4. view: image size and wait are checked before connecting -------------------------------


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--size", "0", "--size must be 16..4096 pixels, got 0"),
        ("--size", "-5", "--size must be 16..4096 pixels, got -5"),
        ("--size", "100000", "--size must be 16..4096 pixels, got 100000"),
        ("--wait", "-1", "--wait must be 0..600 seconds, got -1"),
        ("--wait", "nan", "--wait must be 0..600 seconds, got nan"),
        ("--seconds", "-1", "--seconds must be >= 0"),
    ],
)
def test_view_options_are_checked_before_connecting(
    capsys: pytest.CaptureFixture[str], refused_port: int, option: str, value: str, message: str
) -> None:
    url = f"ws://127.0.0.1:{refused_port}"
    code, err = _run(capsys, "view", "--headless", "--url", url, option, value)
    assert code == 1
    line = _error_line(err, "view")
    assert message in line, line
    assert "cannot connect" not in line


# -- 5. loadtest: nobody connected, nothing arrived, bad options ------------------------------


def test_loadtest_with_no_viewer_connected_fails(
    capsys: pytest.CaptureFixture[str], refused_port: int, tmp_path: Path
) -> None:
    url = f"ws://127.0.0.1:{refused_port}"
    report = tmp_path / "r.json"
    argv = ["loadtest", "--url", url, "--viewers", "2", "--seconds", "1", "--processes", "1"]
    code, err = _run(capsys, *argv, "--json", str(report))
    assert code == 1
    line = _error_line(err, "loadtest")
    assert f"0/2 viewers connected to {url}: " in line
    assert "cannot connect" in line  # the first viewer's own reason
    assert "most viewers held" not in err
    assert not report.exists()


def _step(**overrides: Any) -> dict[str, Any]:
    step: dict[str, Any] = {
        "viewers": 2,
        "connected": 2,
        "frames": 0,
        "workers": [{"errors": {}}],
        "errors": [],
    }
    step.update(overrides)
    return step


def test_loadtest_step_without_frames_is_an_error() -> None:
    cfg = LoadtestConfig(url="ws://127.0.0.1:1", session="nosuch", sources=0, seconds=1.0)
    with pytest.raises(ClientError, match=r"2/2 viewers connected .* no frame of session 'nosuch'"):
        check_step(_step(), cfg, cfg.urls[0])
    with pytest.raises(ConnectError, match=r"0/2 viewers connected to ws://127\.0\.0\.1:1: boom"):
        check_step(_step(connected=0, workers=[{"errors": {"boom": 2}}]), cfg, cfg.urls[0])
    check_step(_step(frames=10), cfg, cfg.urls[0])  # a measured step passes


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--processes", "0"], "--processes must be in 1..32, got 0"),
        (["--ramp", ""], "--ramp must be comma-separated viewer counts"),
        (["--ramp", ",,"], "--ramp must be comma-separated viewer counts"),
        (["--url", "notaurl"], "'notaurl' is not a ws:// or http:// URL with a host"),
        (["--url", "ws://127.0.0.1:99999"], "port must be 1..65535"),
        (["--plot", "r.json"], "matplotlib cannot write .json files"),
    ],
)
def test_loadtest_option_errors(
    capsys: pytest.CaptureFixture[str], refused_port: int, argv: list[str], message: str
) -> None:
    url = ["--url", f"ws://127.0.0.1:{refused_port}"] if "--url" not in argv else []
    code, err = _run(capsys, "loadtest", *url, "--seconds", "1", *argv)
    assert code == 1
    line = _error_line(err, "loadtest")
    assert message in line
    assert "refusing to load-test" not in line


def test_loadtest_ramp_and_viewers_exclude_each_other(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["loadtest", "--ramp", "2", "--viewers", "3"])
    assert info.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_loadtest_summary_counts_failed_viewers_and_names_the_plot(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import client.load.runner as loadtest

    report = {
        "config": {"urls": ["ws://127.0.0.1:1"]},
        "criterion": {"latency_p99_max_ms": 100.0},
        "steps": [
            {
                "viewers": 10,
                "connected": 7,
                "fps_median": 30.0,
                "fps_p5": 29.0,
                "latency_ms": {"p50": 1.0, "p95": 2.0, "p99": 3.0},
            },
            {
                "viewers": 10,
                "connected": 6,
                "failed": 1,
                "ended_early": 3,
                "dropped_connections": 2,
                "stalled": 1,
                "fps_median": 30.0,
                "fps_p5": 29.0,
                "latency_ms": {"p50": 1.0, "p95": 2.0, "p99": 3.0},
            },
        ],
        "max_viewers_held": None,
    }

    async def fake_run(cfg: LoadtestConfig, progress: Any) -> dict[str, Any]:
        return report

    monkeypatch.setattr(loadtest, "run_loadtest", fake_run)
    plot = tmp_path / "adir"
    code, err = _run(capsys, "loadtest", "--url", "ws://127.0.0.1:1", "--plot", str(plot))
    assert code == 0
    assert (
        "most viewers held at 30 fps: none (3 of 10 viewers failed to connect; 1 of 10 viewers "
        "failed to connect; 3 of 10 viewers ended early (2 closed, 1 stalled))"
    ) in err
    assert f"wrote {plot}.png" in err.splitlines()[-1]
    assert (tmp_path / "adir.png").read_bytes()[:4] == b"\x89PNG"


# -- 6. --speed has a lower bound -------------------------------------------------------------


@pytest.mark.timeout(20)
@pytest.mark.parametrize("speed", ["1e-9", "0.001", "1000"])
def test_replay_speed_bounds(
    capsys: pytest.CaptureFixture[str], fap_file: Path, speed: str
) -> None:
    code, err = _run(
        capsys, "replay", str(fap_file), "--dry-run", "--speed", speed, "--frames", "3"
    )
    assert code == 1
    assert "--speed must be in 0.01..100" in _error_line(err, "replay")


# -- 7. an output that is the input -----------------------------------------------------------


def test_same_file_through_spellings_and_links(tmp_path: Path) -> None:
    target = tmp_path / "a.fap"
    target.write_text("x")
    link = tmp_path / "link.fap"
    link.symlink_to(target)
    assert same_file(target, tmp_path / "sub" / ".." / "a.fap")
    assert same_file(link, target)
    assert not same_file(target, tmp_path / "b.fap")
    assert same_file(tmp_path / "new.fap", tmp_path / "." / "new.fap")  # neither exists
    refuse_overwriting_inputs("-", {"the input file": "-"})
    refuse_overwriting_inputs(None, {"the input file": target})


def test_track_refuses_to_write_over_its_input_or_map(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, npz_file: Path
) -> None:
    original = npz_file.read_bytes()
    code, err = _run(capsys, "track", "mediapipe", str(npz_file), "--out", str(npz_file))
    assert code == 1
    assert _error_line(err, "track").endswith(
        f"--out {npz_file}: is the input file; choose another output"
    )
    assert npz_file.read_bytes() == original
    lmap = tmp_path / "map.tsv"
    lmap.write_text("fp\tlandmark\n2.1\t152\n")
    code, err = _run(
        capsys, "track", "mediapipe", str(npz_file), "--out", str(lmap), "--map", str(lmap)
    )
    assert code == 1
    assert "is the --map file; choose another output" in _error_line(err, "track")
    assert lmap.read_text() == "fp\tlandmark\n2.1\t152\n"


def test_replay_refuses_json_over_the_fap_file(
    capsys: pytest.CaptureFixture[str], fap_file: Path
) -> None:
    original = fap_file.read_bytes()
    code, err = _run(
        capsys, "replay", str(fap_file), "--dry-run", "--frames", "1", "--json", str(fap_file)
    )
    assert code == 1
    assert "is the .fap file being replayed; choose another output" in _error_line(err, "replay")
    assert fap_file.read_bytes() == original


def test_loadtest_refuses_plot_over_its_json(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "r.png"
    code, err = _run(
        capsys, "loadtest", "--json", str(out), "--plot", str(tmp_path / "r"), "--seconds", "1"
    )
    assert code == 1
    assert "is the --json file; choose another output" in _error_line(err, "loadtest")


# -- 9. the token hint only where a credential failed -----------------------------------------


def test_token_hint_only_for_auth_refusals() -> None:
    url = "ws://127.0.0.1:1/ws/viewer"
    no_mesh = ServerRefused(url, "no mesh 'nosuch' on this server", close_code=1008)
    assert "--token" not in str(no_mesh)
    assert str(no_mesh).endswith("(close code 1008): no mesh 'nosuch' on this server")
    bad_token = ServerRefused(url, "watching session 'x' needs the viewer token", close_code=1008)
    assert "check --token" in str(bad_token)
    assert "check --token" in str(ServerRefused(url, "forbidden", http_status=403))


# -- 10. the plot's real path -----------------------------------------------------------------


def test_plot_path_adds_png_only_without_a_suffix(tmp_path: Path) -> None:
    assert plot_path(tmp_path / "adir") == tmp_path / "adir.png"
    assert plot_path(tmp_path / "x.svg") == tmp_path / "x.svg"
    with pytest.raises(ClientError, match=r"cannot write \.json"):
        plot_path(tmp_path / "x.json")
    report = {
        "steps": [
            {
                "viewers": 1,
                "fps_median": 30.0,
                "fps_p5": 30.0,
                "latency_ms": {"p50": 1.0, "p95": 1.0, "p99": 1.0},
            }
        ],
        "criterion": {"latency_p99_max_ms": 100.0},
        "max_viewers_held": 1,
    }
    written = write_plot(report, tmp_path / "plot")
    assert written == tmp_path / "plot.png"
    assert written.is_file()
