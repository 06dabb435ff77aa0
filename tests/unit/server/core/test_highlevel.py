"""FAP 1 / FAP 2: the project's profiles, per-face overrides, and the standard's blending."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from protocol.faps import NUM_FAPS, fap_index
from protocol.frame import Expression, FapFrame, Viseme
from server.core.face import Face
from server.core.highlevel import EXPRESSION_PROFILES, VISEME_PROFILES, HighLevel
from server.errors import FdpError, MeshError


def _vec(profile: dict[int, float]) -> np.ndarray:
    out = np.zeros(NUM_FAPS, dtype=np.float32)
    for n, v in profile.items():
        out[fap_index(n)] = v
    return out


def test_every_viseme_and_expression_has_a_profile() -> None:
    assert sorted(VISEME_PROFILES) == list(range(15))
    assert sorted(EXPRESSION_PROFILES) == list(range(7))
    assert VISEME_PROFILES[0] == {}
    assert EXPRESSION_PROFILES[0] == {}
    for table in (VISEME_PROFILES, EXPRESSION_PROFILES):
        for ident, profile in table.items():
            assert all(3 <= n <= 68 for n in profile), ident
            assert (ident == 0) == (not profile)


def test_viseme_blend_follows_the_standard() -> None:
    hl = HighLevel()
    aa, oh = _vec(VISEME_PROFILES[10]), _vec(VISEME_PROFILES[13])
    np.testing.assert_allclose(hl.contribution(Viseme(10, 13, 63), None), aa)
    np.testing.assert_allclose(hl.contribution(Viseme(10, 13, 0), None), oh)
    mixed = hl.contribution(Viseme(10, 13, 21), None)
    np.testing.assert_allclose(mixed, aa * (21 / 63) + oh * (42 / 63), rtol=1e-6)


def test_expressions_add_with_intensity() -> None:
    hl = HighLevel()
    joy, surprise = _vec(EXPRESSION_PROFILES[1]), _vec(EXPRESSION_PROFILES[6])
    got = hl.contribution(None, Expression(1, 63, 6, 30))
    np.testing.assert_allclose(got, joy + surprise * (30 / 63), rtol=1e-6)
    np.testing.assert_allclose(hl.contribution(None, Expression(1, 0, 6, 0)), 0)


def test_overrides_replace_whole_profiles() -> None:
    hl = HighLevel({1: {3: 10.0}}, {2: {31: -5.0}})
    np.testing.assert_allclose(hl.contribution(Viseme(1), None), _vec({3: 10.0}))
    np.testing.assert_allclose(hl.contribution(None, Expression(2)), _vec({31: -5.0}))
    # Untouched ids keep the project's profile.
    np.testing.assert_allclose(hl.contribution(Viseme(2), None), _vec(VISEME_PROFILES[2]))


@pytest.mark.parametrize(
    ("visemes", "message"),
    [({1: {2: 5.0}}, "FAP 2"), ({1: {3: float("nan")}}, "finite"), ({20: {3: 1.0}}, "id 20")],
)
def test_bad_overrides(visemes: dict[int, dict[int, float]], message: str) -> None:
    with pytest.raises(FdpError, match=message):
        HighLevel(visemes, {})


@pytest.fixture(scope="module")
def demo() -> Face:
    try:
        return Face.demo()
    except MeshError as exc:
        pytest.skip(str(exc))


def test_face_adds_high_level_to_low_level(demo: Face) -> None:
    frame = FapFrame.from_mapping({31: 100.0, 3: 50.0}, viseme=Viseme(10, 0, 63))
    expected = _vec(VISEME_PROFILES[10]) + _vec({31: 100.0, 3: 50.0})
    np.testing.assert_allclose(demo.fap_values(frame), expected)
    np.testing.assert_allclose(demo.deform(frame), demo.deform(expected), atol=1e-6)
    assert np.any(demo.deform(FapFrame(expression=Expression(6, 63))))


def test_face_uses_fdp_profiles(demo: Face) -> None:
    fdp = copy.deepcopy(demo.fdp)
    fdp.viseme_profiles = {10: {3: 1024.0}}
    face = Face.from_parts(demo.mesh, fdp)
    d = face.deform(FapFrame(viseme=Viseme(10)))
    np.testing.assert_allclose(d, demo.deform({3: 1024.0}), atol=1e-6)
