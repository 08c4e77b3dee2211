"""Training: from paired recordings to a :class:`~kinect_recon.model.Model`.

1. The reference skeleton is the median bone lengths of the ground truth (the sensor's where a
   joint has no ground truth).
2. Every frame is put in the body frame the *sensor's* posture defines (online, that is all there
   is), the joints the sensor lost are imputed as online
   (:func:`~kinect_recon.reference.normalize.impute_lost`, frame after frame), the sensor posture
   is retargeted to the reference skeleton, and per joint the GP input is the retargeted
   positions of the joint and its neighbours; the target is the offset ``(mocap - kinect) / s``
   in the body frame, ``s`` the subject's size against the reference. Every frame with ground
   truth for the joint is a training row, whatever the sensor's states: the GPs learn to place
   the joints the sensor loses (only frames without ground truth are left out).
3. One sparse GP per joint (hyper-parameters on a random subset of ``fit_frames`` frames, then
   the posterior on up to ``posterior_frames`` frames). ``t1_scale`` and ``noise_scale`` multiply
   the fitted inverse squared length scale and noise variance before the posterior (1: the
   marginal-likelihood optimum; ``train --tune`` chooses them by cross-validation, see
   :mod:`kinect_recon.tune`). They change only the numbers stored, not what prediction computes.
4. The calibrated energy's scales: per-joint variance of the ground truth's second difference
   (motion prior) and of the offsets.
"""

from __future__ import annotations

import os
import time as _time
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import KinectReconError
from ..io.csv_npz import Pair
from .model import INPUT_MODES, Model, gp_input_joints
from ..options import EnergyConfig
from ..reference import normalize as nz
from ..reference.sparse_gp import KERNELS, GPParams, Method, SparseGPModel, build_sparse_gp, fit_sparse_gp
from ..sequence import NOT_TRACKED, TRACKED
from ..skeletons import Skeleton


MIN_FRAMES = 10   # a joint with fewer training frames gets no GP (zero offset)
#: Bone length (m) given to a bone that neither the sensor nor the ground truth ever shows (the
#: hands of a data set whose sensor lacks them): it only places the joint in the reference
#: posture; such joints have no GP and are in no other joint's input (:attr:`Model.absent`).
NOMINAL_BONE_M = 0.08


def absent_joints(pairs: list[Pair]) -> tuple[str, ...]:
    """The joints the sensor of ``pairs`` never gives: tracked or inferred (with a finite
    position) in fewer than :data:`MIN_FRAMES` frames of all of them together, in joint order."""
    if not pairs:
        return ()
    skel = pairs[0].kinect.skeleton
    seen = np.zeros(skel.n_joints, dtype=np.int64)
    for p in pairs:
        k = p.kinect
        seen += ((k.states != NOT_TRACKED) & np.all(np.isfinite(k.positions), axis=2)).sum(0)
    return tuple(skel.joints[j] for j in range(skel.n_joints) if seen[j] < MIN_FRAMES)


#: The gate ``(shrink, reach, knee)`` of a joint passed through uncorrected: no offset at all, the
#: sensor's own position under the energy (the prior mean zeroed and the fallback complete,
#: :func:`gated_gp`). The selection gives it to a joint where, on held-out people or motions,
#: even the constant offset did worse than the sensor (``kinect_recon.select``).
PASS_THROUGH: tuple[float, float, float] = (float("inf"), 0.0, 1.0)


def gated_gp(gp: SparseGPModel, shrink: float, reach: float = 1.0, knee: float = 1.0) -> SparseGPModel:
    """``gp`` with the fallback ``(shrink, reach, knee)`` (nothing refitted); :data:`PASS_THROUGH`:
    the mean is zero everywhere (the prior zeroed, the fallback complete)."""
    import dataclasses

    if (shrink, reach, knee) == PASS_THROUGH:
        return dataclasses.replace(gp, prior=np.zeros_like(gp.prior), shrink=float("inf"), reach=1.0, knee=1.0)
    return dataclasses.replace(gp, shrink=shrink, reach=reach, knee=knee)


@dataclass(frozen=True)
class TrainConfig:
    inducing: int = 128              # M inducing inputs per joint
    method: Method = "fitc"          # "fitc" or "vfe"
    fit_frames: int = 2000           # frames per joint for the hyper-parameter search
    posterior_frames: int = 20000    # frames per joint for the final posterior
    max_iter: int = 100              # L-BFGS-B iterations
    prior_mean: bool = True          # learned mean offset per joint
    up: str = "camera"               # "camera" or "auto" (vertical from the mean spine direction)
    inputs: str = "neighbours"       # GP input joints: "neighbours" (paper), "extended" or "posture"
    kernel: str = "iso"              # "iso" (paper: one length scale) or "ard" (one per input dimension)
    shrink: float = 0.0              # fallback of the mean to the mean offset, max(0, 1 - r/reach)^shrink (0: none, inf: the floor)
    reach: float = 1.0               # the fallback's reach: the relative variance r at which it is complete, (0, 1]
    knee: float = 1.0                # the fallback's knee: max(0, 1 - (r/reach)^knee)^shrink, >= 1
    floor_joints: tuple[str, ...] = ()   # joints whose GP mean is the floor (shrink inf; the selection sets joint_gates)
    joint_gates: tuple[tuple[str, float, float, float], ...] = ()   # per joint (name, shrink, reach, knee): the selection's
    #: (inputs, kernel) of each model of an ensemble (the first is the model, the rest its
    #: ``members``; :attr:`Model.members`), every one trained with this config otherwise; empty:
    #: one model of ``inputs`` and ``kernel``.
    ensemble: tuple[tuple[str, str], ...] = ()
    t1_scale: float = 1.0            # multiplies the fitted t1 (> 1: shorter length scale)
    noise_scale: float = 1.0         # multiplies the fitted noise variance 1/beta
    #: ``(t1_scale, noise_scale)`` per set of smooth copies: every model of the ensemble is
    #: copied with its hyper-parameters so scaled (posteriors rebuilt, no new fit;
    #: :func:`with_smooth_copies`) and the copies join its members. Empty: none (the default; a
    #: study's option, ``select.SMOOTH_COPIES``).
    smooth_copies: tuple[tuple[float, float], ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("t1_scale", "noise_scale"):
            v = getattr(self, name)
            if not (v > 0 and v < float("inf")):
                raise KinectReconError(f"TrainConfig.{name} must be finite and > 0, got {v!r}")
        if not self.shrink >= 0:
            raise KinectReconError(f"TrainConfig.shrink must be >= 0 (inf: the floor), got {self.shrink!r}")
        object.__setattr__(self, "floor_joints", tuple(self.floor_joints))
        object.__setattr__(self, "joint_gates", tuple((str(j), float(s), float(r), float(k))
                                                      for j, s, r, k in self.joint_gates))
        for j, s, r, k in (("(all)", self.shrink, self.reach, self.knee), *self.joint_gates):
            if (s, r, k) == PASS_THROUGH and j != "(all)":
                continue
            if not (s >= 0 and 0 < r <= 1 and 1 <= k < float("inf")):
                raise KinectReconError(f"TrainConfig: the fallback of {j} needs shrink >= 0, reach in (0, 1] and "
                                       f"knee >= 1 (or, per joint, the pass-through {PASS_THROUGH}), got {s!r}, "
                                       f"{r!r}, {k!r}")
        object.__setattr__(self, "ensemble", tuple((str(i), str(k)) for i, k in self.ensemble))
        object.__setattr__(self, "smooth_copies", tuple((float(a), float(b)) for a, b in self.smooth_copies))
        for a, b in self.smooth_copies:
            if not (0 < a < float("inf") and 0 < b < float("inf")):
                raise KinectReconError(f"TrainConfig.smooth_copies: scales must be finite and > 0, got {(a, b)!r}")
        for inputs, kernel in ((self.inputs, self.kernel), *self.ensemble):
            if kernel not in KERNELS:
                raise KinectReconError(f"unknown kernel {kernel!r} (known: {', '.join(KERNELS)})")
            if inputs not in INPUT_MODES:
                raise KinectReconError(f"unknown GP input mode {inputs!r} (known: {', '.join(INPUT_MODES)})")


@dataclass
class TrainingSet:
    """Per-joint GP inputs and targets plus the statistics the energy needs."""

    skeleton: Skeleton
    ref_lengths: np.ndarray
    ref_pose: np.ndarray
    absent: tuple[str, ...] = ()                              # joints the sensor never gives
    inputs: list[np.ndarray] = field(default_factory=list)    # per joint (N_j, D_j)
    targets: list[np.ndarray] = field(default_factory=list)   # per joint (N_j, 3)
    scales: list[np.ndarray] = field(default_factory=list)    # per joint (N_j,): s of each row
    recordings: list[np.ndarray] = field(default_factory=list)  # per joint (N_j,): index of its pair
    var_temporal: np.ndarray | None = None
    frames: int = 0


def _pair_up(pair: Pair, mode: str) -> np.ndarray:
    if mode == "auto":
        return nz.estimate_up(pair.kinect.positions, pair.kinect.states, pair.kinect.skeleton)
    return nz.CAMERA_UP


def reference_skeleton(pairs: list[Pair]) -> np.ndarray:
    """Median ground-truth bone lengths (sensor's median for bones without ground truth)."""
    skel = pairs[0].kinect.skeleton
    mocap = np.concatenate([p.mocap.positions for p in pairs])
    mstates = np.concatenate([p.mocap.states for p in pairs])
    kin = np.concatenate([p.kinect.positions for p in pairs])
    kstates = np.concatenate([p.kinect.states for p in pairs])
    fallback = nz.robust_bone_lengths(kin, kstates, skel)
    lengths = nz.robust_bone_lengths(mocap, mstates, skel, fallback=fallback)
    # A bone neither system ever shows (its joint is absent from the sensor, and the mocap has
    # no such point): a nominal length, so that the reference posture places it.
    return np.where(np.isfinite(lengths), lengths, NOMINAL_BONE_M)


def pair_body_frames(pair: Pair, mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_body_frames` of ``pair`` with the vertical of ``mode``, computed once per pair and
    data (the cache is keyed by a checksum of the arrays, so a pair whose data changed is
    computed anew). The arrays returned are read-only."""
    k, m = pair.kinect, pair.mocap
    key = ("body_frames", mode, zlib.crc32(k.positions.tobytes()), zlib.crc32(k.states.tobytes()),
           zlib.crc32(m.positions.tobytes()), zlib.crc32(m.states.tobytes()))
    hit = pair.cache.get("body_frames")
    if hit is not None and hit[0] == key:
        return hit[1]
    out = _body_frames(pair, _pair_up(pair, mode))
    for a in out:
        a.flags.writeable = False
    pair.cache["body_frames"] = (key, out)
    return out


def _body_frames(pair: Pair, up: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices of the frames whose sensor posture defines a body frame, and both postures in it."""
    k, m = pair.kinect, pair.mocap
    keep, Xl, Ml = [], [], []
    for t in range(k.n_frames):
        fr = nz.body_frame(k.positions[t], k.states[t], k.skeleton, up)
        if fr is None:
            continue
        R, o = fr
        keep.append(t)
        Xl.append(nz.to_local(k.positions[t], R, o))
        Ml.append(nz.to_local(m.positions[t], R, o))
    J = k.skeleton.n_joints
    if not keep:
        return np.zeros(0, dtype=np.int64), np.zeros((0, J, 3)), np.zeros((0, J, 3))
    return np.array(keep, dtype=np.int64), np.array(Xl), np.array(Ml)


def _mean_pose(frames: list[tuple[Pair, np.ndarray, np.ndarray, np.ndarray]], J: int) -> np.ndarray:
    """Mean body-frame posture: ground truth where a joint has it, else the sensor's."""
    sums, counts = np.zeros((2, J, 3)), np.zeros((2, J))
    for pair, idx, Xl, Ml in frames:
        for k, (pos, st) in enumerate(((Ml, pair.mocap.states[idx]), (Xl, pair.kinect.states[idx]))):
            ok = (st == TRACKED) & np.all(np.isfinite(pos), axis=2)
            sums[k] += np.where(ok[:, :, None], pos, 0.0).sum(0)
            counts[k] += ok.sum(0)
    mean = sums / np.maximum(counts, 1)[:, :, None]
    pose = np.where(counts[0][:, None] > 0, mean[0], mean[1])
    # A joint neither shows: continue its parent's bone (from the grandparent) by a nominal length.
    skel = frames[0][0].kinect.skeleton
    for j in skel.topological_order:
        if counts[0, j] == 0 and counts[1, j] == 0 and skel.parents[j] >= 0:
            par = skel.parents[j]
            grand = skel.parents[par]
            d = pose[par] - pose[grand] if grand >= 0 else np.array([0.0, -1.0, 0.0])
            n = float(np.linalg.norm(d))
            pose[j] = pose[par] + NOMINAL_BONE_M * (d / n if n > 1e-9 else np.array([0.0, -1.0, 0.0]))
    return pose


def _second_difference_variance(pairs: list[Pair], J: int) -> np.ndarray:
    """Per-axis variance of the ground truth's second difference per joint, over regular steps."""
    acc_sum, acc_n = np.zeros(J), np.zeros(J)
    for pair in pairs:
        mp, mst, tt = pair.mocap.positions, pair.mocap.states, pair.mocap.time
        if mp.shape[0] < 3:
            continue
        dt = np.diff(tt)
        regular = np.abs(dt[1:] - dt[:-1]) < 0.25 * dt[:-1]
        acc = mp[2:] - 2 * mp[1:-1] + mp[:-2]
        good = regular[:, None] & (mst[2:] == TRACKED) & (mst[1:-1] == TRACKED) & (mst[:-2] == TRACKED)
        acc_sum += np.where(good, (acc * acc).sum(-1), 0.0).sum(0)
        acc_n += good.sum(0)
    var_t = np.where(acc_n > 0, acc_sum / np.maximum(acc_n, 1) / 3.0, np.nan)
    fill = float(np.nanmedian(var_t)) if np.isfinite(var_t).any() else 1e-4
    return np.maximum(np.where(np.isfinite(var_t), var_t, fill), 1e-10)


def build_training_set(pairs: list[Pair], config: TrainConfig,
                       reference: tuple[np.ndarray, np.ndarray] | None = None,
                       absent: tuple[str, ...] | None = None) -> TrainingSet:
    """GP inputs and targets of ``pairs``. ``reference`` (``ref_lengths``, ``ref_pose``) expresses
    them on another training set's reference skeleton (to score a model on held-out pairs);
    without it the reference is made from ``pairs`` (:func:`reference_skeleton`). ``absent``:
    the joints to treat as never given by the sensor (default :func:`absent_joints` of ``pairs``):
    no targets, in no joint's input."""
    if not pairs:
        raise KinectReconError("no training pairs")
    skel = pairs[0].kinect.skeleton
    for p in pairs:
        if p.kinect.skeleton.name != skel.name:
            raise KinectReconError(f"pair {p.name!r} uses {p.kinect.skeleton.name}, others {skel.name}")
    J = skel.n_joints
    frames = [(pair, *pair_body_frames(pair, config.up)) for pair in pairs]
    if reference is None:
        ref_lengths = reference_skeleton(pairs)
        mean_pose = _mean_pose(frames, J)
        ref_pose = nz.retarget(mean_pose, skel, ref_lengths, mean_pose)
    else:
        ref_lengths, ref_pose = reference
    absent = absent_joints(pairs) if absent is None else tuple(absent)
    absent_idx = frozenset(skel.index(n) for n in absent)
    inputs = [np.array(gp_input_joints(skel, j, config.inputs, absent_idx)) for j in range(J)]
    xs: list[list[np.ndarray]] = [[] for _ in range(J)]
    ys: list[list[np.ndarray]] = [[] for _ in range(J)]
    ss: list[list[np.ndarray]] = [[] for _ in range(J)]
    rs: list[list[np.ndarray]] = [[] for _ in range(J)]
    for i, (pair, idx, Xl, Ml) in enumerate(frames):
        if idx.size == 0:
            continue
        ms = pair.mocap.states[idx]
        s, Xl, F = _retargeted(pair, config.up, Xl, idx, ref_lengths, ref_pose)
        for j in range(J):
            rows = (ms[:, j] == TRACKED) & np.all(np.isfinite(Ml[:, j]), axis=1)
            if rows.any() and j not in absent_idx:
                xs[j].append(F[rows][:, inputs[j]].reshape(int(rows.sum()), -1))
                ys[j].append((Ml[rows, j] - Xl[rows, j]) / s)
                ss[j].append(np.full(int(rows.sum()), s))
                rs[j].append(np.full(int(rows.sum()), i))
    ts = TrainingSet(skel, ref_lengths, ref_pose, absent=absent, frames=int(sum(f[1].size for f in frames)),
                     var_temporal=_second_difference_variance(pairs, J))
    for j in range(J):
        ts.inputs.append(np.concatenate(xs[j]) if xs[j] else np.zeros((0, 3 * len(inputs[j]))))
        ts.targets.append(np.concatenate(ys[j]) if ys[j] else np.zeros((0, 3)))
        ts.scales.append(np.concatenate(ss[j]) if ss[j] else np.zeros(0))
        ts.recordings.append(np.concatenate(rs[j]) if rs[j] else np.zeros(0, dtype=np.int64))
    return ts


#: Reference skeletons whose retargeted recordings a pair keeps (:func:`_retargeted`): the
#: selection trains its candidates fold by fold, so those sharing a split follow each other.
RETARGET_CACHE = 2


def _retargeted(pair: Pair, mode: str, Xl: np.ndarray, idx: np.ndarray, ref_lengths: np.ndarray,
                ref_pose: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``(s, Xl, F)`` of ``pair`` on the reference ``(ref_lengths, ref_pose)``: its size ``s``
    against the reference, its body-frame sensor postures ``Xl`` (of :func:`pair_body_frames`)
    with the lost joints imputed, and those retargeted to the reference. Kept per pair for the
    last :data:`RETARGET_CACHE` references (every model trained on the same pairs, as the
    selection's candidates of a fold are, uses the same), keyed by the body frames' key and a
    checksum of the reference; the arrays returned are read-only."""
    skel = pair.kinect.skeleton
    key = (pair.cache["body_frames"][0], mode, zlib.crc32(np.ascontiguousarray(ref_lengths).tobytes()),
           zlib.crc32(np.ascontiguousarray(ref_pose).tobytes()))
    kept: dict[Any, tuple[float, np.ndarray, np.ndarray]] = pair.cache.setdefault("retargeted", {})
    hit = kept.get(key)
    if hit is not None:
        return hit
    kin_len = nz.robust_bone_lengths(pair.kinect.positions, pair.kinect.states, skel, fallback=ref_lengths)
    s = nz.subject_scale(kin_len, ref_lengths)
    Xi = impute_recording(Xl, pair.kinect.states[idx], skel, s * ref_pose)
    F = nz.retarget(Xi, skel, ref_lengths, ref_pose)
    for a in (Xi, F):
        a.flags.writeable = False
    while len(kept) >= RETARGET_CACHE:
        kept.pop(next(iter(kept)))
    kept[key] = (s, Xi, F)
    return s, Xi, F


def impute_recording(Xl: np.ndarray, states: np.ndarray, skeleton: Skeleton, first: np.ndarray) -> np.ndarray:
    """A recording's body-frame postures (T,J,3) with the lost joints imputed frame after frame
    as a Reconstructor does (``first``: the fill before any frame, the scaled reference pose);
    a joint whose position is not finite counts as lost, as online."""
    out = np.array(Xl, dtype=np.float64)
    held = first
    for t in range(out.shape[0]):
        missing = (states[t] == NOT_TRACKED) | ~np.all(np.isfinite(out[t]), axis=1)
        if missing.any():
            nz.impute_lost(out[t], missing, held, skeleton)
        held = out[t]
    return out


def _subset(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    return np.sort(rng.choice(n, size=k, replace=False)) if n > k else np.arange(n)


def scaled_params(params: GPParams, t1_scale: float, noise_scale: float) -> GPParams:
    """``params`` with t1 times ``t1_scale`` and the noise variance times ``noise_scale``."""
    return GPParams(params.t0, params.t1 * t1_scale, params.t2, params.beta / noise_scale)


def _posterior_rows(j: int, n: int, config: TrainConfig) -> np.ndarray:
    """The frames of joint j's posterior (the same draw as in :func:`_fit_joint`)."""
    rng = np.random.default_rng([config.seed, j])
    _subset(rng, n, config.fit_frames)
    return _subset(rng, n, config.posterior_frames)


def _fit_joint(j: int, X: np.ndarray, Y: np.ndarray, config: TrainConfig) -> SparseGPModel:
    """One joint's GP: hyper-parameters on a subset, then the posterior on (up to) all frames;
    no fallback (:func:`gated_gp` gives it one)."""
    rng = np.random.default_rng([config.seed, j])
    fit_rows = _subset(rng, len(X), config.fit_frames)
    fitted = fit_sparse_gp(X[fit_rows], Y[fit_rows], M=config.inducing, method=config.method,
                           prior_mean=config.prior_mean, max_iter=config.max_iter, seed=config.seed + j,
                           kernel=config.kernel)
    post_rows = _subset(rng, len(X), config.posterior_frames)
    params = scaled_params(fitted.params, config.t1_scale, config.noise_scale)
    return build_sparse_gp(X[post_rows], Y[post_rows], fitted.Z, params, config.method,
                           prior_mean=config.prior_mean, n_iter=fitted.n_iter,
                           input_scale=fitted.input_scale)


#: Training inputs per joint on which :func:`matched_gate_scale` compares two GPs' variances.
GATE_MATCH_ROWS = 2000


def matched_gate_scale(gp: SparseGPModel, fitted: SparseGPModel, X: np.ndarray) -> float:
    """The ``gate_scale`` that puts ``gp``'s relative variance on ``fitted``'s scale: the ratio
    of their medians over the training inputs ``X`` (in (0, 1]). A much smoother GP's variance
    hardly rises away from the data (t1 x 2^-11: the held-out people's novelty 0.000), so its own
    would never gate; read relative to its own typical value, it rises where its inputs are new
    to it (REAL UI-PRMD: rank correlation 0.24-0.87 with the fitted GP's per joint,
    `scripts/copy_novelty_study.py`)."""
    rows = X[np.linspace(0, len(X) - 1, min(len(X), GATE_MATCH_ROWS)).astype(int)]
    mine, theirs = (float(np.median(g.relative_variance(g.predict(rows)[1]))) for g in (gp, fitted))
    return float(np.clip(mine / theirs, 1e-12, 1.0)) if theirs > 0 else 1.0


def rescaled_model(model: Model, ts: TrainingSet, config: TrainConfig, t1_scale: float,
                   noise_scale: float, match_gate: bool = False) -> Model:
    """``model`` (trained with ``config`` on the data of ``ts``) with every GP's posterior rebuilt
    for its hyper-parameters scaled by ``t1_scale`` / ``noise_scale`` *relative to the model's*
    (the same inducing inputs, no new marginal-likelihood fit): how ``train --tune`` scores the
    scales cheaply on every fold. With ``match_gate`` each GP's gate reads its relative variance
    on the fitted GP's scale (:func:`matched_gate_scale`; the smooth copies')."""
    import dataclasses

    gps: list[SparseGPModel | None] = []
    for j, gp in enumerate(model.gps):
        if gp is None:
            gps.append(None)
            continue
        X, Y = ts.inputs[j], ts.targets[j]
        rows = _posterior_rows(j, len(X), config)
        new = build_sparse_gp(X[rows], Y[rows], gp.Z, scaled_params(gp.params, t1_scale, noise_scale),
                              config.method, prior_mean=config.prior_mean, n_iter=gp.n_iter,
                              input_scale=gp.input_scale, shrink=gp.shrink, reach=gp.reach, knee=gp.knee)
        if match_gate:
            new = dataclasses.replace(new, gate_scale=matched_gate_scale(new, gp, X[rows]))
        gps.append(new)
    return dataclasses.replace(model, gps=gps)


def rescaled_models(model: Model, pairs: list[Pair], config: TrainConfig,
                    scales: Iterable[tuple[float, float]], match_gate: bool = False) -> list[Model]:
    """``model`` (trained by :func:`train_model` with ``config`` on ``pairs``; with
    ``config.ensemble``, every member) at each ``(t1_scale, noise_scale)`` of ``scales``:
    ``model`` itself at ``(1, 1)``, otherwise :func:`rescaled_model` of every member of its
    :attr:`~Model.ensemble`. The training sets are built once, and only where a scale needs them.
    How ``train --tune-gp`` (with the selection or without) and ``scripts/gp_scale_study.py`` score
    the scales on their folds; ``match_gate`` as for :func:`rescaled_model`."""
    import dataclasses

    parts = [dataclasses.replace(config, inputs=i, kernel=k, ensemble=()) for i, k in config.ensemble] or [config]
    if len(parts) != len(model.ensemble):
        raise KinectReconError(f"the model has {len(model.ensemble)} members, its config {len(parts)}")
    sets: list[TrainingSet] = []
    out: list[Model] = []
    for t1_scale, noise_scale in scales:
        if (t1_scale, noise_scale) == (1.0, 1.0):
            out.append(model)
            continue
        sets = sets or [build_training_set(pairs, c) for c in parts]
        head, *more = [rescaled_model(m, ts, c, t1_scale, noise_scale, match_gate)
                       for m, ts, c in zip(model.ensemble, sets, parts)]
        out.append(dataclasses.replace(head, members=tuple(more)))
    return out


def with_smooth_copies(model: Model, pairs: list[Pair], config: TrainConfig) -> Model:
    """``model`` (trained by :func:`train_models` or :func:`train_model` with ``config`` on
    ``pairs``, without copies) with, per scale of ``config.smooth_copies``, a copy of every
    model of its ensemble at that scale (:func:`rescaled_models`) among its members. Smoother
    maps differ from the fitted ones most where a person is new, so the mean of both spreads the
    bets (REAL UI-PRMD, 3 folds of whole people: the five-model ensemble 4.095 -> 3.957 cm with
    copies at ``t1`` x 2^-11, noise x 4; ``scripts/gp_scale_study.py --ensemble --mixed``)."""
    import dataclasses

    if not config.smooth_copies:
        return model
    copies = rescaled_models(model, pairs, config, config.smooth_copies, match_gate=True)
    extra = tuple(dataclasses.replace(m, members=()) for copy in copies for m in copy.ensemble)
    return dataclasses.replace(model, members=model.members + extra)


def train_model(pairs: list[Pair], config: TrainConfig | None = None,
                energy: EnergyConfig | None = None, progress: bool = True, jobs: int | None = None) -> Model:
    """Train a model on ``pairs`` (with ``config.ensemble``, its members too: :func:`train_models`
    of every member's config, the first the model, the rest its :attr:`Model.members`);
    ``progress`` shows a tqdm bar over joints."""
    import dataclasses

    config = config or TrainConfig()
    t_start = _time.perf_counter()
    if not config.ensemble:
        model = train_models(pairs, [config], energy=energy, progress=progress, jobs=jobs)[0]
        return with_smooth_copies(model, pairs, config)
    head, *rest = train_models(pairs, [dataclasses.replace(config, inputs=inputs, kernel=kernel, ensemble=())
                                       for inputs, kernel in config.ensemble],
                               energy=energy, progress=progress, jobs=jobs)
    head.members = tuple(rest)
    head = with_smooth_copies(head, pairs, config)
    head.summary["train"] = {**head.summary["train"], "ensemble": [list(e) for e in config.ensemble]}
    head.summary["wall_seconds"] = round(_time.perf_counter() - t_start, 2)
    return head


def train_models(pairs: list[Pair], configs: list[TrainConfig], energy: EnergyConfig | None = None,
                 progress: bool = True, jobs: int | None = None) -> list[Model]:
    """One model per config of ``configs`` (none with an ``ensemble``) on the same ``pairs``, the
    same as :func:`train_model` of each gives.

    The joints of all of them are fitted ``jobs`` at a time (default: one per core) in threads,
    the costliest first (the widest inputs, ARD before isotropic), each with a single-threaded
    BLAS: the O(N M^2) products release the GIL, and OpenBLAS's own threads are several times
    slower on these small matrices than one thread per joint. One pool for all the models keeps
    every core busy to the end (a pool per model waits on its slowest joint, model after model).
    """
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    if any(c.ensemble for c in configs):
        raise KinectReconError("train_models takes configs without an ensemble (train_model trains one)")
    t_start = _time.perf_counter()
    sets = [build_training_set(pairs, c) for c in configs]
    todo = [(m, j) for m, ts in enumerate(sets) for j in range(ts.skeleton.n_joints)
            if len(ts.inputs[j]) >= MIN_FRAMES]
    todo.sort(key=lambda t: -sets[t[0]].inputs[t[1]].shape[1] * (2 if configs[t[0]].kernel == "ard" else 1))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), desc="training joint GPs", unit="joint")
    seconds: dict[tuple[int, int], float] = {}
    gates = [{name: (s, r, k) for name, s, r, k in c.joint_gates} for c in configs]

    def work(task: tuple[int, int]) -> SparseGPModel:
        m, j = task
        t0 = _time.perf_counter()
        config, ts = configs[m], sets[m]
        name = ts.skeleton.joints[j]
        shrink, reach, knee = gates[m].get(name, (config.shrink, config.reach, config.knee))
        if name in config.floor_joints:
            shrink = float("inf")
        gp = gated_gp(_fit_joint(j, ts.inputs[j], ts.targets[j], config), shrink, reach, knee)
        seconds[task] = _time.perf_counter() - t0
        if bar is not None:
            bar.update(1)
        return gp

    with threadpool_limits(limits=1, user_api="blas"):
        with ThreadPoolExecutor(max_workers=jobs or min(len(todo), os.cpu_count() or 1) or 1) as pool:
            fitted = dict(zip(todo, pool.map(work, todo)))
    if bar is not None:
        bar.close()
    wall = _time.perf_counter() - t_start
    return [_assemble(pairs, ts, config, {j: gp for (k, j), gp in fitted.items() if k == m},
                      {j: t for (k, j), t in seconds.items() if k == m}, energy, wall)
            for m, (ts, config) in enumerate(zip(sets, configs))]


def _assemble(pairs: list[Pair], ts: TrainingSet, config: TrainConfig, fitted: dict[int, SparseGPModel],
              seconds: dict[int, float], energy: EnergyConfig | None, wall: float) -> Model:
    """The model of training set ``ts``, its joints' GPs ``fitted`` (by index; fitted in
    ``seconds``) and the energy's scales; ``wall``: the seconds of its training."""
    skel = ts.skeleton
    J = skel.n_joints
    gates = {name: (s, r, k) for name, s, r, k in config.joint_gates}
    gps: list[SparseGPModel | None] = [fitted.get(j) for j in range(J)]
    var_offset = np.full(J, 1e-4)  # (1 cm)^2 where there is no data: a weak pull to zero offset
    per_joint: dict[str, Any] = {}
    assert ts.var_temporal is not None    # build_training_set sets it
    for j in range(J):
        Yj, gp = ts.targets[j], gps[j]
        name = skel.joints[j]
        if gp is None:
            per_joint[name] = {"frames": int(len(Yj)), "gp": None}
            if name in ts.absent:
                per_joint[name]["absent"] = True
            continue
        var_offset[j] = max(float((Yj * Yj).mean()), 1e-8)  # per-axis mean square offset
        per_joint[name] = {"frames": int(len(Yj)), "seconds": round(seconds[j], 3),
                           "iterations": gp.n_iter, "t0": gp.t0, "t1": gp.t1, "t2": gp.t2,
                           "noise_sd_cm": 100 / np.sqrt(gp.beta),
                           "mean_offset_cm": float(np.linalg.norm(Yj.mean(0)) * 100)}
    # The floor (the mean-offset baseline): each joint's mean training offset, 0 without truth.
    mean_offset = np.array([Y.mean(0) if len(Y) >= MIN_FRAMES else np.zeros(3) for Y in ts.targets])
    def plain(v: Any) -> Any:     # JSON has no infinity
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return str(v) if isinstance(v, float) and not np.isfinite(v) else v

    train_cfg = {k: plain(v) for k, v in config.__dict__.items()}
    summary = {"pairs": [p.name for p in pairs], "frames": ts.frames, "train": train_cfg, "absent": list(ts.absent),
               "per_joint": per_joint, "wall_seconds": round(wall, 2)}
    return Model(skeleton=skel, ref_lengths=ts.ref_lengths, ref_pose=ts.ref_pose, gps=gps,
                 var_temporal=ts.var_temporal, var_offset=var_offset,
                 energy=energy or EnergyConfig(), up=config.up, inputs=config.inputs, summary=summary,
                 absent=ts.absent, passthrough=tuple(n for n, g in gates.items() if g == PASS_THROUGH
                                                     and gps[skel.index(n)] is not None),
                 extras={"mean-offset/offset": mean_offset})
