"""What a file a user named really is, in words: missing (with the near names beside it), or
binary content of a known kind where text was expected.

Every command reads files a user typed; a raw ``[Errno 2]`` or "not UTF-8" says what broke but
not what to do. These helpers give the end of a one-line message (the caller puts the file and
the option before it), so the CLI, the mesh loader and the ``.fap`` reader word it alike.
"""

from __future__ import annotations

import difflib
import errno
import os
from pathlib import Path
from typing import Final

SNIFF_BYTES: Final = 64
"""How many leading bytes :func:`binary_kind` needs."""

# Leading bytes -> (what the file is, what it is for). Kept to the kinds a user plausibly
# gives by mistake in place of a mesh, an FDP or a .fap file.
_SIGNATURES: Final[tuple[tuple[bytes, str], ...]] = (
    (b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"GIF87a", "a GIF image"),
    (b"GIF89a", "a GIF image"),
    (b"BM", "a BMP image"),
    (b"II*\x00", "a TIFF image"),
    (b"MM\x00*", "a TIFF image"),
    (b"%PDF", "a PDF document"),
    (b"PK\x03\x04", "a ZIP archive (or a .npz / .docx / .usdz inside one)"),
    (b"\x1f\x8b", "a gzip-compressed file"),
    (b"BZh", "a bzip2-compressed file"),
    (b"\xfd7zXZ\x00", "an xz-compressed file"),
    (b"7z\xbc\xaf\x27\x1c", "a 7-Zip archive"),
    (b"\x28\xb5\x2f\xfd", "a zstandard-compressed file"),
    (b"glTF", "a binary glTF (.glb) mesh"),
    (b"\x93NUMPY", "a NumPy .npy array"),
    (b"\x7fELF", "a program (ELF executable)"),
    (b"MZ", "a Windows program"),
    (b"OggS", "an Ogg audio/video file"),
    (b"\x1aE\xdf\xa3", "a Matroska/WebM video"),
    (b"ID3", "an MP3 audio file"),
    (b"fLaC", "a FLAC audio file"),
    (b"\x00\x00\x01\xba", "an MPEG video"),
    (b"\xd0\xcf\x11\xe0", "an old Microsoft Office document"),
    (b"SQLite format 3\x00", "an SQLite database"),
    (b"Kaydara FBX Binary", "a binary FBX scene"),
    (b"ply\n", "a PLY mesh"),
    (b"ply\r\n", "a PLY mesh"),
)


def binary_kind(head: bytes) -> str | None:
    """What ``head`` (a file's first :data:`SNIFF_BYTES` bytes) shows the file to be, such as
    ``"a PNG image"``, or None when it looks like text (or an unknown binary: see
    :func:`looks_binary`)."""
    for magic, kind in _SIGNATURES:
        if head.startswith(magic):
            return kind
    # ISO base media (MP4, MOV, HEIC, AVIF): a size, then "ftyp" and a brand.
    if head[4:8] == b"ftyp":
        brand = head[8:12]
        if brand in (b"heic", b"heix", b"mif1", b"avif"):
            return "an HEIC/AVIF image"
        return "an MP4/MOV video"
    if head[:4] == b"RIFF" and head[8:12] in (b"WEBP", b"AVI ", b"WAVE"):
        return {b"WEBP": "a WebP image", b"AVI ": "an AVI video", b"WAVE": "a WAV audio file"}[
            head[8:12]
        ]
    return None


def looks_binary(head: bytes) -> bool:
    """Whether ``head`` is binary rather than text: a NUL byte, or mostly control bytes."""
    if not head:
        return False
    if b"\x00" in head:
        return True
    control = sum(1 for b in head if b < 32 and b not in (9, 10, 12, 13))
    return control > len(head) // 10


def read_head(path: str | os.PathLike[str], size: int = SNIFF_BYTES) -> bytes:
    """The first ``size`` bytes of ``path`` (fewer for a short file); raises OSError."""
    with open(path, "rb") as fh:
        return fh.read(size)


def near_names(path: str | os.PathLike[str], limit: int = 3) -> list[str]:
    """Names beside ``path`` that look like a typo of its name (``joy.fap`` for ``jyo.fap``),
    closest first; empty when its folder cannot be listed."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    try:
        names = [entry.name for entry in folder.iterdir()]
    except OSError:
        return []
    close = difflib.get_close_matches(p.name, names, n=limit, cutoff=0.6)
    return [str(folder / name) if str(p.parent) not in ("", ".") else name for name in close]


def missing_file(path: str | os.PathLike[str], what: str = "file") -> str:
    """``"no such file; did you mean joy.fap?"``: why ``path`` cannot be opened and what to do,
    for a path that does not exist (``what`` names the kind: ``"mesh file"``)."""
    p = Path(path)
    folder = p.parent
    if str(folder) not in ("", ".") and not folder.is_dir():
        top = folder
        while str(top) not in ("", ".") and not top.exists() and top != top.parent:
            top = top.parent
        if top.exists() and not top.is_dir():
            return f"no such {what}: {top} is a file, not a folder; check the path"
        return f"no such {what}: the folder {folder} does not exist; check the path"
    near = near_names(p)
    if near:
        return f"no such {what}; did you mean {' or '.join(near)}?"
    where = "the current folder" if str(folder) in ("", ".") else str(folder)
    return f"no such {what} in {where}; check the path (`ls {folder}` lists what is there)"


def os_error_reason(exc: OSError) -> str:
    """What an OSError about a named file means to a user and what to do, without the
    ``[Errno N]`` prefix or the file name (the caller names the file)."""
    name = exc.filename
    if isinstance(exc, FileNotFoundError) and name is not None:
        return missing_file(os.fsdecode(name))
    if isinstance(exc, IsADirectoryError):
        return "is a folder; give a file inside it"
    if isinstance(exc, NotADirectoryError):
        return "a part of the path is a file, not a folder; check the path"
    if isinstance(exc, PermissionError):
        return "permission denied; check that this user may read (or write) it"
    if exc.errno == errno.ENOSPC:
        return "no space left on the device; free some space or write elsewhere"
    return (exc.strerror or str(exc)).rstrip(".")


UTF16_TEXT: Final = (
    "is text saved as UTF-16; save it as ASCII or UTF-8 (an editor's 'Save as' offers it)"
)
"""What :func:`wrong_content` says of a text file in UTF-16 (what Windows tools call "Unicode")."""


def is_utf16_text(head: bytes) -> bool:
    """Whether ``head`` is the start of UTF-16 text: a byte-order mark, or ASCII with every
    other byte NUL (BOM-less UTF-16, little- or big-endian)."""
    if head.startswith((b"\xff\xfe", b"\xfe\xff")):
        return True
    pairs = len(head) // 2
    if pairs < 4:
        return False
    for start in (0, 1):  # the NUL byte of each pair: big-endian first, little-endian second
        nul, text = head[start::2][:pairs], head[1 - start :: 2][:pairs]
        if not nul.strip(b"\x00") and all(32 <= b < 127 or b in (9, 10, 13) for b in text):
            return True
    return False


def wrong_content(head: bytes, expected: str, fix: str) -> str | None:
    """``"is a PNG image, not an OBJ mesh; <fix>"`` when ``head`` shows binary content where a
    text file (``expected``, e.g. ``"an OBJ mesh"``) was asked for; :data:`UTF16_TEXT` for text
    in UTF-16; None when it looks like text."""
    if is_utf16_text(head):
        return UTF16_TEXT
    kind = binary_kind(head)
    if kind is None and not looks_binary(head):
        return None
    return f"is {kind or 'a binary file'}, not {expected}; {fix}"
