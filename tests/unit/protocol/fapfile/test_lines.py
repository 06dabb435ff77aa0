"""``.fap`` files that are not UTF-8 or whose header is short: the line is named, or the quirk
repaired."""

from __future__ import annotations

import io

import pytest

from protocol.errors import FapFileError
from protocol.fapfile.quirks import Quirk
from protocol.fapfile.reader import FapReader, read_fap

MASK = " ".join(["0", "0", "1"] + ["0"] * 65)
GOOD_FAP = f"2.1 name 25 2\n{MASK}\n0 100\n{MASK}\n1 200\n"


def _strict_stream(data: bytes) -> io.TextIOWrapper:
    return io.TextIOWrapper(io.BytesIO(data), encoding="utf-8", newline="")


@pytest.mark.parametrize("line", [1, 3, 5])
def test_latin1_bytes_through_a_strict_utf8_stream_name_their_line(line: int) -> None:
    lines = GOOD_FAP.splitlines(keepends=True)
    lines[line - 1] = (
        lines[line - 1].replace("0", "\u00e9", 1) if line > 1 else "2.1 caf\u00e9 25 2\n"
    )
    data = "".join(lines).encode("latin-1")
    with pytest.raises(FapFileError, match="not UTF-8 text") as info:
        list(FapReader.from_stream(_strict_stream(data), "l1.fap"))
    assert info.value.line == line
    assert info.value.source == "l1.fap"


def test_latin1_far_into_a_long_stream_is_found_past_the_first_chunk() -> None:
    frames = "".join(f"{MASK}\n{n} 100\n" for n in range(400))  # ~60 KB: several chunks
    data = (f"2.1 name 25 400\n{frames}".encode() + b"\xe9\n").replace(b"\n\xe9", b"\n1 \xe9")
    bad_line = data.count(b"\n", 0, data.index(b"\xe9")) + 1
    with pytest.raises(FapFileError) as info:
        list(FapReader.from_stream(_strict_stream(data), "long.fap"))
    assert info.value.line == bad_line


def test_short_header_of_numbers_is_still_a_quirk() -> None:
    fap = read_fap(f"960\n{MASK}\n0 100\n", "semaine.fap")
    assert len(fap.frames) == 1
    assert Quirk.SHORT_HEADER in fap.counts


@pytest.mark.parametrize(
    ("data", "kind"),
    [
        (bytes([0x8F, 0x3C, 0xE1, 0x9A, 0x07, 0xFF, 0x6B, 0x30, 0xC4, 0x12]), "a binary file"),
        (b"PK\x03\x04 x", "a ZIP archive"),
        (b"\x89PNG\r\n\x1a\n\x00\x00", "a PNG image"),
    ],
)
def test_binary_content_is_named_for_what_it_is(data: bytes, kind: str) -> None:
    with pytest.raises(FapFileError, match=f"^garbage.fap: is {kind}") as info:
        read_fap(data, "garbage.fap")
    assert "not a .fap animation; give an ASCII MPEG-4 .fap file" in str(info.value)


def test_short_header_that_is_not_numbers_is_refused() -> None:
    with pytest.raises(FapFileError, match="is not a number") as info:
        read_fap(b"\xe9t\xe9 x\n", "garbage.fap")
    assert info.value.line == 1
