"""Smoothness and consistency metrics that need no ground truth: bone-length variation and jitter.

Both are measured on a sequence's positions only, so they apply to raw sensor output, to every
method's reconstruction and to recordings without mocap (MSR Action3D) alike.

- **Bone-length variation**: per bone (parent -> child) the standard deviation over time of its
  length, in centimetres. A rigid skeleton gives 0; the Kinect's tracker, which fits each joint
  independently, lets bones stretch and shrink by centimetres.
- **Jitter**: per joint the mean magnitude of the acceleration, estimated by the second difference
  over the real (possibly uneven) time steps,
  ``a_t = 2 ((x_{t+1} - x_t)/h_1 - (x_t - x_{t-1})/h_0) / (h_0 + h_1)``, in m/s^2. It is exact for
  a track of constant acceleration, whatever the steps. Real motion has acceleration too, so
  jitter is read against the ground truth's (where there is one), not against zero.

A frame takes part only where the joints involved are *present* (a mask, normally "tracked or
inferred in the sensor's input"); the same mask is used for every method so they are compared on
the same frames. Clips are pooled by :class:`SmoothnessStats`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import KinectReconError
from ..skeletons import Skeleton


def bone_names(skeleton: Skeleton) -> tuple[str, ...]:
    """``"Parent-Child"`` for every bone of ``skeleton``, in :attr:`Skeleton.bones` order."""
    return tuple(f"{skeleton.joints[p]}-{skeleton.joints[c]}" for p, c in skeleton.bones)


def _present_mask(positions: np.ndarray, present: np.ndarray | None) -> np.ndarray:
    ok = np.all(np.isfinite(positions), axis=2)
    if present is not None:
        if present.shape != positions.shape[:2]:
            raise KinectReconError(f"present mask has shape {present.shape}, positions {positions.shape}")
        ok &= present.astype(bool)
    return ok


def bone_lengths(positions: np.ndarray, skeleton: Skeleton, present: np.ndarray | None = None) -> np.ndarray:
    """Bone lengths ``(T, B)`` in metres; NaN where either end of the bone is not present."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[1:] != (skeleton.n_joints, 3):
        raise KinectReconError(f"positions must have shape (T, {skeleton.n_joints}, 3), got {positions.shape}")
    ok = _present_mask(positions, present)
    parents = np.array([p for p, _ in skeleton.bones], dtype=np.intp)
    children = np.array([c for _, c in skeleton.bones], dtype=np.intp)
    lengths = np.linalg.norm(positions[:, children] - positions[:, parents], axis=2)
    return np.where(ok[:, children] & ok[:, parents], lengths, np.nan)


def bone_length_sd(positions: np.ndarray, skeleton: Skeleton,
                   present: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(standard deviation over time of each bone's length in metres, frames used per bone).

    The deviation is NaN for a bone present in fewer than 2 frames.
    """
    lengths = bone_lengths(positions, skeleton, present)
    ok = np.isfinite(lengths)
    counts = ok.sum(axis=0)
    n = np.maximum(counts, 1)
    # np.nanstd per bone, for all bones at once (two passes: the mean, then the squared deviations)
    mean = np.where(ok, lengths, 0.0).sum(axis=0) / n
    var = np.where(ok, (lengths - mean) ** 2, 0.0).sum(axis=0) / n
    return np.where(counts >= 2, np.sqrt(var), np.nan), counts


def accelerations(positions: np.ndarray, time: np.ndarray, present: np.ndarray | None = None) -> np.ndarray:
    """Acceleration magnitudes ``(T - 2, J)`` in m/s^2 at frames 1..T-2 (second difference over
    the real time steps); NaN where the joint is not present in all three frames."""
    positions = np.asarray(positions, dtype=np.float64)
    time = np.asarray(time, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3 or time.shape != positions.shape[:1]:
        raise KinectReconError(f"positions (T, J, 3) and time (T,) expected, got {positions.shape} and {time.shape}")
    if positions.shape[0] < 3:
        return np.empty((0, positions.shape[1]))
    ok = _present_mask(positions, present)
    h0 = np.diff(time)[:-1, None, None]
    h1 = np.diff(time)[1:, None, None]
    if np.any(h0 <= 0) or np.any(h1 <= 0):
        raise KinectReconError("time must be strictly increasing")
    v0 = (positions[1:-1] - positions[:-2]) / h0
    v1 = (positions[2:] - positions[1:-1]) / h1
    acc = np.linalg.norm(2.0 * (v1 - v0) / (h0 + h1), axis=2)
    return np.where(ok[:-2] & ok[1:-1] & ok[2:], acc, np.nan)


def jitter(positions: np.ndarray, time: np.ndarray,
           present: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(mean acceleration magnitude per joint in m/s^2, frames used per joint); NaN where unused."""
    acc = accelerations(positions, time, present)
    counts = np.isfinite(acc).sum(axis=0)
    sums = np.where(np.isfinite(acc), acc, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan), counts


@dataclass
class SmoothnessStats:
    """Bone-length variation and jitter pooled over clips.

    Bone-length deviations are taken per clip (bone lengths differ between people and clips)
    and averaged over clips weighted by the frames each bone was present; jitter pools frames.
    """

    skeleton: Skeleton
    bone_sd_sums: np.ndarray = field(init=False)
    bone_counts: np.ndarray = field(init=False)
    acc_sums: np.ndarray = field(init=False)
    acc_counts: np.ndarray = field(init=False)
    frames: int = 0

    def __post_init__(self) -> None:
        B, J = len(self.skeleton.bones), self.skeleton.n_joints
        self.bone_sd_sums = np.zeros(B)
        self.bone_counts = np.zeros(B, dtype=np.int64)
        self.acc_sums = np.zeros(J)
        self.acc_counts = np.zeros(J, dtype=np.int64)

    def add(self, positions: np.ndarray, time: np.ndarray, present: np.ndarray | None = None,
            bones: bool = True) -> float:
        """Add one clip; returns its jitter (mean acceleration magnitude over its present
        joint-frames, m/s^2; NaN if none). ``bones=False``: its jitter only (the bone-length
        deviations are left as they were)."""
        if bones:
            sd, n = bone_length_sd(positions, self.skeleton, present)
            use = np.isfinite(sd)
            self.bone_sd_sums += np.where(use, sd * n, 0.0)
            self.bone_counts += np.where(use, n, 0)
        mean_acc, m = jitter(positions, time, present)
        acc = np.where(m > 0, mean_acc * m, 0.0)
        self.acc_sums += acc
        self.acc_counts += m
        self.frames += int(np.asarray(positions).shape[0])
        total = int(m.sum())
        return float(acc.sum() / total) if total else float("nan")

    def per_bone_sd_cm(self) -> dict[str, float]:
        """Bone-length standard deviation per bone, cm (bones never present are left out)."""
        return {b: float(100 * s / c) for b, s, c in zip(bone_names(self.skeleton), self.bone_sd_sums,
                                                          self.bone_counts) if c}

    @property
    def bone_sd_cm(self) -> float:
        """Mean over bones of the per-bone deviation, cm (bones weigh equally)."""
        vals = list(self.per_bone_sd_cm().values())
        return float(np.mean(vals)) if vals else float("nan")

    def per_joint_jitter(self) -> dict[str, float]:
        """Mean acceleration magnitude per joint, m/s^2."""
        return {j: float(s / c) for j, s, c in zip(self.skeleton.joints, self.acc_sums, self.acc_counts) if c}

    @property
    def jitter(self) -> float:
        """Mean acceleration magnitude over all present joint-frames, m/s^2."""
        n = self.acc_counts.sum()
        return float(self.acc_sums.sum() / n) if n else float("nan")

    def to_json(self) -> dict:
        return {"bone_length_sd_cm": self.bone_sd_cm, "per_bone_sd_cm": self.per_bone_sd_cm(),
                "jitter_m_s2": self.jitter, "per_joint_jitter_m_s2": self.per_joint_jitter(),
                "frames": self.frames}
