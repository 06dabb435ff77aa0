"""The tracker's model of the demo face: its weights at its 468 vertices (= MediaPipe landmarks).

The client cannot import the server, so the tracker (``client.tracking.landmark_model``) reads
this model from ``client/tracking/landmark_model.json``: the robust weights of
:meth:`Face.demo <server.core.face.Face.demo>` in ELL form, its FDP's feature points and links,
the canonical neutral positions and the stable landmarks of the fidelity benchmark. Rewrite it
whenever the demo face's weights change (a test compares it with what this module builds)::

    .venv/bin/python -m server.core.demo.landmark_model          # rewrite the file
    .venv/bin/python -m server.core.demo.landmark_model --check  # exit 1 when it is stale
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

MODEL_FORMAT = "facecast-landmark-model/1"
MODEL_PATH = Path(__file__).resolve().parents[3] / "client" / "tracking" / "landmark_model.json"

# The fidelity benchmark's stable landmarks: forehead, nose bridge, temples, the face oval at
# the temples and the cheekbone roots (server.bench.fidelity.track.STABLE_LANDMARKS, kept
# equal by a test; server.core may not import the benchmarks).
STABLE: tuple[int, ...] = (
    10, 151, 9, 8, 168, 6, 197, 195, 5, 127, 356, 162, 389, 21, 251, 54, 284, 103, 332, 109,
    338, 67, 297, 234, 454, 93, 323,
)  # fmt: skip


def build_landmark_model() -> dict[str, Any]:
    """The ``facecast-landmark-model/1`` object of the demo face (module doc)."""
    from server.core.face import Face
    from server.core.weights.params import ALGORITHM_VERSION

    face = Face.demo()
    ell = face.operator.ell
    if not ell.shared:
        raise AssertionError("the demo face's axes share one control set")
    return {
        "format": MODEL_FORMAT,
        "source": f"Face.demo(), mode {face.mode.value}, algorithm version {ALGORITHM_VERSION}",
        "vertices": face.vertex_count,
        "feature_points": [fp.label for fp in face.feature_points],
        "fp_vertices": [int(v) for v in face.weights.fp_vertices],
        "links": {
            f.label: {"leader": link.leader.label, "factor": [float(x) for x in link.factor]}
            for f, link in face.fdp.links.items()
        },
        "stable": list(STABLE),
        "neutral": [[float(c) for c in row] for row in face.mesh.vertices],
        "ell_indices": ell.indices.astype(int).tolist(),
        "ell_weights": [[float(w) for w in row] for row in ell.weights],
    }


def model_text() -> str:
    """The file's exact text."""
    return json.dumps(build_landmark_model(), separators=(",", ":")) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check that it is fresh")
    args = parser.parse_args(argv)
    text = model_text()
    if args.check:
        fresh = MODEL_PATH.is_file() and MODEL_PATH.read_text(encoding="utf-8") == text
        if not fresh:
            sys.stderr.write(f"{MODEL_PATH} is stale: run python -m {__spec__.name}\n")
        return 0 if fresh else 1
    MODEL_PATH.write_text(text, encoding="utf-8")
    sys.stderr.write(f"wrote {MODEL_PATH}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
