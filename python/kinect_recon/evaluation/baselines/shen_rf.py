"""``shen-rf``: exemplar-based correction after Shen et al. (CVPR 2012), a regression forest.

A multi-output random forest (scikit-learn ``RandomForestRegressor``) maps the normalised whole
sensor posture (every joint retargeted to the reference skeleton in the body frame, the gp
method's normalisation) to the offsets ``(mocap - kinect) / s`` of all joints in the body frame,
trained on the same pairs as the GP. The prediction is ``kinect + s * offset``, mapped back to
camera space; frame by frame, causal.

The model file holds no pickle, so the fitted trees are exported to plain arrays: per node the
left and right child (-1 at a leaf), the split feature and threshold, all trees concatenated
with ``roots`` giving each tree's first node. A leaf's value is not stored: it is the weighted
mean of the training offsets of the bootstrap samples that reached it, so the file keeps each
tree's in-bag rows (node, row, multiplicity) and the offsets once, which is several times smaller
than one value vector per leaf. The offsets are rounded to float32 *before* fitting, so storing
them as float32 loses nothing, and the rebuilt forest predicts what scikit-learn's does to 1e-12
(checked when it is exported). Prediction is NumPy, vectorised over frames and trees; scikit-learn
is needed for training only.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np

from ...errors import KinectReconError, ModelError
from ...method.model import Model
from ...sequence import Sequence
from ...method.normalise import normalise_sequence
from .training_set import LearnedTrainingSet, extras_of, require_baseline

NAME = "shen-rf"


@dataclass(frozen=True)
class ShenRFConfig:
    """Forest settings: moderate, so that the model file stays a few MB."""

    n_trees: int = 40
    max_depth: int = 18
    min_samples_leaf: int = 5
    max_features: float = 1.0 / 3.0   # fraction of the inputs tried per split (Breiman's p/3)
    max_frames: int = 20000           # training frames (a seeded subset beyond this)
    seed: int = 0


def _sklearn_forest(config: ShenRFConfig, jobs: int) -> Any:
    try:
        from sklearn.ensemble import RandomForestRegressor
    except ImportError:  # pragma: no cover - a runtime dependency, but say what is missing
        raise KinectReconError("train --baselines needs scikit-learn (pip install scikit-learn)") from None
    return RandomForestRegressor(n_estimators=0, max_depth=config.max_depth,
                                 min_samples_leaf=config.min_samples_leaf,
                                 max_features=config.max_features, bootstrap=True,
                                 random_state=config.seed, n_jobs=jobs, warm_start=True)


def grow_forest(X: np.ndarray, Y: np.ndarray, config: ShenRFConfig, progress: bool = False,
                jobs: int = 1) -> Any:
    """A fitted ``RandomForestRegressor`` (grown a few trees at a time for the progress bar;
    warm starting draws the same trees as one fit)."""
    forest = _sklearn_forest(config, jobs)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=config.n_trees, desc="training shen-rf trees", unit="tree")
    step = max(1, jobs) * 2
    while forest.n_estimators < config.n_trees:
        grown = forest.n_estimators
        forest.set_params(n_estimators=min(config.n_trees, grown + step))
        forest.fit(X, Y)
        if bar is not None:
            bar.update(forest.n_estimators - grown)
    if bar is not None:
        bar.close()
    return forest


def export_forest(forest: Any, X: np.ndarray, Y: np.ndarray) -> dict[str, np.ndarray]:
    """The fitted forest as plain arrays (module docstring); ``X, Y`` are its training data,
    ``Y`` exactly representable in float32. Checks that the leaf values rebuild exactly."""
    if not np.array_equal(Y, Y.astype(np.float32).astype(np.float64)):
        raise KinectReconError("shen-rf: training offsets must be rounded to float32 before fitting")
    lefts, rights, feats, thrs, roots = [], [], [], [], []
    m_node, m_row, m_count, values = [], [], [], []
    offset = 0
    X32 = np.asarray(X, dtype=np.float32)
    for tree, drawn in zip(forest.estimators_, forest.estimators_samples_):
        t = tree.tree_
        n = t.node_count
        roots.append(offset)
        leaf = t.children_left < 0
        lefts.append(np.where(leaf, -1, t.children_left + offset))
        rights.append(np.where(leaf, -1, t.children_right + offset))
        feats.append(np.where(leaf, 0, t.feature))
        thrs.append(np.where(leaf, 0.0, t.threshold))
        counts = np.bincount(drawn, minlength=X.shape[0])
        rows = np.flatnonzero(counts)
        m_node.append(tree.apply(X32[rows]) + offset)
        m_row.append(rows)
        m_count.append(counts[rows])
        values.append(np.asarray(t.value)[:, :, 0])
        offset += n
    arrays: dict[str, np.ndarray] = {
        "left": np.concatenate(lefts).astype(np.int32), "right": np.concatenate(rights).astype(np.int32),
        "feature": np.concatenate(feats).astype(np.int32), "threshold": np.concatenate(thrs).astype(np.float64),
        "roots": np.array(roots, dtype=np.int64),
        "member_node": np.concatenate(m_node).astype(np.int32), "member_row": np.concatenate(m_row).astype(np.int32),
        "member_count": np.concatenate(m_count).astype(np.uint16), "targets": Y.astype(np.float32),
    }
    rebuilt = ForestPredictor(arrays).values
    sk_values = np.concatenate(values)
    leaves = arrays["left"] < 0
    err = float(np.abs(rebuilt[leaves] - sk_values[leaves]).max())
    if not err <= 1e-12:
        raise KinectReconError(f"shen-rf: leaf values do not rebuild from the in-bag samples (max "
                               f"difference {err:.3g}); this scikit-learn's bootstrap is not supported")
    return arrays


class ForestPredictor:
    """A forest exported by :func:`export_forest`, predicting in NumPy."""

    KEYS = ("left", "right", "feature", "threshold", "roots", "member_node", "member_row",
            "member_count", "targets")

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        missing = [k for k in self.KEYS if k not in arrays]
        if missing:
            raise ModelError(f"shen-rf arrays missing from the model: {', '.join(missing)}")
        self.left = np.asarray(arrays["left"], dtype=np.int64)
        self.right = np.asarray(arrays["right"], dtype=np.int64)
        self.feature = np.asarray(arrays["feature"], dtype=np.int64)
        self.threshold = np.asarray(arrays["threshold"], dtype=np.float64)
        self.roots = np.asarray(arrays["roots"], dtype=np.int64)
        n_nodes = self.left.size
        node = np.asarray(arrays["member_node"], dtype=np.int64)
        row = np.asarray(arrays["member_row"], dtype=np.int64)
        count = np.asarray(arrays["member_count"], dtype=np.float64)
        targets = np.asarray(arrays["targets"], dtype=np.float64)
        shapes_ok = (self.right.size == n_nodes and self.feature.size == n_nodes
                     and self.threshold.size == n_nodes and targets.ndim == 2
                     and node.size == row.size == count.size and self.roots.size > 0)
        if not shapes_ok or (node.size and (node.min() < 0 or node.max() >= n_nodes
                                            or row.min() < 0 or row.max() >= targets.shape[0])):
            raise ModelError("shen-rf arrays in the model are inconsistent")
        from scipy.sparse import csr_matrix
        membership = csr_matrix((count, (node, row)), shape=(n_nodes, targets.shape[0]))
        weight = np.asarray(membership.sum(axis=1)).ravel()
        self.values = (membership @ targets) / np.maximum(weight, 1e-300)[:, None]
        self.n_outputs = targets.shape[1]

    @property
    def n_trees(self) -> int:
        return int(self.roots.size)

    def apply(self, X: np.ndarray) -> np.ndarray:
        """(N, n_trees) the leaf each row reaches in each tree. Like scikit-learn, the inputs are
        compared as float32 values against float64 thresholds."""
        X32 = np.asarray(X, dtype=np.float32)
        node = np.repeat(self.roots[None, :], X32.shape[0], axis=0)
        rows, trees = np.nonzero(self.left[node] >= 0)
        while rows.size:
            cur = node[rows, trees]
            go_left = X32[rows, self.feature[cur]] <= self.threshold[cur]
            nxt = np.where(go_left, self.left[cur], self.right[cur])
            node[rows, trees] = nxt
            inner = self.left[nxt] >= 0
            rows, trees = rows[inner], trees[inner]
        return node

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(N, n_outputs): the mean of the trees' leaf values, as ``RandomForestRegressor.predict``."""
        leaves = self.apply(X)
        out = np.zeros((leaves.shape[0], self.n_outputs))
        for t in range(self.n_trees):
            out += self.values[leaves[:, t]]
        return out / self.n_trees


def fit_shen_rf(ts: LearnedTrainingSet, config: ShenRFConfig | None = None, progress: bool = False,
                jobs: int = 1) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Fit the forest on the learned training set: (arrays for ``Model.extras``, metadata)."""
    config = config or ShenRFConfig()
    N = ts.scale.size
    rows = np.arange(N)
    if N > config.max_frames:
        rows = np.sort(np.random.default_rng([config.seed, 7]).choice(N, config.max_frames, replace=False))
    X = ts.features[rows].reshape(rows.size, -1)
    Y = ts.offsets[rows].reshape(rows.size, -1).astype(np.float32).astype(np.float64)
    forest = grow_forest(X, Y, config, progress=progress, jobs=jobs)
    arrays = export_forest(forest, X, Y)
    meta = {**asdict(config), "frames": int(rows.size), "nodes": int(arrays["left"].size),
            "leaves": int((arrays["left"] < 0).sum()), "has_truth": ts.has_truth.tolist(),
            "max_depth_reached": int(max(e.get_depth() for e in forest.estimators_))}
    return arrays, meta


def make_shen_rf(model: Model) -> Callable[[Sequence], np.ndarray]:
    """The ``shen-rf`` method of a model trained with ``--baselines``."""
    require_baseline(model, NAME)
    forest = ForestPredictor(extras_of(model, NAME))
    J = model.skeleton.n_joints
    if forest.n_outputs != 3 * J:
        raise ModelError(f"shen-rf predicts {forest.n_outputs} values, the skeleton has {J} joints")

    def run(seq: Sequence) -> np.ndarray:
        n = normalise_sequence(seq, model)
        local = n.local.copy()
        v = n.valid
        if v.any():
            off = forest.predict(n.features[v].reshape(int(v.sum()), -1)).reshape(-1, J, 3)
            local[v] += n.scale[v][:, None, None] * off
        return n.to_camera(local, seq.positions)
    return run
