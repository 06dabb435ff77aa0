"""Which MediaPipe Face Mesh landmark is which MPEG-4 feature point (docs/FDP.md, "Automatic
tagging").

The map is the demo face's own FDP (``server/core/demo/data/demo_face.fdp.json``): the demo face
is MediaPipe's canonical face, whose vertex i is landmark i, so its verified FDP *is* the
landmark map (the same map the tracker ships, with 8.9/8.10 swapped; docs/FDP.md). The pupils,
off that mesh, are the refined iris centres 473 (left) and 468 (right).

Points MediaPipe cannot know are left out: the hairline 11.x (landmark 10 is the top of
MediaPipe's mask, not the hairline), ears 10.x, tongue 6.x, teeth 9.9-9.11 and the top of the
spine 7.1 (the head pivot is estimated, docs/FDP.md).

``PRECISE`` are the points with a sharp image feature (eye and lip corners, lid and lip
midpoints, nose tip, subnasale, chin bottom): the validation's median is taken over these, as the
issue's feasibility test did, and they start with a higher confidence.
"""

from __future__ import annotations

from functools import cache

from protocol.feature_points import FeaturePoint
from server.core.demo.face import INNER_LIP_RING, LEFT_EYE_RING, RIGHT_EYE_RING, demo_fdp_text
from server.core.fdp.facecast_json import parse_json

LEFT_PUPIL_LANDMARK = 473
RIGHT_PUPIL_LANDMARK = 468
LANDMARK_COUNT = 478

UNKNOWABLE_GROUPS = (6, 7, 10, 11)
"""Tongue, spine, ears and hairline: not in a face mesh's landmarks."""

PRECISE: frozenset[str] = frozenset(
    {
        "2.1", "2.2", "2.3", "2.4", "2.5", "3.1", "3.2", "3.3", "3.4", "3.7", "3.8", "3.11",
        "3.12", "8.1", "8.2", "8.3", "8.4", "9.3", "9.15",
    }
)  # fmt: skip

MIRROR_PAIRS: tuple[tuple[int, int], ...] = (
    (33, 263), (133, 362), (61, 291), (78, 308), (159, 386), (145, 374), (70, 300),
    (105, 334), (107, 336), (234, 454), (172, 397), (98, 327), (468, 473),
)  # fmt: skip
"""(right, left) landmark pairs that mirror each other across the face's midline."""
MIDLINE = (1, 2, 4, 0, 13, 14, 17, 152, 199, 10, 168, 6)
"""Landmarks on the face's midline."""
RIGID_CORE = (33, 133, 263, 362, 1, 4, 168, 6, 2, 61, 291, 152, 10, 234, 454)
"""Landmarks that barely move with expression: for fitting a view's face pose."""

APERTURE_RINGS: dict[str, tuple[int, ...]] = {
    "mouth": INNER_LIP_RING,
    "left eye": LEFT_EYE_RING,
    "right eye": RIGHT_EYE_RING,
}
"""The closed landmark contours of the mouth and the eyes, in walking order."""


@cache
def feature_landmarks() -> dict[FeaturePoint, int]:
    """MPEG-4 feature point -> the MediaPipe landmark (0..477) that marks it."""
    raw = parse_json(demo_fdp_text(), "server/core/demo/data/demo_face.fdp.json")
    out: dict[FeaturePoint, int] = {}
    for point in raw.points:
        if point.fp.group in UNKNOWABLE_GROUPS:
            continue
        if point.vertex is not None:
            out[point.fp] = int(point.vertex)
    out[FeaturePoint(3, 5)] = LEFT_PUPIL_LANDMARK
    out[FeaturePoint(3, 6)] = RIGHT_PUPIL_LANDMARK
    return dict(sorted(out.items()))


PUPILS = (FeaturePoint(3, 5), FeaturePoint(3, 6))


def is_precise(fp: FeaturePoint) -> bool:
    return fp.label in PRECISE
