"""Choosing training settings and energy weights by cross-validation on the training pairs only
(``train --tune``).

Two stages, on the same folds (whole recordings held out), each fold's model trained once:

1. GP hyper-parameter scales (:data:`HYPER_GRID`; only with ``--tune-gp``, see below). The
   marginal likelihood is maximised on temporally correlated frames, which hold far fewer
   independent observations than frames, so its length scale and noise need not be what
   predicts a held-out recording best. Every candidate ``(t1_scale, noise_scale)`` multiplies the
   fold model's fitted t1 and noise variance, the posterior is rebuilt on the fold's training
   frames (same inducing inputs) and the held-out recordings are reconstructed with the base
   energy. The candidate with the lowest pooled error wins (ties: the one nearest the unscaled
   fit). Optionally the GP input mode is a candidate too (``modes``; one fold model per mode).
2. The energy weights (:data:`GRID`), with the stage-1 choice, as below.

Stage 1 is opt-in (``train --tune --tune-gp``; ``tune_and_train(hyper_grid=HYPER_GRID)``) because
folds of whole recordings measure generalisation to recordings like the training ones, not to
unseen motions. On the REAL KERAAL pairs the scales it chose left the error on held-out
repetitions as it was (2.78 -> 2.77 cm) but raised it on unseen exercises (5.55 / 10.24 / 8.45 ->
6.96 / 10.48 / 9.14 cm), while on the SIMULATED held-out styles it lowered it (``--tune`` 8.13 ->
7.63 cm). See docs/evaluation.md and the README.

The training pairs are split by recording into ``folds`` folds; for each fold a model is trained
on the others and every candidate weight setting is scored on the held-out fold: the mean joint
error and the jitter (mean acceleration magnitude, :mod:`kinect_recon.metrics`), and the share
of held-out recordings whose jitter the setting leaves at most the input's. The choice (:func:`choose`):
first, do no harm: only the settings that leave at least ``DO_NO_HARM_SHARE`` (95%) of the
held-out recordings no more jittery than the sensor gave them (or, where none does, those that
come closest); among those, the one with the least jitter within ``SMOOTHNESS_TOLERANCE`` (1%)
of their lowest pooled error, since errors that close are not told apart by a few recordings
while the jitter a user sees differs by up to half (README, held-out styles). The final model is
trained on all pairs with it. Test data never enters: callers pass training pairs only.
"""

from __future__ import annotations

import math
from typing import Any, Iterator

import numpy as np

from ..evaluation.baselines.tuning import candidates
from ..method.engine import iter_many_variants
from ..errors import KinectReconError
from ..evaluation.evaluate import ErrorStats, joint_errors
from ..io.csv_npz import Pair
from ..evaluation.metrics import SmoothnessStats
from ..method.model import Model
from ..options import EnergyConfig
from ..sequence import Sequence
from ..method.train import TrainConfig, rescaled_models, train_model

GRID: dict[str, tuple[float, ...]] = {
    "w_temporal": (0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 3.0, 5.0),
    "w_reliability": (0.0, 0.05, 0.2),
    "w_continuity": (0.0, 0.3, 1.0, 3.0),
}
SMOOTHNESS_TOLERANCE = 0.01   # relative error within which the smoothest setting wins
#: Share of held-out recordings whose jitter a chosen energy setting must leave at most the
#: input's (issue 15's "do no harm" target, asked of the training folds).
DO_NO_HARM_SHARE = 0.95
#: :func:`choose`'s rule, as the model summaries record it.
ENERGY_RULE = (f"among the settings leaving >= {DO_NO_HARM_SHARE:.0%} of held-out recordings (and of the "
               f"sensor recordings without ground truth, if given) no more jittery than their input, the least "
               f"jitter within {SMOOTHNESS_TOLERANCE:.0%} of their lowest error")
#: The sensor recordings the energy choice reconstructs, at most (each one by every fold model,
#: for every energy setting): SENSOR_FRAMES frames in all, each recording's first
#: SENSOR_CLIP_FRAMES (30 s at 30 fps), the recordings drawn in a seeded order. The bundled
#: kinect_v1 model's 232 MSR recordings (9.0k frames) are all used.
SENSOR_FRAMES = 30_000
SENSOR_CLIP_FRAMES = 900
#: Multipliers of the fitted inverse squared length scale and noise variance (stage 1), around
#: the marginal-likelihood fit (1): longer (0.25, 0.5) or shorter (2, 4) length scales, more noise.
HYPER_GRID: dict[str, tuple[float, ...]] = {
    "t1_scale": (0.25, 0.5, 1.0, 2.0, 4.0),
    "noise_scale": (1.0, 4.0, 16.0, 64.0),
}
#: Stage 1 without scales: the marginal-likelihood fit as it is (``train --tune`` without ``--tune-gp``).
NO_SCALES: dict[str, tuple[float, ...]] = {"t1_scale": (1.0,), "noise_scale": (1.0,)}


def _harm_share(row: dict[str, Any]) -> float:
    """The smaller of a row's shares of recordings left no more jittery (held-out pairs, and the
    sensor recordings without ground truth where there are any)."""
    return min(row["jitter_not_worse"], row.get("sensor_not_worse", 1.0))


def choose(table: list[dict[str, Any]], tolerance: float = SMOOTHNESS_TOLERANCE) -> int:
    """Index of the chosen row of ``table`` (rows with ``heldout_error_cm``, ``heldout_jitter``
    and optionally ``jitter_not_worse`` and ``sensor_not_worse``): first, do no harm, the rows
    that leave the jitter at most the input's on :data:`DO_NO_HARM_SHARE` of the held-out
    recordings and of the sensor recordings (or, where none does, the rows that come closest);
    among those, the least jitter within ``tolerance`` of their lowest error (ties: lower error)."""
    rows = list(range(len(table)))
    if rows and all("jitter_not_worse" in row for row in table):
        top = max(_harm_share(row) for row in table)
        rows = [i for i in rows if _harm_share(table[i]) >= min(DO_NO_HARM_SHARE, top) - 1e-12]
    best = min(table[i]["heldout_error_cm"] for i in rows)
    near = [i for i in rows if table[i]["heldout_error_cm"] <= best * (1 + tolerance)]
    return min(near, key=lambda i: (table[i]["heldout_jitter"], table[i]["heldout_error_cm"]))


def _folds(pairs: list[Pair], folds: int, seed: int) -> list[tuple[list[Pair], list[Pair]]]:
    """(training, held-out) pairs of each fold: a seeded permutation of the recordings, dealt."""
    folds = min(folds, len(pairs))
    order = np.random.default_rng(seed).permutation(len(pairs))
    return [([pairs[i] for k, i in enumerate(order) if k % folds != f], [pairs[i] for i in order[f::folds]])
            for f in range(folds)]


def score_candidates(models: list[Model], held: list[list[Pair]], cands: list[dict[str, Any]],
                     bones: bool = False, bar: Any = None) -> list[tuple[ErrorStats, SmoothnessStats, dict[str, float]]]:
    """Pooled held-out error and jitter of every energy candidate over the folds' models (and,
    with ``bones``, the bone-length variation), and the shares of held-out recordings whose output
    leaves the input's jitter (``"jitter"``) and, with ``bones``, its bone-length variation
    (``"bone_sd"``) no worse (on the input's present joints,
    as ``scripts/do_no_harm.py`` measures them; :func:`sensor_shares` for recordings without
    ground truth). ``bar``: a progress bar, advanced by one per (model, candidate)."""
    skeleton = models[0].skeleton
    out = [(ErrorStats(skeleton.joints), SmoothnessStats(skeleton)) for _ in cands]
    not_worse = np.zeros(len(cands))
    bone_ok = np.zeros(len(cands))
    n = n_b = 0
    for model, pairs in zip(models, held):
        j_in = [_jitter(pair.kinect.positions, pair.kinect) for pair in pairs]
        b_in = [_bone_sd(pair.kinect.positions, pair.kinect) if bones else math.nan for pair in pairs]
        n += len(pairs)
        n_b += sum(math.isfinite(b) and b > 0 for b in b_in)
        for c, ((errors, smooth), recs) in enumerate(zip(out, _runs(model, [p.kinect for p in pairs], cands))):
            for pair, ji, bi, rec in zip(pairs, j_in, b_in, recs):
                k = pair.kinect
                errors.add(joint_errors(rec, pair.mocap), k.states)
                not_worse[c] += not (smooth.add(rec, k.time, k.states > 0, bones=bones) > ji)
                if math.isfinite(bi) and bi > 0:
                    bone_ok[c] += not (_bone_sd(rec, k) > bi)
            if bar is not None:
                bar.update(1)
    return [(e, s, {"jitter": float(w / max(n, 1)), **({"bone_sd": float(b / max(n_b, 1))} if bones else {})})
            for (e, s), w, b in zip(out, not_worse, bone_ok)]


def sensor_shares(models: list[Model], recordings: list[Sequence], cands: list[dict[str, Any]],
                  bones: bool = True) -> list[dict[str, float]]:
    """Per candidate (reconstruction options), the share of (fold model, recording) whose output
    jitter (``"jitter"``) and, with ``bones``, bone-length variation (``"bone_sd"``) are at most
    the recording's own, on its present joints (as ``scripts/do_no_harm.py`` measures them):
    sensor recordings without ground truth, reconstructed whole by every fold model (the check
    needs no mocap, only the sensor the model is meant for)."""
    j_in = [_jitter(seq.positions, seq) for seq in recordings]
    b_in = [_bone_sd(seq.positions, seq) for seq in recordings] if bones else []
    counts = np.zeros((len(cands), 4))        # ok_j, n_j, ok_b, n_b
    for model in models:
        for c, outs in enumerate(_runs(model, recordings, cands)):
            for i, (seq, out) in enumerate(zip(recordings, outs)):
                if math.isfinite(j_in[i]) and j_in[i] > 0:
                    counts[c, :2] += (not (_jitter(out, seq) > j_in[i]), 1)
                if bones and math.isfinite(b_in[i]) and b_in[i] > 0:
                    counts[c, 2:] += (not (_bone_sd(out, seq) > b_in[i]), 1)
    return [{"jitter": float(ok_j / max(n_j, 1)), **({"bone_sd": float(ok_b / max(n_b, 1))} if bones else {})}
            for ok_j, n_j, ok_b, n_b in counts]


def _runs(model: Model, sequences: list[Sequence], cands: list[dict[str, Any]]) -> Iterator[list[np.ndarray]]:
    """The reconstructions of ``sequences`` with each of ``cands`` in turn (``run_many`` of each,
    in parallel over the sequences), sharing each sequence's GP predictions
    (:func:`~kinect_recon.engine.iter_many_variants`)."""
    return iter_many_variants([model] * len(cands), sequences, cands)


def _bone_sd(positions: np.ndarray, seq: Any) -> float:
    """One recording's bone-length variation (cm) on the input's present joints."""
    stats = SmoothnessStats(seq.skeleton)
    stats.add(positions, seq.time, seq.states > 0)
    return float(stats.bone_sd_cm)


def _jitter(positions: np.ndarray, seq: Any) -> float:
    """One recording's jitter on the input's present joints (as :attr:`SmoothnessStats.jitter`)."""
    return SmoothnessStats(seq.skeleton).add(positions, seq.time, seq.states > 0, bones=False)


def sensor_sample(recordings: list[tuple[str, Sequence]], seed: int, max_frames: int = SENSOR_FRAMES,
                  clip_frames: int = SENSOR_CLIP_FRAMES) -> list[tuple[str, Sequence]]:
    """The sensor recordings the energy choice uses: in a seeded order, each cut to its first
    ``clip_frames``, until ``max_frames`` in all; recordings under 3 frames (no acceleration) are
    left out. Returned in the given order."""
    order = np.random.default_rng(seed).permutation(len(recordings))
    chosen: dict[int, tuple[str, Sequence]] = {}
    total = 0
    for i in order:
        name, seq = recordings[i]
        n = min(seq.n_frames, clip_frames, max_frames - total)
        if n < 3:
            continue
        chosen[int(i)] = (name, seq if n == seq.n_frames else seq.slice(0, n))
        total += n
        if total >= max_frames:
            break
    return [chosen[i] for i in sorted(chosen)]


def _check_pairs(pairs: list[Pair]) -> None:
    if len(pairs) < 2:
        raise KinectReconError("--tune needs at least 2 training pairs (it holds some out)")


def cross_validate(pairs: list[Pair], config: TrainConfig, grid: dict[str, tuple[float, ...]] | None = None,
                   folds: int = 3, base: EnergyConfig | None = None, progress: bool = True,
                   models: list[Model] | None = None,
                   split: list[tuple[list[Pair], list[Pair]]] | None = None,
                   sensor_recordings: list[Sequence] | None = None, bar: Any = None
                   ) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """(chosen energy setting, table of every setting's held-out error and jitter).

    ``models``: the folds' models if already trained (one per fold of :func:`_folds`, trained
    with ``config`` and the energy ``base``), so stage 1's models are reused; ``split``: other
    folds (``(training, held-out)`` pairs), as the predictor selection's, with their models;
    ``sensor_recordings``: recordings of the target sensor without ground truth, which the
    do-no-harm rule also asks of (``sensor_not_worse`` in the table); ``bar``: a progress bar for
    the scoring, advanced by one per (fold model, setting)."""
    _check_pairs(pairs)
    base = base or EnergyConfig()
    cands = candidates(grid or GRID)
    split = split or _folds(pairs, folds, config.seed)
    if models is None:
        fold_iter: Any = split
        if progress:
            from tqdm import tqdm
            fold_iter = tqdm(fold_iter, desc="tuning folds", unit="fold")
        models = [train_model(rest, config, energy=base, progress=False) for rest, _ in fold_iter]
    scores = score_candidates(models, [held for _, held in split], cands, bar=bar)
    table = [{**cand, "heldout_error_cm": e.mean_cm, "heldout_jitter": s.jitter, "jitter_not_worse": w["jitter"]}
             for cand, (e, s, w) in zip(cands, scores)]
    if sensor_recordings:
        for row, share in zip(table, sensor_shares(models, sensor_recordings, cands, bones=False)):
            row["sensor_not_worse"] = share["jitter"]
    return cands[choose(table)], table


def _distance_from_fit(row: dict[str, Any]) -> float:
    """How far a candidate's scales are from the marginal-likelihood fit (ties go to the nearest)."""
    return abs(math.log(row["t1_scale"])) + abs(math.log(row["noise_scale"]))


def cross_validate_training(pairs: list[Pair], config: TrainConfig,
                            hyper_grid: dict[str, tuple[float, ...]] | None = None,
                            modes: tuple[str, ...] | None = None, folds: int = 3,
                            base: EnergyConfig | None = None, progress: bool = True
                            ) -> tuple[TrainConfig, list[dict[str, Any]], list[Model]]:
    """Stage 1: (chosen training config, table of every candidate's held-out error, the folds'
    models for the chosen config). Candidates: every input mode of ``modes`` (default: the
    config's) times every ``(t1_scale, noise_scale)`` of ``hyper_grid``, relative to the fit."""
    import dataclasses

    _check_pairs(pairs)
    base = base or EnergyConfig()
    hypers = candidates(hyper_grid or HYPER_GRID)
    modes = modes or (config.inputs,)
    split = _folds(pairs, folds, config.seed)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(modes) * len(split), desc="tuning GP folds", unit="fold")
    table: list[dict[str, Any]] = []
    fold_models: dict[tuple[str, int], list[Model]] = {}
    for mode in modes:
        cfg = dataclasses.replace(config, inputs=mode)
        per_hyper: list[list[Model]] = [[] for _ in hypers]
        for rest, _ in split:
            fitted = train_model(rest, cfg, energy=base, progress=False)
            # The unscaled candidate is the fitted model itself; the others rebuild its posteriors.
            scaled = rescaled_models(fitted, rest, cfg, [(h["t1_scale"], h["noise_scale"]) for h in hypers])
            for h, model in enumerate(scaled):
                per_hyper[h].append(model)
            if bar is not None:
                bar.update(1)
        for h, hyper in enumerate(hypers):
            (errors, smooth, _), = score_candidates(per_hyper[h], [held for _, held in split], [{}])
            table.append({"inputs": mode, **hyper, "heldout_error_cm": errors.mean_cm,
                          "heldout_jitter": smooth.jitter})
            fold_models[(mode, h)] = per_hyper[h]
    if bar is not None:
        bar.close()
    best = min(range(len(table)), key=lambda i: (table[i]["heldout_error_cm"], _distance_from_fit(table[i])))
    row = table[best]
    chosen = dataclasses.replace(config, inputs=row["inputs"], t1_scale=config.t1_scale * row["t1_scale"],
                                 noise_scale=config.noise_scale * row["noise_scale"])
    return chosen, table, fold_models[(row["inputs"], best % len(hypers))]


def tune_and_train(pairs: list[Pair], config: TrainConfig, progress: bool = True,
                   hyper_grid: dict[str, tuple[float, ...]] | None = None,
                   modes: tuple[str, ...] | None = None,
                   sensor_recordings: list[tuple[str, Sequence]] | None = None) -> Model:
    """Stage 1 (GP scales of ``hyper_grid``, default none; input mode if ``modes``), stage 2
    (energy; its do-no-harm rule also asked of ``sensor_recordings``, ``(name, sequence)`` without
    ground truth, as :func:`kinect_recon.select.select_predictor` does), then the final model on
    every pair; ``model.summary["tuning"]`` records both tables and choices."""
    hyper_grid = hyper_grid or NO_SCALES
    chosen, gp_table, models = cross_validate_training(pairs, config, hyper_grid, modes, progress=progress)
    sensor = sensor_sample(list(sensor_recordings or []), config.seed)
    best, table = cross_validate(pairs, chosen, progress=progress, models=models,
                                 sensor_recordings=[seq for _, seq in sensor])
    energy = EnergyConfig().replace(**best)
    model = train_model(pairs, chosen, energy=energy, progress=progress)
    model.summary["tuning"] = {
        "chosen": best, "table": table, "grid": GRID,
        "rule": ENERGY_RULE, "sensor_recordings": [name for name, _ in sensor],
        "gp": {"chosen": {"inputs": chosen.inputs, "t1_scale": chosen.t1_scale,
                          "noise_scale": chosen.noise_scale},
               "table": gp_table, "grid": {"inputs": list(modes or (config.inputs,)), **hyper_grid},
               "rule": "lowest held-out error (base energy); scales relative to the marginal-likelihood fit"},
    }
    return model
