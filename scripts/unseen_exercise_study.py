"""Can anything chosen inside ``train`` keep REAL KERAAL's unseen exercises at the floor?

    python scripts/unseen_exercise_study.py [--json FILE]      (about 7 min on 2 cores)

An exploration, not a benchmark of the shipped method (that is ``scripts/benchmark_keraal.py``).
KERAAL has one person and three exercises (CTK, ELK, RTK); the benchmark's leave-one-exercise-out
protocol trains on two and tests on the third, and the default model is above ``mean-offset`` on
CTK and ELK. Two levers are measured per protocol (the held-out repetition C-2, and each exercise
left out), every one fitted on the training recordings only:

1. **Every predictor** (``neighbours/iso`` ... ``posture/ard``, ``select.TRAINED``) with the
   default energy and the fallback exponent 0.25, against ``mean-offset`` on the test
   recordings. Does any input or kernel extrapolate to an exercise it never saw?
2. **A recording-level novelty gate.** Per frame, the model's novelty (:mod:`kinect_recon.
   novelty`, the mean relative variance of the GPs) is smoothed causally (exponential, time
   constant :data:`TAU` s). The highest smoothed novelty that the selection's primary folds
   scored on their held-out recordings is the range cross-validation has covered, ``lo``. Above
   it, the output blends toward ``mean-offset``'s: weight ``clip((f lo - e) / (f lo - lo), 0, 1)``
   on the gp output for the ramps ``f`` of :data:`RAMPS` (``hard``: a switch at ``lo``). The ramp
   is chosen where it could be in ``train``: on folds that hold out each training exercise in
   turn (one fold model per exercise, 500 fit frames), the lowest pooled error. The blend is of
   the two methods' outputs, after the solve (an approximation of the gate inside the energy).

Every figure is REAL data. The test recordings choose nothing: the rows marked "chosen" use the
ramp the exercise folds picked; the other test rows are shown to say how far the lever could go.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "scripts"))

from benchmark_keraal import exercise_of, protocols  # noqa: E402
from keraal_pairs import keraal_pairs  # noqa: E402

from kinect_recon.evaluate import ErrorStats, evaluate_methods, joint_errors  # noqa: E402
from kinect_recon.io import Pair  # noqa: E402
from kinect_recon.methods import make_method  # noqa: E402
from kinect_recon.model import Model  # noqa: E402
from kinect_recon.novelty import novelty  # noqa: E402
from kinect_recon.options import EnergyConfig  # noqa: E402
from kinect_recon.select import TRAINED, select_predictor, selected_config  # noqa: E402
from kinect_recon.train import TrainConfig, train_model  # noqa: E402

TAU = 1.0                 # s, the smoothing of the per-frame novelty
#: The ramps above the covered range: the gp weight falls from 1 at ``lo`` to 0 at ``f lo``.
RAMPS: dict[str, float | None] = {"none": None, "2": 2.0, "1.5": 1.5, "1.25": 1.25, "hard": 1.0 + 1e-9}
FOLD_FIT_FRAMES = 500


def smoothed(values: np.ndarray, times: np.ndarray, tau: float = TAU) -> np.ndarray:
    """Causal exponential smoothing of ``values`` (NaN frames keep the last value; NaN before
    the first finite one)."""
    out = np.full(values.shape, np.nan)
    s, last = math.nan, 0.0
    for i, (x, t) in enumerate(zip(values, times)):
        if np.isfinite(x):
            s = x if not np.isfinite(s) else s + (1.0 - math.exp(-(t - last) / tau)) * (x - s)
            last = t
        out[i] = s
    return out


def blend_errors(model: Model, held: list[Pair], lo: float,
                 stats: dict[str, ErrorStats] | None = None) -> dict[str, ErrorStats]:
    """Per ramp (and the floor alone), the errors on ``held`` of the gp output blended toward
    ``mean-offset``'s above the covered range ``lo`` (added to ``stats`` where given)."""
    gp, floor = make_method("gp", model), make_method("mean-offset", model)
    joints = held[0].kinect.skeleton.joints
    stats = stats if stats is not None else {k: ErrorStats(joints) for k in (*RAMPS, "mean-offset")}
    for p in held:
        a, b = gp(p.kinect), floor(p.kinect)
        e = np.nan_to_num(smoothed(novelty(model, p.kinect), p.kinect.time), nan=0.0)
        for k, f in RAMPS.items():
            w = np.ones_like(e) if f is None else np.clip((f * lo - e) / (f * lo - lo), 0.0, 1.0)
            stats[k].add(joint_errors(w[:, None, None] * a + (1 - w[:, None, None]) * b, p.mocap), p.kinect.states)
        stats["mean-offset"].add(joint_errors(b, p.mocap), p.kinect.states)
    return stats


def predictors(train: list[Pair], test: list[Pair]) -> dict[str, float]:
    """Every trained candidate of the selection, default energy, fallback 0.25, on ``test``."""
    methods = {}
    for inputs, kernel in TRAINED:
        model = train_model(train, TrainConfig(inputs=inputs, kernel=kernel, shrink=0.25), energy=EnergyConfig(),
                            progress=False)
        methods[f"{inputs}/{kernel}"] = make_method("gp", model)
    methods["mean-offset"] = make_method("mean-offset", model)
    overall, _ = evaluate_methods(test, methods)
    return {k: round(s.mean_cm, 3) for k, s in overall.items()}


def novelty_gate(train: list[Pair], test: list[Pair]) -> dict[str, Any]:
    """Lever 2 of the module docstring for one protocol."""
    sel = select_predictor(train, TrainConfig(), progress=False)
    config, options = selected_config(TrainConfig(), sel)
    energy = EnergyConfig().replace(**options)
    model = train_model(train, config, energy=energy, progress=False)
    covered = np.concatenate([smoothed(novelty(fm, p.kinect), p.kinect.time)
                              for fm, (_, held) in zip(sel.fold_models, sel.split) for p in held])
    lo = float(np.nanmax(covered))
    folds = {k: ErrorStats(train[0].kinect.skeleton.joints) for k in (*RAMPS, "mean-offset")}
    for ex in sorted({exercise_of(p.name) for p in train}):
        rest = [p for p in train if exercise_of(p.name) != ex]
        fold_model = train_model(rest, dataclasses.replace(config, fit_frames=FOLD_FIT_FRAMES), energy=energy,
                                 progress=False)
        blend_errors(fold_model, [p for p in train if exercise_of(p.name) == ex], lo, folds)
    chosen = min(RAMPS, key=lambda k: folds[k].mean_cm)
    test_stats = blend_errors(model, test, lo)
    return {"selected": sel.chosen.label, "covered_novelty": round(lo, 4), "chosen_ramp": chosen,
            "exercise_folds_cm": {k: round(s.mean_cm, 3) for k, s in folds.items()},
            "test_cm": {k: round(s.mean_cm, 3) for k, s in test_stats.items()}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the figures to FILE")
    args = ap.parse_args()
    shared = ROOT.parent / "shared" / "data"
    if not (shared / "keraal").is_dir():
        sys.exit(f"error: no KERAAL data under {shared / 'keraal'}")
    pairs = keraal_pairs(shared)
    results: dict[str, Any] = {}
    print("REAL KERAAL; mean joint error over the 9 joints with ground truth, cm")
    for name, (train, test) in protocols(pairs).items():
        row: dict[str, Any] = {"predictors_cm": predictors(train, test) if name.startswith("unseen") else None}
        row.update(novelty_gate(train, test))
        results[name] = row
        print(f"\n{name} (selected: {row['selected']}; covered smoothed novelty {row['covered_novelty']:.3f})")
        if row["predictors_cm"]:
            print("  predictors, fallback 0.25: " + ", ".join(f"{k} {v:.2f}" for k, v in row["predictors_cm"].items()))
        for what, key in (("exercise folds (training side)", "exercise_folds_cm"), ("test", "test_cm")):
            print(f"  novelty gate, {what}: " + ", ".join(
                f"{k} {v:.2f}" + (" (chosen)" if k == row["chosen_ramp"] else "") for k, v in row[key].items()))
        sys.stdout.flush()
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
