"""Tuning the filter baselines on training pairs only (``train --baselines``).

One procedure for every filter: a full grid over its main settings (:data:`GRIDS`; the settings
not in a grid keep their defaults) plus the filter's default settings, each candidate run over
the same training recordings, and the candidate with the lowest mean joint error against the
ground truth (the ``evaluate`` figure: frames and joints pooled) wins, so the tuned filter is
never worse than the default on the training pairs. The filters have nothing else to learn, so no data is
held out; test pairs never enter, as callers pass training pairs only. At most ``max_frames``
frames are used (whole recordings in a seeded order), which bounds the cost: each candidate is a
pure-Python pass over them. The chosen settings go to ``model.extras_meta["filters"][name]``,
where :func:`kinect_recon.methods.filter_settings` reads them.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from ...errors import KinectReconError
from ..evaluate import ErrorStats, joint_errors
from ...io.csv_npz import Pair
from .filters import make_filter

GRIDS: dict[str, dict[str, tuple[float, ...]]] = {
    "holt": {"smoothing": (0.25, 0.5, 0.75), "prediction": (0.0, 0.5),
             "jitter_radius": (0.01, 0.05), "max_deviation_radius": (0.02, 0.05, 0.1)},
    "one-euro": {"mincutoff": (0.1, 0.3, 1.0, 3.0, 10.0), "beta": (0.0, 1.0, 4.0, 16.0, 40.0)},
    "kalman": {"accel_psd": (2.0, 20.0, 200.0), "measurement_sd": (0.005, 0.01, 0.02),
               "inferred_noise_gain": (1.0, 10.0, 100.0)},
}
MAX_FRAMES = 6000


def candidates(grid: dict[str, tuple[float, ...]]) -> list[dict[str, float]]:
    """Every combination of a grid, keys in sorted order."""
    keys = sorted(grid)
    return [dict(zip(keys, map(float, values))) for values in itertools.product(*(grid[k] for k in keys))]


def tuning_pairs(pairs: list[Pair], max_frames: int = MAX_FRAMES, seed: int = 0) -> list[Pair]:
    """Whole recordings in a seeded order until ``max_frames`` frames (at least one recording)."""
    order = np.random.default_rng([seed, 17]).permutation(len(pairs))
    chosen: list[Pair] = []
    frames = 0
    for i in order:
        if chosen and frames + pairs[i].kinect.n_frames > max_frames:
            continue
        chosen.append(pairs[i])
        frames += pairs[i].kinect.n_frames
    return chosen


def filter_error_cm(name: str, settings: dict[str, Any], pairs: list[Pair]) -> float:
    """Mean joint error (cm) of filter ``name`` with ``settings`` over ``pairs``."""
    filt = make_filter(name, settings)
    stats = ErrorStats(pairs[0].kinect.skeleton.joints)
    for pair in pairs:
        k = pair.kinect
        stats.add(joint_errors(filt.run(k.positions, k.states, k.time), pair.mocap))
    return stats.mean_cm


def tune_filters(pairs: list[Pair], grids: dict[str, dict[str, tuple[float, ...]]] | None = None,
                 max_frames: int = MAX_FRAMES, seed: int = 0,
                 progress: bool = True) -> tuple[dict[str, dict[str, float]], dict[str, Any]]:
    """(chosen settings per filter, the report: grids, every candidate's error, the defaults')."""
    if not pairs:
        raise KinectReconError("no training pairs to tune the filters on")
    grids = grids or GRIDS
    used = tuning_pairs(pairs, max_frames, seed)
    todo: dict[str, list[dict[str, float]]] = {name: [{}, *candidates(grid)]   # {}: the defaults
                                               for name, grid in grids.items()}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=sum(len(c) for c in todo.values()), desc="tuning filters", unit="setting")
    chosen: dict[str, dict[str, float]] = {}
    report: dict[str, Any] = {"frames": int(sum(p.kinect.n_frames for p in used)), "pairs": len(used),
                              "criterion": "mean joint error (cm) on the training pairs", "filters": {}}
    for name, cands in todo.items():
        errors = []
        for cand in cands:
            errors.append(filter_error_cm(name, cand, used))
            if bar is not None:
                bar.update(1)
        default = errors[0]
        best = int(np.argmin(errors))
        chosen[name] = cands[best]
        report["filters"][name] = {"grid": {k: list(v) for k, v in grids[name].items()},
                                   "chosen": cands[best], "error_cm": errors[best], "default_error_cm": default,
                                   "table": [{**c, "error_cm": e} for c, e in zip(cands, errors)]}
    if bar is not None:
        bar.close()
    return chosen, report
