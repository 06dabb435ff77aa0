"""Each quirk of docs/FAP.md §7 in a minimal synthetic file, strict mode, and unreadable input.

Every file in ``tests/data/fap`` derives from ``standard.fap`` (2 frames; FAPs 3, 19, 48 with
values 100 -50 2000 and -20 1080 -3000) with one deviation.
"""

from __future__ import annotations

import io
import itertools
from collections.abc import Iterator

import numpy as np
import pytest

from protocol.errors import FapFileError
from protocol.fapfile.model import DEFAULT_FPS, FapFile
from protocol.fapfile.quirks import FapWarning, Quirk
from protocol.fapfile.reader import FapReader, read_fap
from protocol.frame import Expression, Viseme
from tests.support.paths import DATA

FAP_DATA = DATA / "fap"
STANDARD_VALUES = [{3: 100.0, 19: -50.0, 48: 2000.0}, {3: -20.0, 19: 1080.0, 48: -3000.0}]


def _mask(*faps: int, tokens: int = 68) -> str:
    return " ".join("1" if i in faps else "0" for i in range(1, tokens + 1))


MASK = _mask(3, 19, 48)


def _read(name: str, **kwargs: bool) -> FapFile:
    return read_fap((FAP_DATA / name).read_bytes(), source=name, **kwargs)


# file, the quirk it carries (line of its first occurrence), every quirk code in the file.
QUIRKS: list[tuple[str, Quirk, int, set[Quirk]]] = [
    ("comment.fap", Quirk.COMMENT, 1, {Quirk.COMMENT}),
    ("crlf.fap", Quirk.CRLF, 1, {Quirk.CRLF}),
    ("tab.fap", Quirk.TAB, 3, {Quirk.TAB}),
    ("trailing_space.fap", Quirk.TRAILING_SPACE, 2, {Quirk.TRAILING_SPACE}),
    ("blank_line.fap", Quirk.BLANK_LINE, 4, {Quirk.BLANK_LINE}),
    ("no_final_newline.fap", Quirk.NO_FINAL_NEWLINE, 5, {Quirk.NO_FINAL_NEWLINE}),
    ("header_name_spaces.fap", Quirk.HEADER_NAME_SPACES, 1, {Quirk.HEADER_NAME_SPACES}),
    ("no_header.fap", Quirk.NO_HEADER, 1, {Quirk.NO_HEADER}),
    ("short_header.fap", Quirk.SHORT_HEADER, 1, {Quirk.SHORT_HEADER}),
    ("version_2_0.fap", Quirk.VERSION_2_0, 1, {Quirk.VERSION_2_0}),
    ("unknown_version.fap", Quirk.UNKNOWN_VERSION, 1, {Quirk.UNKNOWN_VERSION}),
    ("mask_69.fap", Quirk.MASK_69, 2, {Quirk.MASK_69}),
    ("fap1_single.fap", Quirk.FAP12_SINGLE, 3, {Quirk.FAP12_SINGLE}),
    ("fap2_single.fap", Quirk.FAP12_SINGLE, 3, {Quirk.FAP12_SINGLE}),
    ("fap12_both_single.fap", Quirk.FAP12_SINGLE, 3, {Quirk.FAP12_SINGLE}),
    ("extra_value.fap", Quirk.EXTRA_VALUE, 5, {Quirk.EXTRA_VALUE}),
    ("decimal_value.fap", Quirk.DECIMAL_VALUE, 3, {Quirk.DECIMAL_VALUE}),
    ("frame_numbering.fap", Quirk.FRAME_NUMBERING, 3, {Quirk.FRAME_NUMBERING}),
    ("frame_numbering_arbitrary.fap", Quirk.FRAME_NUMBERING, 3, {Quirk.FRAME_NUMBERING}),
    ("frame_count.fap", Quirk.FRAME_COUNT, 1, {Quirk.FRAME_COUNT}),
]

# Not quirks: the standard form allows these, and the writer produces the first three.
STANDARD_FILES = ["standard.fap", "fap12_fields.fap", "mask_changes.fap", "windows_path.fap"]


def test_every_quirk_has_a_data_file() -> None:
    assert {code for _, code, _, _ in QUIRKS} == set(Quirk)
    listed = {name for name, *_ in QUIRKS} | set(STANDARD_FILES)
    assert listed == {p.name for p in FAP_DATA.glob("*.fap")}


@pytest.mark.parametrize(("name", "code", "line", "codes"), QUIRKS, ids=[q[0] for q in QUIRKS])
def test_quirk_is_repaired_with_a_warning(
    name: str, code: Quirk, line: int, codes: set[Quirk]
) -> None:
    fap_file = _read(name)
    assert {w.code for w in fap_file.warnings} == codes
    warning = next(w for w in fap_file.warnings if w.code == code)
    assert warning == FapWarning(name, line, code, warning.message)
    assert str(warning).startswith(f"{name}:{line}: ")
    assert str(warning).endswith(f"[{code}]")
    assert fap_file.frames, "a repaired file still has its frames"


@pytest.mark.parametrize(("name", "code", "line", "codes"), QUIRKS, ids=[q[0] for q in QUIRKS])
def test_strict_mode_refuses_the_quirk(
    name: str, code: Quirk, line: int, codes: set[Quirk]
) -> None:
    with pytest.raises(FapFileError) as info:
        _read(name, strict=True)
    assert info.value.line == line
    assert info.value.source == name
    assert f"[{code}]" in str(info.value)
    assert str(info.value).startswith(f"{name}:{line}: ")


@pytest.mark.parametrize("name", STANDARD_FILES)
def test_standard_files_read_in_strict_mode_without_warnings(name: str) -> None:
    fap_file = _read(name, strict=True)
    assert fap_file.warnings == []
    assert fap_file.counts == {}
    assert [f.number for f in fap_file.frames] == list(range(len(fap_file.frames)))


def _low_level(fap_file: FapFile) -> list[dict[int, float]]:
    return [frame.as_mapping() for frame in fap_file.frames]


@pytest.mark.parametrize(
    "name",
    [
        "standard.fap",
        "comment.fap",
        "crlf.fap",
        "tab.fap",
        "trailing_space.fap",
        "blank_line.fap",
        "no_final_newline.fap",
        "header_name_spaces.fap",
        "windows_path.fap",
        "no_header.fap",
        "short_header.fap",
        "version_2_0.fap",
        "unknown_version.fap",
        "mask_69.fap",
        "extra_value.fap",
        "frame_count.fap",
        "frame_numbering.fap",
    ],
)
def test_repair_keeps_the_values(name: str) -> None:
    assert _low_level(_read(name)) == STANDARD_VALUES


def test_header_fields() -> None:
    header = _read("standard.fap").header
    assert (header.version, header.name, header.fps, header.declared_frames, header.line) == (
        "2.1",
        "synthetic",
        25.0,
        2,
        1,
    )
    assert _read("header_name_spaces.fap").header.name == "AU Interpolation 2.fap"
    assert _read("windows_path.fap").header.name == "C:\\Users\\someone\\exml2fap\\files\\TempFile"
    assert _read("version_2_0.fap").header.fps == 5.0
    assert _read("unknown_version.fap").header.version == "3.0"


def test_comments_anywhere_including_inline() -> None:
    fap_file = _read("comment.fap")
    assert fap_file.header.line == 2
    assert fap_file.counts[Quirk.COMMENT] == 3  # before the header, after it, inline
    lines = ["2.1 x 25 1 # header comment\n", MASK + "\n", "0 1 2 3 #4 5\n"]
    assert read_fap("".join(lines)).frames[0].as_mapping() == {3: 1.0, 19: 2.0, 48: 3.0}


def test_hash_inside_a_token_is_not_a_comment() -> None:
    # Old Greta only treats tokens that *start* with '#' as comments.
    fap_file = read_fap(f"2.1 name#1 25 1\n{_mask()}\n0\n", strict=True)
    assert fap_file.header.name == "name#1"


def test_no_header_assumes_default_fps() -> None:
    fap_file = _read("no_header.fap")
    assert fap_file.header.version == ""
    assert fap_file.header.fps == DEFAULT_FPS
    assert fap_file.header.declared_frames is None
    assert fap_file.header.line is None
    assert fap_file.frames[1].timestamp == 1 / DEFAULT_FPS
    other = FapReader(io.StringIO((FAP_DATA / "no_header.fap").read_text()), "x", default_fps=50.0)
    assert [frame.timestamp for frame in other] == [0.0, 0.02]


def test_short_header_is_ignored() -> None:
    fap_file = _read("short_header.fap")
    assert fap_file.header.declared_frames is None
    assert fap_file.header.line == 1
    assert "960" in fap_file.warnings[0].message


def test_version_2_0_vreng_reading_is_opt_in() -> None:
    plain = _read("version_2_0.fap")
    assert "vreng_v20" in plain.warnings[0].message
    vreng = _read("version_2_0.fap", vreng_v20=True)
    assert _low_level(vreng) == [{k: v / 20 for k, v in m.items()} for m in STANDARD_VALUES]
    assert "divided by 20" in vreng.warnings[0].message
    # 2.1 files are never scaled.
    assert _low_level(_read("standard.fap", vreng_v20=True)) == STANDARD_VALUES


def test_fap1_and_fap2_single_integers() -> None:
    single = _read("fap1_single.fap")
    assert [f.viseme for f in single.frames] == [Viseme(0), Viseme(14)]
    assert _low_level(single) == [{3: 100.0}, {3: -20.0}]
    assert single.counts[Quirk.FAP12_SINGLE] == 2
    expression = _read("fap2_single.fap").frames[0]
    assert expression.expression == Expression(3)
    assert expression.viseme is None
    assert expression.get(3) == 100
    both = _read("fap12_both_single.fap").frames[0]
    assert (both.viseme, both.expression, both.get(3)) == (Viseme(7), Expression(1), 100)


def test_fap1_and_fap2_fields() -> None:
    frames = _read("fap12_fields.fap", strict=True).frames
    assert frames[0].viseme == Viseme(10, 11, 32, 0)
    assert frames[0].expression == Expression(1, 63, 6, 20, 0, 0)
    assert frames[0].as_mapping() == {3: 100.0}
    assert frames[1].viseme == Viseme(1, 2, 63, 1)
    assert frames[1].expression is None
    assert frames[1].as_mapping() == {3: -20.0}


@pytest.mark.parametrize(
    ("faps", "values", "viseme", "expression"),
    [
        # n + 4 / n + 1 with FAP 1; n + 6 / n + 1 with FAP 2; n + 10/7/5/2 with both.
        ((1,), "1 2 63 0", Viseme(1, 2, 63, 0), None),
        ((1,), "5", Viseme(5), None),
        ((2,), "1 63 2 10 0 0", None, Expression(1, 63, 2, 10)),
        ((2,), "4", None, Expression(4)),
        ((1, 2), "1 2 63 0 1 63 2 10 0 0", Viseme(1, 2, 63, 0), Expression(1, 63, 2, 10)),
        ((1, 2), "5 1 63 2 10 0 0", Viseme(5), Expression(1, 63, 2, 10)),
        ((1, 2), "1 2 63 0 4", Viseme(1, 2, 63, 0), Expression(4)),
        ((1, 2), "5 4", Viseme(5), Expression(4)),
    ],
)
def test_fap12_layout_is_decided_by_the_token_count(
    faps: tuple[int, ...], values: str, viseme: Viseme | None, expression: Expression | None
) -> None:
    for extra in ("", " 9"):  # and the same counts plus a stray last value
        text = f"2.1 x 25 1\n{_mask(*faps, 3, 4)}\n0 {values} -7 8{extra}\n"
        frame = read_fap(text).frames[0]
        assert (frame.viseme, frame.expression) == (viseme, expression)
        assert frame.as_mapping() == {3: -7.0, 4: 8.0}


def test_decimal_values_are_kept_as_written() -> None:
    fap_file = _read("decimal_value.fap")
    assert fap_file.frames[0].get(3) == 100.5
    assert fap_file.frames[0].get(19) == -50.0
    assert fap_file.counts[Quirk.DECIMAL_VALUE] == 2
    # an integral decimal frame number or FAP 1 field is read as the integer
    frame = read_fap(f"2.1 x 25 1\n{_mask(1)}\n0.0 3.0 0 63 0\n").frames[0]
    assert frame.viseme == Viseme(3)


def test_frame_numbers_are_kept_and_timestamps_follow_file_order() -> None:
    fap_file = _read("frame_numbering_arbitrary.fap")
    assert [f.number for f in fap_file.frames] == [1720, 1760]
    assert [f.timestamp for f in fap_file.frames] == [0.0, 1 / 25]


def test_frame_count_warning_comes_after_the_frames() -> None:
    reader = FapReader(io.StringIO((FAP_DATA / "frame_count.fap").read_text()), "fc")
    frames = list(reader)
    assert len(frames) == 2
    assert [w.code for w in reader.warnings] == [Quirk.FRAME_COUNT]
    assert "declares 3" in reader.warnings[0].message


def test_mask_changes_between_frames() -> None:
    frames = _read("mask_changes.fap", strict=True).frames
    assert [sorted(f.as_mapping()) for f in frames] == [[3, 19, 48], [3], []]
    assert frames[1].get(3) == 7
    assert frames[2].get(19) == 0.0
    assert not frames[2].mask.any()


def test_only_the_first_occurrence_is_listed_but_all_are_counted() -> None:
    fap_file = _read("crlf.fap")
    assert len(fap_file.warnings) == 1
    assert fap_file.counts == {Quirk.CRLF: 5}


def test_lines_without_terminators_are_accepted_silently() -> None:
    lines = (FAP_DATA / "standard.fap").read_text().splitlines()
    reader = FapReader(lines, "list")
    assert [f.as_mapping() for f in reader] == STANDARD_VALUES
    assert reader.warnings == []


def test_lone_cr_line_endings() -> None:
    text = (FAP_DATA / "standard.fap").read_text().replace("\n", "\r")
    fap_file = read_fap(text)
    assert _low_level(fap_file) == STANDARD_VALUES
    assert Quirk.CRLF in fap_file.counts


def test_byte_order_mark_is_skipped() -> None:
    data = b"\xef\xbb\xbf" + (FAP_DATA / "standard.fap").read_bytes()
    assert _low_level(read_fap(data, strict=True)) == STANDARD_VALUES


def test_bytes_input_and_invalid_utf8_in_the_name() -> None:
    data = b"2.1 caf\xe9 25 1\n" + _mask().encode() + b"\n0\n"
    fap_file = read_fap(data)
    assert fap_file.header.name == "caf\ufffd"
    assert len(fap_file.frames) == 1


# -- laziness -----------------------------------------------------------------------------


def _endless() -> Iterator[str]:
    yield "2.1 endless 25 0\n"
    for number in itertools.count():
        yield MASK + "\n"
        yield f"{number} 1 2 3\n"


def test_reader_is_lazy_on_an_endless_stream() -> None:
    reader = FapReader(_endless(), "endless")
    assert reader.header.name == "endless"
    frames = list(itertools.islice(reader, 1000))
    assert frames[-1].number == 999
    assert frames[-1].timestamp == 999 / 25


def test_strict_reader_raises_lazily_at_the_quirk() -> None:
    text = "2.1 x 25 3\n" + f"{MASK}\n0 1 2 3\n{MASK}\n1 1 2 3\n{MASK} \n2 1 2 3\n"
    reader = FapReader(io.StringIO(text), "lazy", strict=True)
    assert next(reader).number == 0
    with pytest.raises(FapFileError) as info:
        next(reader)  # the look-ahead line 6 has the trailing space
    assert info.value.line == 6


# -- errors -------------------------------------------------------------------------------

HEADER = "2.1 x 25 1\n"

ERRORS: list[tuple[str, str, int | None, str]] = [
    ("empty", "", None, "empty"),
    ("only comments", "# nothing\n#\n", None, "empty"),
    ("truncated value line", f"{HEADER}{MASK}\n0 100 -50\n", 3, "found 2"),
    ("missing value line", f"{HEADER}{MASK}\n", 2, "expected a value line"),
    ("non-numeric value", f"{HEADER}{MASK}\n0 100 abc 2000\n", 3, "FAP 19 is 'abc'"),
    ("nan value", f"{HEADER}{MASK}\n0 nan -50 2000\n", 3, "finite"),
    ("inf value", f"{HEADER}{MASK}\n0 100 -inf 2000\n", 3, "finite"),
    ("huge value", f"{HEADER}{MASK}\n0 100 1e40 2000\n", 3, "too large"),
    ("mask with a 2", f"{HEADER}{MASK.replace('1', '2', 1)}\n0 100 -50 2000\n", 2, "FAP 3"),
    ("short mask", f"{HEADER}{_mask(3, tokens=67)}\n0 1\n", 2, "found 67"),
    ("long mask", f"{HEADER}{_mask(3, tokens=70)}\n0 1\n", 2, "found 70"),
    ("69th mask token 1", f"{HEADER}{_mask(3, 69, tokens=69)}\n0 1 2\n", 2, "no FAP 69"),
    ("headerless mask with 2s", _mask(3).replace("0", "2", 1) + "\n0 1\n", 1, "FAP 1"),
    ("non-numeric frame", f"{HEADER}{MASK}\nx 100 -50 2000\n", 3, "frame number"),
    ("fractional frame", f"{HEADER}{MASK}\n0.5 100 -50 2000\n", 3, "frame number"),
    ("bad version", "two x 25 1\n", 1, "version"),
    ("zero fps", "2.1 x 0 1\n", 1, "frame rate"),
    ("nan fps", "2.1 x nan 1\n", 1, "frame rate"),
    ("non-numeric fps", "2.1 x fast 1\n", 1, "frame rate"),
    ("negative count", "2.1 x 25 -1\n", 1, "frame count"),
    ("fractional count", "2.1 x 25 1.5\n", 1, "frame count"),
    ("viseme out of range", f"{HEADER}{_mask(1)}\n0 15 0 63 0\n", 3, "viseme_select1"),
    ("blend out of range", f"{HEADER}{_mask(1)}\n0 1 0 64 0\n", 3, "viseme_blend"),
    (
        "expression out of range",
        f"{HEADER}{_mask(2)}\n0 7 63 0 0 0 0\n",
        3,
        "expression_select1",
    ),
    ("decimal viseme", f"{HEADER}{_mask(1)}\n0 1.5 0 63 0\n", 3, "FAP 1"),
    (
        "extra value before the last line",
        f"2.1 x 25 2\n{MASK}\n0 1 2 3 4\n{MASK}\n1 1 2 3\n",
        3,
        "only on the last line",
    ),
    ("nan as the stray value", f"{HEADER}{MASK}\n0 1 2 3 nan\n", 3, "stray last value"),
    ("two extra values", f"{HEADER}{MASK}\n0 1 2 3 4 5\n", 3, "found 5"),
]


@pytest.mark.parametrize(("label", "text", "line", "needle"), ERRORS, ids=[e[0] for e in ERRORS])
def test_unreadable_input_raises_with_the_line(
    label: str, text: str, line: int | None, needle: str
) -> None:
    with pytest.raises(FapFileError) as info:
        read_fap(text, source="bad.fap")
    assert info.value.line == line, label
    assert info.value.source == "bad.fap"
    assert needle in str(info.value), str(info.value)
    where = f"bad.fap:{line}: " if line is not None else "bad.fap: "
    assert str(info.value).startswith(where)
    # Strict mode refuses it too, at the same line or at a quirk before it.
    with pytest.raises(FapFileError) as strict:
        read_fap(text, source="bad.fap", strict=True)
    if line is not None:
        assert strict.value.line is not None
        assert strict.value.line <= line


def test_non_text_lines_are_an_error() -> None:
    with pytest.raises(FapFileError, match="expected text lines"):
        list(FapReader([b"2.1 x 25 0\n"], "bytes"))  # type: ignore[list-item]


def test_bad_default_fps() -> None:
    with pytest.raises(FapFileError, match="default_fps"):
        FapReader([], default_fps=0.0)


def test_values_are_float32_and_unmasked_values_zero() -> None:
    frame = _read("standard.fap").frames[0]
    assert frame.values.dtype == np.float32
    assert frame.values.shape == (68,)
    assert np.count_nonzero(frame.values) == 3
    assert np.flatnonzero(frame.mask).tolist() == [2, 18, 47]
