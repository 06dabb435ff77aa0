"""The 84 MPEG-4 feature points (ISO/IEC 14496-2 FDP), as data.

A feature point is identified by ``(group, index)``, parsed from labels such as ``"2.10"``;
labels are never compared or sorted as strings ("2.10" sorts after "2.9" here).
Left and right are the face's own: +x is the face's left.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass

from protocol.errors import TableError


def _is_number(text: str) -> bool:
    """ASCII digits only: ``str.isdigit`` also takes '²', which ``int`` refuses."""
    return text.isascii() and text.isdecimal()


@dataclass(frozen=True, order=True, slots=True)
class FeaturePoint:
    """An MPEG-4 feature point label, e.g. ``FeaturePoint(2, 10)`` for "2.10".

    Orders by (group, index), never as a string.
    """

    group: int
    index: int

    @classmethod
    def parse(cls, label: str | FeaturePoint | tuple[int, int]) -> FeaturePoint:
        """Parse ``"2.10"`` (or pass through a tuple); raise :class:`TableError` if unknown."""
        if isinstance(label, FeaturePoint):
            fp = label
        elif isinstance(label, tuple | list):
            try:
                if len(label) != 2 or any(isinstance(x, bool) for x in label):
                    raise TypeError
                group_number, index_number = (operator.index(x) for x in label)
            except TypeError:
                raise TableError(
                    f"feature point {label!r}: expected (group, index) as two integers"
                ) from None
            fp = cls(group_number, index_number)
        elif isinstance(label, str):
            text = label.strip()
            group, sep, index = text.partition(".")
            if not sep or not _is_number(group) or not _is_number(index):
                raise TableError(
                    f"feature point {text!r} is not of the form GROUP.INDEX (e.g. '2.10')"
                )
            fp = cls(int(group), int(index))
        else:
            # a float cannot tell 2.1 from 2.10: labels are text
            raise TableError(
                f"feature point {label!r}: expected a label such as '2.10' (text, not a "
                f"{type(label).__name__})"
            )
        if fp not in _DESCRIPTIONS:
            raise TableError(
                f"feature point {fp} is not one of the 84 MPEG-4 feature points (2.1 .. 11.6)"
            )
        return fp

    def __str__(self) -> str:
        return f"{self.group}.{self.index}"

    @property
    def label(self) -> str:
        """The standard label, e.g. ``"2.10"``."""
        return f"{self.group}.{self.index}"

    @property
    def description(self) -> str:
        """The standard's wording for this point."""
        return _DESCRIPTIONS[self]

    @property
    def side(self) -> int:
        """+1 for the face's left, -1 for its right, 0 on the midline (from the description)."""
        return _SIDES.get(self, 0)

    @property
    def mirror(self) -> FeaturePoint:
        """The left/right counterpart (itself on the midline)."""
        return _MIRROR.get(self, self)


_TABLE = """\
2.1	Bottom of the chin
2.2	Middle point of inner upper lip contour
2.3	Middle point of inner lower lip contour
2.4	Left corner of inner lip contour
2.5	Right corner of inner lip contour
2.6	Midpoint between FP 2.2 and 2.4 in the inner upper lip contour
2.7	Midpoint between FP 2.2 and 2.5 in the inner upper lip contour
2.8	Midpoint between FP 2.3 and 2.4 in the inner lower lip contour
2.9	Midpoint between FP 2.3 and 2.5 in the inner lower lip contour
2.10	Chin boss
2.11	Chin left corner
2.12	Chin right corner
2.13	Left corner of jaw bone
2.14	Right corner of jaw bone
3.1	Center of upper inner left eyelid
3.2	Center of upper inner right eyelid
3.3	Center of lower inner left eyelid
3.4	Center of lower inner right eyelid
3.5	Center of the pupil of left eye
3.6	Center of the pupil of right eye
3.7	Left corner of left eye (= outer corner of left eye)
3.8	Left corner of right eye (= inner corner of right eye)
3.9	Center of lower outer left eyelid
3.10	Center of lower outer right eyelid
3.11	Right corner of left eye (= inner corner of left eye)
3.12	Right corner of right eye (= outer corner of right eye)
3.13	Center of upper outer left eyelid
3.14	Center of upper outer right eyelid
4.1	Right corner of left eyebrow (= inner end of left eyebrow)
4.2	Left corner of right eyebrow (= inner end of right eyebrow)
4.3	Uppermost point of the left eyebrow
4.4	Uppermost point of the right eyebrow
4.5	Left corner of left eyebrow (= outer end)
4.6	Right corner of right eyebrow (= outer end)
5.1	Center of the left cheek
5.2	Center of the right cheek
5.3	Left cheek bone
5.4	Right cheek bone
6.1	Tip of the tongue
6.2	Center of the tongue body
6.3	Left border of the tongue
6.4	Right border of the tongue
7.1	Top of spine (centre of head rotation)
8.1	Middle point of outer upper lip contour
8.2	Middle point of outer lower lip contour
8.3	Left corner of outer lip contour
8.4	Right corner of outer lip contour
8.5	Midpoint between FP 8.3 and 8.1 in outer upper lip contour
8.6	Midpoint between FP 8.4 and 8.1 in outer upper lip contour
8.7	Midpoint between FP 8.3 and 8.2 in outer lower lip contour
8.8	Midpoint between FP 8.4 and 8.2 in outer lower lip contour
8.9	Right high point of Cupid's bow
8.10	Left high point of Cupid's bow
9.1	Left nostril border
9.2	Right nostril border
9.3	Nose tip
9.4	Bottom right edge of nose
9.5	Bottom left edge of nose
9.6	Right upper edge of nose bone
9.7	Left upper edge of nose bone
9.8	Top of the upper teeth
9.9	Bottom of the lower teeth
9.10	Bottom of the upper teeth
9.11	Top of the lower teeth
9.12	Middle lower edge of nose bone (or nose bump)
9.13	Left lower edge of nose bone
9.14	Right lower edge of nose bone
9.15	Bottom middle edge of nose
10.1	Top of left ear
10.2	Top of right ear
10.3	Back of left ear
10.4	Back of right ear
10.5	Bottom of left ear lobe
10.6	Bottom of right ear lobe
10.7	Lower contact point between left lobe and face
10.8	Lower contact point between right lobe and face
10.9	Upper contact point between left ear and face
10.10	Upper contact point between right ear and face
11.1	Middle border between hair and forehead
11.2	Right border between hair and forehead
11.3	Left border between hair and forehead
11.4	Top of skull
11.5	Hair thickness over FP 11.4
11.6	Back of skull
"""

_DESCRIPTIONS: dict[FeaturePoint, str] = {}
for _line in _TABLE.splitlines():
    _label, _desc = _line.split("\t")
    _g, _i = _label.split(".")
    _DESCRIPTIONS[FeaturePoint(int(_g), int(_i))] = _desc

#: All 84 feature points in standard order (by group, then index).
FEATURE_POINTS: tuple[FeaturePoint, ...] = tuple(sorted(_DESCRIPTIONS))

# Left/right pairs. MPEG-4 numbers most pairs as (odd = left, even = right) within a group,
# but not all: these are checked against the descriptions in the unit tests.
_PAIRS: tuple[tuple[str, str], ...] = (
    ("2.4", "2.5"),
    ("2.6", "2.7"),
    ("2.8", "2.9"),
    ("2.11", "2.12"),
    ("2.13", "2.14"),
    ("3.1", "3.2"),
    ("3.3", "3.4"),
    ("3.5", "3.6"),
    ("3.7", "3.12"),
    ("3.11", "3.8"),
    ("3.9", "3.10"),
    ("3.13", "3.14"),
    ("4.1", "4.2"),
    ("4.3", "4.4"),
    ("4.5", "4.6"),
    ("5.1", "5.2"),
    ("5.3", "5.4"),
    ("6.3", "6.4"),
    ("8.3", "8.4"),
    ("8.5", "8.6"),
    ("8.7", "8.8"),
    ("8.10", "8.9"),
    ("9.1", "9.2"),
    ("9.5", "9.4"),
    ("9.7", "9.6"),
    ("9.13", "9.14"),
    ("10.1", "10.2"),
    ("10.3", "10.4"),
    ("10.5", "10.6"),
    ("10.7", "10.8"),
    ("10.9", "10.10"),
    ("11.3", "11.2"),
)
_MIRROR: dict[FeaturePoint, FeaturePoint] = {}
_SIDES: dict[FeaturePoint, int] = {}
for _left, _right in _PAIRS:
    _lf = FeaturePoint(*map(int, _left.split(".")))
    _rf = FeaturePoint(*map(int, _right.split(".")))
    _MIRROR[_lf], _MIRROR[_rf] = _rf, _lf
    _SIDES[_lf], _SIDES[_rf] = 1, -1


def fp(label: str | FeaturePoint | tuple[int, int]) -> FeaturePoint:
    """Shorthand for :meth:`FeaturePoint.parse`."""
    return FeaturePoint.parse(label)
