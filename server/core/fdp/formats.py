"""FDP files of any supported format, parsed into a mesh-independent :class:`RawFdp`.

Three formats are read, each by its own importer, chosen by the file's content
(:func:`sniff_format`):

* ``facecast-fdp/1`` (JSON): ours, documented in ``docs/FDP.md``
  (:mod:`server.core.fdp.facecast_json`, which also writes it);
* Xface ``.fdp`` (XML, root ``<xfdp>``): :mod:`server.core.fdp.xface`;
* old Greta ``<head>_FDPs.txt``: :mod:`server.core.fdp.greta`.

Parsing never needs the mesh: :func:`server.core.fdp.model.resolve_fdp` turns a
:class:`RawFdp` (:mod:`server.core.fdp.raw`) into an :class:`server.core.fdp.model.Fdp` for a
given mesh (range checks, snapping, duplicates). That split is what lets ``alice.fdp``, whose
meshes are lost, be parsed and tested on its own.
"""

from __future__ import annotations

from pathlib import Path

from protocol.files import SNIFF_BYTES, missing_file, wrong_content
from server.core.fdp.facecast_json import parse_json
from server.core.fdp.greta import parse_greta
from server.core.fdp.raw import RawFdp
from server.core.fdp.xface import parse_xface
from server.errors import FdpError


def sniff_format(text: str) -> str:
    """``"json"``, ``"xface"`` or ``"greta"`` from the file content (not its name)."""
    head = text.lstrip("\ufeff \t\r\n")
    if head.startswith("{"):
        return "json"
    if head.startswith("<") and "<xfdp" in text[:4096]:
        return "xface"
    if head.startswith("#START"):
        return "greta"
    raise FdpError(
        "not a recognised FDP file (expected facecast-fdp/1 JSON, Xface <xfdp> XML "
        "or an old-Greta '#START' text file)"
    )


def parse_fdp_file(path: str | Path) -> RawFdp:
    """Read and parse any supported FDP file, chosen by content. Needs no mesh."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError as exc:
        raise FdpError(f"{p}: {missing_file(p, 'FDP file')}") from exc
    except IsADirectoryError as exc:
        raise FdpError(
            f"{p}: is a directory, not an FDP file; give the FDP file inside it"
        ) from exc
    except UnicodeDecodeError as exc:
        wrong = wrong_content(
            exc.object[:SNIFF_BYTES],
            "an FDP file",
            "give the facecast-fdp/1 JSON, Xface .fdp or old-Greta _FDPs.txt file of the face",
        )
        text_problem = f"not a text file ({exc.reason} at byte {exc.start}); save it as UTF-8"
        raise FdpError(f"{p}: {wrong or text_problem}") from exc
    try:
        kind = sniff_format(text)
    except FdpError as exc:
        raise FdpError(f"{p}: {exc}") from exc
    parse = {"json": parse_json, "xface": parse_xface, "greta": parse_greta}[kind]
    return parse(text, str(p))
