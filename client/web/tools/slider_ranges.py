"""Derive the control panel's default slider ranges from real ``.fap`` files and captures.

The standard range of a FAP (``protocol.faps``) is what the format can carry, not what a face
does: open_jaw reaches 4320 MNS, four times the mouth-nose distance, and drags the chin off the
screen. The page's sliders open instead on the span real animations use, with the full
standard range one toggle away. For each low-level FAP::

    S = 1.25 × the largest |value| seen in the files given       (a margin past what was seen)
    S = max(S, standard / 6)       (a FAP seen barely moving still moves visibly on a slider)
    S = standard / 3               (a FAP no file moves)
    S rounded up to two significant digits, then to a multiple of the FAP's quantisation step
    (so 0 stays on the slider's grid), and never past the standard range

and the range is ``[-S, S]``, or ``[0, S]`` for a unidirectional FAP. A left FAP and its right
twin (``yaw_l_eyeball``, ``yaw_r_eyeball``) share the larger of their two spans, so a face
moved by both sides' sliders stays symmetric. The result is
``client/web/src/slider_ranges.json``, the one place the ranges live. Run from the repository
root with the files to learn from (the repository's own, plus any takes you trust)::

    .venv/bin/python client/web/tools/slider_ranges.py FILE.fap ... \
        > client/web/src/slider_ranges.json

``tests/unit/client/test_slider_ranges.py`` checks the file against the standard ranges.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:  # running as a script from anywhere
    sys.path.insert(0, str(ROOT))

from protocol.fapfile.reader import read_fap  # noqa: E402
from protocol.faps import FAPS, Fap  # noqa: E402

FORMAT = "facecast-slider-ranges/1"
MARGIN = 1.25
FLOOR = 1 / 6
UNSEEN = 1 / 3


def largest_values(paths: list[Path]) -> np.ndarray[Any, np.dtype[np.float64]]:
    """(68,) the largest |value| of each FAP over every frame that carries it, FAP units."""
    largest = np.zeros(68, dtype=np.float64)
    for path in paths:
        fap_file = read_fap(path.read_bytes(), str(path), vreng_v20="vreng" in path.parts)
        for frame in fap_file.frames:
            seen = np.where(frame.mask, np.abs(frame.values.astype(np.float64)), 0.0)
            np.maximum(largest, seen, out=largest)
    return largest


def twin(name: str) -> str:
    """The name of a FAP's other-side twin (itself for a FAP of the midline)."""
    for left, right in (("_l_", "_r_"), ("_lm", "_rm")):
        if left in name:
            return name.replace(left, right)
        if right in name:
            return name.replace(right, left)
    return name


def nice_up(x: float) -> float:
    """``x`` rounded up to two significant digits."""
    if x <= 0:
        return 0.0
    unit = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.ceil(x / unit - 1e-9) * unit


def slider_range(fap: Fap, largest: float) -> list[int]:
    """``[lo, hi]`` of one FAP's default slider, FAP units (see the module docstring)."""
    standard = max(abs(fap.value_range[0]), abs(fap.value_range[1]))
    span = max(MARGIN * largest, FLOOR * standard) if largest > 0 else UNSEEN * standard
    step = fap.quant_step
    span = math.ceil(nice_up(span) / step) * step
    span = min(span, standard - standard % step)
    return [0 if fap.unidirectional else -int(span), int(span)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", type=Path, help=".fap files to learn the spans from")
    args = parser.parse_args(argv)
    largest = largest_values(args.files)
    number = {f.name: f.number for f in FAPS}
    paired = largest.copy()
    for f in FAPS:
        paired[f.number - 1] = max(largest[f.number - 1], largest[number[twin(f.name)] - 1])
    table = {
        "format": FORMAT,
        "about": (
            "Default slider ranges of the control panel, FAP units: 1.25 x the largest value "
            "seen in real .fap files and tracked captures (at least 1/6 of the standard range; "
            "1/3 of it for a FAP never seen moving), within the standard range "
            "(client/web/tools/slider_ranges.py)."
        ),
        "sources": sorted({p.name for p in args.files}),
        "ranges": {
            str(f.number): slider_range(f, float(paired[f.number - 1]))
            for f in FAPS
            if f.number >= 3
        },
    }
    json.dump(table, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
