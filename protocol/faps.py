"""The 68 MPEG-4 Facial Animation Parameters (FAPs), FAPU, visemes and expressions, as data.

FAP numbers are 1-based everywhere in the public API (1 = viseme, 2 = expression,
3 = open_jaw … 68 = pull_r_ear); :func:`fap_index` is the one place that turns a FAP
number into a 0-based array index.

Axes are the MPEG-4 face axes: +x the face's own left, +y up, +z out of the face.
A translational FAP moves its feature point by ``value × FAPU`` along ``sign × axis``;
FAPU = FAPU0 / 1024 in model units; rotations use AU = 1e-5 rad.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from enum import Enum, IntEnum

from protocol.errors import TableError
from protocol.feature_points import FeaturePoint

NUM_FAPS = 68
"""FAPs 1..68: two high-level (viseme, expression) and 66 low-level."""

LOW_LEVEL_FAPS: tuple[int, ...] = tuple(range(3, NUM_FAPS + 1))
"""The 66 low-level FAP numbers, 3..68."""

AU_RADIANS = 1e-5
"""One angle unit (AU) in radians; rotation FAPs are not divided by 1024."""


class Fapu(Enum):
    """Facial Animation Parameter Units (each measured on the neutral face as FAPU0)."""

    IRISD = "IRISD"  # iris diameter: 3.1.y - 3.3.y
    ES = "ES"  # eye separation: 3.5.x - 3.6.x
    ENS = "ENS"  # eye-nose separation: 3.5.y - 9.15.y
    MNS = "MNS"  # mouth-nose separation: 9.15.y - 2.2.y
    MW = "MW"  # mouth width: 8.3.x - 8.4.x
    AU = "AU"  # angle unit, 1e-5 rad
    NA = "na"  # high-level FAPs 1 and 2

    @property
    def is_distance(self) -> bool:
        return self not in (Fapu.AU, Fapu.NA)


DISTANCE_FAPUS: tuple[Fapu, ...] = (Fapu.IRISD, Fapu.ES, Fapu.ENS, Fapu.MNS, Fapu.MW)


class Axis(IntEnum):
    X = 0
    Y = 1
    Z = 2


class Motion(Enum):
    """How a FAP moves its feature point."""

    TRANSLATION = "translation"
    ROTATION = "rotation"  # head and eyeball rotations, tongue roll
    SCALE = "scale"  # pupil dilation
    HIGH_LEVEL = "high_level"  # viseme, expression


# positive_motion -> (axis, sign) for translations, or the rotation axis and sign
# derived in docs/ALGORITHM.md §10.3 (right-hand rule about +x left, +y up, +z out: §10.1).
_DIRECTIONS: dict[str, tuple[Axis, int]] = {
    "down": (Axis.Y, -1),
    "up": (Axis.Y, +1),
    "left": (Axis.X, +1),
    "right": (Axis.X, -1),
    "forward": (Axis.Z, +1),
}
_ROTATIONS: dict[int, tuple[Axis, int]] = {
    23: (Axis.Y, +1),
    24: (Axis.Y, +1),  # yaw: gaze turns to the face's left
    25: (Axis.X, +1),
    26: (Axis.X, +1),  # pitch: gaze turns down
    48: (Axis.X, +1),  # head pitch, down
    49: (Axis.Y, +1),  # head yaw, to the face's left
    50: (Axis.Z, +1),  # head roll, top of head towards the face's right
    47: (Axis.Z, +1),  # tongue roll (concave upward); axis nominal
}


@dataclass(frozen=True, slots=True)
class Fap:
    """One FAP's definition.

    ``axis``/``sign``: for translations, the direction of positive motion (sign × unit axis);
    for rotations, the rotation axis and the sign of a positive angle (right-hand rule).
    ``quant_step`` is the quantiser step; ranges are in quantised symbols (× quant_step for values).
    """

    number: int
    name: str
    fapu: Fapu
    unidirectional: bool
    positive_motion: str
    group: int
    feature_points: tuple[FeaturePoint, ...]
    quant_step: int
    i_range: tuple[int, int]
    p_range: tuple[int, int]
    motion: Motion
    axis: Axis | None
    sign: int

    @property
    def feature_point(self) -> FeaturePoint | None:
        """The feature point this FAP moves (the first one, for tongue roll)."""
        return self.feature_points[0] if self.feature_points else None

    @property
    def value_range(self) -> tuple[int, int]:
        """The I-frame range in FAP units (quantised range × quant_step)."""
        return (self.i_range[0] * self.quant_step, self.i_range[1] * self.quant_step)

    @property
    def index(self) -> int:
        """0-based index into a 68-vector."""
        return self.number - 1


_TABLE = """\
3	open_jaw	MNS	uni	down	2	2.1	4	-1080	1080	-360	360
4	lower_t_midlip	MNS	bi	down	2	2.2	2	-600	600	-180	180
5	raise_b_midlip	MNS	bi	up	2	2.3	2	-1860	1860	-600	600
6	stretch_l_cornerlip	MW	bi	left	2	2.4	2	-600	600	-180	180
7	stretch_r_cornerlip	MW	bi	right	2	2.5	2	-600	600	-180	180
8	lower_t_lip_lm	MNS	bi	down	2	2.6	2	-600	600	-180	180
9	lower_t_lip_rm	MNS	bi	down	2	2.7	2	-600	600	-180	180
10	raise_b_lip_lm	MNS	bi	up	2	2.8	2	-1860	1860	-600	600
11	raise_b_lip_rm	MNS	bi	up	2	2.9	2	-1860	1860	-600	600
12	raise_l_cornerlip	MNS	bi	up	2	2.4	2	-600	600	-180	180
13	raise_r_cornerlip	MNS	bi	up	2	2.5	2	-600	600	-180	180
14	thrust_jaw	MNS	uni	forward	2	2.1	1	-600	600	-180	180
15	shift_jaw	MW	bi	right	2	2.1	1	-1080	1080	-360	360
16	push_b_lip	MNS	bi	forward	2	2.3	1	-1080	1080	-360	360
17	push_t_lip	MNS	bi	forward	2	2.2	1	-1080	1080	-360	360
18	depress_chin	MNS	bi	up	2	2.10	1	-420	420	-180	180
19	close_t_l_eyelid	IRISD	bi	down	3	3.1	1	-1080	1080	-600	600
20	close_t_r_eyelid	IRISD	bi	down	3	3.2	1	-1080	1080	-600	600
21	close_b_l_eyelid	IRISD	bi	up	3	3.3	1	-600	600	-240	240
22	close_b_r_eyelid	IRISD	bi	up	3	3.4	1	-600	600	-240	240
23	yaw_l_eyeball	AU	bi	left	3	na	128	-1200	1200	-420	420
24	yaw_r_eyeball	AU	bi	left	3	na	128	-1200	1200	-420	420
25	pitch_l_eyeball	AU	bi	down	3	na	128	-900	900	-300	300
26	pitch_r_eyeball	AU	bi	down	3	na	128	-900	900	-300	300
27	thrust_l_eyeball	ES	bi	forward	3	na	1	-600	600	-180	180
28	thrust_r_eyeball	ES	bi	forward	3	na	1	-600	600	-180	180
29	dilate_l_pupil	IRISD	bi	growing	3	3.5	1	-420	420	-120	120
30	dilate_r_pupil	IRISD	bi	growing	3	3.6	1	-420	420	-120	120
31	raise_l_i_eyebrow	ENS	bi	up	4	4.1	2	-900	900	-360	360
32	raise_r_i_eyebrow	ENS	bi	up	4	4.2	2	-900	900	-360	360
33	raise_l_m_eyebrow	ENS	bi	up	4	4.3	2	-900	900	-360	360
34	raise_r_m_eyebrow	ENS	bi	up	4	4.4	2	-900	900	-360	360
35	raise_l_o_eyebrow	ENS	bi	up	4	4.5	2	-900	900	-360	360
36	raise_r_o_eyebrow	ENS	bi	up	4	4.6	2	-900	900	-360	360
37	squeeze_l_eyebrow	ES	bi	right	4	4.1	1	-900	900	-300	300
38	squeeze_r_eyebrow	ES	bi	left	4	4.2	1	-900	900	-300	300
39	puff_l_cheek	ES	bi	left	5	5.1	2	-900	900	-300	300
40	puff_r_cheek	ES	bi	right	5	5.2	2	-900	900	-300	300
41	lift_l_cheek	ENS	uni	up	5	5.3	2	-600	600	-180	180
42	lift_r_cheek	ENS	uni	up	5	5.4	2	-600	600	-180	180
43	shift_tongue_tip	MW	bi	right	6	6.1	1	-1080	1080	-420	420
44	raise_tongue_tip	MNS	bi	up	6	6.1	1	-1080	1080	-420	420
45	thrust_tongue_tip	MW	bi	forward	6	6.1	1	-1080	1080	-420	420
46	raise_tongue	MNS	bi	up	6	6.2	1	-1080	1080	-420	420
47	tongue_roll	AU	uni	concave_upward	6	6.3,6.4	512	-1080	1080	-420	420
48	head_pitch	AU	bi	down	7	na	170	-1860	1860	-600	600
49	head_yaw	AU	bi	left	7	na	170	-1860	1860	-600	600
50	head_roll	AU	bi	right	7	na	170	-1860	1860	-600	600
51	lower_t_midlip_o	MNS	bi	down	8	8.1	2	-600	600	-180	180
52	raise_b_midlip_o	MNS	bi	up	8	8.2	2	-1860	1860	-600	600
53	stretch_l_cornerlip_o	MW	bi	left	8	8.3	2	-600	600	-180	180
54	stretch_r_cornerlip_o	MW	bi	right	8	8.4	2	-600	600	-180	180
55	lower_t_lip_lm_o	MNS	bi	down	8	8.5	2	-600	600	-180	180
56	lower_t_lip_rm_o	MNS	bi	down	8	8.6	2	-600	600	-180	180
57	raise_b_lip_lm_o	MNS	bi	up	8	8.7	2	-1860	1860	-600	600
58	raise_b_lip_rm_o	MNS	bi	up	8	8.8	2	-1860	1860	-600	600
59	raise_l_cornerlip_o	MNS	bi	up	8	8.3	2	-600	600	-180	180
60	raise_r_cornerlip_o	MNS	bi	up	8	8.4	2	-600	600	-180	180
61	stretch_l_nose	ENS	bi	left	9	9.1	1	-540	540	-120	120
62	stretch_r_nose	ENS	bi	right	9	9.2	1	-540	540	-120	120
63	raise_nose	ENS	bi	up	9	9.3	1	-680	680	-180	180
64	bend_nose	ENS	bi	right	9	9.3	1	-900	900	-180	180
65	raise_l_ear	ENS	bi	up	10	10.1	1	-900	900	-240	240
66	raise_r_ear	ENS	bi	up	10	10.2	1	-900	900	-240	240
67	pull_l_ear	ENS	bi	left	10	10.3	1	-900	900	-300	300
68	pull_r_ear	ENS	bi	right	10	10.4	1	-900	900	-300	300
"""


def _build() -> tuple[Fap, ...]:
    faps: list[Fap] = [
        Fap(
            1,
            "viseme",
            Fapu.NA,
            False,
            "na",
            1,
            (),
            1,
            (0, 14),
            (-14, 14),
            Motion.HIGH_LEVEL,
            None,
            0,
        ),
        Fap(
            2,
            "expression",
            Fapu.NA,
            False,
            "na",
            1,
            (),
            1,
            (0, 6),
            (-6, 6),
            Motion.HIGH_LEVEL,
            None,
            0,
        ),
    ]
    for line in _TABLE.splitlines():
        num, name, fapu, direction, positive, group, fps, qs, imin, imax, pmin, pmax = line.split(
            "\t"
        )
        number = int(num)
        points = tuple(
            FeaturePoint(*map(int, label.split("."))) for label in fps.split(",") if label != "na"
        )
        if number in _ROTATIONS:
            motion = Motion.ROTATION
            axis, sign = _ROTATIONS[number]
        elif positive == "growing":
            motion, axis, sign = Motion.SCALE, None, 1
        else:
            motion = Motion.TRANSLATION
            axis, sign = _DIRECTIONS[positive]
        faps.append(
            Fap(
                number,
                name,
                Fapu(fapu),
                direction == "uni",
                positive,
                int(group),
                points,
                int(qs),
                (int(imin), int(imax)),
                (int(pmin), int(pmax)),
                motion,
                axis,
                sign,
            )
        )
    return tuple(faps)


FAPS: tuple[Fap, ...] = _build()
"""All 68 FAPs; ``FAPS[fap_index(n)].number == n``."""

_BY_NAME: dict[str, Fap] = {f.name: f for f in FAPS}


def fap_index(number: int) -> int:
    """The 0-based array index of FAP ``number`` (1..68); raises :class:`TableError`.

    Any integer type is taken (``np.flatnonzero(mask) + 1`` gives numpy integers); booleans,
    floats and strings are not numbers of FAPs.
    """
    if type(number) is not int:
        if isinstance(number, bool):
            raise TableError(f"FAP number {number!r}: expected an integer 1..68")
        try:
            number = operator.index(number)
        except TypeError:
            raise TableError(f"FAP number {number!r}: expected an integer 1..68") from None
    if not 1 <= number <= NUM_FAPS:
        raise TableError(f"FAP number {number!r} is out of range: FAPs are numbered 1..68")
    return number - 1


def fap(key: int | str) -> Fap:
    """Look up a FAP by number (1-based) or by its standard name (e.g. ``"open_jaw"``)."""
    if isinstance(key, str):
        if key.isascii() and key.isdecimal():
            return FAPS[fap_index(int(key))]
        try:
            return _BY_NAME[key]
        except KeyError:
            raise TableError(f"unknown FAP name {key!r} (e.g. 'open_jaw', 'head_yaw')") from None
    return FAPS[fap_index(key)]


#: FAP groups as MPEG-4 defines them: group number -> (name, FAP numbers).
FAP_GROUPS: dict[int, tuple[str, tuple[int, ...]]] = {
    1: ("visemes and expressions", (1, 2)),
    2: ("jaw, chin, inner lips", tuple(range(3, 19))),
    3: ("eyes", tuple(range(19, 31))),
    4: ("eyebrows", tuple(range(31, 39))),
    5: ("cheeks", tuple(range(39, 43))),
    6: ("tongue", tuple(range(43, 48))),
    7: ("head rotation", (48, 49, 50)),
    8: ("outer lips", tuple(range(51, 61))),
    9: ("nose", tuple(range(61, 65))),
    10: ("ears", tuple(range(65, 69))),
}


@dataclass(frozen=True, slots=True)
class VisemeDef:
    number: int
    name: str
    phonemes: str
    examples: str


VISEMES: tuple[VisemeDef, ...] = tuple(
    VisemeDef(i, n, p, e)
    for i, (n, p, e) in enumerate(
        (
            ("sil", "none", "(neutral)"),
            ("PP", "p, b, m", "put, bed, mill"),
            ("FF", "f, v", "far, voice"),
            ("TH", "T, D", "think, that"),
            ("DD", "t, d", "tip, doll"),
            ("kk", "k, g", "call, gas"),
            ("CH", "tS, dZ, S", "chair, join, she"),
            ("SS", "s, z", "sir, zeal"),
            ("nn", "n, l", "lot, not"),
            ("RR", "r", "red"),
            ("aa", "A:", "car"),
            ("E", "e", "bed"),
            ("ih", "I", "tip"),
            ("oh", "Q", "top"),
            ("ou", "U", "book"),
        )
    )
)
"""The 15 MPEG-4 visemes, ids 0..14."""

EXPRESSIONS: tuple[str, ...] = ("neutral", "joy", "sadness", "anger", "fear", "disgust", "surprise")
"""The 7 MPEG-4 expressions, ids 0..6."""

BLEND_MAX = 63
"""viseme_blend and expression intensities run 0..63."""
