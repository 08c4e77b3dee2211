"""The definition-free error: each recording's constant offset per joint removed before the error
is taken (evaluate.definition_free_errors), pooled like the usual error, in `evaluate`'s table,
its --json and its --report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon.cli import main  # noqa: E402
from kinect_recon.evaluation.evaluate import (DEFINITION_FREE_LABEL, ErrorStats, definition_free_errors,  # noqa: E402
                                   joint_errors)
from kinect_recon.io import write_pair  # noqa: E402
from kinect_recon.sequence import Sequence  # noqa: E402
from kinect_recon.skeletons import KINECT_V1  # noqa: E402


def _truth(frames: int = 40, seed: int = 0) -> Sequence:
    return synthetic_pair("take", seed, frames=frames).mocap


def test_a_constant_offset_per_joint_is_not_counted() -> None:
    truth = _truth()
    rng = np.random.default_rng(1)
    offset = rng.normal(scale=0.03, size=(KINECT_V1.n_joints, 3))
    estimate = truth.positions + offset
    free = definition_free_errors(estimate, truth)
    assert free.shape == truth.states.shape
    np.testing.assert_allclose(free, 0.0, atol=1e-12)
    stats = ErrorStats(KINECT_V1.joints)
    stats.add(joint_errors(estimate, truth), definition_free=free)
    norms = np.linalg.norm(offset, axis=1)
    assert stats.mean_cm == pytest.approx(100 * norms.mean(), rel=1e-9)
    for j, name in enumerate(KINECT_V1.joints):
        assert stats.per_joint_cm()[name] == pytest.approx(100 * norms[j], rel=1e-9)
        assert stats.definition_free_per_joint_cm()[name] == pytest.approx(0.0, abs=1e-10)
    assert stats.definition_free_cm == pytest.approx(0.0, abs=1e-10)


def test_a_pose_dependent_error_is_kept() -> None:
    truth = _truth()
    T, J = truth.states.shape
    sign = np.where(np.arange(T) % 2 == 0, 1.0, -1.0)       # +-2 cm along x: mean zero, so all of it stays
    estimate = truth.positions.copy()
    estimate[:, :, 0] += 0.02 * sign[:, None]
    np.testing.assert_allclose(definition_free_errors(estimate, truth), 0.02, rtol=1e-9)
    # With a constant 5 cm on top, the usual error grows and the definition-free one does not move.
    shifted = estimate + np.array([0.0, 0.05, 0.0])
    np.testing.assert_allclose(definition_free_errors(shifted, truth), 0.02, rtol=1e-9)
    assert np.all(joint_errors(shifted, truth) > 0.05)


def test_the_offset_is_each_recordings_own_and_missing_frames_are_left_out() -> None:
    truth = _truth(frames=30)
    states = truth.states.copy()
    states[:10, 0] = 0                                      # joint 0: 20 valid frames
    states[1:, 1] = 0                                       # joint 1: one valid frame only
    states[:, 2] = 0                                        # joint 2: none
    truth = Sequence(truth.time, truth.positions, states, KINECT_V1)
    estimate = truth.positions + 0.04
    estimate[:10, 0] += 1.0                                 # the frames without truth must not shift the offset
    estimate[5, 3] = np.nan                                 # a non-finite estimate is left out too
    free = definition_free_errors(estimate, truth)
    assert np.all(np.isnan(free[:10, 0])) and np.allclose(free[10:, 0], 0.0, atol=1e-12)
    assert np.all(np.isnan(free[:, 1])) and np.all(np.isnan(free[:, 2]))
    assert np.isnan(free[5, 3]) and np.allclose(np.delete(free[:, 3], 5), 0.0, atol=1e-12)
    stats = ErrorStats(KINECT_V1.joints)
    stats.add(joint_errors(estimate, truth), definition_free=free)
    per = stats.definition_free_per_joint_cm()
    assert "HipCenter" in per and "Spine" not in per and "ShoulderCenter" not in per
    assert "Spine" in stats.per_joint_cm()                 # the usual error keeps the single frame


def test_pooling_weighs_frames_and_removes_each_recordings_offset() -> None:
    a, b = _truth(frames=20, seed=2), _truth(frames=60, seed=3)
    stats = ErrorStats(KINECT_V1.joints)
    # Two recordings with different constant offsets and a pose-dependent part of 1 and 3 cm.
    for truth, const, wobble in ((a, 0.10, 0.01), (b, -0.07, 0.03)):
        T = truth.states.shape[0]
        est = truth.positions + const
        est[:, :, 2] += wobble * np.where(np.arange(T) % 2 == 0, 1.0, -1.0)[:, None]
        stats.add(joint_errors(est, truth), definition_free=definition_free_errors(est, truth))
    assert stats.definition_free_cm == pytest.approx((20 * 1.0 + 60 * 3.0) / 80, rel=1e-9)
    assert stats.definition_free.frames == 80


def test_plain_error_stats_are_unchanged() -> None:
    truth = _truth()
    stats = ErrorStats(KINECT_V1.joints)
    stats.add(joint_errors(truth.positions + 0.01, truth), truth.states)
    assert stats.definition_free is None and np.isnan(stats.definition_free_cm)
    assert stats.definition_free_per_joint_cm() == {}
    assert set(stats.to_json()) == {"mean_error_cm", "per_joint_cm", "frames", "per_state_cm", "state_shares"}


def test_a_one_frame_recording_gives_null_not_nan_in_json() -> None:
    truth = _truth(frames=1)
    stats = ErrorStats(KINECT_V1.joints)
    est = truth.positions + 0.01
    stats.add(joint_errors(est, truth), definition_free=definition_free_errors(est, truth))
    doc = stats.to_json()
    assert doc["definition_free_cm"] is None and doc["definition_free_per_joint_cm"] == {}
    assert doc["mean_error_cm"] == pytest.approx(100 * np.sqrt(3e-4))
    json.dumps(doc, allow_nan=False)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("definition_free") / "pairs"
    for name, seed in (("dataset-1_wave_t0_001", 70), ("dataset-1_kick_t1_001", 71)):
        p = synthetic_pair(name, seed, frames=50)
        write_pair(folder, p.name, p.kinect, p.mocap)
    return folder


def run(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_evaluate_prints_and_writes_the_definition_free_error(pairs: Path, capsys, tmp_path: Path) -> None:
    js = tmp_path / "e.json"
    rc, out, err = run(capsys, "evaluate", str(pairs), "--methods", "raw", "--json", str(js), "-q")
    assert rc == 0, err
    assert f"({DEFINITION_FREE_LABEL}, cm)" in out
    doc = json.loads(js.read_text())
    raw = doc["methods"]["raw"]
    # FORMATS.md's keys are all there, the new ones beside them.
    assert {"mean_error_cm", "per_joint_cm", "frames"} <= set(raw)
    assert set(raw["definition_free_per_joint_cm"]) == set(raw["per_joint_cm"]) == set(KINECT_V1.joints)
    # synthetic.py's sensor has a constant per-joint bias: removing it lowers the error.
    assert 0 < raw["definition_free_cm"] < raw["mean_error_cm"]
    for motion in ("wave", "kick"):
        assert 0 < doc["motions"][motion]["raw"]["definition_free_cm"]
    # The figure is the one definition_free_errors gives, pooled over the two recordings.
    from kinect_recon.io import find_pairs, read_pair
    stats = ErrorStats(KINECT_V1.joints)
    for p in (read_pair(*paths) for paths in find_pairs(pairs)):
        stats.add(joint_errors(p.kinect.positions, p.mocap),
                  definition_free=definition_free_errors(p.kinect.positions, p.mocap))
    assert raw["definition_free_cm"] == pytest.approx(stats.definition_free_cm, rel=1e-12)


def test_report_has_the_labelled_table(pairs: Path, capsys, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    rc, _, err = run(capsys, "evaluate", str(pairs), "--methods", "raw,holt", "--report", str(out), "--no-gif", "-q")
    assert rc == 0, err
    md = (out / "report.md").read_text()
    assert f"## Mean error and {DEFINITION_FREE_LABEL}, per joint (cm)" in md
    assert "| joint | raw | raw definition-free | holt | holt definition-free |" in md
    assert "| **all** |" in md and "| HandRight |" in md
    doc = json.loads((out / "report.json").read_text())
    for m in ("raw", "holt"):
        entry = doc["methods"][m]
        assert 0 < entry["definition_free_cm"] < entry["mean_error_cm"]
        assert len(entry["definition_free_per_joint_cm"]) == 20
