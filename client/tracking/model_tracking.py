"""FAPs chosen so that the server's deformation matches what was tracked (docs/TRACKING.md §10).

Two inputs:

* **landmarks** (MediaPipe: the canonical face's 468 vertices): every landmark, head motion
  taken out on the stable landmarks (:mod:`client.tracking.landmarks`), is matched by the
  server's deformation of the demo face under the semantics in force, with the performer's FAPU
  (:class:`~client.tracking.solver.FapSolver` over ``W · rows``, 1404 coordinates);
* **feature points** only (C3D markers, OpenFace's 68): their own compensated displacements
  are matched by the semantics' rows at those points (what they have: no vertex between them).

Under the standard semantics and with every point tracked, the second is the one-axis readout
of docs/TRACKING.md §5 up to the bounds and the ridge. Eyeball FAPs (the irises) and head FAPs
(the pose) are measured as before (§5.4, §6); the model gives the translational FAPs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from client.tracking.faps_from_points import FapExtractor
from client.tracking.headmotion import Method
from client.tracking.landmark_model import LandmarkModel, landmark_model
from client.tracking.landmarks import LandmarkTake, compensate
from client.tracking.solver import FapSolver
from client.tracking.sources import Track
from protocol.faps import NUM_FAPS, Fapu
from protocol.feature_points import FeaturePoint
from protocol.semantics import (
    STANDARD,
    TRANSLATION_FAPS,
    FapSemantics,
    fap_rows,
    resolve_semantics,
)

Array = NDArray[np.float64]

FITS: tuple[str, ...] = ("model", "direct")
"""``model``: FAPs by bounded least squares under the semantics (this module); ``direct``: the
one-axis readout of the standard semantics (docs/TRACKING.md §5)."""


def translation_mask() -> NDArray[np.bool_]:
    """(68,) the FAPs a semantics gives coefficients for (translations of feature points)."""
    out = np.zeros(NUM_FAPS, dtype=np.bool_)
    out[[n - 1 for n in TRANSLATION_FAPS]] = True
    return out


def resolve_fit(fit: str | None, semantics: str | FapSemantics | None) -> tuple[str, FapSemantics]:
    """The fit and the semantics it runs under: ``model`` under the shipped calibrated
    semantics by default; ``direct`` reads the standard semantics only."""
    kind = fit or "model"
    if kind not in FITS:
        raise TrackingError(f"unknown fit {kind!r}: use one of {', '.join(FITS)}")
    if kind == "direct":
        chosen = resolve_semantics(semantics if semantics is not None else STANDARD)
        if not chosen.is_standard:
            raise TrackingError(
                f"--fit direct reads each FAP off its own feature point, which is the standard "
                f"semantics; under {chosen.name!r} use --fit model (or --semantics standard)"
            )
        return kind, chosen
    return kind, resolve_semantics(semantics)


@dataclass(frozen=True, slots=True)
class ModelFaps:
    """The model's FAPs of a take.

    Attributes:
        values: (F, 68) FAP values (translational FAPs only; NaN rows where no face).
        faps: the FAP numbers the model can move on this take.
        rms: (F,) RMS residual of the fit per frame (capture units), NaN where no face.
        coordinates: the number of tracked coordinates each frame is fitted to.
    """

    values: Array
    faps: tuple[int, ...]
    rms: Array
    coordinates: int


def landmark_fit(
    take: LandmarkTake,
    semantics: FapSemantics,
    model: LandmarkModel | None = None,
    faps: Sequence[int] | None = None,
) -> ModelFaps:
    """Fit every frame of a landmark take (all the model's vertices, three axes)."""
    model = model or landmark_model()
    fapu = {u: v / 1024.0 for u, v in take.fapu.fapu0.items()}
    basis = model.basis(semantics, fapu).reshape(-1, NUM_FAPS)
    solver = FapSolver(basis, faps=faps)
    targets = take.displacements.reshape(len(take.displacements), -1)
    values = solver.solve(targets)
    rms = np.full(len(values), np.nan)
    ok = np.all(np.isfinite(values), axis=1)
    rms[ok] = solver.residual(targets[ok], values[ok])
    return ModelFaps(values, solver.faps, rms, basis.shape[0])


def _held(deltas: Array) -> Array:
    """(F, K, 3) with each lost point's coordinates held from its last sighting (0 before)."""
    out = np.array(deltas, dtype=np.float64)
    last = np.zeros(out.shape[1:])
    for f in range(len(out)):
        lost = ~np.isfinite(out[f])
        out[f][lost] = last[lost]
        last = out[f]
    return out


def point_fit(
    deltas: Array,
    labels: Sequence[FeaturePoint],
    fapu0: dict[Fapu, float],
    semantics: FapSemantics,
    *,
    use_depth: bool,
    model: LandmarkModel | None = None,
) -> ModelFaps:
    """Fit (F, K, 3) compensated feature-point displacements (``labels``; NaN = lost, held
    from the last sighting) with the semantics' rows at those points (links of the demo FDP
    included, as the server folds them); z only when the tracker measures depth."""
    model = model or landmark_model()
    fapu = {u: v / 1024.0 for u, v in fapu0.items()}
    rows = fap_rows(semantics, tuple(labels), fapu, links=model.links)
    axes = 3 if use_depth else 2
    basis = rows.reshape(len(labels), 3, NUM_FAPS)[:, :axes].reshape(-1, NUM_FAPS)
    held = _held(deltas)[:, :, :axes].reshape(len(deltas), -1)
    seen = np.isfinite(deltas).all(axis=2).any(axis=0)  # points the take ever sees
    keep = np.repeat(seen, axes)
    if not keep.any():
        raise TrackingError("no feature point of the take is ever tracked")
    solver = FapSolver(basis[keep])
    values = solver.solve(held[:, keep])
    rms = solver.residual(held[:, keep], values)
    return ModelFaps(values, solver.faps, rms, int(keep.sum()))


def extractor_of(track: Track, take: LandmarkTake) -> FapExtractor:
    """The one-axis extractor on the take's compensated feature points: gaze and head FAPs."""
    return FapExtractor(
        track.labels,
        take.fp_points[take.neutral],
        take.fapu.fapu0,
        use_depth=track.use_depth,
        gaze=track.gaze,
    )


def landmark_take(track: Track, neutral: int, method: Method = "kabsch") -> LandmarkTake:
    """:func:`~client.tracking.landmarks.compensate` with the shipped model."""
    return compensate(track, neutral, landmark_model(), method)
