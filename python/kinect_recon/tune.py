"""Choosing the energy weights by cross-validation on the training pairs only (``train --tune``).

The training pairs are split by recording into ``folds`` folds; for each fold a model is trained
on the others and every candidate weight setting is scored on the held-out fold: the mean joint
error and the jitter (mean acceleration magnitude, :mod:`kinect_recon.metrics`). The choice:
among the settings whose pooled error is within ``SMOOTHNESS_TOLERANCE`` (1%) of the lowest, the
one with the least jitter, since errors that close are not told apart by a few recordings while
the jitter a user sees differs by up to half (README, held-out styles). The final model is
trained on all pairs with it. Test data never enters: callers pass training pairs only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .baselines.tuning import candidates
from .engine import Reconstructor
from .errors import KinectReconError
from .evaluate import ErrorStats, joint_errors
from .io import Pair
from .metrics import SmoothnessStats
from .model import Model
from .options import EnergyConfig
from .train import TrainConfig, train_model

GRID: dict[str, tuple[float, ...]] = {
    "w_temporal": (0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 3.0),
    "w_reliability": (0.0, 0.05, 0.2),
}
SMOOTHNESS_TOLERANCE = 0.01   # relative error within which the smoothest setting wins


def choose(table: list[dict[str, Any]], tolerance: float = SMOOTHNESS_TOLERANCE) -> int:
    """Index of the chosen row of ``table`` (rows with ``heldout_error_cm``, ``heldout_jitter``):
    the least jitter among the rows within ``tolerance`` of the lowest error (ties: lower error)."""
    best = min(row["heldout_error_cm"] for row in table)
    near = [i for i, row in enumerate(table) if row["heldout_error_cm"] <= best * (1 + tolerance)]
    return min(near, key=lambda i: (table[i]["heldout_jitter"], table[i]["heldout_error_cm"]))


def cross_validate(pairs: list[Pair], config: TrainConfig, grid: dict[str, tuple[float, ...]] | None = None,
                   folds: int = 3, base: EnergyConfig | None = None,
                   progress: bool = True) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """(chosen setting, table of every setting's held-out error and jitter)."""
    if len(pairs) < 2:
        raise KinectReconError("--tune needs at least 2 training pairs (it holds some out)")
    base = base or EnergyConfig()
    cands = candidates(grid or GRID)
    folds = min(folds, len(pairs))
    order = np.random.default_rng(config.seed).permutation(len(pairs))
    skeleton = pairs[0].kinect.skeleton
    errors = [ErrorStats(skeleton.joints) for _ in cands]
    smooth = [SmoothnessStats(skeleton) for _ in cands]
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
                k = pair.kinect
                out = Reconstructor(model, **cand).run(k.positions, k.states, k.time)
                errors[c].add(joint_errors(out, pair.mocap))
                smooth[c].add(out, k.time, k.states > 0)
    table = [{**cand, "heldout_error_cm": e.mean_cm, "heldout_jitter": s.jitter}
             for cand, e, s in zip(cands, errors, smooth)]
    return cands[choose(table)], table


def tune_and_train(pairs: list[Pair], config: TrainConfig, progress: bool = True) -> Model:
    best, table = cross_validate(pairs, config, progress=progress)
    energy = EnergyConfig().replace(**best)
    model = train_model(pairs, config, energy=energy, progress=progress)
    model.summary["tuning"] = {"chosen": best, "table": table, "grid": GRID,
                               "rule": f"least jitter within {SMOOTHNESS_TOLERANCE:.0%} of the lowest error"}
    return model
