"""Choosing the energy weights by cross-validation on the training pairs only (``train --tune``).

The training pairs are split by recording into ``folds`` folds; for each fold a model is trained
on the others and every candidate weight setting is scored (mean joint error) on the held-out
fold. The setting with the lowest pooled error wins and the final model is trained on all pairs
with it. Test data never enters: callers pass training pairs only.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from .errors import KinectReconError
from .evaluate import ErrorStats, joint_errors
from .io import Pair
from .model import Model
from .options import EnergyConfig
from .reference.reconstructor import Reconstructor
from .train import TrainConfig, train_model

GRID: dict[str, tuple[float, ...]] = {
    "w_temporal": (0.0, 0.01, 0.03, 0.1, 0.3),
    "w_reliability": (0.0, 0.05, 0.2),
}


def _candidates(grid: dict[str, tuple[float, ...]]) -> list[dict[str, float]]:
    keys = sorted(grid)
    return [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]


def cross_validate(pairs: list[Pair], config: TrainConfig, grid: dict[str, tuple[float, ...]] | None = None,
                   folds: int = 3, base: EnergyConfig | None = None,
                   progress: bool = True) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """(best setting, table of every setting's held-out error)."""
    if len(pairs) < 2:
        raise KinectReconError("--tune needs at least 2 training pairs (it holds some out)")
    base = base or EnergyConfig()
    cands = _candidates(grid or GRID)
    folds = min(folds, len(pairs))
    order = np.random.default_rng(config.seed).permutation(len(pairs))
    joints = pairs[0].kinect.skeleton.joints
    stats = [ErrorStats(joints) for _ in cands]
    fold_iter: Any = range(folds)
    if progress:
        from tqdm import tqdm
        fold_iter = tqdm(fold_iter, desc="tuning folds", unit="fold")
    for f in fold_iter:
        held = [pairs[i] for i in order[f::folds]]
        rest = [pairs[i] for k, i in enumerate(order) if k % folds != f]
        model = train_model(rest, config, energy=base, progress=False)
        for c, cand in enumerate(cands):
            for pair in held:
                out = Reconstructor(model, **cand).run(pair.kinect.positions, pair.kinect.states, pair.kinect.time)
                stats[c].add(joint_errors(out, pair.mocap))
    table = [{**cand, "heldout_error_cm": st.mean_cm} for cand, st in zip(cands, stats)]
    best = min(range(len(cands)), key=lambda c: stats[c].mean_cm)
    return cands[best], table


def tune_and_train(pairs: list[Pair], config: TrainConfig, progress: bool = True) -> Model:
    best, table = cross_validate(pairs, config, progress=progress)
    energy = EnergyConfig().replace(**best)
    model = train_model(pairs, config, energy=energy, progress=progress)
    model.summary["tuning"] = {"chosen": best, "table": table, "grid": GRID}
    return model
