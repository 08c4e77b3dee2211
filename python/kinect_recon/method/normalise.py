"""The gp method's normalisation of a whole recording, applied causally: what the learned
baselines (``shen-rf``, ``shum-knn``, ``mean-offset``) and the novelty score see of a frame.

Normalisation is the gp method's (:mod:`kinect_recon.reference.normalize`, docs/method.md section
1), applied causally as the online :class:`~kinect_recon.reference.reconstructor.Reconstructor`
does it, so that the baselines see a frame exactly as the gp method does: the user's bone lengths
are the median of the last ``BONE_WINDOW`` tracked samples up to this frame, the body frame comes
from the hips (or shoulders, or the previous frame), not-tracked joints keep their last offset
from their parent (:func:`~kinect_recon.reference.normalize.impute_lost`; the scaled reference
pose before any), and the posture is retargeted to the
model's reference skeleton. Only the per-frame loop is here; every formula is the reference's.
(Moved from ``kinect_recon.baselines.learned``, issue 26: it sits below both its users.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ModelError
from ..reference import normalize as nz
from ..reference.reconstructor import BONE_WINDOW, UP_FRAMES
from ..reference.reliability import reliability
from ..sequence import NOT_TRACKED, TRACKED, Sequence
from .model import Model


@dataclass
class NormalisedSequence:
    """A recording in the body frame, frame by frame (``T`` frames, ``J`` joints).

    Frames before the first one with a body frame are not ``valid``: the methods pass them through.
    """

    valid: np.ndarray          # (T,) bool
    rotation: np.ndarray       # (T, 3, 3) R: local = R (p - o)
    origin: np.ndarray         # (T, 3)
    local: np.ndarray          # (T, J, 3) sensor posture in the body frame, not-tracked joints imputed
    features: np.ndarray       # (T, J, 3) ``local`` retargeted to the model's reference skeleton
    scale: np.ndarray          # (T,) user's size against the reference skeleton
    reliability: np.ndarray | None = None   # (T, J) in [0, 1] when asked for

    def to_camera(self, local: np.ndarray, fallback: np.ndarray) -> np.ndarray:
        """Body-frame postures (T, J, 3) back to camera space; ``fallback`` where not valid."""
        cam = np.einsum("tjk,tkl->tjl", local, self.rotation) + self.origin[:, None, :]
        return np.where(self.valid[:, None, None], cam, fallback)


def causal_user_lengths(positions: np.ndarray, states: np.ndarray, model: Model) -> np.ndarray:
    """(T, J) the user's bone lengths at each frame: per bone the median of its last
    ``BONE_WINDOW`` samples with both ends tracked, this frame's included (the reference length
    before any), as the Reconstructor estimates them online."""
    skel = model.skeleton
    T, J = states.shape
    lengths = nz.bone_lengths(positions, skel)
    out = np.broadcast_to(model.ref_lengths, (T, J)).copy()
    for p, c in skel.bones:
        with np.errstate(invalid="ignore"):
            ok = (states[:, c] == TRACKED) & (states[:, p] == TRACKED) & (lengths[:, c] >= nz.MIN_BONE)
        samples = lengths[ok, c]
        n = samples.size
        if n == 0:
            continue
        # Window k holds samples k-89..k; NaN padding stands for "fewer samples so far".
        padded = np.concatenate([np.full(BONE_WINDOW - 1, np.nan), samples])
        med = np.nanmedian(np.lib.stride_tricks.sliding_window_view(padded, BONE_WINDOW), axis=1)
        count = np.cumsum(ok)                        # samples up to and including frame t
        seen = count > 0
        out[seen, c] = med[count[seen] - 1]
    return out


def _causal_up(positions: np.ndarray, states: np.ndarray, model: Model) -> np.ndarray:
    """(T, 3) the vertical per frame: the camera's y, or for ``up == "auto"`` the running mean
    spine direction of the first ``UP_FRAMES`` tracked frames (the Reconstructor's estimate)."""
    T = positions.shape[0]
    up = np.broadcast_to(nz.CAMERA_UP, (T, 3)).copy()
    if model.up != "auto":
        return up
    r, s = model.skeleton.root, model.skeleton.spine_top
    total, n = np.zeros(3), 0
    for t in range(T):
        if n < UP_FRAMES and states[t, r] == TRACKED and states[t, s] == TRACKED:
            d = positions[t, s] - positions[t, r]
            norm = float(np.linalg.norm(d))
            if norm > 1e-6:
                total += d / norm
                n += 1
        if n:
            up[t] = total / np.linalg.norm(total)
    return up


def normalise_sequence(seq: Sequence, model: Model, with_reliability: bool = False) -> NormalisedSequence:
    """Normalise ``seq`` as the gp method does online (module docstring), in one pass."""
    skel = model.skeleton
    if seq.skeleton.name != skel.name:
        raise ModelError(f"the model is for {skel.name}, the recording is {seq.skeleton.name}")
    T, J = seq.n_frames, skel.n_joints
    states = seq.states.copy()
    X = seq.positions.copy()
    states[~nz.usable(X)] = NOT_TRACKED
    X[states == NOT_TRACKED] = np.nan
    user_len = causal_user_lengths(X, states, model)
    scales = np.ones(T)
    if model.energy.scale_offsets:
        scales = np.array([nz.subject_scale(user_len[t], model.ref_lengths) for t in range(T)])
    ups = _causal_up(X, states, model)
    rot, org = np.tile(np.eye(3), (T, 1, 1)), np.zeros((T, 3))
    local = np.zeros((T, J, 3))
    valid = np.zeros(T, dtype=bool)
    rel = np.zeros((T, J)) if with_reliability else None
    cfg = model.energy
    frame, held = None, None
    raw: list[np.ndarray] = []
    last_time = None
    for t in range(T):
        fr = nz.body_frame(X[t], states[t], skel, ups[t])
        frame = fr if fr is not None else frame
        if frame is None:
            continue
        if last_time is not None and seq.time[t] - last_time > cfg.max_gap:
            raw.clear()                              # the Reconstructor forgets its history
        last_time = seq.time[t]
        R, o = frame
        Xl = nz.to_local(X[t], R, o)
        missing = states[t] == NOT_TRACKED
        if missing.any():
            fill = held if held is not None else scales[t] * model.ref_pose
            nz.impute_lost(Xl, missing, fill, skel)
        held = Xl
        valid[t], rot[t], org[t], local[t] = True, R, o, Xl
        if rel is not None:
            Xc = nz.to_camera(Xl, R, o)
            rel[t] = reliability(Xc, states[t], raw[-1] if raw else None,
                                 raw[-2] if len(raw) > 1 else None, skel, user_len[t], cfg.reliability)
            raw = (raw + [Xc])[-2:]
    features = nz.retarget(local, skel, model.ref_lengths, model.ref_pose)
    return NormalisedSequence(valid, rot, org, local, features, scales, rel)
