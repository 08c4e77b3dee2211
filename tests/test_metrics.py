"""Bone-length variation and jitter (kinect_recon.metrics) on hand-built sequences."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import BASE  # noqa: E402

from kinect_recon.errors import KinectReconError  # noqa: E402
from kinect_recon.evaluation.metrics import (SmoothnessStats, accelerations, bone_length_sd, bone_lengths,  # noqa: E402
                                  bone_names, jitter)
from kinect_recon.skeletons import KINECT_V1  # noqa: E402


def _rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rigid_motion(frames: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The stick figure turning and walking rigidly, at uneven time steps."""
    rng = np.random.default_rng(seed)
    time = np.cumsum(rng.uniform(0.02, 0.06, size=frames))
    pos = np.stack([BASE @ _rotation_y(0.8 * t).T + np.array([0.3 * t, 0.9, 2.5 - 0.2 * t]) for t in time])
    return pos, time


def test_bone_names_follow_the_skeleton() -> None:
    names = bone_names(KINECT_V1)
    assert len(names) == KINECT_V1.n_joints - 1
    assert "ShoulderLeft-ElbowLeft" in names and "HipCenter-Spine" in names


def test_a_rigid_skeleton_has_no_bone_length_variation() -> None:
    pos, _ = rigid_motion()
    sd, counts = bone_length_sd(pos, KINECT_V1)
    np.testing.assert_allclose(sd, 0.0, atol=1e-12)
    assert np.all(counts == pos.shape[0])
    lengths = bone_lengths(pos, KINECT_V1)
    p, c = KINECT_V1.bones[4]
    np.testing.assert_allclose(lengths[:, 4], np.linalg.norm(BASE[c] - BASE[p]), rtol=1e-12)


def test_a_stretching_bone_has_the_known_deviation() -> None:
    pos, _ = rigid_motion(frames=40)
    b = bone_names(KINECT_V1).index("ElbowRight-WristRight")
    p, c = KINECT_V1.bones[b]
    direction = (pos[:, c] - pos[:, p]) / np.linalg.norm(pos[:, c] - pos[:, p], axis=1, keepdims=True)
    # The wrist (and the hand beyond it) moves 2 cm along the bone on every other frame.
    shift = np.where(np.arange(40) % 2 == 0, 0.0, 0.02)[:, None] * direction
    for j in (c, KINECT_V1.index("HandRight")):
        pos[:, j] += shift
    sd, _ = bone_length_sd(pos, KINECT_V1)
    assert sd[b] == pytest.approx(0.01, abs=1e-12)          # std of {L, L + 2 cm}, half and half
    others = np.delete(sd, b)
    np.testing.assert_allclose(others, 0.0, atol=1e-12)


def test_absent_joints_are_left_out() -> None:
    pos, _ = rigid_motion(frames=30)
    present = np.ones(pos.shape[:2], bool)
    e = KINECT_V1.index("ElbowLeft")
    pos[::3, e] = (0.0, 0.0, 0.0)                            # the SDK's not-tracked placeholder
    present[::3, e] = False
    pos[1, KINECT_V1.index("Head")] = np.nan
    sd, counts = bone_length_sd(pos, KINECT_V1, present)
    np.testing.assert_allclose(sd, 0.0, atol=1e-12)
    names = bone_names(KINECT_V1)
    assert counts[names.index("ShoulderLeft-ElbowLeft")] == 20
    assert counts[names.index("ShoulderCenter-Head")] == 29
    assert bone_length_sd(pos, KINECT_V1)[0][names.index("ShoulderLeft-ElbowLeft")] > 0.1   # unmasked


def test_constant_acceleration_gives_the_known_jitter_at_uneven_steps() -> None:
    rng = np.random.default_rng(1)
    time = np.cumsum(rng.uniform(0.02, 0.1, size=50))      # dropped frames: uneven steps
    a = np.array([1.5, -2.0, 0.5])                           # m/s^2, |a| = 2.5495
    v0 = np.array([0.3, 0.1, -0.2])
    track = 0.5 * a * time[:, None] ** 2 + v0 * time[:, None] + np.array([0.0, 1.0, 2.5])
    pos = np.repeat(track[:, None, :], 2, axis=1)
    pos[:, 1] = (0.1, 0.2, 3.0)                               # a joint standing still
    acc = accelerations(pos, time)
    assert acc.shape == (48, 2)
    np.testing.assert_allclose(acc[:, 0], np.linalg.norm(a), rtol=1e-9)
    mean, counts = jitter(pos, time)
    assert mean[0] == pytest.approx(np.linalg.norm(a), rel=1e-9)
    assert mean[1] == pytest.approx(0.0, abs=1e-12)
    assert list(counts) == [48, 48]


def test_jitter_needs_three_present_frames() -> None:
    time = np.arange(6) / 30.0
    pos = np.zeros((6, 1, 3))
    pos[3, 0, 0] = 0.01                                       # one 1 cm spike
    present = np.ones((6, 1), bool)
    full, n_full = jitter(pos, time, present)
    # A 1 cm spike at 30 fps: |second differences| 0, 9, 18, 9 m/s^2 at frames 1..4.
    assert n_full[0] == 4 and full[0] == pytest.approx((9 + 18 + 9) / 4)
    present[3] = False
    masked, n = jitter(pos, time, present)
    assert n[0] == 1 and masked[0] == 0.0
    assert accelerations(pos[:2], time[:2]).shape == (0, 1)
    with pytest.raises(KinectReconError):
        jitter(pos, time[::-1])


def test_pooling_takes_bone_deviation_per_clip() -> None:
    """Two rigid people of different sizes: zero variation each, so zero pooled (not the spread
    between their bone lengths)."""
    stats = SmoothnessStats(KINECT_V1)
    pos, time = rigid_motion(frames=30)
    stats.add(pos, time)
    stats.add(1.2 * pos, time)
    assert stats.frames == 60
    assert stats.bone_sd_cm == pytest.approx(0.0, abs=1e-9)
    assert set(stats.per_bone_sd_cm()) == set(bone_names(KINECT_V1))
    doc = stats.to_json()
    assert doc["frames"] == 60 and doc["jitter_m_s2"] == pytest.approx(stats.jitter)
    # Jitter pools frames: the scaled clip's accelerations are 1.2 times larger.
    a1 = np.nanmean(accelerations(pos, time))
    assert stats.jitter == pytest.approx(a1 * (1 + 1.2) / 2, rel=1e-9)


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(KinectReconError):
        bone_lengths(np.zeros((5, 3, 3)), KINECT_V1)
    with pytest.raises(KinectReconError):
        accelerations(np.zeros((5, 20, 3)), np.arange(4.0))
