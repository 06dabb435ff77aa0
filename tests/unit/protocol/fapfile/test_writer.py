"""The writer's standard form, and the incremental FapWriter used by the server's recorder."""

from __future__ import annotations

import io
import logging
import re
from pathlib import Path

import numpy as np
import pytest

from protocol.errors import FapFileError
from protocol.fapfile.quirks import FapWarning
from protocol.fapfile.reader import read_fap
from protocol.fapfile.writer import (
    WRITER_FPS_ROUNDED,
    FapWriter,
    format_frame,
    format_header,
    header_fps,
    sanitize_name,
    write_fap,
)
from protocol.frame import Expression, FapFrame, Viseme


def _mask_line(*faps: int) -> str:
    return " ".join("1" if i in faps else "0" for i in range(1, 69))


FRAMES = [
    FapFrame.from_mapping({3: 100, 19: -50, 48: 2000}),
    FapFrame.from_mapping(
        {3: -20},
        viseme=Viseme(10, 11, 32, 0),
        expression=Expression(1, 63, 6, 20, 0, 1),
    ),
]


def test_write_fap_exact_text() -> None:
    text = write_fap(FRAMES, 25, "my face")
    assert text == (
        "2.1 my_face 25 2\n"
        f"{_mask_line(3, 19, 48)}\n"
        "0 100 -50 2000\n"
        f"{_mask_line(1, 2, 3)}\n"
        "1 10 11 32 0 1 63 6 20 0 1 -20\n"
    )


def test_written_text_reads_back_strictly() -> None:
    fap_file = read_fap(write_fap(FRAMES, 30.0, "x"), strict=True)
    assert fap_file.header.fps == 30.0
    assert fap_file.header.version == "2.1"
    for index, (written, read) in enumerate(zip(FRAMES, fap_file.frames, strict=True)):
        assert read.number == index
        assert read.timestamp == index / 30.0
        assert np.array_equal(read.values, written.values)
        assert np.array_equal(read.mask, written.mask)
        assert (read.viseme, read.expression) == (written.viseme, written.expression)


def test_empty_recording() -> None:
    text = write_fap([], 25, "nothing")
    assert text == "2.1 nothing 25 0\n"
    assert read_fap(text, strict=True).frames == []


@pytest.mark.parametrize(
    ("value", "written"),
    [
        (2.5, 3),
        (-2.5, -3),
        (0.49, 0),
        (-0.49, 0),
        (-0.5, -1),
        (1.5, 2),
        (1079.6, 1080),
        (-316200.0, -316200),
    ],
)
def test_values_round_half_away_from_zero(value: float, written: int) -> None:
    frame = FapFrame.from_mapping({3: value})
    assert format_frame(frame, 0).splitlines()[1] == f"0 {written}"


def test_masked_zero_values_are_kept() -> None:
    # Unlike Xface's writer, a masked FAP with value 0 stays masked.
    frame = FapFrame.from_mapping({3: 0.0, 4: 0.0})
    assert read_fap(write_fap([frame], 25), strict=True).frames[0].as_mapping() == {
        3: 0.0,
        4: 0.0,
    }


def test_frame_numbers_are_positions() -> None:
    frames = [FapFrame.from_mapping({3: 1}, number=1720), FapFrame.from_mapping({3: 2}, number=9)]
    numbers = [f.number for f in read_fap(write_fap(frames, 25), strict=True).frames]
    assert numbers == [0, 1]


@pytest.mark.parametrize(
    ("name", "clean"),
    [
        ("AU Interpolation_1111.fap", "AU_Interpolation_1111.fap"),
        ("C:\\Users\\x\\TempFile", "C:\\Users\\x\\TempFile"),
        ("  tabs\tand  spaces ", "tabs_and_spaces"),
        ("#comment", "_comment"),
        ("", "facecast"),
        ("   ", "facecast"),
    ],
)
def test_names_are_sanitised(name: str, clean: str) -> None:
    assert sanitize_name(name) == clean
    assert read_fap(write_fap([], 25, name), strict=True).header.name == clean


@pytest.mark.parametrize(
    ("fps", "token"),
    [
        (25, "25"),
        (25.0, "25"),
        (29.97, "30"),
        (30000 / 1001, "30"),
        (12.5, "13"),  # half up, not to even
        (999.9999999999991, "1000"),  # 1 / median(dt) of a 1 ms OpenFace timestamp column
        (0.5, "1"),  # never 0: that is not a frame rate
        (0.01, "1"),
    ],
)
def test_header_fps_is_a_rounded_integer(fps: float, token: str) -> None:
    assert format_header("x", fps, 3) == f"2.1 x {token} 3\n"
    assert header_fps(fps) == int(token)
    assert read_fap(format_header("x", fps, 0)).header.fps == int(token)


def _greta_header(text: str) -> tuple[int, str, int, int]:
    """The header as old Greta's ReadFapFile scans it: ``fscanf("%s")``, then "%s %d %d".

    Returns (conversions matched by the second fscanf, name, fps, frame count); like C, ``%d``
    takes an optional sign and digits and stops at anything else (a '.'), and a failed
    conversion leaves its variable at the initial 0.
    """
    pos = 0

    def skip_space() -> None:
        nonlocal pos
        while pos < len(text) and text[pos].isspace():
            pos += 1

    def scan_string() -> str | None:
        nonlocal pos
        skip_space()
        match = re.compile(r"\S+").match(text, pos)
        if match is None:
            return None
        pos = match.end()
        return match.group()

    def scan_int() -> int | None:
        nonlocal pos
        skip_space()
        match = re.compile(r"[+-]?[0-9]+").match(text, pos)
        if match is None:
            return None
        pos = match.end()
        return int(match.group())

    scan_string()  # the version, read with "%s" and sscanf'd as a float
    matched, fps, count = 0, 0, 0
    name = scan_string()
    if name is not None:
        matched = 1
        got = scan_int()
        if got is not None:
            matched, fps = 2, got
            got = scan_int()
            if got is not None:
                matched, count = 3, got
    return matched, name or "", fps, count


@pytest.mark.parametrize("fps", [25, 29.97, 999.9999999999991, 12.5, 59.94, 0.5])
def test_old_greta_reads_the_header_write_fap_writes(fps: float) -> None:
    frames = [FRAMES[0]] * 3
    notes: list[FapWarning] = []
    text = write_fap(frames, fps, "take", notes=notes)
    assert _greta_header(text) == (3, "take", header_fps(fps), 3)


def test_greta_header_scan_is_the_c_one() -> None:
    # What a C reader of old Greta's header (`%d` for the rate) printed for the tracker's old
    # output: fps 999, 0 frames.
    assert _greta_header("2.1 OpenFace_Test 999.9999999999991 100\n") == (
        2,
        "OpenFace_Test",
        999,
        0,
    )
    assert _greta_header("2.1 x 25 0000000043\n") == (3, "x", 25, 43)


def test_rounding_the_frame_rate_is_reported() -> None:
    notes: list[FapWarning] = []
    write_fap(FRAMES, 29.97, "take", notes=notes)
    assert [n.code for n in notes] == [WRITER_FPS_ROUNDED]
    assert notes[0].where == "take:1"
    assert "29.97" in notes[0].message
    assert "30" in notes[0].message
    exact: list[FapWarning] = []
    write_fap(FRAMES, 30.0, "take", notes=exact)
    assert exact == []


def test_rounding_without_a_notes_list_is_logged(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="protocol.fapfile.writer"):
        write_fap(FRAMES, 23.976, "film")
        write_fap(FRAMES, 24, "film")
    messages = [r.getMessage() for r in caplog.records if r.name == "protocol.fapfile.writer"]
    assert len(messages) == 1
    assert "23.976" in messages[0]
    assert WRITER_FPS_ROUNDED in messages[0]


def test_fap_writer_rounds_and_reports_once() -> None:
    stream = io.StringIO()
    notes: list[FapWarning] = []
    with FapWriter(stream, 59.94, "rec", notes=notes) as writer:
        writer.write(FRAMES[0])
    assert stream.getvalue().splitlines()[0] == "2.1 rec 60 0000000001"
    assert [n.code for n in notes] == [WRITER_FPS_ROUNDED]
    assert _greta_header(stream.getvalue()) == (3, "rec", 60, 1)
    with pytest.raises(FapFileError, match="frame rate"):
        FapWriter(io.StringIO(), float("nan"))


@pytest.mark.parametrize("fps", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_fps_is_refused(fps: float) -> None:
    with pytest.raises(FapFileError, match="frame rate"):
        format_header("x", fps, 0)


def test_header_padding() -> None:
    assert format_header("x", 25, 43, width=10) == "2.1 x 25 0000000043\n"
    assert read_fap(format_header("x", 25, 0, width=10), strict=True).header.declared_frames == 0
    with pytest.raises(FapFileError):
        format_header("x", 25, -1)


class _CountingStream(io.StringIO):
    def __init__(self) -> None:
        super().__init__()
        self.flushes = 0

    def flush(self) -> None:
        self.flushes += 1
        super().flush()


def test_fap_writer_rewrites_the_count_on_a_seekable_stream() -> None:
    stream = _CountingStream()
    with FapWriter(stream, 25, "recording") as writer:
        assert stream.getvalue() == "2.1 recording 25 0000000000\n"
        for frame in FRAMES:
            before = stream.flushes
            writer.write(frame)
            assert stream.flushes > before  # flushed after every frame
        assert writer.frames_written == 2
        # mid-recording, the frames already written are readable (count not yet final)
        partial = read_fap(stream.getvalue())
        assert len(partial.frames) == 2
    text = stream.getvalue()
    assert text.splitlines()[0] == "2.1 recording 25 0000000002"
    assert text.split("\n", 1)[1] == write_fap(FRAMES, 25, "recording").split("\n", 1)[1]
    assert len(read_fap(text, strict=True).frames) == 2


def test_fap_writer_on_a_real_file(tmp_path: Path) -> None:
    path = tmp_path / "out.fap"
    with (
        path.open("w", encoding="utf-8", newline="\n") as stream,
        FapWriter(stream, 25, "file") as writer,
    ):
        for _ in range(12):
            writer.write(FRAMES[0])
    data = path.read_bytes()
    assert b"\r" not in data
    assert data.endswith(b"\n")
    fap_file = read_fap(data, strict=True)
    assert fap_file.header.declared_frames == 12
    assert len(fap_file.frames) == 12


def test_fap_writer_close_is_idempotent_and_final() -> None:
    stream = io.StringIO()
    writer = FapWriter(stream, 25)
    writer.write(FRAMES[0])
    writer.close()
    writer.close()
    with pytest.raises(FapFileError, match="after close"):
        writer.write(FRAMES[0])


class _Pipe(io.StringIO):
    def seekable(self) -> bool:
        return False


def test_fap_writer_needs_a_count_on_a_pipe() -> None:
    with pytest.raises(FapFileError, match="nframes"):
        FapWriter(_Pipe(), 25)
    pipe = _Pipe()
    with FapWriter(pipe, 25, "pipe", nframes=2) as writer:
        for frame in FRAMES:
            writer.write(frame)
    assert pipe.getvalue() == write_fap(FRAMES, 25, "pipe")


def test_fap_writer_reports_a_wrong_declared_count() -> None:
    writer = FapWriter(_Pipe(), 25, nframes=3)
    writer.write(FRAMES[0])
    with pytest.raises(FapFileError, match="declared 3 frames but 1"):
        writer.close()


def test_fap_writer_refuses_append_mode_without_a_count(tmp_path: Path) -> None:
    path = tmp_path / "append.fap"
    with path.open("a", encoding="utf-8") as stream, pytest.raises(FapFileError):
        FapWriter(stream, 25)
