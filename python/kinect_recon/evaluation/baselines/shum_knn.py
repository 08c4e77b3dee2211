"""``shum-knn``: database reconstruction after Shum et al. (2013), reliability-weighted neighbours.

The database holds the training pairs' ground-truth (mocap) postures, each in the body frame of
its paired sensor posture and divided by the subject's size ``s`` (so every entry is at the
reference size). Its search keys are those postures retargeted to the reference skeleton, the
same normalisation the query gets: the sensor posture of the frame, retargeted in its body frame
(the gp method's, :mod:`kinect_recon.baselines.learned`). The distance weighs joint ``j`` by its
reliability ``r_j`` this frame (the project's reliability, :mod:`kinect_recon.reference.reliability`:
behaviour x kinematics x tracking state, so a not-tracked joint does not count),
``d^2 = sum_j r_j |q_j - key_j|^2``. The ``k`` nearest entries, scaled by the user's ``s``, span
a local posture model (their inverse-distance weighted mean and sample covariance: local PCA with
every component), and the frame's posture is the one in it closest to the reliable sensor joints
(:func:`local_pca_fit`, Shum et al.'s local PCA and per-frame fit); it is mapped back to camera
space, then smoothed over frames by a causal exponential filter (Shum et al. add a smoothness
term to their per-frame optimisation).

Keeping the entries in the sensor's body frame (Shum et al. normalise the mocap by itself) lets
the result inherit no error of the sensor's root or facing direction when mapped back.

``k``, the observation sd of the fit (or the plain weighted mean) and the smoothing are chosen on
the training pairs only: the recordings are split into
folds, each fold is reconstructed from a database of the others, and the pooled mean joint error
picks the setting. Search is brute force (two float32 matrix products per block of queries, the
chosen neighbours' distances then recomputed in float64), a database of up to ``max_postures``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ...errors import ModelError
from ..evaluate import ErrorStats, joint_errors
from ...io.csv_npz import Pair
from ...method.model import Model
from ...reference import normalize as nz
from ...sequence import Sequence
from ...method.normalise import NormalisedSequence, normalise_sequence
from .training_set import LearnedTrainingSet, extras_of, require_baseline

NAME = "shum-knn"
DISTANCE_EPS = 1e-3     # m: inverse-distance weights 1 / (d + eps), so an exact match does not divide by 0
CHUNK = 256             # queries per block of the brute-force search
FIT_BLOCK = 128         # frames per block of the local fits


@dataclass(frozen=True)
class ShumKNNConfig:
    """Database size and the settings the training-pair validation chooses from."""

    max_postures: int = 20000
    k_grid: tuple[int, ...] = (8, 16, 32, 64)
    obs_sd_grid: tuple[float, ...] = (0.01, 0.02, 0.05, float("inf"))   # m; inf: the weighted mean
    smoothing_grid: tuple[float, ...] = (0.0, 0.3, 0.6, 0.8)
    folds: int = 3
    seed: int = 0
    default: tuple[int, float, float] = (16, 0.05, 0.0)   # (k, obs_sd, smoothing) without validation


class PostureDatabase:
    """Ground-truth postures (N, J, 3) at the reference size, searchable by reliability-weighted
    distance between retargeted postures."""

    def __init__(self, postures: np.ndarray, model: Model) -> None:
        postures = np.asarray(postures, dtype=np.float64)
        J = model.skeleton.n_joints
        if postures.ndim != 3 or postures.shape[1:] != (J, 3) or postures.shape[0] == 0:
            raise ModelError(f"shum-knn database must have shape (N, {J}, 3), got {postures.shape}")
        self.values = postures
        self.keys = nz.retarget(postures, model.skeleton, model.ref_lengths, model.ref_pose).reshape(len(postures), -1)
        self._keys32 = self.keys.astype(np.float32)
        self._keys_sq32 = self._keys32 * self._keys32

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def neighbours(self, queries: np.ndarray, weights: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest entries of each query (n, D) under per-query, per-joint weights (n, J):
        indices (n, k) and squared distances (n, k), nearest first."""
        n = queries.shape[0]
        k = min(k, len(self))
        w = np.repeat(weights, 3, axis=1)                        # per coordinate
        idx = np.zeros((n, k), dtype=np.int64)
        d2 = np.zeros((n, k))
        for a in range(0, n, CHUNK):
            q, wq = queries[a:a + CHUNK], w[a:a + CHUNK]
            q32, wq32 = q.astype(np.float32), wq.astype(np.float32)
            approx = (wq32 * q32 * q32).sum(1)[:, None] - 2.0 * (wq32 * q32) @ self._keys32.T \
                + wq32 @ self._keys_sq32.T
            cand = np.argpartition(approx, k - 1, axis=1)[:, :k] if k < len(self) else \
                np.broadcast_to(np.arange(len(self)), approx.shape).copy()
            diff = self.keys[cand] - q[:, None, :]
            exact = (wq[:, None, :] * diff * diff).sum(2)
            order = np.argsort(exact, axis=1, kind="stable")
            idx[a:a + CHUNK] = np.take_along_axis(cand, order, 1)
            d2[a:a + CHUNK] = np.take_along_axis(exact, order, 1)
        return idx, d2


def query_weights(n: NormalisedSequence, has_truth: np.ndarray) -> np.ndarray:
    """(T, J) distance weights: the reliability on joints with ground truth; where a frame has no
    reliable joint at all, every joint with ground truth counts equally."""
    assert n.reliability is not None
    w = np.clip(n.reliability, 0.0, 1.0) * has_truth[None, :]
    none = w.sum(1) < 1e-6
    w[none] = has_truth.astype(np.float64)
    return w


def smooth(positions: np.ndarray, valid: np.ndarray, time: np.ndarray, amount: float,
           max_gap: float) -> np.ndarray:
    """Causal exponential smoothing ``y_t = (1 - a) x_t + a y_{t-1}`` over valid frames; it
    restarts after an invalid frame or a gap over ``max_gap`` seconds."""
    if amount <= 0.0:
        return positions
    out = positions.copy()
    for t in range(1, len(out)):
        if valid[t] and valid[t - 1] and time[t] - time[t - 1] <= max_gap:
            out[t] = (1.0 - amount) * positions[t] + amount * out[t - 1]
    return out


def local_pca_fit(neighbours: np.ndarray, weights: np.ndarray, observed: np.ndarray,
                  reliability: np.ndarray, obs_sd: float) -> np.ndarray:
    """Shum et al.'s reconstruction of a frame from its neighbours, batched over ``n`` frames.

    ``neighbours`` (n, k, D) candidate postures, ``weights`` (n, k) their blend weights (summing
    to 1), ``observed`` (n, D) the sensor's posture, ``reliability`` (n, D) per coordinate.
    The neighbours' weighted mean ``mu`` and their spread ``C`` (rows ``v_i - mu``) give a local
    Gaussian posture model, ``x = mu + C^T a`` with ``a ~ N(0, I / (k - 1))`` (the covariance is
    the neighbours' sample covariance: PCA keeping all ``k - 1`` components). The posture
    minimises ``(k - 1) |a|^2 + sum_d r_d (x - observed)_d^2 / obs_sd^2``: close to the reliable
    observations, within the neighbours' spread; a ``k x k`` solve per frame. ``obs_sd = inf``
    returns the weighted mean.
    """
    mu = np.einsum("nk,nkd->nd", weights, neighbours)
    k = neighbours.shape[1]
    if not np.isfinite(obs_sd) or k < 2:
        return mu
    C = neighbours - mu[:, None, :]
    Cr = C * reliability[:, None, :]
    A = np.matmul(Cr, C.transpose(0, 2, 1)) / obs_sd ** 2 + (k - 1) * np.eye(k)[None]
    rhs = np.einsum("nkd,nd->nk", Cr, observed - mu) / obs_sd ** 2
    a = np.linalg.solve(A, rhs[:, :, None])[:, :, 0]
    return mu + np.einsum("nk,nkd->nd", a, C)


class _Reconstruction:
    """One recording's neighbours, reconstructed for any setting (the validation reuses them)."""

    def __init__(self, db: PostureDatabase, n: NormalisedSequence, has_truth: np.ndarray, k_max: int) -> None:
        self.db, self.n, self.has_truth = db, n, has_truth
        v = n.valid
        self.weights = query_weights(n, has_truth)[v]
        q = n.features[v].reshape(int(v.sum()), -1)
        self.idx: np.ndarray = np.zeros((0, 1), dtype=np.int64)
        self.d2: np.ndarray = np.zeros((0, 1))
        if v.any():
            self.idx, self.d2 = db.neighbours(q, self.weights, k_max)

    def local(self, k: int, obs_sd: float) -> np.ndarray:
        """(n_valid, J, 3) body-frame reconstruction at the user's size."""
        n, v = self.n, self.n.valid
        scale = n.scale[v][:, None, None]
        k = min(k, self.idx.shape[1])
        w = 1.0 / (np.sqrt(np.maximum(self.d2[:, :k], 0.0)) + DISTANCE_EPS)
        w /= w.sum(1, keepdims=True)
        r = np.repeat(self.weights, 3, axis=1)
        observed = n.local[v].reshape(len(w), -1)
        fit = np.empty_like(observed)
        for a in range(0, len(w), FIT_BLOCK):      # blocks keep the (frames, k, D) arrays in cache
            b = slice(a, a + FIT_BLOCK)
            cands = (scale[b, None] * self.db.values[self.idx[b, :k]]).reshape(len(w[b]), k, -1)
            fit[b] = local_pca_fit(cands, w[b], observed[b], r[b], obs_sd)
        return fit.reshape(-1, *n.local.shape[1:])

    def positions(self, raw: np.ndarray, time: np.ndarray, k: int, obs_sd: float, smoothing: float,
                  max_gap: float) -> np.ndarray:
        n, v = self.n, self.n.valid
        local = n.local.copy()
        if v.any():
            local[v] = np.where(self.has_truth[None, :, None], self.local(k, obs_sd), local[v])
        cam = n.to_camera(local, raw)
        return smooth(cam, v, time, smoothing, max_gap)


def _folds(n_pairs: int, folds: int, seed: int) -> np.ndarray:
    order = np.random.default_rng([seed, 11]).permutation(n_pairs)
    fold = np.empty(n_pairs, dtype=np.int64)
    fold[order] = np.arange(n_pairs) % folds
    return fold


def _subsample(rows: np.ndarray, limit: int, seed: int) -> np.ndarray:
    if rows.size <= limit:
        return rows
    return np.sort(np.random.default_rng([seed, 13]).choice(rows, limit, replace=False))


def _json_sd(sd: float) -> float | None:
    """obs_sd for JSON (which has no infinity): None for the plain weighted mean."""
    return float(sd) if np.isfinite(sd) else None


def fit_shum_knn(ts: LearnedTrainingSet, pairs: list[Pair], model: Model, config: ShumKNNConfig | None = None,
                 progress: bool = False) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Choose ``k`` and the smoothing by validation over recordings, then build the database."""
    config = config or ShumKNNConfig()
    postures = (ts.truth / ts.scale[:, None, None]).astype(np.float32)
    folds = min(config.folds, len(pairs))
    table: list[dict[str, Any]] = []
    (k, obs_sd, smoothing), best_err = config.default, float("nan")
    if folds >= 2:
        fold_of_pair = _folds(len(pairs), folds, config.seed)
        cands = [(k_, o_, s_) for k_ in config.k_grid for o_ in config.obs_sd_grid
                 for s_ in config.smoothing_grid]
        stats = {c: ErrorStats(model.skeleton.joints) for c in cands}
        items: Any = range(len(pairs))
        if progress:
            from tqdm import tqdm
            items = tqdm(items, desc="validating shum-knn", unit="clip")
        dbs: dict[int, PostureDatabase] = {}
        for i in items:
            f = int(fold_of_pair[i])
            if f not in dbs:
                rows = _subsample(np.flatnonzero(fold_of_pair[ts.recording] != f), config.max_postures, config.seed)
                dbs[f] = PostureDatabase(postures[rows], model)
            rec = _Reconstruction(dbs[f], ts.normalised[i], ts.has_truth, max(config.k_grid))
            seq = pairs[i].kinect
            for kk, sd in {(c[0], c[1]) for c in cands}:
                fitted = rec.positions(seq.positions, seq.time, kk, sd, 0.0, model.energy.max_gap)
                for s_ in config.smoothing_grid:
                    out = smooth(fitted, rec.n.valid, seq.time, s_, model.energy.max_gap)
                    stats[(kk, sd, s_)].add(joint_errors(out, pairs[i].mocap))
        table = [{"k": c[0], "obs_sd": _json_sd(c[1]), "smoothing": c[2], "error_cm": stats[c].mean_cm}
                 for c in cands]
        k, obs_sd, smoothing = min(cands, key=lambda c: stats[c].mean_cm)
        best_err = stats[(k, obs_sd, smoothing)].mean_cm
    rows = _subsample(np.arange(postures.shape[0]), config.max_postures, config.seed)
    meta = {"k": int(k), "obs_sd": _json_sd(obs_sd), "smoothing": float(smoothing), "postures": int(rows.size), "folds": folds,
            "validation_error_cm": best_err, "table": table, "has_truth": ts.has_truth.tolist(),
            "max_postures": config.max_postures, "distance": "reliability-weighted, retargeted postures",
            "blend": "local PCA fit to the reliable joints (obs_sd null: inverse-distance mean)"}
    return {"postures": postures[rows]}, meta


def make_shum_knn(model: Model, **options: Any) -> Callable[[Sequence], np.ndarray]:
    """The ``shum-knn`` method of a model trained with ``--baselines``; ``k``, ``obs_sd`` (None:
    the weighted mean) and ``smoothing`` may be overridden."""
    meta = require_baseline(model, NAME)
    known = ("k", "obs_sd", "smoothing")
    unknown = set(options) - set(known)
    if unknown:
        raise ModelError(f"shum-knn: unknown option(s) {', '.join(sorted(unknown))} (known: {', '.join(known)})")
    arrays = extras_of(model, NAME)
    if "postures" not in arrays:
        raise ModelError("shum-knn postures missing from the model")
    db = PostureDatabase(arrays["postures"], model)
    k = int(options.get("k", meta.get("k", 8)))
    smoothing = float(options.get("smoothing", meta.get("smoothing", 0.0)))
    sd = options.get("obs_sd", meta.get("obs_sd"))
    obs_sd = float("inf") if sd is None else float(sd)
    if k < 1 or not 0.0 <= smoothing < 1.0 or not obs_sd > 0:
        raise ModelError(f"shum-knn: k >= 1, obs_sd > 0 and smoothing in [0, 1) are needed, got "
                         f"{k}, {obs_sd}, {smoothing}")
    has_truth = np.asarray(meta.get("has_truth", [True] * model.skeleton.n_joints), dtype=bool)
    if has_truth.shape != (model.skeleton.n_joints,):
        raise ModelError("shum-knn metadata does not match the skeleton")

    def run(seq: Sequence) -> np.ndarray:
        n = normalise_sequence(seq, model, with_reliability=True)
        rec = _Reconstruction(db, n, has_truth, k)
        return rec.positions(seq.positions, seq.time, k, obs_sd, smoothing, model.energy.max_gap)
    return run
