"""Predictor selection inside ``train``: honest grouped cross-validation on the training pairs.

The paper fixes one predictor (the joint and its bone neighbours as input, one isotropic length
scale, the closed-form solve). Which predictor carries best to new recordings depends on the
data, and choosing it on the test recordings is not honest; choosing it by cross-validation over
*whole training recordings* (or whole motions, ``group_by``) is, and it is what a user training
on their own pairs needs. ``train`` does it by default (``--select none``: the paper's exact
configuration).

Candidates (:data:`TRAINED` x :data:`SHRINKS` x :data:`SOLVERS`):

- trained: the GP input (``neighbours``: the paper's; ``extended``: two bones away;
  ``posture``: every joint) and the kernel (``iso``: one length scale; ``ard``: one per input
  dimension, fitted by marginal likelihood). One fold model per (candidate, fold).
- post hoc, on each fold model (no retraining): the fallback exponent ``shrink`` of the mean
  to the mean training offset, ``(1 - r)^shrink`` with ``r`` the GP's variance relative to its
  value far from the data (:class:`~kinect_recon.reference.sparse_gp.SparseGPModel`), so that
  far from the training data the correction is the floor, never an extrapolation; and the
  solver (closed form; Gauss-Newton, on the best single predictor at its exponent and those
  beside it).

Folds: the groups (a recording each by default; ``group_by="motion"`` reads a ``# motion: NAME``
comment, any other value is a regular expression whose first group, or whole match, in the pair
name is the group) are dealt into ``folds`` folds by a seeded permutation; each fold model is
trained on the other folds and scored on its own, with the model's energy, by the Rust engine.
The score is the mean joint error pooled over the folds. The choice: the lowest score; among
candidates within :data:`TOLERANCE` of it, the first in the order of :func:`candidate_order`
(simplest first). Then, per joint (the closed form is separable by joint), the floor (``shrink``
inf) where its pooled error is lower by more than the tolerance; then the energy weights on the
same folds and fold models (``train --tune``'s grid and rule, :func:`kinect_recon.tune.
cross_validate`; with ``sensor_recordings``, recordings of the target sensor without ground
truth, the do-no-harm rule asks of them too); then the output stage on the same folds: the free positions or the
constant-bone skeleton fit (as ``reconstruct`` gives it: offline over each held-out recording,
:func:`kinect_recon.skeleton_fit.fit_reconstruction`; a streaming ``Reconstructor`` fits the same
online, :class:`kinect_recon.skeleton_fit.OutputFit`), alone or with some of the free positions mixed
back in (:data:`FIT_BLENDS`), by :data:`OUTPUT_RULE` (:func:`pick_output`: do no harm first, then the
lowest error, within :data:`TOLERANCE` of it the most constant bones; constant bones are what
animation needs, and a real sensor's bones hardly vary: the free correction made them vary 4x as
much on REAL MSR Action3D). The floors ``raw`` and
``mean-offset`` are scored on the same folds and shown beside the candidates. Deterministic for
a seed.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time as _time
from dataclasses import dataclass
from itertools import product
from typing import Any, Callable, cast

import numpy as np

from ..errors import KinectReconError
from ..evaluation.evaluate import ErrorStats, joint_errors
from ..io.csv_npz import Pair, comment_tags
from ..method.model import Model
from ..options import EnergyConfig
from ..sequence import Sequence
from ..method.train import PASS_THROUGH, TrainConfig, gated_gp, train_models, with_smooth_copies
from .tune import (DO_NO_HARM_SHARE, ENERGY_RULE, GRID, _distance_from_fit, score_candidates, sensor_sample,
                   sensor_shares)

#: (inputs, kernel) candidates that need a fold model each, simplest first.
TRAINED: tuple[tuple[str, str], ...] = (("neighbours", "iso"), ("neighbours", "ard"), ("extended", "ard"),
                                        ("posture", "iso"), ("posture", "ard"))
#: The ensemble candidate: the mean of the reconstructions of one model per other trained
#: candidate (:attr:`Model.members`); its fold models are theirs, so it costs no training on the
#: primary folds. REAL UI-PRMD, 3 folds of whole people over s01-s05: 4.31 cm against 4.39 for
#: the best single predictor (posture/ARD), whose rank changes from fold to fold; people s06 and
#: s07, never seen: 3.85 against 4.08-4.43 (docs/method.md).
ENSEMBLE: tuple[str, str] = ("ensemble", "mean")
#: Fallback exponents tried on every fold model (all > 0: the floor holds by construction);
#: ``inf`` is the floor itself (the gate is 0: the mean training offset under the energy).
SHRINKS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, math.inf)
#: The exponents of the fallback's calibration (with every reach and knee; the floor among them).
CALIBRATION_SHRINKS: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0, 8.0, math.inf)
SOLVERS: tuple[str, ...] = ("closed", "gauss-newton")
#: The fallback's reaches tried in its calibration (:func:`_calibrate_joints`): the relative
#: variance at which the correction is the floor; 1 is only far from every training input.
REACHES: tuple[float, ...] = (1.0, 0.5, 0.25)
#: The fallback's knees tried in its calibration (with a reach below 1): 1, the gate falls from
#: the start; 2, it stays near 1 close to the training data and falls to the floor at the reach.
KNEES: tuple[float, ...] = (1.0, 2.0)
#: The energy options of each solver candidate: the Gauss-Newton one is the paper's coupled
#: variant (GP inputs from the estimate); uncoupled, it is the closed form exactly.
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {"closed": {"solver": "closed"},
                                            "gauss-newton": {"solver": "gauss-newton", "coupled_inputs": True}}
TOLERANCE = 0.005        # relative score difference within which the simpler candidate wins
#: The GP hyper-parameter scales tried first with ``train --tune-gp`` (opt-in), ``(t1_scale,
#: noise_scale)`` relative to every GP's
#: marginal-likelihood fit (``t1`` is the kernel's inverse squared length scale: below 1 is
#: smoother, a length scale up to 90x the fitted one). The likelihood treats one person's
#: temporally correlated frames as independent observations of everyone, so its length scale
#: follows one person's motion; the next person is better served by a smoother map (REAL
#: UI-PRMD, 3 folds of whole people, the default energy, ``scripts/gp_scale_study.py``:
#: neighbours/iso 4.49 cm at the fit, 4.17 at ``t1`` x 2^-11, noise x 4; the five-model ensemble
#: 4.09 -> 4.05, so it stays opt-in; docs/method.md). Each scale rebuilds the fold models'
#: posteriors on their training frames, with the same inducing inputs: no new fit.
GP_SCALES: tuple[tuple[float, float], ...] = ((1.0, 1.0), (1.0, 4.0), (2.0 ** -3, 4.0), (2.0 ** -6, 4.0),
                                             (2.0 ** -9, 4.0), (2.0 ** -11, 1.0), (2.0 ** -11, 4.0),
                                             (2.0 ** -13, 1.0))
#: The smooth copies of ``train --smooth-copies`` (opt-in; ``TrainConfig.smooth_copies``): every
#: model of the ensemble copied at ``t1`` x 2^-11, noise x 4, each gating on its own relative
#: variance read on its fitted model's scale (``train.matched_gate_scale``). REAL UI-PRMD, the
#: people benchmark (3 folds): 4.17 -> 4.11 cm, lower for every person and movement; SIMULATED
#: held-out styles 8.23 -> 8.05 (docs/results.md). Not the default yet: twice the ensemble's
#: per-frame work, and not every benchmark of docs/results.md was rerun with it.
SMOOTH_COPIES: tuple[tuple[float, float], ...] = ((2.0 ** -11, 4.0),)
#: How the GP scales are chosen (the model summaries record it).
SCALE_RULE = (f"the lowest pooled held-out error of the first trained candidate's fold models (the GP mean, no "
              f"fallback); within {TOLERANCE:.1%} of it, the scale nearest the marginal-likelihood fit")
#: Frames per joint for the fold models' hyper-parameters (the final model uses the config's):
#: a quarter of the default 2000 makes a fold model 2-3x cheaper (REAL KERAAL, one fold model on
#: the shared machine: posture/ARD 104 -> 36 s, neighbours/iso 9.8 -> 5.4 s); the folds only rank.
FOLD_FIT_FRAMES = 500
FOLDS = 3
SELECT_MODES = ("auto", "none")
#: ``auto``: the fallback calibrated per joint on folds of whole motions (or posture clusters);
#: ``none``: chosen on the primary folds only (the best for the motions trained on, no guard for others).
FALLBACK_MODES = ("auto", "none")
#: Fewest held-out groups (motions, or posture clusters) the fallback is calibrated on. With fewer,
#: each fold model has seen one or two motions and is unlike the final model: on REAL KERAAL
#: (3 exercises) the calibration cost the held-out repetitions 2.0 -> 4.8 cm and still left an
#: unseen exercise above the floor (docs/method.md), so it is not applied there.
MIN_FALLBACK_GROUPS = 4


@dataclass(frozen=True)
class Candidate:
    inputs: str
    kernel: str
    shrink: float
    solver: str
    reach: float = 1.0
    knee: float = 1.0

    @property
    def gate(self) -> tuple[float, float, float]:
        """``(shrink, reach, knee)``: the fallback's gate ``max(0, 1 - (r / reach)^knee)^shrink``."""
        return (self.shrink, self.reach, self.knee)

    @property
    def label(self) -> str:
        predictor = "ensemble" if (self.inputs, self.kernel) == ENSEMBLE else f"{self.inputs}/{self.kernel}"
        if self.gate == PASS_THROUGH:
            return f"{predictor}/pass-through/{self.solver}"
        reach = "" if self.reach == 1.0 else f" reach {self.reach:g}"
        knee = "" if self.knee == 1.0 else f" knee {self.knee:g}"
        return f"{predictor}/shrink {self.shrink:g}{reach}{knee}/{self.solver}"

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["shrink"] = "inf" if math.isinf(self.shrink) else self.shrink   # JSON has no infinity
        return d


def candidate_order(c: Candidate) -> tuple[int, int, float, float, float]:
    """Simplest first: the closed form, then fewer trained parameters, then a stronger fallback
    (the floor itself, ``shrink`` inf, the simplest of all; then a shorter reach)."""
    predictor = (c.inputs, c.kernel)
    rank = TRAINED.index(predictor) if predictor in TRAINED else len(TRAINED)   # the ensemble: the most parameters
    return (SOLVERS.index(c.solver), rank, -c.shrink, c.reach, c.knee)


#: ``group_by`` values that name a tag of the pairs (``# subject:`` / ``# motion:`` comments).
TAG_GROUPS = ("subject", "motion")


def _tag(pair: Pair, key: str, paths: dict[str, Any] | None) -> str | None:
    """A pair's ``key`` tag: read with the pair, or from its sensor file's comments (``paths``)."""
    if key in pair.tags:
        return pair.tags[key]
    if paths and pair.name in paths:
        return comment_tags(paths[pair.name], (key,)).get(key)
    return None


def auto_group(pairs: list[Pair], paths: dict[str, Any] | None = None) -> str:
    """What ``group_by="auto"`` groups the predictor's folds by: ``subject`` where every pair
    names its person and there are at least two (a model for the next person is what a user
    training on a cohort needs), else ``recording`` (the next recording of the people trained
    on). Motions are not a primary grouping: the motions a user will record are mostly the ones
    trained on; what an unseen motion needs, a fallback to the floor, is calibrated on folds of
    whole motions (:func:`fallback_keys`)."""
    values = [_tag(p, "subject", paths) for p in pairs]
    if all(v is not None for v in values) and len(set(values)) >= 2:
        return "subject"
    return "recording"


def group_keys(pairs: list[Pair], group_by: str | None, paths: dict[str, Any] | None = None) -> list[str]:
    """The group of every pair: its own name (``None`` or ``"recording"``), its ``# subject:`` or
    ``# motion:`` comment (``"subject"``, ``"motion"``; read with the pair, or from ``paths``,
    which maps a pair's name to its sensor file), what :func:`auto_group` picks (``"auto"``), or
    a regular expression's first group (or whole match) in its name (the first group that took
    part, for alternatives). A pair the rule does not place is an error naming it."""
    if group_by == "auto":
        group_by = auto_group(pairs, paths)
    if group_by is None or group_by == "recording":
        return [p.name for p in pairs]
    if group_by in TAG_GROUPS:
        keys = []
        for p in pairs:
            value = _tag(p, group_by, paths)
            if value is None:
                raise KinectReconError(f"--group-by {group_by}: pair {p.name!r} has no '# {group_by}: NAME' "
                                       f"comment (or use --group-by REGEX on the pair names)")
            keys.append(value)
        return keys
    try:
        rx = re.compile(group_by)
    except re.error as exc:
        raise KinectReconError(f"--group-by {group_by!r} is not a regular expression: {exc}") from None
    keys = []
    for p in pairs:
        m = rx.search(p.name)
        if m is None:
            raise KinectReconError(f"--group-by {group_by!r} does not match pair {p.name!r}")
        keys.append(next((g for g in m.groups() if g is not None), m.group(0)))
    return keys


def posture_clusters(pairs: list[Pair], k: int, seed: int = 0) -> list[str]:
    """Groups of recordings far apart in posture, for the fallback's folds where the files name
    no motion: each recording's mean sensor posture in its body frame (lost joints left out),
    clustered into ``k`` groups by k-means (k-means++ start, seeded). Returns ``"cluster N"``
    per pair."""
    from ..method.train import pair_body_frames

    feats: list[np.ndarray | None] = []
    for p in pairs:
        idx, Xl, _ = pair_body_frames(p, "camera")     # cached: the training of the folds reuses it
        if idx.size == 0:
            feats.append(None)
            continue
        ok = (p.kinect.states[idx] != 0)[:, :, None] & np.isfinite(Xl)
        mean = np.where(ok, Xl, 0.0).sum(0) / np.maximum(ok.sum(0), 1)
        feats.append(mean.ravel())
    width = next((f.size for f in feats if f is not None), 0)
    F = np.array([f if f is not None else np.full(width, np.nan) for f in feats])
    F = np.where(np.isfinite(F), F, np.nanmean(F, axis=0) if np.isfinite(F).any() else 0.0)
    F = np.nan_to_num(F)
    k = max(1, min(k, len(pairs)))
    rng = np.random.default_rng(seed)
    centres = [F[int(rng.integers(len(F)))]]
    for _ in range(1, k):
        d = np.min([((F - c) ** 2).sum(1) for c in centres], axis=0)
        centres.append(F[int(rng.choice(len(F), p=d / d.sum()))] if d.sum() > 0 else F[int(rng.integers(len(F)))])
    C = np.array(centres)
    for _ in range(50):
        lab = np.argmin(((F[:, None, :] - C[None]) ** 2).sum(2), axis=1)
        new = np.array([F[lab == c].mean(0) if np.any(lab == c) else C[c] for c in range(k)])
        if np.allclose(new, C):
            break
        C = new
    return [f"cluster {int(c) + 1}" for c in lab]


def fallback_keys(pairs: list[Pair], group_by: str, folds: int, seed: int,
                  paths: dict[str, Any] | None = None) -> tuple[str, list[str]]:
    """``(how, keys)`` of the folds the fallback is calibrated on: whole motions where every pair
    names one (at least two), else groups of recordings far apart in posture
    (:func:`posture_clusters`). On these folds the GP meets postures it never saw."""
    values = [_tag(p, "motion", paths) for p in pairs]
    if all(v is not None for v in values) and len(set(values)) >= 2:
        return "motion", [str(v) for v in values]
    return "posture clusters", posture_clusters(pairs, max(folds, MIN_FALLBACK_GROUPS), seed)


def grouped_folds(pairs: list[Pair], keys: list[str], folds: int, seed: int
                  ) -> list[tuple[list[Pair], list[Pair]]]:
    """(training, held-out) pairs per fold: the groups, in a seeded permutation, dealt into
    ``min(folds, groups)`` folds; a group is never split."""
    groups = sorted(set(keys))
    k = min(folds, len(groups))
    order = np.random.default_rng(seed).permutation(len(groups))
    fold_of = {groups[g]: i % k for i, g in enumerate(order)}
    return [([p for p, key in zip(pairs, keys) if fold_of[key] != f],
             [p for p, key in zip(pairs, keys) if fold_of[key] == f]) for f in range(k)]


def calibration_gates(chosen_shrink: float = 1.0, shrinks: tuple[float, ...] = SHRINKS,
                      reaches: tuple[float, ...] = REACHES, knees: tuple[float, ...] = KNEES
                      ) -> list[tuple[float, float, float]]:
    """The ``(shrink, reach, knee)`` fallbacks the calibration scores per joint: every exponent of
    :data:`CALIBRATION_SHRINKS` among ``shrinks`` (and the chosen one) with every reach and knee
    (a knee only below reach 1), the floor once, then :data:`PASS_THROUGH`."""
    return [(s, c, k) for s in sorted({*CALIBRATION_SHRINKS, chosen_shrink} & {*shrinks, math.inf})
            for c in reaches for k in knees
            if (k == 1.0 or c < 1.0) and not (math.isinf(s) and (c, k) != (1.0, 1.0))] + [PASS_THROUGH]


def _refine_gates(shrink: float, shrinks: tuple[float, ...]) -> list[tuple[float, float, float]]:
    """The plain gates the other solvers refine the lead at: its exponent of ``shrinks`` and the
    exponents beside it (each other solver costs a whole reconstruction per gate)."""
    k = shrinks.index(shrink)
    return [(s, 1.0, 1.0) for s in shrinks[max(0, k - 1):k + 2]]


def with_shrink(model: Model, shrink: float, reach: float = 1.0, knee: float = 1.0) -> Model:
    """``model`` with every GP's fallback exponent set to ``shrink``, its reach to ``reach`` and
    its knee to ``knee`` (nothing is refitted; :data:`PASS_THROUGH`: no correction)."""
    gps = [None if gp is None else gated_gp(gp, shrink, reach, knee) for gp in model.gps]
    passed = tuple(n for n, gp in zip(model.skeleton.joints, gps) if gp is not None) \
        if (shrink, reach, knee) == PASS_THROUGH else ()
    return dataclasses.replace(model, gps=gps, passthrough=passed,
                               members=tuple(with_shrink(m, shrink, reach, knee) for m in model.members))


def with_gates(model: Model, gates: dict[str, tuple[float, float, float]]) -> Model:
    """``model`` with the GP of every joint of ``gates`` given its ``(shrink, reach, knee)``."""
    names = model.skeleton.joints
    gps = [gp if gp is None or names[j] not in gates else gated_gp(gp, *gates[names[j]])
           for j, gp in enumerate(model.gps)]
    passed = tuple(n for n, gp in zip(names, gps) if gp is not None and (
        gates[n] == PASS_THROUGH if n in gates else n in model.passthrough))
    return dataclasses.replace(model, gps=gps, passthrough=passed,
                               members=tuple(with_gates(m, gates) for m in model.members))


def _errors(run: Callable[[Pair], np.ndarray], held: list[Pair], joints: tuple[str, ...],
            pooled: ErrorStats | None = None) -> ErrorStats:
    """The errors of ``run`` on ``held``; also added to ``pooled`` (over the folds) if given."""
    stats = ErrorStats(joints)
    for pair in held:
        err = joint_errors(run(pair), pair.mocap)
        stats.add(err, pair.kinect.states)
        if pooled is not None:
            pooled.add(err, pair.kinect.states)
    return stats


@dataclass
class _FoldScores:
    """What one set of folds measured: per candidate the held-out error of every fold, pooled
    stats over the folds and per held-out group; the floors likewise; the fold models."""

    scores: dict[Candidate, list[float]]
    pooled: dict[Candidate, ErrorStats]
    groups: dict[Candidate, dict[str, ErrorStats]]
    floors: dict[str, list[float]]
    floor_groups: dict[str, ErrorStats]
    floor_pooled: ErrorStats
    models: dict[tuple[str, str], list[Model]]
    #: Per candidate, and per floor (``raw``, ``mean-offset``), the stats of every fold.
    folds: dict[Candidate, list[ErrorStats]] = dataclasses.field(default_factory=dict)
    floor_folds: dict[str, list[ErrorStats]] = dataclasses.field(default_factory=dict)
    #: The sensor's own error per held-out group (the floor ``raw``).
    raw_groups: dict[str, ErrorStats] = dataclasses.field(default_factory=dict)


def _pooled_by(split: list[tuple[list[Pair], list[Pair]]], values: list[float]) -> float:
    """Per-fold errors pooled with the folds' frame counts as weights (NaN folds left out)."""
    weights = np.array([sum(p.kinect.n_frames for p in held) for _, held in split], dtype=float)
    ok = np.isfinite(values)
    return float(np.average(np.asarray(values)[ok], weights=weights[ok])) if ok.any() else float("nan")


def _choose_scales(split: list[tuple[list[Pair], list[Pair]]], config: TrainConfig, energy: EnergyConfig,
                   predictor: tuple[str, str], scales: tuple[tuple[float, float], ...], fold_fit_frames: int
                   ) -> tuple[tuple[float, float], list[dict[str, Any]], list[Model]]:
    """The GP scales of :data:`SCALE_RULE`: ``predictor``'s fold models (trained as
    :func:`_fold_scores` trains them) with every scale of ``scales`` (their posteriors rebuilt),
    each scored on its fold's held-out pairs. Returns the chosen ``(t1_scale, noise_scale)``, the
    table and the fold models at the chosen scale (the candidate's fold models from then on)."""
    from ..method.train import rescaled_models

    inputs, kernel = predictor
    cfg = dataclasses.replace(config, inputs=inputs, kernel=kernel, shrink=0.0,
                              fit_frames=min(config.fit_frames, fold_fit_frames))
    per_scale: list[list[Model]] = [[] for _ in scales]
    for rest, _ in split:
        (fitted,) = train_models(rest, [cfg], energy=energy, progress=False)
        for k, model in enumerate(rescaled_models(fitted, rest, cfg, scales)):
            per_scale[k].append(model)
    held = [h for _, h in split]
    table: list[dict[str, Any]] = []
    for (t1_scale, noise_scale), models in zip(scales, per_scale):
        ((err, _, _),) = score_candidates(models, held, [{}])
        table.append({"predictor": f"{inputs}/{kernel}", "t1_scale": t1_scale, "noise_scale": noise_scale,
                      "heldout_error_cm": round(err.mean_cm, 4)})
    best = min(r["heldout_error_cm"] for r in table)
    k = min((i for i, r in enumerate(table) if r["heldout_error_cm"] <= best * (1 + TOLERANCE)),
            key=lambda i: _distance_from_fit(table[i]))
    return scales[k], table, per_scale[k]


def _fold_scores(split: list[tuple[list[Pair], list[Pair]]], key_of: dict[int, str], config: TrainConfig,
                 energy: EnergyConfig, trained: tuple[tuple[str, str], ...], gates: list[tuple[float, float, float]],
                 solvers: tuple[str, ...], fold_fit_frames: int, joints: tuple[str, ...], bar: Any,
                 out: _FoldScores | None = None, unscored: tuple[tuple[str, str], ...] = (),
                 pretrained: dict[tuple[str, str], list[Model]] | None = None) -> _FoldScores:
    """Train a fold model per (trained candidate, fold) and score every fallback ``(shrink,
    reach, knee)`` of ``gates`` and solver on the fold's held-out pairs, with the floors ``raw`` and
    ``mean-offset`` beside them; ``key_of``: each pair's group, by ``id``. :data:`ENSEMBLE` in
    ``trained`` (after the others): the fold's models of the others as one ensemble, no training.
    ``unscored``: candidates trained (for the ensemble) but not scored. With ``out`` (what an
    earlier call on the same folds returned), its fold models are scored on more gates, into it.
    ``pretrained``: fold models (one per fold) of some candidates, used instead of training them."""
    from ..evaluation.baselines.mean_offset import make_mean_offset
    from ..method.engine import iter_many_variants

    again = out is not None
    if out is None:
        out = _FoldScores({}, {}, {}, {"raw": [], "mean-offset": []}, {}, ErrorStats(joints), {t: [] for t in trained})

    def add(run: Callable[[list[Pair]], list[np.ndarray]], held: list[Pair], pool: ErrorStats,
            groups: dict[str, ErrorStats], folds: list[ErrorStats]) -> float:
        stats = ErrorStats(joints)
        for pair, out in zip(held, run(held)):
            err = joint_errors(out, pair.mocap)
            for st in (stats, pool, groups.setdefault(key_of[id(pair)], ErrorStats(joints))):
                st.add(err, pair.kinect.states)
        folds.append(stats)
        return stats.mean_cm

    for f, (rest, held) in enumerate(split):
        floor_model: Model | None = None
        if not again:     # the fold's candidates trained together (one pool of joints: train_models)
            given = pretrained or {}
            own = [t for t in trained if t != ENSEMBLE and t not in given]
            cfgs = [dataclasses.replace(config, inputs=inputs, kernel=kernel, shrink=0.0,
                                        fit_frames=min(config.fit_frames, fold_fit_frames)) for inputs, kernel in own]
            fresh = dict(zip(own, train_models(rest, cfgs, energy=energy, progress=False))) if own else {}
            for t in trained:
                if t != ENSEMBLE:
                    out.models[t].append(given[t][f] if t in given else fresh[t])
        combos = [(g, solver) for g in gates for solver in solvers]
        # Where every member is scored on the same gates before it, the ensemble's runs are
        # their mean (what running it gives, summed in the same order): no run of its own.
        sums: list[list[np.ndarray]] = []
        share = (not again and ENSEMBLE in trained and not any(t in unscored for t in trained)
                 and not config.smooth_copies)
        for inputs, kernel in trained:
            if (inputs, kernel) == ENSEMBLE and not again:
                head, *others = [out.models[t][f] for t in trained if t != ENSEMBLE]
                model = dataclasses.replace(head, members=tuple(others))
                if config.smooth_copies:       # the final ensemble's copies (train.with_smooth_copies)
                    model = with_smooth_copies(model, rest, dataclasses.replace(
                        config, ensemble=tuple(t for t in trained if t != ENSEMBLE)))
                out.models[ENSEMBLE].append(model)
            else:
                model = out.models[(inputs, kernel)][f]
            floor_model = floor_model or model
            if (inputs, kernel) in unscored:
                if bar is not None:
                    bar.update(1)
                continue
            # Every gate and solver of this fold model, sharing each held-out recording's body
            # frames and raw GP predictions (iter_many_variants).
            if share and (inputs, kernel) == ENSEMBLE:
                n = len(model.ensemble)
                recs: Any = ([a / n for a in per_combo] for per_combo in sums)
            else:
                recs = iter_many_variants([with_shrink(model, *g) for g, _ in combos], [p.kinect for p in held],
                                          [SOLVER_OPTIONS[s] for _, s in combos])
            for c, (((shrink, reach, knee), solver), rec) in enumerate(zip(combos, recs)):
                cand = Candidate(inputs, kernel, shrink, solver, reach, knee)
                out.scores.setdefault(cand, []).append(add(cast("Callable[[list[Pair]], list[np.ndarray]]",
                                                                lambda _, r=rec: r), held,
                                                           out.pooled.setdefault(cand, ErrorStats(joints)),
                                                           out.groups.setdefault(cand, {}),
                                                           out.folds.setdefault(cand, [])))
                if share and (inputs, kernel) != ENSEMBLE:     # scored: summed into the ensemble's
                    if len(sums) <= c:
                        sums.append(rec)
                    else:
                        for a, b in zip(sums[c], rec):
                            a += b
            if bar is not None and not again and (inputs, kernel) != ENSEMBLE:
                bar.update(1)
        if again:
            continue
        assert floor_model is not None
        mean_offset = make_mean_offset(floor_model)
        out.floors["raw"].append(add(lambda ps: [p.kinect.positions for p in ps], held, ErrorStats(joints),
                                     out.raw_groups, out.floor_folds.setdefault("raw", [])))
        out.floors["mean-offset"].append(add(lambda ps: [mean_offset(p.kinect) for p in ps], held, out.floor_pooled,
                                             out.floor_groups, out.floor_folds.setdefault("mean-offset", [])))
    return out


#: How the output stage is chosen (the model summaries record it).
OUTPUT_RULE = (f"do no harm first: an output that leaves fewer than {DO_NO_HARM_SHARE:.0%} of the held-out recordings "
               f"(their sensor side), or of the sensor recordings without ground truth where given, no worse in "
               f"bone-length variation and jitter is out where another does not (where "
               f"none does, the closest); then the lowest error, and within {TOLERANCE:.1%} of it the most constant "
               f"bones (the skeleton fit, then the fit with more and more of the free positions mixed back in, "
               f"then the free positions)")
#: The shares of the free positions mixed back into the skeleton fit that the output stage tries
#: (``EnergyConfig.fit_blend``; 0: the fit alone). Mixing fit and free averages two estimates
#: whose errors differ (the fit cannot follow a ground truth whose bones are not rigid: REAL
#: UI-PRMD's Plug-in Gait shin changes 3-6 cm in a squat or lunge), and the bones vary by the
#: share of the free output's variation (REAL UI-PRMD, the people folds of the fold without m04
#: and m09: the fit 4.39 cm, 1/4 free 4.35, 1/2 4.33, 3/4 4.34, the free 4.36, with 100, 100, 99,
#: 60 and 5% of the held-out recordings' bones no more varied than the sensor's).
FIT_BLENDS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75)


def pick_output(rows: list[dict[str, Any]]) -> int:
    """The index of the output :data:`OUTPUT_RULE` picks among ``rows`` (the output stage's
    table: ``skeleton_fit``, ``fit_blend``, ``heldout_error_cm`` and the shares of recordings no
    worse, ``jitter_not_worse``, ``bone_sd_not_worse`` and, where sensor recordings were given,
    ``sensor_*``)."""
    harm = [min(r["jitter_not_worse"], r["bone_sd_not_worse"], r.get("sensor_jitter_not_worse", 1.0),
                r.get("sensor_bone_sd_not_worse", 1.0)) for r in rows]
    pool = [i for i, h in enumerate(harm) if h >= DO_NO_HARM_SHARE] or \
        [i for i, h in enumerate(harm) if h == max(harm)]
    best = min(rows[i]["heldout_error_cm"] for i in pool)
    near = [i for i in pool if rows[i]["heldout_error_cm"] <= best * (1 + TOLERANCE)]
    return min(near, key=lambda i: (not rows[i]["skeleton_fit"], rows[i].get("fit_blend", 0.0)))

#: How the fallback's calibration chooses (the model summaries record it).
FALLBACK_RULE = (f"per joint, among the fallbacks (exponent, reach and knee; the floor; the pass-through, no correction) "
                 f"the one with the lowest error on the primary folds among those that keep the joint at most "
                 f"{TOLERANCE:.1%} above the better of raw and mean-offset in every held-out group of the fallback "
                 f"folds (whole motions, or posture clusters) and in every primary fold (whole people, where the files "
                 f"name them); where none does, the one whose worst group or fold is closest to that floor")


def _per_joint_floor(raw: ErrorStats, floor: ErrorStats) -> dict[str, float]:
    """Per joint, the better of the sensor (``raw``) and the constant offset (``floor``)."""
    r, f = raw.per_joint_cm(), floor.per_joint_cm()
    return {j: min(r.get(j, math.inf), f.get(j, math.inf)) for j in set(r) | set(f)}


def _calibrate_joints(chosen: Candidate, primary: _FoldScores, fb: _FoldScores, how: str,
                      joints: tuple[str, ...], has_gp: set[str]
                      ) -> tuple[dict[str, tuple[float, float, float]], dict[str, Any]]:
    """Per joint, the fallback ``(shrink, reach, knee)`` of :data:`FALLBACK_RULE` for the chosen
    predictor (the closed form is separable by joint, so each joint's error depends on its own
    GP alone), and the table that led to it. The floor a joint is held to in a group or fold is
    the better of the sensor and the constant offset there: the next person's constant offset
    may be unlike the people trained on (REAL UI-PRMD hips), and then the sensor is the floor."""
    same = [c for c in fb.groups if (c.inputs, c.kernel, c.solver) == (chosen.inputs, chosen.kernel, chosen.solver)
            and fb.groups[c] and c in primary.pooled]
    groups = sorted(fb.floor_groups)
    prim = {c: primary.pooled[c].per_joint_cm() for c in same}
    per_group = {c: {g: fb.groups[c][g].per_joint_cm() for g in groups if g in fb.groups[c]} for c in same}
    floor = {g: _per_joint_floor(fb.raw_groups[g], fb.floor_groups[g]) for g in groups}
    # The primary folds (whole people where the files name them) as more held-out groups.
    n_folds = len(primary.floor_folds.get("raw", []))
    fold_floor = [_per_joint_floor(primary.floor_folds["raw"][f], primary.floor_folds["mean-offset"][f])
                  for f in range(n_folds)]
    per_fold = {c: [st.per_joint_cm() for st in primary.folds.get(c, [])] for c in same}
    gates: dict[str, tuple[float, float, float]] = {}
    rows: dict[str, Any] = {}
    picked: dict[str, Candidate] = {}
    for j in joints:
        if j not in has_gp:
            continue
        cands = []
        for c in same:
            ratios = [per_group[c][g][j] / floor[g][j] for g in groups
                      if j in per_group[c].get(g, {}) and 0 < floor[g].get(j, math.inf) < math.inf]
            ratios += [fold[j] / fold_floor[f][j] for f, fold in enumerate(per_fold[c][:n_folds])
                       if j in fold and 0 < fold_floor[f].get(j, math.inf) < math.inf]
            if j in prim[c] and math.isfinite(prim[c][j]):
                cands.append((c, prim[c][j], max(ratios) if ratios else float("nan")))
        if not cands:
            continue
        known = [x for x in cands if math.isfinite(x[2])]
        if not known:                 # the fallback folds have no truth for this joint: the primary's choice
            pick = next((x for x in cands if x[0] == chosen), min(cands, key=lambda x: x[1]))
        else:
            feasible = [x for x in known if x[2] <= 1 + TOLERANCE]
            if feasible:
                best = min(x[1] for x in feasible)
                pick = min((x for x in feasible if x[1] <= best * (1 + TOLERANCE)),
                           key=lambda x: (-x[0].shrink, x[0].reach, -x[0].knee))
            else:
                pick = min(known, key=lambda x: (x[2], -x[0].shrink, x[0].reach, -x[0].knee))
        c, err, worst = pick
        gates[j] = c.gate
        picked[j] = c
        rows[j] = {"shrink": "inf" if math.isinf(c.shrink) else c.shrink, "reach": c.reach, "knee": c.knee,
                   "pass_through": c.gate == PASS_THROUGH, "primary_cm": round(err, 4),
                   "worst_over_floor": round(worst, 4), "feasible": bool(worst <= 1 + TOLERANCE)}
    idx = {j: joints.index(j) for j in picked}
    combo_primary = _joint_errors_of_many({idx[j]: primary.pooled[c] for j, c in picked.items()})
    combo_groups = {g: round(_joint_errors_of_many({idx[j]: fb.groups[c][g] for j, c in picked.items()
                                                     if g in fb.groups[c]}), 4) for g in groups}
    info = {"group_by": how, "groups": len(groups), "floor_cm": fb.floor_pooled.mean_cm,
            "floor_per_group_cm": {g: round(fb.floor_groups[g].mean_cm, 4) for g in groups},
            "per_group_cm": combo_groups, "primary_cm": round(combo_primary, 4),
            "primary_uncalibrated_cm": round(primary.pooled[chosen].mean_cm, 4),
            "joints": rows, "rule": FALLBACK_RULE}
    return gates, info


def _worse_than_raw(chosen: ErrorStats, raw_folds: list[ErrorStats], has_gp: set[str]) -> list[str]:
    """The joints with a GP whose pooled error in ``chosen`` is above the sensor's (``raw_folds``,
    the same held-out folds), in joint order."""
    sums = cast(np.ndarray, sum(st.sums for st in raw_folds))
    counts = cast(np.ndarray, sum(st.counts for st in raw_folds))
    return [j for k, j in enumerate(chosen.joints)
            if j in has_gp and chosen.counts[k] and counts[k]
            and chosen.sums[k] / chosen.counts[k] > sums[k] / counts[k]]


def _joint_errors_of_many(picks: dict[int, ErrorStats]) -> float:
    """The mean error (cm) of a combination: joint ``j``'s errors from ``picks[j]``."""
    sums = sum(float(st.sums[j]) for j, st in picks.items())
    counts = sum(int(st.counts[j]) for j, st in picks.items())
    return 100.0 * sums / counts if counts else float("nan")


@dataclass
class Selection:
    """The outcome: the chosen candidate and everything that led to it."""

    chosen: Candidate
    table: list[dict[str, Any]]
    floors: dict[str, dict[str, Any]]
    groups: int
    folds: list[list[str]]
    group_by: str
    seconds: float
    fold_models: list[Model]           # the chosen candidate's fold models (for --tune)
    split: list[tuple[list[Pair], list[Pair]]]
    floor_joints: dict[str, tuple[float, float]] = dataclasses.field(default_factory=dict)
    energy: dict[str, Any] = dataclasses.field(default_factory=dict)
    energy_table: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    output_table: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    sensor_recordings: list[str] = dataclasses.field(default_factory=list)
    fallback_calibration: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: Per joint ``(shrink, reach, knee)`` where it differs from the chosen candidate's.
    joint_gates: dict[str, tuple[float, float, float]] = dataclasses.field(default_factory=dict)
    #: Where the :data:`ENSEMBLE` is chosen: the (inputs, kernel) of its models, in order.
    members: tuple[tuple[str, str], ...] = ()
    #: The chosen GP scales ``(t1_scale, noise_scale)``, relative to the marginal-likelihood fit
    #: (:data:`SCALE_RULE`), and every scale's row.
    gp_scales: tuple[float, float] = (1.0, 1.0)
    scale_table: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    @property
    def fallback(self) -> tuple[str, ...]:
        """The joints whose correction is the floor (the cross-validation preferred it there)."""
        return tuple(j for j, g in self.joint_gates.items() if math.isinf(g[0]) and g != PASS_THROUGH)

    @property
    def passed_through(self) -> tuple[str, ...]:
        """The joints left uncorrected (:data:`PASS_THROUGH`: even the constant offset did worse
        than the sensor in a held-out group or fold)."""
        return tuple(j for j, g in self.joint_gates.items() if g == PASS_THROUGH)

    def summary(self) -> dict[str, Any]:
        return {"chosen": self.chosen.as_dict(), "ensemble": [list(m) for m in self.members],
                "rule": f"lowest cross-validated mean error; within "
                f"{TOLERANCE:.1%} of it the simplest (closed form, fewer parameters, stronger fallback)",
                "group_by": self.group_by, "groups": self.groups, "folds": self.folds,
                "floor_joints": {j: {"chosen_cm": a, "floor_cm": b} for j, (a, b) in self.floor_joints.items()},
                "energy": {"chosen": self.energy, "table": self.energy_table,
                           "rule": ENERGY_RULE + " (kinect_recon.tune.choose)",
                           "sensor_recordings": self.sensor_recordings},
                "fallback": self.fallback_calibration,
                "joint_gates": {j: {"shrink": "inf" if math.isinf(s) else s, "reach": r, "knee": k}
                                for j, (s, r, k) in self.joint_gates.items()},
                "output": {"skeleton_fit": bool(self.energy.get("skeleton_fit", False)),
                           "fit_blend": self.energy.get("fit_blend", 0.0) if self.energy.get("skeleton_fit") else 1.0,
                           "table": self.output_table, "rule": OUTPUT_RULE},
                "gp_scales": {"chosen": {"t1_scale": self.gp_scales[0], "noise_scale": self.gp_scales[1]},
                              "table": self.scale_table, "rule": SCALE_RULE},
                "table": self.table, "floors": self.floors, "seconds": round(self.seconds, 1)}

    def format(self, top: int = 12) -> str:
        """The cross-validated table as text: floors, the best ``top`` candidates, the choice."""
        nf = len(self.folds)
        head = f"{'candidate':<44}" + "".join(f"{'fold ' + str(i + 1):>9}" for i in range(nf)) + f"{'mean':>9}"
        lines = [f"predictor selection: {nf}-fold cross-validation over {self.groups} "
                 f"{'recordings' if self.group_by == 'recording' else 'groups (' + self.group_by + ')'}, "
                 f"mean joint error (cm) on the held-out folds", head]
        for name, row in self.floors.items():
            lines.append(f"{'floor: ' + name:<44}" + "".join(f"{v:>9.2f}" for v in row["folds_cm"])
                         + f"{row['mean_cm']:>9.2f}")
        ranked = sorted(self.table, key=lambda r: r["mean_cm"])
        for row in ranked[:top]:
            mark = " <- chosen" if row["label"] == self.chosen.label else ""
            lines.append(f"{row['label']:<44}" + "".join(f"{v:>9.2f}" for v in row["folds_cm"])
                         + f"{row['mean_cm']:>9.2f}{mark}")
        if len(ranked) > top:
            lines.append(f"({len(ranked) - top} more candidates in the model's training summary)")
        if self.scale_table:
            lines.append("GP scales (t1 x, noise x; held-out cm, " + self.scale_table[0].get("predictor", "first candidate")
                         + "): " + ", ".join(f"{r['t1_scale']:g}/{r['noise_scale']:g} {r['heldout_error_cm']:.2f}"
                                             for r in self.scale_table)
                         + f"; chosen t1 x {self.gp_scales[0]:g}, noise x {self.gp_scales[1]:g} for every candidate")
        best = ranked[0]
        chosen = next(r for r in self.table if r["label"] == self.chosen.label)
        why = ("the lowest cross-validated error" if chosen is best else
               f"within {TOLERANCE:.1%} of the lowest ({best['mean_cm']:.2f} cm, {best['label']}) and simpler")
        lines.append(f"chosen: {self.chosen.label} ({chosen['mean_cm']:.2f} cm): {why}; "
                     f"floor mean-offset {self.floors['mean-offset']['mean_cm']:.2f} cm")
        if self.members:
            lines.append(f"the ensemble: the mean of the reconstructions of {len(self.members)} models, "
                         + ", ".join(f"{i}/{k}" for i, k in self.members))
        fb = self.fallback_calibration
        if fb.get("skipped"):
            lines.append(f"fallback not calibrated on held-out motions: {fb['skipped']} (chosen on the folds above)")
        elif fb:
            rows = fb["joints"]
            ok = sum(r["feasible"] for r in rows.values())
            groups = ", ".join(f"{g} {v:.2f}/{fb['floor_per_group_cm'][g]:.2f}" for g, v in fb["per_group_cm"].items())
            lines.append(f"fallback calibrated per joint on {fb['groups']} held-out {fb['group_by']} groups "
                         f"(gp/floor cm: {groups}): {ok} of {len(rows)} joints kept within {TOLERANCE:.1%} of the "
                         f"floor (the better of raw and mean-offset) in every group and primary fold; "
                         f"{fb['primary_cm']:.2f} cm on the primary folds ({fb['primary_uncalibrated_cm']:.2f} "
                         f"uncalibrated). Per joint (shrink/reach/knee, or pass-through: no correction): " + ", ".join(
                             f"{j} pass-through" if r.get("pass_through") else
                             f"{j} {r['shrink']}/{r['reach']:g}/{r.get('knee', 1.0):g}" for j, r in rows.items()))
        if self.floor_joints:
            lines.append("per joint, the floor (gate 0) where it cross-validated lower: " + ", ".join(
                f"{j} ({b:.2f} against {a:.2f} cm)" for j, (a, b) in self.floor_joints.items()))
        weights = {k: v for k, v in self.energy.items() if k not in ("skeleton_fit", "fit_blend")}
        if weights:
            row = next(r for r in self.energy_table if all(r[k] == v for k, v in weights.items()))
            lines.append("energy weights, on the same folds: " + ", ".join(f"{k} {v:g}" for k, v in weights.items())
                         + f" ({row['heldout_error_cm']:.2f} cm, jitter {row['heldout_jitter']:.1f} m/s^2, at most "
                         f"the input's on {row.get('jitter_not_worse', float('nan')):.0%} of held-out recordings"
                         + (f" and {row['sensor_not_worse']:.0%} of the {len(self.sensor_recordings)} sensor "
                            f"recordings" if "sensor_not_worse" in row else "")
                         + f": {ENERGY_RULE})")
        if self.output_table:
            def output_name(r: dict[str, Any]) -> str:
                share = r.get("fit_blend", 0.0)
                return "free" if not r["skeleton_fit"] else "fitted" if not share else f"fitted + {share:g} free"

            rows = "; ".join(
                f"{output_name(r)} {r['heldout_error_cm']:.2f} cm, bone-length sd {r['bone_sd_cm']:.2f} cm, "
                f"{r['bone_sd_not_worse']:.0%} / {r['jitter_not_worse']:.0%} of the held-out recordings no worse in "
                f"bone-length sd / jitter"
                + (f" ({r['sensor_bone_sd_not_worse']:.0%} / {r['sensor_jitter_not_worse']:.0%} of the sensor "
                   f"recordings no worse)" if "sensor_bone_sd_not_worse" in r else "")
                for r in self.output_table)
            chosen_row = self.output_table[pick_output(self.output_table)]
            lines.append(f"output, on the same folds: {output_name(chosen_row)}"
                         f"{' (constant bones)' if output_name(chosen_row) == 'fitted' else ''} ({rows}: {OUTPUT_RULE})")
        last = self.fallback_calibration.get("passed_through_last")
        if last:
            lines.append(f"passed through last (the chosen energy and output left them worse than the sensor on the "
                         f"held-out folds): {', '.join(last)}")
        return "\n".join(lines)


def select_predictor(pairs: list[Pair], config: TrainConfig, energy: EnergyConfig | None = None,
                     group_by: str | None = None, paths: dict[str, Any] | None = None,
                     folds: int = FOLDS, trained: tuple[tuple[str, str], ...] = TRAINED,
                     shrinks: tuple[float, ...] = SHRINKS, solvers: tuple[str, ...] = SOLVERS,
                     reaches: tuple[float, ...] = REACHES, knees: tuple[float, ...] = KNEES,
                     fold_fit_frames: int = FOLD_FIT_FRAMES, tune_energy: bool = True,
                     choose_output: bool = True, progress: bool = True, fallback: str = "auto",
                     sensor_recordings: list[tuple[str, Sequence]] | None = None,
                     ensemble: bool = True, scales: tuple[tuple[float, float], ...] = ((1.0, 1.0),),
                     fit_blends: tuple[float, ...] = FIT_BLENDS) -> Selection:
    """Cross-validate every candidate on the training ``pairs`` (module docstring);
    ``sensor_recordings``: ``(name, sequence)`` of recordings without ground truth from the sensor
    the model is for, of the pairs' joint set, for the energy's do-no-harm rule (at most
    :data:`kinect_recon.tune.SENSOR_FRAMES` frames of them, :func:`kinect_recon.tune.sensor_sample`;
    the summary names those used). ``ensemble``: score :data:`ENSEMBLE` too (with two or more
    ``trained``). ``scales``: the GP scales tried first (``train --tune-gp``: :data:`GP_SCALES`,
    :data:`SCALE_RULE`); one (the default) or none: the marginal-likelihood fit as it is.
    ``fit_blends``: the skeleton fits the output stage tries beside the free output
    (:data:`FIT_BLENDS`; ``(0.0,)``: the fit alone)."""
    from ..evaluation.baselines.mean_offset import make_mean_offset
    from ..method.engine import Reconstructor

    t_start = _time.perf_counter()
    energy = energy or EnergyConfig()
    sensor = list(sensor_recordings or [])
    skeleton_name = pairs[0].kinect.skeleton.name if pairs else None
    wrong = [(name, seq.skeleton.name) for name, seq in sensor if seq.skeleton.name != skeleton_name]
    if wrong:
        raise KinectReconError(f"sensor recordings must have the training pairs' joint set ({skeleton_name}); "
                               f"{wrong[0][0]} has {wrong[0][1]}"
                               + (f" (and {len(wrong) - 1} more)" if len(wrong) > 1 else ""))
    if sensor and not tune_energy:
        raise KinectReconError("sensor recordings are used by the energy choice; it is off (tune_energy=False)")
    sensor = sensor_sample(sensor, config.seed)
    keys = group_keys(pairs, group_by or "auto", paths)
    if len(set(keys)) < 2:
        raise KinectReconError(f"predictor selection needs at least 2 groups of training recordings to "
                               f"hold one out; got {len(set(keys))} (train on more recordings, or "
                               f"--select none for the paper's configuration)")
    split = grouped_folds(pairs, keys, folds, config.seed)
    joints = pairs[0].kinect.skeleton.joints
    group_how = auto_group(pairs, paths) if group_by in (None, "auto") else group_by
    if fallback not in FALLBACK_MODES:
        raise KinectReconError(f"--fallback {fallback!r}: expected one of {', '.join(FALLBACK_MODES)}")
    fb_how, fb_keys = fallback_keys(pairs, group_how or "recording", folds, config.seed, paths)
    fb_split = split if fb_keys == keys else grouped_folds(pairs, fb_keys, folds, config.seed)
    # fallback "none", or too few groups: the shrink and the per-joint floors from the primary folds
    calibrate = fallback == "auto" and len(set(fb_keys)) >= MIN_FALLBACK_GROUPS
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(trained) * len(split) + (len(fb_split) if calibrate and fb_split is not split else 0),
                   desc="selecting predictor (fold models)", unit="model")
    key_of = {id(p): k for p, k in zip(pairs, keys)}
    plain = [(s, 1.0, 1.0) for s in shrinks]
    first, rest_solvers = solvers[:1], solvers[1:]
    members = tuple(t for t in trained if t != ENSEMBLE)
    scored = (*members, ENSEMBLE) if ensemble and len(members) >= 2 else members
    # The GP scales first, on the first candidate's fold models; every fold model from then on,
    # and the final model, has its hyper-parameters scaled so (TrainConfig.t1_scale, noise_scale).
    scale_table: list[dict[str, Any]]
    pretrained: dict[tuple[str, str], list[Model]] | None
    scale, scale_table, pretrained = (1.0, 1.0), [], None
    if len(scales) > 1 and members:
        if bar is not None:
            bar.set_description("selecting predictor (GP scales)")
        scale, scale_table, at_scale = _choose_scales(split, config, energy, members[0], scales, fold_fit_frames)
        config = dataclasses.replace(config, t1_scale=config.t1_scale * scale[0],
                                     noise_scale=config.noise_scale * scale[1])
        pretrained = {members[0]: at_scale}
        if bar is not None:
            bar.set_description("selecting predictor (fold models)")
    primary = _fold_scores(split, key_of, config, energy, scored, plain, first, fold_fit_frames, joints, bar,
                           pretrained=pretrained)
    scores, pooled_stats, chosen_models = primary.scores, primary.pooled, primary.models
    if rest_solvers:
        # The other solvers (Gauss-Newton: several times the closed form's cost with coupled
        # posture inputs, and no gate sharing) refine the best single predictor of the first
        # solver, on its fold models, with its fallback exponent and the fallback's neighbours.
        lead = min((c for c in scores if (c.inputs, c.kernel) != ENSEMBLE),
                   key=lambda c: (_pooled_by(split, scores[c]), candidate_order(c)))
        _fold_scores(split, key_of, config, energy, ((lead.inputs, lead.kernel),), _refine_gates(lead.shrink, shrinks),
                     rest_solvers, fold_fit_frames, joints, None, out=primary)

    def pooled(v: list[float]) -> float:
        return _pooled_by(split, v)

    floors = {k: {"folds_cm": [round(x, 4) for x in v], "mean_cm": pooled(v)} for k, v in primary.floors.items()}
    best = min(pooled(v) for v in scores.values())
    near = [c for c, v in scores.items() if pooled(v) <= best * (1 + TOLERANCE)]
    chosen = min(near, key=candidate_order)
    # The fallback, calibrated where the GP meets what it never saw: the chosen predictor's fold
    # models on folds that hold out whole motions (or posture clusters), every gate scored per
    # held-out group against the floor and on the primary folds; chosen per joint below.
    calibration: dict[str, Any] = {} if calibrate or fallback == "none" else {
        "skipped": f"{len(set(fb_keys))} {fb_how} groups; the calibration needs {MIN_FALLBACK_GROUPS}"}
    fb: _FoldScores | None = None
    if calibrate:
        gates = calibration_gates(chosen.shrink, shrinks, reaches, knees)
        extra = [g for g in gates if g[1:] != (1.0, 1.0)]
        lead_only: tuple[tuple[str, str], ...] = ((chosen.inputs, chosen.kernel),)
        fit_only: tuple[tuple[str, str], ...] = ()
        if lead_only == (ENSEMBLE,):      # every member is trained on the fallback folds, the ensemble scored
            lead_only, fit_only = (*members, ENSEMBLE), members
            if bar is not None and fb_split is not split:
                bar.total += (len(members) - 1) * len(fb_split)
                bar.refresh()
        if extra:     # the chosen predictor's fold models on the primary folds, with the shorter reaches
            _fold_scores(split, key_of, config, energy, ((chosen.inputs, chosen.kernel),), extra, (chosen.solver,),
                         fold_fit_frames, joints, None, out=primary)
        if fb_split is split:
            fb = primary
        else:
            fb = _fold_scores(fb_split, {id(p): k for p, k in zip(pairs, fb_keys)}, config, energy, lead_only,
                              gates, (chosen.solver,), fold_fit_frames, joints, bar, unscored=fit_only)
    if bar is not None:
        bar.close()
    table = [{**c.as_dict(), "label": c.label, "folds_cm": [round(v, 4) for v in v_], "mean_cm": pooled(v_)}
             for c, v_ in scores.items()]
    has_gp = {joints[j] for j, gp in enumerate(chosen_models[(chosen.inputs, chosen.kernel)][0].gps)
              if gp is not None}
    floor_cand = dataclasses.replace(chosen, shrink=math.inf, reach=1.0, knee=1.0)
    joint_gates: dict[str, tuple[float, float, float]] = {}
    if fb is not None:
        # Per joint, the fallback calibrated where the GP meets what it never saw (above).
        joint_gates, calibration = _calibrate_joints(chosen, primary, fb, fb_how, joints, has_gp)
    elif floor_cand in pooled_stats and not math.isinf(chosen.shrink):
        # No fallback folds: per joint (the closed form is separable by joint), the floor where the
        # pooled held-out error of the chosen predictor with gate 0 is lower by more than the tolerance.
        mine, floor = pooled_stats[chosen].per_joint_cm(), pooled_stats[floor_cand].per_joint_cm()
        joint_gates = {j: (math.inf, 1.0, 1.0) for j in joints
                       if j in has_gp and j in mine and j in floor and floor[j] < mine[j] * (1 - TOLERANCE)}
    floor_joints = {j: (round(pooled_stats[chosen].per_joint_cm().get(j, float("nan")), 4),
                        round(pooled_stats[floor_cand].per_joint_cm().get(j, float("nan")), 4)
                        if floor_cand in pooled_stats else float("nan"))
                    for j, g in joint_gates.items()
                    if math.isinf(g[0]) and g != PASS_THROUGH and not math.isinf(chosen.shrink)}
    fold_models = [with_gates(with_shrink(m, *chosen.gate), joint_gates) for m in
                   chosen_models[(chosen.inputs, chosen.kernel)]]
    fold_models = [dataclasses.replace(m, energy=m.energy.replace(**SOLVER_OPTIONS[chosen.solver])) for m in fold_models]
    energy_choice: dict[str, Any] = {}
    energy_table: list[dict[str, Any]] = []
    stage_bar = None
    if progress and (tune_energy or choose_output):
        from tqdm import tqdm

        from ..evaluation.baselines.tuning import candidates
        stage_bar = tqdm(total=len(split) * (len(candidates(GRID)) * tune_energy
                                             + (1 + len(fit_blends)) * choose_output),
                         desc="selecting energy and output (fold model x setting)", unit="run")
    if tune_energy:
        from .tune import cross_validate
        energy_choice, energy_table = cross_validate(pairs, config, base=energy, progress=False,
                                                     models=fold_models, split=split,
                                                     sensor_recordings=[seq for _, seq in sensor], bar=stage_bar)
    output_table: list[dict[str, Any]] = []
    if choose_output:
        # The output stage, on the same folds: free positions, or the constant-bone skeleton fit
        # (offline over each held-out recording, as reconstruct gives it), alone or with some of
        # the free positions mixed back in. Constant bones are what an animation needs, so
        # within the tolerance of the lowest error the most constant bones win (pick_output).
        # Do no harm first: an output that leaves fewer than DO_NO_HARM_SHARE of the held-out
        # recordings (their sensor side) or of the sensor recordings without ground truth no
        # worse in bone-length variation and jitter is out where the other does better (REAL MSR
        # Action3D: the free output of a model trained on REAL UI-PRMD made the bones of every
        # recording vary 3x as much, the fit of none; REAL KERAAL, the same with Kinect v2).
        cands = [{**energy_choice, "skeleton_fit": False}] + [
            {**energy_choice, "skeleton_fit": True, "fit_blend": share} for share in fit_blends]
        errs: list[ErrorStats] = []
        for cand, (err, smooth, not_worse) in zip(cands, score_candidates(fold_models, [held for _, held in split],
                                                                          cands, bones=True, bar=stage_bar)):
            errs.append(err)
            output_table.append({"skeleton_fit": cand["skeleton_fit"], "fit_blend": cand.get("fit_blend", 1.0),
                                 "heldout_error_cm": err.mean_cm,
                                 "heldout_jitter": smooth.jitter, "bone_sd_cm": smooth.bone_sd_cm,
                                 "jitter_not_worse": not_worse["jitter"], "bone_sd_not_worse": not_worse["bone_sd"]})
        if sensor:
            for row, sh in zip(output_table, sensor_shares(fold_models, [seq for _, seq in sensor], cands)):
                row.update({"sensor_jitter_not_worse": sh["jitter"], "sensor_bone_sd_not_worse": sh["bone_sd"]})
        pick = pick_output(output_table)
        energy_choice = {**energy_choice, "skeleton_fit": bool(output_table[pick]["skeleton_fit"])}
        if output_table[pick]["skeleton_fit"]:
            energy_choice["fit_blend"] = output_table[pick]["fit_blend"]
        # Do no harm, last: the energy and output were chosen on the mean over the joints, so a
        # joint the chosen settings leave worse than the sensor on the held-out folds (pooled) is
        # passed through (REAL UI-PRMD: the strong temporal term made the floor of the root lag
        # it, 4.003 against the sensor's 4.001 cm on two people never seen).
        harmed = _worse_than_raw(errs[pick], primary.floor_folds["raw"], has_gp)
        for j in harmed:
            joint_gates[j] = PASS_THROUGH
            floor_joints.pop(j, None)      # no longer held at the floor
        if harmed:
            calibration = {**calibration, "passed_through_last": harmed}
    if stage_bar is not None:
        stage_bar.close()
    return Selection(chosen=chosen, table=table, floors=floors, groups=len(set(keys)), floor_joints=floor_joints,
                     members=members if (chosen.inputs, chosen.kernel) == ENSEMBLE else (),
                     fallback_calibration=calibration, joint_gates=joint_gates,
                     energy=energy_choice, energy_table=energy_table, output_table=output_table,
                     sensor_recordings=[name for name, _ in sensor],
                     folds=[sorted({k for p, k in zip(pairs, keys) if any(p is h for h in held)}) for _, held in split],
                     group_by=group_how or "recording", seconds=_time.perf_counter() - t_start,
                     fold_models=fold_models, split=split, gp_scales=scale, scale_table=scale_table)


def selected_config(config: TrainConfig, selection: Selection) -> tuple[TrainConfig, dict[str, Any]]:
    """The training config and the energy options of the chosen candidate."""
    c = selection.chosen
    inputs, kernel = selection.members[0] if selection.members else (c.inputs, c.kernel)
    return (dataclasses.replace(config, inputs=inputs, kernel=kernel, ensemble=selection.members,
                                smooth_copies=config.smooth_copies if selection.members else (),
                                t1_scale=config.t1_scale * selection.gp_scales[0],
                                noise_scale=config.noise_scale * selection.gp_scales[1],
                                shrink=c.shrink, reach=c.reach,
                                knee=c.knee, joint_gates=tuple((j, *g) for j, g in selection.joint_gates.items())),
            {**SOLVER_OPTIONS[c.solver], **selection.energy})
