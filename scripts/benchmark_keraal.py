"""The real benchmark: KERAAL group 3 (REAL Kinect v2 + Vicon), every method side by side.

    python scripts/benchmark_keraal.py [--json FILE] [--no-baselines] [--select none]
                                       [--tune [--tune-gp] [--tune-inputs]] [--smooth-copies]

Pairs come through the importer (``kinect-recon import-keraal``: lag by cross-correlation, 9 ART
targets as joints, Kabsch on the torso). Two protocols, each training on some recordings and
testing on the others (the test recordings never enter training, tuning or the baselines' fits):

- held-out repetition: train on repetitions C-0 and C-1 of the three exercises, test on C-2;
- leave one exercise out: for each exercise (CTK, ELK, RTK) train on the two others, test on it.

Per protocol, ``train --baselines`` is reproduced in Python (the GP, shen-rf, shum-knn, the
filters tuned on the training recordings) and all methods run on the test recordings. The error
is over the 9 joints with ground truth. The gp model is trained as ``kinect-recon train`` does by
default, with no flags: the predictor is selected by cross-validation over the *training*
recordings (:mod:`kinect_recon.select`): folds of whole recordings (KERAAL names one person),
and the fallback to the floor calibrated on folds of whole exercises (the ``# motion:`` the
importer writes), in both protocols. ``--select none`` trains the
paper's configuration instead. ``mean-offset`` is the floor (a constant per-joint offset).

``--tune`` trains the gp model as ``kinect-recon train --tune`` does (the energy weights by 3-fold
cross-validation over the *training* recordings only); ``--tune-gp`` as ``train --tune-gp`` (first
the GP length-scale and noise multipliers); ``--tune-inputs`` also lets stage 1 choose the GP
input mode (neighbours, extended, posture). The choices are printed per protocol.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from keraal_pairs import keraal_pairs  # noqa: E402

from kinect_recon.evaluate import evaluate_methods  # noqa: E402
from kinect_recon.io import Pair  # noqa: E402
from kinect_recon.methods import make_method  # noqa: E402
from kinect_recon.model import INPUT_MODES  # noqa: E402
from kinect_recon.options import EnergyConfig  # noqa: E402
from kinect_recon.train import TrainConfig, train_model  # noqa: E402

FILTERS = ("holt", "one-euro", "kalman")
LEARNED = ("shen-rf", "shum-knn")
EXERCISES = ("CTK", "ELK", "RTK")


def exercise_of(name: str) -> str:
    return next((e for e in EXERCISES if e in name), name)


def protocols(pairs: list[Pair]) -> dict[str, tuple[list[Pair], list[Pair]]]:
    """``(training, test)`` pairs of each protocol: ``"held-out repetition"`` (train C-0 and C-1,
    test C-2), then ``"unseen EX"`` per exercise (train on the two others, test on it)."""
    out = {"held-out repetition": ([p for p in pairs if not p.name.endswith("C-2")],
                                   [p for p in pairs if p.name.endswith("C-2")])}
    for ex in EXERCISES:
        out[f"unseen {ex}"] = ([p for p in pairs if exercise_of(p.name) != ex],
                               [p for p in pairs if exercise_of(p.name) == ex])
    return out


def run(train: list[Pair], test: list[Pair], baselines: bool, tune: bool = False, tune_gp: bool = False,
        tune_inputs: bool = False, select: str = "auto", group_by: str | None = None,
        fallback: str = "auto", smooth_copies: bool = False) -> dict[str, dict[str, float]]:
    """Mean error (cm) per exercise and overall, per method."""
    from kinect_recon.select import SMOOTH_COPIES
    config = TrainConfig(smooth_copies=SMOOTH_COPIES if smooth_copies else ())
    energy = EnergyConfig()
    if select == "auto":
        from kinect_recon.select import select_predictor, selected_config
        sel = select_predictor(train, config, group_by=group_by, progress=False, fallback=fallback)
        config, options = selected_config(config, sel)
        energy = energy.replace(**options)
        print(sel.format(top=5), flush=True)
    if tune or tune_gp or tune_inputs:
        from kinect_recon.tune import HYPER_GRID, tune_and_train
        model = tune_and_train(train, config, progress=False,
                               hyper_grid=HYPER_GRID if tune_gp else None,
                               modes=INPUT_MODES if tune_inputs else None)
        t = model.summary["tuning"]
        print(f"  tuned on {len(train)} training recordings: gp {t['gp']['chosen']}, energy {t['chosen']}",
              flush=True)
        model.energy = model.energy.replace(solver=energy.solver)
    else:
        model = train_model(train, config, energy=energy, progress=False)
    names = ["raw", "mean-offset", "gp", *FILTERS]
    if baselines:
        from kinect_recon.baselines.learned import fit_baselines
        fit_baselines(model, train, progress=False)
        names += list(LEARNED)
    methods = {n: make_method(n, model) for n in names}
    overall, grouped = evaluate_methods(test, methods, group=exercise_of)
    table = {g: {n: grouped[g][n].mean_cm for n in names} for g in sorted(grouped)}
    table["all"] = {n: overall[n].mean_cm for n in names}
    return table


def show(title: str, table: dict[str, dict[str, float]]) -> None:
    names = list(next(iter(table.values())))
    print(f"\n{title}\n| exercise | " + " | ".join(names) + " | gp margin |")
    print("|---" * (len(names) + 2) + "|")
    for g, row in table.items():
        best_other = min(v for n, v in row.items() if n != "gp")
        print(f"| {g} | " + " | ".join(f"{row[n]:.2f}" for n in names)
              + f" | {best_other - row['gp']:+.2f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the tables to FILE")
    ap.add_argument("--no-baselines", action="store_true", help="skip shen-rf and shum-knn")
    ap.add_argument("--tune", action="store_true",
                    help="train gp as `train --tune` does (cross-validation on the training recordings)")
    ap.add_argument("--tune-gp", action="store_true",
                    help="--tune, and first the GP length-scale and noise multipliers (train --tune-gp)")
    ap.add_argument("--tune-inputs", action="store_true",
                    help="--tune, and let the cross-validation also choose the GP input mode")
    ap.add_argument("--select", choices=["auto", "none"], default="auto",
                    help="auto (default, as `kinect-recon train`): predictor selection on the training "
                         "recordings; none: the paper's configuration")
    ap.add_argument("--fallback", choices=["auto", "none"], default="auto",
                    help="as train --fallback (auto: calibrated on folds of whole exercises)")
    ap.add_argument("--protocol", choices=["heldout", "lomo", "both"], default="both")
    ap.add_argument("--smooth-copies", action="store_true",
                    help="a study: give the ensemble smooth copies (select.SMOOTH_COPIES; docs/results.md)")
    args = ap.parse_args()
    shared = ROOT.parent / "shared" / "data"
    if not (shared / "keraal").is_dir():
        sys.exit(f"error: no KERAAL data under {shared / 'keraal'}")
    pairs = keraal_pairs(shared)
    baselines = not args.no_baselines
    results = {}
    splits = protocols(pairs)
    opts = {"tune": args.tune, "tune_gp": args.tune_gp, "tune_inputs": args.tune_inputs, "select": args.select,
            "fallback": args.fallback, "smooth_copies": args.smooth_copies}
    tag = " (gp: train --tune" + (" --tune-gp" if args.tune_gp else "") \
        + (" with input modes" if args.tune_inputs else "") + ")" \
        if args.tune or args.tune_gp or args.tune_inputs else ""
    tag += "" if args.select == "auto" else " (gp: --select none, the paper's configuration)"
    tag += "" if args.fallback == "auto" else " (gp: --fallback none)"
    tag += " (gp: with smooth copies)" if args.smooth_copies else ""
    if args.protocol in ("heldout", "both"):
        print("held-out repetition", flush=True)
        title = "held-out repetition (train C-0, C-1; test C-2)"
        results[title] = run(*splits["held-out repetition"], baselines, **opts)
        show(f"REAL KERAAL, {title}; mean joint error, cm{tag}", results[title])
    lomo: dict[str, dict[str, float]] = {}
    for ex in EXERCISES if args.protocol in ("lomo", "both") else ():
        print(f"unseen exercise {ex}", flush=True)
        t = run(*splits[f"unseen {ex}"], baselines, **opts)
        lomo[ex] = t[ex]
        show(f"REAL KERAAL, unseen {ex}; mean joint error, cm{tag}", {ex: t[ex]})
    if lomo:
        title = "leave one exercise out (each row: trained on the other two)"
        results[title] = lomo
        show(f"REAL KERAAL, {title}; mean joint error, cm{tag}", lomo)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
