"""WeightParams and Mode: each mode's defaults and what each parameter accepts
(docs/ALGORITHM.md §5, §9)."""

from __future__ import annotations

import pytest

from server.core.weights.params import Metric, Mode, WeightParams
from server.errors import WeightsError


def test_unknown_mode() -> None:
    with pytest.raises(WeightsError, match="faithful, robust, continuous"):
        Mode.parse("smooth")


def test_mode_defaults_and_validation() -> None:
    assert WeightParams(Mode.FAITHFUL).metric is Metric.EDGES  # the §5 reference
    assert WeightParams(Mode.ROBUST).metric is Metric.UNFOLDED
    assert WeightParams(Mode.CONTINUOUS).metric is Metric.UNFOLDED
    assert WeightParams(Mode.ROBUST, metric="edges").metric is Metric.EDGES  # type: ignore[arg-type]
    with pytest.raises(WeightsError, match="unknown metric 'fmm'"):
        WeightParams(metric="fmm")  # type: ignore[arg-type]
    with pytest.raises(WeightsError, match="support_scale"):
        WeightParams(support_scale=0.5)
    with pytest.raises(WeightsError, match="not the paper"):
        WeightParams(Mode.FAITHFUL, support_scale=1.2)


def test_two_scale_needs_the_coverage_fade() -> None:
    with pytest.raises(WeightsError, match="two_scale"):
        WeightParams(Mode.FAITHFUL, two_scale=True)
    assert not WeightParams().two_scale  # off by default
