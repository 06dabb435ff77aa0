"""Write the JSON tables the browser reads, from the Python sources of truth.

* ``client/web/src/fap_table.json``: the FAP table (:mod:`protocol.faps`) for the control panel.
* ``client/web/src/capture/mediapipe_map.json``: the MediaPipe landmark → feature point map and
  the rigid head landmarks of the Python tracker (:mod:`client.tracking.sources`), so the
  in-page capture measures the same points.
* ``client/web/src/capture/capture_model.json``: the Python tracker's landmark model
  (``client/tracking/landmark_model.json``, the server's deformation of the demo face at its 468
  vertices, written by ``python -m server.core.demo.landmark_model``) with the standard and the
  shipped calibrated FAP semantics (:mod:`protocol.semantics`), for the in-page tracker.

The browser cannot import Python, so the tables are exported once and checked for freshness by
``tests/browser/test_tables.py``. Run from the repository root::

    .venv/bin/python client/web/tools/gen_tables.py          # rewrite the files
    .venv/bin/python client/web/tools/gen_tables.py --check  # exit 1 when one is stale
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:  # running as a script from anywhere
    sys.path.insert(0, str(ROOT))

from client.tracking.sources import MEDIAPIPE_HEAD, shipped_map  # noqa: E402
from protocol.faps import (  # noqa: E402
    BLEND_MAX,
    EXPRESSIONS,
    FAP_GROUPS,
    FAPS,
    NUM_FAPS,
    VISEMES,
    Fap,
)

SRC = Path(__file__).resolve().parent.parent / "src"
FAP_TABLE = SRC / "fap_table.json"
CAPTURE_MAP = SRC / "capture" / "mediapipe_map.json"
LANDMARK_MODEL = ROOT / "client" / "tracking" / "landmark_model.json"
CAPTURE_MODEL = SRC / "capture" / "capture_model.json"
FORMAT = "facecast-fap-table/1"
MAP_FORMAT = "facecast-landmark-map/1"


def _fap_record(f: Fap) -> dict[str, Any]:
    lo, hi = f.value_range
    return {
        "number": f.number,
        "name": f.name,
        "group": f.group,
        "fapu": f.fapu.value,
        "unidirectional": f.unidirectional,
        "positive_motion": f.positive_motion,
        "feature_points": [fp.label for fp in f.feature_points],
        "motion": f.motion.value,
        "axis": None if f.axis is None else int(f.axis),
        "sign": f.sign,
        "quant_step": f.quant_step,
        # Slider range in FAP units; a unidirectional FAP never goes below 0.
        "min": 0 if f.unidirectional else lo,
        "max": hi,
    }


def build_table() -> dict[str, Any]:
    """The table as a JSON-ready dict (FAP numbers 1-based, as everywhere)."""
    return {
        "format": FORMAT,
        "num_faps": NUM_FAPS,
        "blend_max": BLEND_MAX,
        "faps": [_fap_record(f) for f in FAPS],
        "groups": [
            {"group": g, "name": name, "faps": list(numbers)}
            for g, (name, numbers) in sorted(FAP_GROUPS.items())
        ],
        "visemes": [
            {"id": v.number, "name": v.name, "phonemes": v.phonemes, "examples": v.examples}
            for v in VISEMES
        ],
        "expressions": [{"id": i, "name": name} for i, name in enumerate(EXPRESSIONS)],
    }


def build_capture_map() -> dict[str, Any]:
    """Feature point label -> MediaPipe landmark indices (averaged), and the head landmarks."""
    lmap = shipped_map("mediapipe")
    return {
        "format": MAP_FORMAT,
        "tracker": "mediapipe-face-mesh",
        "points": [
            {"fp": fp.label, "landmarks": list(idx), "side": fp.side, "mirror": fp.mirror.label}
            for fp, idx in lmap.points.items()
        ],
        "head": list(MEDIAPIPE_HEAD),
    }


def build_capture_model() -> dict[str, Any]:
    """The Python tracker's landmark model and the two FAP semantics the in-page tracker may
    fit under."""
    from protocol.semantics import semantics_to_json, shipped_semantics, standard_semantics

    model = json.loads(LANDMARK_MODEL.read_text(encoding="utf-8"))
    return {
        **model,
        "semantics": {
            s.name: semantics_to_json(s) for s in (standard_semantics(), shipped_semantics())
        },
    }


def _dump(data: dict[str, Any]) -> str:
    return json.dumps(data, indent=1, ensure_ascii=False) + "\n"


def outputs() -> dict[Path, str]:
    """Each generated file and its exact text (stable key order, trailing newline)."""
    return {
        FAP_TABLE: _dump(build_table()),
        CAPTURE_MAP: _dump(build_capture_map()),
        CAPTURE_MODEL: json.dumps(build_capture_model(), separators=(",", ":")) + "\n",
    }


def stale() -> list[Path]:
    """The generated files whose content differs from what the sources give now."""
    return [
        path
        for path, text in outputs().items()
        if not path.exists() or path.read_text(encoding="utf-8") != text
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check that the files are fresh")
    args = parser.parse_args(argv)
    if args.check:
        old = stale()
        for path in old:
            sys.stderr.write(
                f"{path} is stale: run .venv/bin/python client/web/tools/gen_tables.py\n"
            )
        return 1 if old else 0
    for path, text in outputs().items():
        path.write_text(text, encoding="utf-8")
        sys.stderr.write(f"wrote {path}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
