"""Known FAPs -> markers under rigid head motion (+ noise) -> tracker -> FAPs.

At zero noise both head-motion methods must give back every FAP within one quantiser step
(``Fap.quant_step``), head rotation included. At 0.5 mm marker noise the error is measured,
printed and bounded; the figures are recorded as test properties.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from client.tracking.faps_from_points import INNER_FROM_OUTER
from client.tracking.headmotion import METHODS, Method
from client.tracking.pipeline import track_faps
from protocol.faps import AU_RADIANS, FAPS, fap, fap_index
from tests.support.tracking import (
    SynthFace,
    load_face,
    random_motion,
    synth_fapu0,
    synth_track,
)

FRAMES = 40
HEAD = (48, 49, 50)


def _known_faps(
    rng: np.random.Generator, produced: tuple[int, ...], frames: int, *, outer_only: bool
) -> list[dict[int, float]]:
    out: list[dict[int, float]] = [{}]
    for _ in range(frames - 1):
        values: dict[int, float] = {}
        for n in produced:
            f = fap(n)
            lo, hi = (0.0, 300.0) if f.unidirectional else (-150.0, 150.0)
            values[n] = float(rng.uniform(lo, hi))
        if outer_only:  # the inner contour follows the outer one (the derivation's model)
            for inner, outer in INNER_FROM_OUTER.items():
                values[inner] = values[outer]
        out.append(values)
    return out


def _measurable(face: SynthFace) -> tuple[int, ...]:
    labels = set(face.labels)
    return tuple(
        f.number for f in FAPS if f.motion.value == "translation" and f.feature_point in labels
    )


def _run(
    method: Method,
    *,
    noise: float,
    outer_only: bool = False,
    frames: int = FRAMES,
    seed: int = 5,
    head_markers: int = 4,
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...], Callable[[int], float]]:
    """(known, recovered) as (frames, 68) arrays, the produced FAPs, and FAPU0 per FAP (mm)."""
    face = load_face(outer_lip_only=outer_only, head_markers=head_markers)
    rng = np.random.default_rng(seed)
    faps = _known_faps(rng, _measurable(face), frames, outer_only=outer_only)
    angles, shifts = random_motion(rng, frames)
    track = synth_track(face, faps, angles, shifts, noise_mm=noise, seed=seed + 1)
    result = track_faps(track, neutral=0, method=method, fit="direct")
    known = np.zeros((frames, 68))
    for i, (values, a) in enumerate(zip(faps, angles, strict=True)):
        for n, v in values.items():
            known[i, fap_index(n)] = v
        known[i, [47, 48, 49]] = a
    got = np.array([f.values for f in result.frames], dtype=np.float64)
    fapu0 = synth_fapu0(face)

    def unit_mm(n: int) -> float:
        return fapu0[fap(n).fapu] / 1024.0

    return known, got, result.summary.produced, unit_mm


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("outer_only", [False, True], ids=["inner+outer lip", "outer lip only"])
def test_zero_noise_round_trip_within_one_quantiser_step(method: Method, outer_only: bool) -> None:
    known, got, produced, _ = _run(method, noise=0.0, outer_only=outer_only)
    assert set(HEAD) <= set(produced)
    if outer_only:
        assert set(INNER_FROM_OUTER) <= set(produced)  # derived, not measured
    for n in produced:
        err = np.abs(got[:, n - 1] - known[:, n - 1]).max()
        assert err <= fap(n).quant_step, f"FAP {n} ({fap(n).name}): max error {err}"
    # and the rounding a .fap file applies keeps that
    assert np.abs(np.rint(got) - known)[:, [n - 1 for n in produced]].max() <= 1.0


def test_zero_noise_round_trip_is_exact_not_just_within_a_step() -> None:
    known, got, produced, _ = _run("kabsch", noise=0.0)
    cols = [n - 1 for n in produced]
    np.testing.assert_allclose(got[:, cols], known[:, cols], atol=0.05)  # float32 output


NOISE_MM = 0.5


def _noise_errors(method: Method, head_markers: int = 4) -> dict[str, float]:
    known, got, produced, unit_mm = _run(
        method, noise=NOISE_MM, frames=200, seed=11, head_markers=head_markers
    )
    translational = [n for n in produced if n not in HEAD]
    err_mm = np.concatenate(
        [(got[1:, n - 1] - known[1:, n - 1]) * unit_mm(n) for n in translational]
    )
    # unidirectional FAPs are clamped at 0, which only ever reduces their error
    err_fap = {
        n: float(np.sqrt(np.mean((got[1:, n - 1] - known[1:, n - 1]) ** 2))) for n in produced
    }
    head_deg = np.degrees((got[1:, 47:50] - known[1:, 47:50]) * AU_RADIANS)
    return {
        "fp_rms_mm": float(np.sqrt(np.mean(err_mm**2))),
        "head_rms_deg": float(np.sqrt(np.mean(head_deg**2))),
        "fap3_rms": err_fap[3],
        "fap19_rms": err_fap[19],
        "fap53_rms": err_fap[53],
        "fap48_rms_au": err_fap[48],
    }


@pytest.fixture(scope="module")
def noise_figures() -> dict[str, dict[str, float]]:
    return {m: _noise_errors(m) for m in METHODS}


@pytest.mark.parametrize("method", METHODS)
def test_three_head_markers_at_half_a_millimetre_of_noise(
    method: Method, record_property: Callable[[str, object], None]
) -> None:
    """The paper's minimal set: the linear method then sees every marker Kabsch sees."""
    figures = _noise_errors(method, head_markers=3)
    for key, value in figures.items():
        record_property(f"{method}_3markers_{key}", round(value, 4))
    print(
        f"\n{method} (3 head markers) @ {NOISE_MM} mm: "
        + ", ".join(f"{k}={v:.3f}" for k, v in figures.items())
    )
    # docs/TRACKING.md §2.5, 3 markers: ~1.1° rotation RMS, ~2.3 mm at the face points
    assert figures["head_rms_deg"] < 1.5
    assert figures["fp_rms_mm"] < 3.0


@pytest.mark.parametrize("method", METHODS)
def test_error_at_half_a_millimetre_of_noise(
    method: Method,
    noise_figures: dict[str, dict[str, float]],
    record_property: Callable[[str, object], None],
) -> None:
    figures = noise_figures[method]
    for key, value in figures.items():
        record_property(f"{method}_{key}", round(value, 4))
    print(
        f"\n{method} @ {NOISE_MM} mm noise: "
        + ", ".join(f"{k}={v:.3f}" for k, v in figures.items())
    )
    # Four head markers ~150 mm apart, face points up to ~150 mm from them: docs/TRACKING.md
    # §2.5 (3 markers) gives ~1.1° and ~2.3 mm; with 4 markers both must stay below.
    assert figures["head_rms_deg"] < 1.0
    assert figures["fp_rms_mm"] < 2.5
    assert figures["fp_rms_mm"] > 0.5  # the neutral and the current frame are both noisy


def test_kabsch_is_no_worse_than_the_linear_method(
    noise_figures: dict[str, dict[str, float]],
) -> None:
    k, lin = noise_figures["kabsch"], noise_figures["linear"]
    assert k["head_rms_deg"] <= lin["head_rms_deg"] * 1.05
    assert k["fp_rms_mm"] <= lin["fp_rms_mm"] * 1.05
