"""InlierConsistency: the inlier fraction of a run against its start."""

from __future__ import annotations

import pytest

from epihome.errors import InvalidParameterError
from epihome.estimation.consistency import InlierConsistency
from epihome.pipeline.homing import HomingConfig, VisualHomingController


def feed(mon: InlierConsistency, frames: list[tuple[int, int]]) -> list[str | None]:
    return [mon.update(i, n) for i, n in frames]


def test_nothing_is_judged_before_the_reference_and_window_are_full():
    mon = InlierConsistency(0.5, reference_frames=3, window=2)
    assert feed(mon, [(100, 100), (0, 100)]) == [None] * 2  # no reference yet
    # the last reference frame is the first judged: (0 + 0) / 200 < 0.5 x 1/3
    assert mon.update(0, 100) is not None
    assert mon.reference == pytest.approx(1 / 3)


def test_stops_below_the_retention_and_recovers_above_it():
    mon = InlierConsistency(0.5, reference_frames=4, window=2)
    assert feed(mon, [(90, 100)] * 4) == [None] * 4  # reference 0.9
    assert mon.update(50, 100) is None  # window (0.9, 0.5): 0.70 >= 0.45
    why = mon.update(30, 100)  # window (0.5, 0.3): 0.40 < 0.45
    assert why is not None
    assert "fell from 0.90 (first 4 frames) to 0.40 (last 2)" in why
    assert "calibration" in why
    assert mon.update(30, 100) is not None
    assert mon.update(90, 100) is None  # (0.3, 0.9): 0.60


def test_counts_are_pooled_so_a_frame_with_few_points_weighs_little():
    mon = InlierConsistency(0.5, reference_frames=1, window=2)
    mon.update(100, 100)
    mon.update(100, 100)
    assert mon.update(0, 3) is None  # 100 of 103, not the mean of 1.0 and 0.0
    assert mon.recent == pytest.approx(100 / 103)


def test_a_frame_without_points_is_not_counted_and_reset_starts_over():
    mon = InlierConsistency(0.5, reference_frames=2, window=1)
    assert mon.update(0, 0) is None
    feed(mon, [(10, 10), (10, 10)])
    assert mon.update(1, 10) is not None
    mon.reset()
    assert mon.reference != mon.reference  # NaN: no reference yet
    assert feed(mon, [(1, 10), (1, 10), (1, 10)]) == [None] * 3


@pytest.mark.parametrize("bad", [0, 1, 1.5, -0.2, float("nan"), "half"])
def test_retention_must_be_a_fraction(bad):
    with pytest.raises(InvalidParameterError, match="min_retention"):
        InlierConsistency(bad)
    with pytest.raises(InvalidParameterError, match="min_inlier_retention must be a number > 0"):
        HomingConfig(min_inlier_retention=bad)


@pytest.mark.parametrize("name", ["reference_frames", "window"])
def test_frame_counts_must_be_positive_integers(name):
    with pytest.raises(InvalidParameterError, match=name):
        InlierConsistency(**{name: 0})


def test_on_by_default_off_as_published():
    assert VisualHomingController().supervisor.consistency is not None
    assert VisualHomingController(HomingConfig.published()).supervisor.consistency is None
