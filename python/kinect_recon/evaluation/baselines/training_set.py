"""The learned baselines' training set and model extras, shared by :mod:`.shen_rf`,
:mod:`.shum_knn` and ``train --baselines`` (:mod:`.learned`), below all three."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...errors import KinectReconError, ModelError
from ...io.csv_npz import Pair
from ...method.model import Model
from ...method.normalise import NormalisedSequence, normalise_sequence
from ...sequence import TRACKED

LEARNED_METHODS = ("shen-rf", "shum-knn")
MIN_TRAINING_FRAMES = 50
GT_MIN_FRACTION = 0.01   # a joint tracked in fewer training frames of the mocap has no ground truth


@dataclass
class LearnedTrainingSet:
    """Frames of the training pairs for the learned baselines (``N`` frames)."""

    features: np.ndarray       # (N, J, 3) retargeted sensor posture
    local: np.ndarray          # (N, J, 3) sensor posture in its body frame
    truth: np.ndarray          # (N, J, 3) ground truth in the sensor's body frame
    scale: np.ndarray          # (N,)
    has_truth: np.ndarray      # (J,) bool: joints with ground truth
    recording: np.ndarray      # (N,) int index of the pair each frame comes from
    normalised: list[NormalisedSequence] = field(default_factory=list)   # per pair, with reliability

    @property
    def offsets(self) -> np.ndarray:
        """(N, J, 3) the gp method's targets ``(mocap - kinect) / s`` (0 for joints without truth)."""
        off = (self.truth - self.local) / self.scale[:, None, None]
        return np.where(self.has_truth[None, :, None], off, 0.0)


def learned_training_set(pairs: list[Pair], model: Model) -> LearnedTrainingSet:
    """Normalise every pair's sensor recording and express its ground truth in the same frames.

    Joints the mocap tracks in under ``GT_MIN_FRACTION`` of the frames have no ground truth; a
    frame is kept where it has a body frame and the mocap tracks every joint that has one.
    """
    if not pairs:
        raise KinectReconError("no training pairs")
    norm = [normalise_sequence(p.kinect, model, with_reliability=True) for p in pairs]
    mstates = np.concatenate([p.mocap.states[n.valid] for p, n in zip(pairs, norm)])
    if mstates.shape[0] == 0:
        raise KinectReconError("no training frame has a body frame (hips or shoulders tracked)")
    has_truth = (mstates == TRACKED).mean(0) >= GT_MIN_FRACTION
    feats, locs, truths, scales, recs = [], [], [], [], []
    for i, (p, n) in enumerate(zip(pairs, norm)):
        keep = n.valid & np.all((p.mocap.states == TRACKED) | ~has_truth[None, :], axis=1)
        if not keep.any():
            continue
        truth = np.einsum("tjk,tlk->tjl", p.mocap.positions[keep] - n.origin[keep][:, None, :],
                          n.rotation[keep])
        feats.append(n.features[keep])
        locs.append(n.local[keep])
        truths.append(np.where(has_truth[None, :, None], truth, n.local[keep]))
        scales.append(n.scale[keep])
        recs.append(np.full(int(keep.sum()), i))
    N = int(sum(len(s) for s in scales))
    if N < MIN_TRAINING_FRAMES:
        raise KinectReconError(f"only {N} training frames have complete ground truth; the learned "
                               f"baselines need at least {MIN_TRAINING_FRAMES}")
    return LearnedTrainingSet(np.concatenate(feats), np.concatenate(locs), np.concatenate(truths),
                              np.concatenate(scales), has_truth, np.concatenate(recs), norm)


def require_baseline(model: Model, name: str) -> dict[str, Any]:
    """The model's metadata of baseline ``name``, or the error that says how to get it."""
    meta = model.extras_meta.get(name) if isinstance(model.extras_meta, dict) else None
    if not isinstance(meta, dict):
        raise ModelError(f"model has no {name} baseline; train with --baselines")
    return meta


def extras_of(model: Model, name: str) -> dict[str, np.ndarray]:
    """The arrays ``extra/{name}/...`` of the model, keyed by their last part."""
    prefix = f"{name}/"
    return {k[len(prefix):]: v for k, v in model.extras.items() if k.startswith(prefix)}
