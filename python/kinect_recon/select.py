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
  solver (closed form, Gauss-Newton).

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
online, :class:`kinect_recon.skeleton_fit.OutputFit`), the fit unless it is more than :data:`TOLERANCE` less accurate
(constant bones are what animation needs, and a real sensor's bones hardly vary: the free
correction made them vary 4x as much on REAL MSR Action3D). The floors ``raw`` and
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
from typing import Any, Callable

import numpy as np

from .errors import KinectReconError
from .evaluate import ErrorStats, joint_errors
from .io import Pair
from .model import Model
from .options import EnergyConfig
from .sequence import Sequence
from .train import TrainConfig, train_model
from .tune import ENERGY_RULE, sensor_sample

#: (inputs, kernel) candidates that need a fold model each, simplest first.
TRAINED: tuple[tuple[str, str], ...] = (("neighbours", "iso"), ("neighbours", "ard"), ("extended", "ard"),
                                        ("posture", "iso"), ("posture", "ard"))
#: Fallback exponents tried on every fold model (all > 0: the floor holds by construction);
#: ``inf`` is the floor itself (the gate is 0: the mean training offset under the energy).
SHRINKS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, math.inf)
SOLVERS: tuple[str, ...] = ("closed", "gauss-newton")
#: The energy options of each solver candidate: the Gauss-Newton one is the paper's coupled
#: variant (GP inputs from the estimate); uncoupled, it is the closed form exactly.
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {"closed": {"solver": "closed"},
                                            "gauss-newton": {"solver": "gauss-newton", "coupled_inputs": True}}
TOLERANCE = 0.005        # relative score difference within which the simpler candidate wins
#: Frames per joint for the fold models' hyper-parameters (the final model uses the config's):
#: a quarter of the default 2000 makes a fold model 2-3x cheaper (REAL KERAAL, one fold model on
#: the shared machine: posture/ARD 104 -> 36 s, neighbours/iso 9.8 -> 5.4 s); the folds only rank.
FOLD_FIT_FRAMES = 500
FOLDS = 3
SELECT_MODES = ("auto", "none")


@dataclass(frozen=True)
class Candidate:
    inputs: str
    kernel: str
    shrink: float
    solver: str

    @property
    def label(self) -> str:
        return f"{self.inputs}/{self.kernel}/shrink {self.shrink:g}/{self.solver}"

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["shrink"] = "inf" if math.isinf(self.shrink) else self.shrink   # JSON has no infinity
        return d


def candidate_order(c: Candidate) -> tuple[int, int, float]:
    """Simplest first: the closed form, then fewer trained parameters, then a stronger fallback
    (the floor itself, ``shrink`` inf, the simplest of all)."""
    return (SOLVERS.index(c.solver), TRAINED.index((c.inputs, c.kernel)), -c.shrink)


def _comment_value(path: Any, key: str) -> str | None:
    from .report import _comment_lines

    for line in _comment_lines(path):
        if line.lower().startswith(f"{key}:"):
            return line.split(":", 1)[1].strip() or None
    return None


def group_keys(pairs: list[Pair], group_by: str | None, paths: dict[str, Any] | None = None) -> list[str]:
    """The group of every pair: its own name (``None``), its ``# motion:`` comment (``"motion"``,
    ``paths`` maps a pair's name to its sensor file), or a regular expression's first group (or
    whole match) in its name (the first group that took part, for alternatives). A pair the rule
    does not place is an error naming it."""
    if group_by is None:
        return [p.name for p in pairs]
    if group_by == "motion":
        keys = []
        for p in pairs:
            value = _comment_value(paths[p.name], "motion") if paths and p.name in paths else None
            if value is None:
                raise KinectReconError(f"--group-by motion: pair {p.name!r} has no '# motion: NAME' comment "
                                       f"(or use --group-by REGEX on the pair names)")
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


def with_shrink(model: Model, shrink: float) -> Model:
    """``model`` with every GP's fallback exponent set to ``shrink`` (nothing is refitted)."""
    gps = [None if gp is None else dataclasses.replace(gp, shrink=shrink) for gp in model.gps]
    return dataclasses.replace(model, gps=gps)


def with_floor(model: Model, joints: tuple[str, ...]) -> Model:
    """``model`` with the GPs of ``joints`` set to the floor (gate 0: their mean is the prior)."""
    names = model.skeleton.joints
    gps = [gp if gp is None or names[j] not in joints else dataclasses.replace(gp, shrink=math.inf)
           for j, gp in enumerate(model.gps)]
    return dataclasses.replace(model, gps=gps)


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

    @property
    def fallback(self) -> tuple[str, ...]:
        """The joints whose correction is the floor (the cross-validation preferred it there)."""
        return tuple(self.floor_joints)

    def summary(self) -> dict[str, Any]:
        return {"chosen": self.chosen.as_dict(), "rule": f"lowest cross-validated mean error; within "
                f"{TOLERANCE:.1%} of it the simplest (closed form, fewer parameters, stronger fallback)",
                "group_by": self.group_by, "groups": self.groups, "folds": self.folds,
                "floor_joints": {j: {"chosen_cm": a, "floor_cm": b} for j, (a, b) in self.floor_joints.items()},
                "energy": {"chosen": self.energy, "table": self.energy_table,
                           "rule": ENERGY_RULE + " (kinect_recon.tune.choose)",
                           "sensor_recordings": self.sensor_recordings},
                "output": {"skeleton_fit": bool(self.energy.get("skeleton_fit", False)), "table": self.output_table,
                           "rule": f"the skeleton fit (constant bones) unless it is more than {TOLERANCE:.1%} "
                                   f"less accurate than the free output"},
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
        best = ranked[0]
        chosen = next(r for r in self.table if r["label"] == self.chosen.label)
        why = ("the lowest cross-validated error" if chosen is best else
               f"within {TOLERANCE:.1%} of the lowest ({best['mean_cm']:.2f} cm, {best['label']}) and simpler")
        lines.append(f"chosen: {self.chosen.label} ({chosen['mean_cm']:.2f} cm): {why}; "
                     f"floor mean-offset {self.floors['mean-offset']['mean_cm']:.2f} cm")
        if self.floor_joints:
            lines.append("per joint, the floor (gate 0) where it cross-validated lower: " + ", ".join(
                f"{j} ({b:.2f} against {a:.2f} cm)" for j, (a, b) in self.floor_joints.items()))
        weights = {k: v for k, v in self.energy.items() if k != "skeleton_fit"}
        if weights:
            row = next(r for r in self.energy_table if all(r[k] == v for k, v in weights.items()))
            lines.append("energy weights, on the same folds: " + ", ".join(f"{k} {v:g}" for k, v in weights.items())
                         + f" ({row['heldout_error_cm']:.2f} cm, jitter {row['heldout_jitter']:.1f} m/s^2, at most "
                         f"the input's on {row.get('jitter_not_worse', float('nan')):.0%} of held-out recordings"
                         + (f" and {row['sensor_not_worse']:.0%} of the {len(self.sensor_recordings)} sensor "
                            f"recordings" if "sensor_not_worse" in row else "")
                         + f": {ENERGY_RULE})")
        if len(self.output_table) == 2:
            free, fit = self.output_table
            lines.append(f"output, on the same folds: {'skeleton fit (constant bones)' if self.energy.get('skeleton_fit') else 'free'}"
                         f" (free {free['heldout_error_cm']:.2f} cm, bone-length sd {free['bone_sd_cm']:.2f} cm; fitted "
                         f"{fit['heldout_error_cm']:.2f} cm, bone-length sd {fit['bone_sd_cm']:.2f} cm: the fit unless "
                         f"more than {TOLERANCE:.1%} less accurate)")
        return "\n".join(lines)


def select_predictor(pairs: list[Pair], config: TrainConfig, energy: EnergyConfig | None = None,
                     group_by: str | None = None, paths: dict[str, Any] | None = None,
                     folds: int = FOLDS, trained: tuple[tuple[str, str], ...] = TRAINED,
                     shrinks: tuple[float, ...] = SHRINKS, solvers: tuple[str, ...] = SOLVERS,
                     fold_fit_frames: int = FOLD_FIT_FRAMES, tune_energy: bool = True,
                     choose_output: bool = True, progress: bool = True,
                     sensor_recordings: list[tuple[str, Sequence]] | None = None) -> Selection:
    """Cross-validate every candidate on the training ``pairs`` (module docstring);
    ``sensor_recordings``: ``(name, sequence)`` of recordings without ground truth from the sensor
    the model is for, of the pairs' joint set, for the energy's do-no-harm rule (at most
    :data:`kinect_recon.tune.SENSOR_FRAMES` frames of them, :func:`kinect_recon.tune.sensor_sample`;
    the summary names those used)."""
    from .baselines.mean_offset import make_mean_offset
    from .engine import Reconstructor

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
    keys = group_keys(pairs, group_by, paths)
    if len(set(keys)) < 2:
        raise KinectReconError(f"predictor selection needs at least 2 groups of training recordings to "
                               f"hold one out; got {len(set(keys))} (train on more recordings, or "
                               f"--select none for the paper's configuration)")
    split = grouped_folds(pairs, keys, folds, config.seed)
    joints = pairs[0].kinect.skeleton.joints
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(trained) * len(split), desc="selecting predictor (fold models)", unit="model")
    scores: dict[Candidate, list[float]] = {}
    pooled_stats: dict[Candidate, ErrorStats] = {}
    floor_scores: dict[str, list[float]] = {"raw": [], "mean-offset": []}
    chosen_models: dict[tuple[str, str], list[Model]] = {t: [] for t in trained}
    for rest, held in split:
        floor_model: Model | None = None
        for inputs, kernel in trained:
            cfg = dataclasses.replace(config, inputs=inputs, kernel=kernel, shrink=0.0,
                                      fit_frames=min(config.fit_frames, fold_fit_frames))
            model = train_model(rest, cfg, energy=energy, progress=False)
            chosen_models[(inputs, kernel)].append(model)
            floor_model = floor_model or model
            for shrink in shrinks:
                shrunk = with_shrink(model, shrink)
                for solver in solvers:
                    def run(pair: Pair, m: Model = shrunk, s: str = solver) -> np.ndarray:
                        k = pair.kinect
                        return Reconstructor(m, **SOLVER_OPTIONS[s]).run(k.positions, k.states, k.time)
                    cand = Candidate(inputs, kernel, shrink, solver)
                    pool = pooled_stats.setdefault(cand, ErrorStats(joints))
                    scores.setdefault(cand, []).append(_errors(run, held, joints, pool).mean_cm)
            if bar is not None:
                bar.update(1)
        assert floor_model is not None
        mean_offset = make_mean_offset(floor_model)
        floor_scores["raw"].append(_errors(lambda p: p.kinect.positions, held, joints).mean_cm)
        floor_scores["mean-offset"].append(_errors(lambda p: mean_offset(p.kinect), held, joints).mean_cm)
    if bar is not None:
        bar.close()
    weights = np.array([sum(p.kinect.n_frames for p in held) for _, held in split], dtype=float)

    def pooled(v: list[float]) -> float:
        ok = np.isfinite(v)
        return float(np.average(np.asarray(v)[ok], weights=weights[ok])) if ok.any() else float("nan")

    table = [{**c.as_dict(), "label": c.label, "folds_cm": [round(v, 4) for v in v_], "mean_cm": pooled(v_)}
             for c, v_ in scores.items()]
    floors = {k: {"folds_cm": [round(x, 4) for x in v], "mean_cm": pooled(v)} for k, v in floor_scores.items()}
    best = min(r["mean_cm"] for r in table)
    near = [c for c, v in scores.items() if pooled(v) <= best * (1 + TOLERANCE)]
    chosen = min(near, key=candidate_order)
    # Per joint (the closed form is separable by joint), the floor where the pooled held-out error
    # of the chosen predictor with gate 0 is lower by more than the tolerance.
    floor_joints: dict[str, tuple[float, float]] = {}
    floor_cand = dataclasses.replace(chosen, shrink=math.inf)
    if floor_cand in pooled_stats and not math.isinf(chosen.shrink):
        mine, floor = pooled_stats[chosen].per_joint_cm(), pooled_stats[floor_cand].per_joint_cm()
        has_gp = {joints[j] for j, gp in enumerate(chosen_models[(chosen.inputs, chosen.kernel)][0].gps)
                  if gp is not None}
        floor_joints = {j: (round(mine[j], 4), round(floor[j], 4)) for j in joints
                        if j in has_gp and j in mine and j in floor and floor[j] < mine[j] * (1 - TOLERANCE)}
    fold_models = [with_floor(with_shrink(m, chosen.shrink), tuple(floor_joints)) for m in
                   chosen_models[(chosen.inputs, chosen.kernel)]]
    fold_models = [dataclasses.replace(m, energy=m.energy.replace(**SOLVER_OPTIONS[chosen.solver])) for m in fold_models]
    energy_choice: dict[str, Any] = {}
    energy_table: list[dict[str, Any]] = []
    if tune_energy:
        from .tune import cross_validate
        energy_choice, energy_table = cross_validate(pairs, config, base=energy, progress=False,
                                                     models=fold_models, split=split,
                                                     sensor_recordings=[seq for _, seq in sensor])
    output_table: list[dict[str, Any]] = []
    if choose_output:
        # The output stage, on the same folds: free positions, or the constant-bone skeleton fit
        # (offline over each held-out recording, as reconstruct gives it). Constant bones are
        # what an animation needs, so the fit wins unless it costs more than the tolerance.
        from .tune import _score
        cands = [{**energy_choice, "skeleton_fit": fit} for fit in (False, True)]
        for cand, (err, smooth, not_worse) in zip(cands, _score(fold_models, [held for _, held in split], cands)):
            output_table.append({"skeleton_fit": cand["skeleton_fit"], "heldout_error_cm": err.mean_cm,
                                 "heldout_jitter": smooth.jitter, "bone_sd_cm": smooth.bone_sd_cm,
                                 "jitter_not_worse": not_worse})
        free, fit = output_table
        energy_choice = {**energy_choice, "skeleton_fit":
                         bool(fit["heldout_error_cm"] <= free["heldout_error_cm"] * (1 + TOLERANCE))}
    return Selection(chosen=chosen, table=table, floors=floors, groups=len(set(keys)), floor_joints=floor_joints,
                     energy=energy_choice, energy_table=energy_table, output_table=output_table,
                     sensor_recordings=[name for name, _ in sensor],
                     folds=[sorted({k for p, k in zip(pairs, keys) if any(p is h for h in held)}) for _, held in split],
                     group_by=group_by or "recording", seconds=_time.perf_counter() - t_start,
                     fold_models=fold_models, split=split)


def selected_config(config: TrainConfig, selection: Selection) -> tuple[TrainConfig, dict[str, Any]]:
    """The training config and the energy options of the chosen candidate."""
    c = selection.chosen
    return (dataclasses.replace(config, inputs=c.inputs, kernel=c.kernel, shrink=c.shrink,
                                floor_joints=selection.fallback), {**SOLVER_OPTIONS[c.solver], **selection.energy})
