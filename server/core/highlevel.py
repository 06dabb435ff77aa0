"""FAP 1 (viseme) and FAP 2 (expression) as low-level FAP profiles.

MPEG-4 names 15 visemes and 7 expressions but leaves their shapes to the face model. facecast
defines one low-level FAP profile for each (:data:`VISEME_PROFILES`, :data:`EXPRESSION_PROFILES`,
FAP number -> value in FAP units) and lets each face override any of them through
``Fdp.viseme_profiles`` / ``Fdp.expression_profiles`` (an override replaces the whole profile).

Blending follows the standard (docs/ALGORITHM.md §10.4):

* viseme: ``profile[select1] * (blend/63) + profile[select2] * (1 - blend/63)``;
* expression: ``profile[select1] * (intensity1/63) + profile[select2] * (intensity2/63)``;

and the result is added to the frame's low-level FAPs.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from protocol.faps import BLEND_MAX, EXPRESSIONS, NUM_FAPS, VISEMES, fap_index
from protocol.frame import Expression, Viseme
from server.errors import FdpError

# Mouth shapes, FAP units (MNS for vertical lip/jaw motion, MW for corners). Values are sized for
# a clearly readable shape at full blend; 0 (sil) is the neutral face.
VISEME_PROFILES: dict[int, dict[int, float]] = {
    0: {},
    1: {4: 40, 5: 40, 8: 25, 9: 25, 10: 25, 11: 25, 51: 30, 52: 30},  # PP: lips pressed
    2: {3: 60, 5: 140, 10: 110, 11: 110, 52: 90, 57: 70, 58: 70, 16: -60},  # FF: lip to teeth
    3: {3: 120, 5: -40, 52: -40, 44: 80, 45: 120},  # TH: tongue between the teeth
    4: {3: 140, 5: -60, 52: -60, 44: 150},  # DD: tongue tip up
    5: {3: 180, 5: -80, 52: -80, 46: 120},  # kk: tongue body up
    6: {3: 120, 16: 150, 17: 150, 6: -80, 7: -80, 53: -80, 54: -80, 4: -60, 51: -60},  # CH
    7: {3: 60, 6: 60, 7: 60, 53: 60, 54: 60, 4: -40, 51: -40},  # SS: teeth near, corners out
    8: {3: 140, 5: -50, 52: -50, 44: 140},  # nn
    9: {3: 120, 16: 100, 17: 100, 6: -50, 7: -50, 53: -50, 54: -50},  # RR: slight rounding
    10: {3: 420, 5: -150, 52: -150, 10: -120, 11: -120, 57: -120, 58: -120, 4: -60, 51: -60},
    11: {3: 260, 6: 80, 7: 80, 53: 80, 54: 80, 5: -80, 52: -80, 4: -50, 51: -50},  # E
    12: {3: 180, 6: 110, 7: 110, 53: 110, 54: 110, 12: 40, 13: 40, 59: 40, 60: 40},  # ih
    13: {3: 320, 6: -120, 7: -120, 53: -120, 54: -120, 16: 120, 17: 120, 5: -100, 52: -100},
    14: {3: 160, 6: -180, 7: -180, 53: -180, 54: -180, 16: 200, 17: 200},  # ou: rounded
}
"""Viseme id (0..14) -> {FAP number: value}."""

EXPRESSION_PROFILES: dict[int, dict[int, float]] = {
    0: {},
    # joy: mouth open, corners pulled back and up, cheeks lifted
    1: {
        3: 150,
        6: 120,
        7: 120,
        53: 120,
        54: 120,
        12: 150,
        13: 150,
        59: 150,
        60: 150,
        41: 120,
        42: 120,
        21: 60,
        22: 60,
    },
    # sadness: inner brows bent up, eyes slightly closed, corners down
    2: {
        31: 150,
        32: 150,
        35: -60,
        36: -60,
        19: 150,
        20: 150,
        12: -100,
        13: -100,
        59: -100,
        60: -100,
    },
    # anger: inner brows down and together, eyes wide, lips pressed
    3: {
        31: -150,
        32: -150,
        33: -80,
        34: -80,
        37: 80,
        38: 80,
        19: -100,
        20: -100,
        4: 30,
        5: 30,
        51: 30,
        52: 30,
    },
    # fear: brows raised and together, inner brows up, eyes tense, mouth slightly open
    4: {
        31: 200,
        32: 200,
        33: 120,
        34: 120,
        35: 80,
        36: 80,
        37: 60,
        38: 60,
        19: -150,
        20: -150,
        3: 100,
        6: 60,
        7: 60,
    },
    # disgust: upper lip raised, nose wrinkled
    5: {
        4: -120,
        51: -150,
        55: -100,
        56: -100,
        8: -80,
        9: -80,
        63: 80,
        31: -60,
        32: -60,
        12: -40,
        13: -40,
    },
    # surprise: brows raised, upper lids wide open, jaw open
    6: {31: 250, 32: 250, 33: 250, 34: 250, 35: 200, 36: 200, 19: -200, 20: -200, 3: 350},
}
"""Expression id (0..6) -> {FAP number: value}."""


def profile_matrix(
    defaults: Mapping[int, Mapping[int, float]],
    overrides: Mapping[int, Mapping[int, float]],
    count: int,
    what: str,
    source: str = "<fdp>",
) -> NDArray[np.float32]:
    """(count, 68) float32: row i is profile i as a FAP vector; overrides replace whole rows."""
    out = np.zeros((count, NUM_FAPS), dtype=np.float32)
    for ident in range(count):
        profile = overrides.get(ident, defaults.get(ident, {}))
        for number, value in profile.items():
            if not 3 <= number <= NUM_FAPS or not np.isfinite(value):
                raise FdpError(
                    f"{source}: {what} profile {ident} sets FAP {number} = {value!r}: profiles "
                    "may only set low-level FAPs 3..68 to finite values"
                )
            out[ident, fap_index(number)] = value
    for ident in overrides:
        if not 0 <= ident < count:
            raise FdpError(f"{source}: {what} id {ident} is out of range 0..{count - 1}")
    return out


class HighLevel:
    """Per-face viseme and expression profiles, ready to add to a frame.

    Args:
        viseme_overrides / expression_overrides: ``Fdp.viseme_profiles`` /
            ``Fdp.expression_profiles``.
    """

    def __init__(
        self,
        viseme_overrides: Mapping[int, Mapping[int, float]] | None = None,
        expression_overrides: Mapping[int, Mapping[int, float]] | None = None,
        source: str = "<fdp>",
    ) -> None:
        self.visemes = profile_matrix(
            VISEME_PROFILES, viseme_overrides or {}, len(VISEMES), "viseme", source
        )
        self.expressions = profile_matrix(
            EXPRESSION_PROFILES, expression_overrides or {}, len(EXPRESSIONS), "expression", source
        )

    def add_to(
        self,
        values: NDArray[np.float32],
        viseme: Viseme | None,
        expression: Expression | None,
    ) -> None:
        """Add the FAP 1/2 contribution to ``values`` (68,) float32 in place."""
        if viseme is not None:
            a = viseme.blend / BLEND_MAX
            if a:
                values += np.float32(a) * self.visemes[viseme.select1]
            if a < 1.0:
                values += np.float32(1.0 - a) * self.visemes[viseme.select2]
        if expression is not None:
            if expression.intensity1:
                values += (
                    np.float32(expression.intensity1 / BLEND_MAX)
                    * self.expressions[expression.select1]
                )
            if expression.intensity2:
                values += (
                    np.float32(expression.intensity2 / BLEND_MAX)
                    * self.expressions[expression.select2]
                )

    def contribution(
        self, viseme: Viseme | None, expression: Expression | None
    ) -> NDArray[np.float32]:
        """(68,) float32 FAP vector of FAP 1/2 alone."""
        out = np.zeros(NUM_FAPS, dtype=np.float32)
        self.add_to(out, viseme, expression)
        return out
