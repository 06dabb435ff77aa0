"""protocol.files: what a user's file really is, in words."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.files import (
    UTF16_TEXT,
    binary_kind,
    is_utf16_text,
    looks_binary,
    missing_file,
    near_names,
    os_error_reason,
    wrong_content,
)

PNG_HEAD = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR"


@pytest.mark.parametrize(
    ("head", "kind"),
    [
        (PNG_HEAD, "a PNG image"),
        (b"\xff\xd8\xff\xe0\x00\x10JFIF", "a JPEG image"),
        (b"PK\x03\x04\x14\x00", "a ZIP archive (or a .npz / .docx / .usdz inside one)"),
        (b"glTF\x02\x00\x00\x00", "a binary glTF (.glb) mesh"),
        (b"\x00\x00\x00\x18ftypmp42", "an MP4/MOV video"),
        (b"RIFF\x00\x00\x00\x00WEBPVP8 ", "a WebP image"),
        (b"ply\nformat ascii 1.0\n", "a PLY mesh"),
    ],
)
def test_binary_kind_names_known_files(head: bytes, kind: str) -> None:
    assert binary_kind(head) == kind


def test_text_is_no_binary_kind() -> None:
    text = b"# Blender OBJ\nv 0 0 0\nv 1 0 0\nf 1 2 3\n"
    assert binary_kind(text) is None
    assert not looks_binary(text)
    assert not looks_binary("v 0 0 0 # caf\u00e9\n".encode("latin-1"))  # text, badly encoded
    assert looks_binary(b"v 0\x00\x00\x01")


def test_wrong_content_says_what_the_file_is_and_what_to_give() -> None:
    assert wrong_content(PNG_HEAD, "an OBJ mesh", "give the mesh") == (
        "is a PNG image, not an OBJ mesh; give the mesh"
    )
    assert wrong_content(b"\x01\x02\x03\x00\x05", "an OBJ mesh", "x") == (
        "is a binary file, not an OBJ mesh; x"
    )
    assert wrong_content(b"v 0 0 0\n", "an OBJ mesh", "x") is None


def test_missing_file_offers_the_near_names(tmp_path: Path) -> None:
    (tmp_path / "joy.fap").write_bytes(b"")
    (tmp_path / "unrelated.txt").write_bytes(b"")
    assert near_names(tmp_path / "jyo.fap") == [str(tmp_path / "joy.fap")]
    assert missing_file(tmp_path / "jyo.fap", "FAP file") == (
        f"no such FAP file; did you mean {tmp_path / 'joy.fap'}?"
    )
    assert missing_file(tmp_path / "zzzz.bin").startswith(f"no such file in {tmp_path}")


def test_missing_file_names_a_missing_folder_or_a_file_in_the_way(tmp_path: Path) -> None:
    assert missing_file(tmp_path / "a" / "b" / "c.obj") == (
        f"no such file: the folder {tmp_path / 'a' / 'b'} does not exist; check the path"
    )
    (tmp_path / "f").write_bytes(b"")
    assert missing_file(tmp_path / "f" / "c.obj") == (
        f"no such file: {tmp_path / 'f'} is a file, not a folder; check the path"
    )


def test_os_error_reason_drops_the_errno(tmp_path: Path) -> None:
    reason = os_error_reason(IsADirectoryError(21, "Is a directory", str(tmp_path)))
    assert reason == "is a folder; give a file inside it"
    missing = os_error_reason(FileNotFoundError(2, "No such file", str(tmp_path / "x.fap")))
    assert "[Errno" not in missing
    assert missing.startswith("no such file in")
    assert os_error_reason(PermissionError(13, "Permission denied", "x")).startswith(
        "permission denied"
    )


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le", "utf-16-be"])
def test_utf16_text_is_told_to_be_saved_as_ascii(encoding: str) -> None:
    head = "2.1 joy 25 108\n0 0 1 1\n".encode(encoding)
    assert is_utf16_text(head)
    assert wrong_content(head, "a .fap animation", "give a .fap file") == UTF16_TEXT


def test_ascii_and_binary_are_not_utf16() -> None:
    assert not is_utf16_text(b"2.1 joy 25 108\n")
    assert not is_utf16_text(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    assert not is_utf16_text(b"\x00\x00\x00\x00\x00\x00\x00\x00")  # NULs alone are no text
