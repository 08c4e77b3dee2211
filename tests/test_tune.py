"""``train --tune``: cross-validated energy weights on the training pairs, smoothest within 1%."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon.evaluation.baselines.tuning import candidates  # noqa: E402
from kinect_recon.errors import KinectReconError  # noqa: E402
from kinect_recon.method.train import TrainConfig  # noqa: E402
from kinect_recon.selection.tune import DO_NO_HARM_SHARE, SMOOTHNESS_TOLERANCE, choose, cross_validate, tune_and_train  # noqa: E402


def test_choose_takes_the_smoothest_setting_within_the_tolerance() -> None:
    table = [{"heldout_error_cm": 8.00, "heldout_jitter": 30.0},
             {"heldout_error_cm": 8.05, "heldout_jitter": 20.0},    # within 1%: smoother, wins
             {"heldout_error_cm": 8.50, "heldout_jitter": 5.0}]     # smoothest, but 6% worse
    assert choose(table) == 1
    assert choose(table, tolerance=0.0) == 0
    assert choose(table, tolerance=0.1) == 2


def test_choose_does_no_harm_to_the_jitter_first() -> None:
    """Only settings leaving >= 95% of held-out recordings no more jittery than the input are
    eligible (where none is, the closest); the 1% rule then applies among them."""
    table = [{"heldout_error_cm": 8.00, "heldout_jitter": 30.0, "jitter_not_worse": 0.80},
             {"heldout_error_cm": 8.05, "heldout_jitter": 20.0, "jitter_not_worse": 0.90},
             {"heldout_error_cm": 8.30, "heldout_jitter": 12.0, "jitter_not_worse": 0.96},
             {"heldout_error_cm": 8.35, "heldout_jitter": 11.0, "jitter_not_worse": 0.99},   # within 1% of 8.30
             {"heldout_error_cm": 9.50, "heldout_jitter": 5.0, "jitter_not_worse": 1.00}]
    assert choose(table) == 3
    for row in table:
        row["jitter_not_worse"] = min(row["jitter_not_worse"], 0.9)
    # None reaches 95%: the ones that come closest (0.90: rows 1-4), then the 1% rule among them.
    assert choose(table) == 1
    table[1]["jitter_not_worse"] = 0.85
    assert choose(table) == 3
    assert DO_NO_HARM_SHARE == 0.95


def test_choose_asks_the_sensor_recordings_too() -> None:
    """With sensor recordings (no ground truth), a setting must leave 95% of them no more jittery
    as well; where none does, the closest on the smaller of the two shares."""
    table = [{"heldout_error_cm": 8.00, "heldout_jitter": 12.0, "jitter_not_worse": 1.0, "sensor_not_worse": 0.92},
             {"heldout_error_cm": 8.05, "heldout_jitter": 13.0, "jitter_not_worse": 1.0, "sensor_not_worse": 0.99},
             {"heldout_error_cm": 8.06, "heldout_jitter": 14.0, "jitter_not_worse": 0.96, "sensor_not_worse": 0.97},
             {"heldout_error_cm": 8.10, "heldout_jitter": 9.0, "jitter_not_worse": 0.90, "sensor_not_worse": 1.0}]
    assert choose(table) == 1          # row 0 harms the sensor's recordings, row 3 the held-out pairs
    for row in table:
        row["sensor_not_worse"] = min(row["sensor_not_worse"], 0.93)
    assert choose(table) == 1          # all below 95%: the closest (0.93: rows 1 and 2), then the 1% rule
    without = [{k: v for k, v in row.items() if k != "sensor_not_worse"} for row in table]
    assert choose(without) == 0        # without them rows 0-2 are eligible, and row 0 is the smoothest


def test_cross_validation_scores_every_setting_and_the_model_keeps_the_choice() -> None:
    pairs = [synthetic_pair(f"p{i}", i, frames=120) for i in range(4)]
    config = TrainConfig(inducing=12, fit_frames=150, max_iter=0)
    grid = {"w_temporal": (0.0, 1.0, 3.0), "w_reliability": (0.2,)}
    chosen, table = cross_validate(pairs, config, grid=grid, folds=2, progress=False)
    assert [{k: row[k] for k in grid} for row in table] == candidates(grid)
    best = min(row["heldout_error_cm"] for row in table)
    row = next(r for r in table if all(r[k] == chosen[k] for k in grid))
    assert row["heldout_error_cm"] <= best * (1 + SMOOTHNESS_TOLERANCE)
    assert row["heldout_jitter"] == min(r["heldout_jitter"] for r in table
                                        if r["heldout_error_cm"] <= best * (1 + SMOOTHNESS_TOLERANCE))
    # A stronger temporal term smooths: jitter falls monotonically along the grid here.
    jit = [r["heldout_jitter"] for r in table]
    assert jit[0] > jit[1] > jit[2]


def test_tune_needs_two_pairs() -> None:
    with pytest.raises(KinectReconError, match="at least 2"):
        tune_and_train([synthetic_pair("only", 0, frames=60)], TrainConfig(inducing=8), progress=False)


def test_cross_validation_scores_the_sensor_recordings() -> None:
    """``sensor_recordings``: every setting's share of them (reconstructed by every fold model)
    left no more jittery than the sensor gave them, in the table."""
    pairs = [synthetic_pair(f"p{i}", i, frames=120) for i in range(4)]
    sensor = [synthetic_pair(f"s{i}", 10 + i, frames=90).kinect for i in range(3)]
    config = TrainConfig(inducing=12, fit_frames=150, max_iter=0)
    grid = {"w_temporal": (0.0, 3.0), "w_continuity": (0.0,)}
    _, table = cross_validate(pairs, config, grid=grid, folds=2, progress=False, sensor_recordings=sensor)
    shares = [row["sensor_not_worse"] for row in table]
    assert all(abs(6 * s - round(6 * s)) < 1e-9 for s in shares)   # of 2 fold models x 3 recordings
    assert shares[1] >= shares[0] and shares[1] == 1.0     # the strong temporal term smooths them all


def test_tune_and_train_asks_the_sensor_recordings_too() -> None:
    """``train --tune-gp`` chooses the energy again (``tune_and_train``): the sensor recordings
    reach that choice as well, and the summary names them."""
    pairs = [synthetic_pair(f"p{i}", i, frames=100) for i in range(3)]
    sensor = [(f"s{i}", synthetic_pair(f"s{i}", 10 + i, frames=60).kinect) for i in range(2)]
    model = tune_and_train(pairs, TrainConfig(inducing=8, fit_frames=100, max_iter=0), progress=False,
                           sensor_recordings=sensor)
    tuning = model.summary["tuning"]
    assert tuning["sensor_recordings"] == ["s0", "s1"]
    assert all(0.0 <= row["sensor_not_worse"] <= 1.0 for row in tuning["table"])
