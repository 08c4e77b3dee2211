"""``train --baselines``: fitting the learned baselines (``shen-rf``, ``shum-knn``) and tuning the
filters into the model file.

What they share lives below: the causal normalisation of a whole recording, the gp method's, in
:mod:`kinect_recon.method.normalise` (the novelty score uses it too), and their training set in
:mod:`.training_set`; both are importable from here as well, their old path.
"""

from __future__ import annotations

import time as _time
from typing import Any

from ...io.csv_npz import Pair
from ...method.model import Model
# The shared parts live below (issue 26); imported here too, as their old path.
from ...method.normalise import NormalisedSequence, causal_user_lengths, normalise_sequence  # noqa: F401
from .training_set import (GT_MIN_FRACTION, LEARNED_METHODS, MIN_TRAINING_FRAMES,  # noqa: F401
                           LearnedTrainingSet, extras_of, learned_training_set, require_baseline)


def fit_baselines(model: Model, pairs: list[Pair], seed: int = 0, progress: bool = True,
                  jobs: int | None = None) -> dict[str, Any]:
    """``train --baselines``: fit shen-rf, shum-knn and the tuned filter settings into ``model``.

    The forest grows in a worker thread (scikit-learn's tree building releases the GIL) while
    the filters are tuned, which is pure Python, in this one; then the posture database is built.
    Returns a summary for printing (also stored in ``model.extras_meta``).
    """
    from concurrent.futures import ThreadPoolExecutor

    from .shen_rf import ShenRFConfig, fit_shen_rf
    from .shum_knn import ShumKNNConfig, fit_shum_knn
    from .tuning import tune_filters

    t0 = _time.perf_counter()
    ts = learned_training_set(pairs, model)
    with ThreadPoolExecutor(max_workers=1) as pool:
        forest = pool.submit(fit_shen_rf, ts, ShenRFConfig(seed=seed), progress, jobs or 1)
        filters, tuning = tune_filters(pairs, progress=progress, seed=seed)
        rf_arrays, rf_meta = forest.result()
    knn_arrays, knn_meta = fit_shum_knn(ts, pairs, model, ShumKNNConfig(seed=seed), progress=progress)
    for prefix, arrays in (("shen-rf", rf_arrays), ("shum-knn", knn_arrays)):
        for k in [k for k in model.extras if k.startswith(f"{prefix}/")]:
            del model.extras[k]
        model.extras.update({f"{prefix}/{k}": v for k, v in arrays.items()})
    model.extras_meta["shen-rf"] = rf_meta
    model.extras_meta["shum-knn"] = knn_meta
    model.extras_meta["filters"] = filters
    model.extras_meta["filter_tuning"] = tuning
    summary = {"frames": int(ts.scale.size), "seconds": round(_time.perf_counter() - t0, 1),
               "shen-rf": rf_meta, "shum-knn": knn_meta, "filters": filters, "filter_tuning": tuning}
    model.summary["baselines"] = {"frames": summary["frames"], "seconds": summary["seconds"]}
    return summary


def format_baselines(summary: dict[str, Any]) -> str:
    """The lines ``train --baselines`` prints: what was fitted and the chosen filter settings."""
    rf, knn, tuning = summary["shen-rf"], summary["shum-knn"], summary["filter_tuning"]
    lines = [f"baselines on {summary['frames']} frames in {summary['seconds']} s:",
             f"  shen-rf: {rf['n_trees']} trees, {rf['nodes']} nodes, depth <= {rf['max_depth']}, "
             f"min_samples_leaf {rf['min_samples_leaf']}, max_features {rf['max_features']}",
             f"  shum-knn: {knn['postures']} postures, k = {knn['k']}, obs_sd = {knn['obs_sd']}, "
             f"smoothing = {knn['smoothing']} "
             f"(chosen by {knn['folds']}-fold validation on the training pairs: "
             f"{knn['validation_error_cm']:.2f} cm)",
             f"  filters tuned by grid search on {tuning['frames']} training frames (mean joint error):"]
    for name, row in tuning["filters"].items():
        chosen = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                           for k, v in row["chosen"].items())
        lines.append(f"    {name:<9} {chosen}  ({row['error_cm']:.2f} cm; defaults "
                     f"{row['default_error_cm']:.2f} cm; {len(row['table'])} settings)")
    return "\n".join(lines)
