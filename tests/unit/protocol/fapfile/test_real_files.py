"""Every real ``.fap`` file that Xface, Greta and VREng wrote reads with the numbers checked by
hand (docs/FAP.md §7 lists their quirks).

The files are not shipped (their licences): they come from the optional reference data, through
the ``realdata`` fixture, and the tests skip without it.

The expected counts were checked against the files with grep/awk (mask lines counted, masked
FAPs unioned over all frames), independently of the reader.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from protocol.errors import FapFileError
from protocol.fapfile.model import FapFile
from protocol.fapfile.quirks import Quirk
from protocol.fapfile.reader import FapReader, read_fap
from protocol.fapfile.writer import write_fap
from protocol.frame import Viseme


def _read(realdata: Path, name: str, **kwargs: bool) -> FapFile:
    path = realdata / "fap" / name
    return read_fap(path.read_bytes(), source=name, **kwargs)


def _masked_union(fap_file: FapFile) -> set[int]:
    union = np.zeros(68, dtype=bool)
    for frame in fap_file.frames:
        union |= frame.mask
    return {int(i) + 1 for i in np.flatnonzero(union)}


# name, frames, fps, version, masked FAPs in all, distinct masks, first/last frame number,
# the quirk codes the file has.
REAL_FILES = [
    (
        "xface/test.fap",
        43,
        25.0,
        "2.1",
        48,
        1,
        (0, 42),
        {Quirk.TRAILING_SPACE},
    ),
    ("xface/joy.fap", 108, 25.0, "2.1", 42, 1, (0, 107), {Quirk.TRAILING_SPACE}),
    ("xface/anger.fap", 108, 25.0, "2.1", 48, 1, (0, 107), {Quirk.TRAILING_SPACE}),
    (
        "greta_cpp/bari21_1.fap",
        408,
        25.0,
        "2.1",
        52,
        6,
        (0, 407),
        {Quirk.CRLF, Quirk.TRAILING_SPACE},
    ),
    (
        "greta_cpp/empty.fap",
        1,
        25.0,
        "2.1",
        0,
        1,
        (0, 0),
        {Quirk.CRLF, Quirk.COMMENT, Quirk.TRAILING_SPACE},
    ),
    (
        "vreng/jag.fap",
        169,
        5.0,
        "2.0",
        66,
        1,
        (0, 168),
        {Quirk.CRLF, Quirk.VERSION_2_0, Quirk.TAB, Quirk.TRAILING_SPACE},
    ),
    (
        "vreng/eyes.fap",
        52,
        2.0,
        "2.0",
        8,
        1,
        (1, 52),
        {Quirk.VERSION_2_0, Quirk.TRAILING_SPACE, Quirk.FRAME_NUMBERING},
    ),
    (
        "greta_java/AU_Interpolation_1111.fap",
        1,
        25.0,
        "2.1",
        4,
        1,
        (0, 0),
        {Quirk.HEADER_NAME_SPACES, Quirk.TRAILING_SPACE, Quirk.MASK_69},
    ),
    (
        "greta_java/AU_Interpolation_2.fap",
        1,
        25.0,
        "2.1",
        28,
        1,
        (0, 0),
        {Quirk.HEADER_NAME_SPACES, Quirk.TRAILING_SPACE, Quirk.MASK_69},
    ),
    (
        "greta_java/1-Welcome_1.fap",
        1,
        25.0,
        "2.1",
        1,
        1,
        (0, 0),
        {Quirk.TRAILING_SPACE, Quirk.MASK_69, Quirk.FAP12_SINGLE},
    ),
]


@pytest.mark.parametrize(
    ("name", "frames", "fps", "version", "faps", "masks", "numbers", "quirks"),
    REAL_FILES,
    ids=[row[0] for row in REAL_FILES],
)
def test_real_file_reads(
    realdata: Path,
    name: str,
    frames: int,
    fps: float,
    version: str,
    faps: int,
    masks: int,
    numbers: tuple[int, int],
    quirks: set[Quirk],
) -> None:
    fap_file = _read(realdata, name)
    assert len(fap_file.frames) == frames
    assert fap_file.header.declared_frames == frames
    assert fap_file.fps == fps
    assert fap_file.header.version == version
    assert len(_masked_union(fap_file)) == faps
    assert len({frame.mask.tobytes() for frame in fap_file.frames}) == masks
    assert (fap_file.frames[0].number, fap_file.frames[-1].number) == numbers
    assert {w.code for w in fap_file.warnings} == quirks
    assert fap_file.duration == pytest.approx(frames / fps)
    for index, frame in enumerate(fap_file.frames):
        assert frame.timestamp == index / fps
        assert frame.values.dtype == np.float32


@pytest.mark.parametrize("name", [row[0] for row in REAL_FILES])
def test_real_files_are_refused_in_strict_mode_and_converted_ones_are_not(
    realdata: Path, name: str
) -> None:
    # Every real file deviates from the standard form somewhere (even if only by trailing
    # spaces); its normalised form passes strict mode and keeps every frame.
    with pytest.raises(FapFileError):
        _read(realdata, name, strict=True)
    original = _read(realdata, name)
    text = write_fap(original.frames, original.fps, original.header.name)
    again = read_fap(text, source="converted", strict=True)
    assert len(again.frames) == len(original.frames)
    for a, b in zip(original.frames, again.frames, strict=True):
        assert np.array_equal(a.values, b.values)
        assert np.array_equal(a.mask, b.mask)
        assert (a.viseme, a.expression) == (b.viseme, b.expression)


def test_joy_widest_frame(realdata: Path) -> None:
    frames = _read(realdata, "xface/joy.fap").frames
    widest = max(frames, key=lambda frame: frame.get(3))
    assert widest.get(3) == 315
    assert widest.number == 35
    for fap in (5, 10, 11, 52, 57, 58):
        assert widest.get(fap) == -368, fap


def test_xface_test_fap_masks_eyeballs_and_head(realdata: Path) -> None:
    union = _masked_union(_read(realdata, "xface/test.fap"))
    assert {23, 24, 25, 26, 48, 49, 50} <= union
    assert not union & {1, 2, 21, 22}
    last = _read(realdata, "xface/test.fap").frames[-1]
    assert last.number == 42
    assert (last.get(3), last.get(48), last.get(49), last.get(50)) == (80, 1764, -3816, -1684)


def test_bari_mask_changes_between_frames(realdata: Path) -> None:
    fap_file = _read(realdata, "greta_cpp/bari21_1.fap")
    first, sixth = fap_file.frames[0], fap_file.frames[5]
    assert not first.mask[18]
    assert sixth.mask[18]
    assert sixth.mask[19]
    assert sixth.get(23) == 11068
    assert sixth.get(25) == 3721
    assert _masked_union(fap_file) == (
        set(range(3, 14)) | {16, 17} | set(range(19, 27)) | set(range(31, 39)) | set(range(41, 64))
    )


def test_jag_values_and_vreng_option(realdata: Path) -> None:
    plain = _read(realdata, "vreng/jag.fap")
    first = plain.frames[0]
    assert (first.get(3), first.get(48), first.get(49), first.get(50)) == (57, -7716, 2665, -1389)
    assert plain.frames[-1].get(50) == -10108
    warning = next(w for w in plain.warnings if w.code == Quirk.VERSION_2_0)
    assert "vreng_v20" in warning.message
    assert warning.line == 1
    vreng = _read(realdata, "vreng/jag.fap", vreng_v20=True)
    assert vreng.frames[0].get(48) == pytest.approx(-7716 / 20)
    assert np.allclose(vreng.frames[7].values * 20, plain.frames[7].values)


def test_eyes_frames_numbered_from_one(realdata: Path) -> None:
    fap_file = _read(realdata, "vreng/eyes.fap")
    assert [frame.number for frame in fap_file.frames] == list(range(1, 53))
    assert fap_file.duration == 26.0
    seventh = fap_file.frames[6]
    assert seventh.as_mapping() == {
        19: 1080.0,
        20: 1080.0,
        21: 600.0,
        22: 600.0,
        23: 0.0,
        24: 0.0,
        25: 0.0,
        26: 0.0,
    }
    warning = next(w for w in fap_file.warnings if w.code == Quirk.FRAME_NUMBERING)
    assert warning.line == 3
    assert fap_file.counts[Quirk.FRAME_NUMBERING] == 52


def test_greta_java_files(realdata: Path) -> None:
    welcome = _read(realdata, "greta_java/1-Welcome_1.fap")
    frame = welcome.frames[0]
    assert frame.viseme == Viseme(0)
    assert frame.expression is None
    assert frame.mask.sum() == 1
    single = next(w for w in welcome.warnings if w.code == Quirk.FAP12_SINGLE)
    assert single.line == 3
    interp = _read(realdata, "greta_java/AU_Interpolation_1111.fap")
    assert interp.header.name == "AU Interpolation_1111.fap"
    assert interp.frames[0].as_mapping() == {19: 0.0, 20: 0.0, 21: 0.0, 22: 0.0}
    interp2 = _read(realdata, "greta_java/AU_Interpolation_2.fap").frames[0]
    assert (interp2.get(3), interp2.get(5), interp2.get(63)) == (73, -362, 0)
    assert interp2.get(62) == 2


def test_empty_fap_has_one_frame_without_faps(realdata: Path) -> None:
    fap_file = _read(realdata, "greta_cpp/empty.fap")
    assert fap_file.header.line == 2  # after the comment line
    assert fap_file.header.name == "empty"
    assert not fap_file.frames[0].mask.any()
    assert fap_file.counts[Quirk.COMMENT] == 2


def test_header_names_keep_windows_paths(realdata: Path) -> None:
    assert _read(realdata, "greta_cpp/bari21_1.fap").header.name == (
        "C:\\code\\OOGreta\\Debug\\input\\bari21_1"
    )


def test_reader_on_an_open_file_is_lazy(realdata: Path) -> None:
    path = realdata / "fap" / "greta_cpp" / "bari21_1.fap"
    consumed = 0

    def counted(lines: Iterator[str]) -> Iterator[str]:
        nonlocal consumed
        for line in lines:
            consumed += 1
            yield line

    with path.open(encoding="utf-8", newline="") as stream:
        assert FapReader.from_stream(stream).source == str(path)
        reader = FapReader(counted(stream), source="bari")
        assert reader.header.declared_frames == 408
        assert consumed == 1
        first = next(reader)
        assert first.number == 0
        assert reader.frames_read == 1
        # Header, one mask and value line, plus one line of look-ahead.
        assert consumed == 4
        assert sum(1 for _ in reader) == 407
