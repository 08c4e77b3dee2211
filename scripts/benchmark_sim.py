"""The simulated benchmark (SIMULATED Kinect from real Bandai-Namco mocap): the paper's Tables 2/3.

    python scripts/benchmark_sim.py [--out out/bench] [--seed 0] [--tune [--tune-gp]]
                                    [--lomo [MOTIONS]] [--baselines] [--smooth-copies]

1. Simulates every in-place Bandai clip (bow, bye, byebye, call, guide, kick, punch, respond,
   slash; all styles) with the project's Kinect simulator (cached in OUT/pairs).
2. Splits by style: the styles in TEST_STYLES are held out; training (and ``--tune``'s
   cross-validation) sees only the others.
3. Trains (``--tune``: as ``train --tune``, the energy weights by cross-validation over the
   training clips; ``--tune --tune-gp``: as ``train --tune-gp``, first the GP length-scale and
   noise multipliers), then evaluates on the held-out styles: raw, the energy ablation (E_S, E_S+E_T,
   E_S+E_R, all terms) and the Gauss-Newton variant, per motion.
4. ``--lomo``: leave-one-motion-out comparison of the learned prior mean against a zero mean.

Writes OUT/results.json and OUT/results.md. The data is SIMULATED (the sensor), the motion is
real mocap: Bandai Namco Research Motion Dataset, CC BY-NC 4.0.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from kinect_recon.evaluate import evaluate_methods, motion_of
from kinect_recon.io import Pair, load_pairs
from kinect_recon.methods import make_method
from kinect_recon.model import save_model
from kinect_recon.options import ABLATION
from kinect_recon.train import TrainConfig, train_model

ROOT = Path(__file__).resolve().parents[1]
BANDAI = ROOT.parent / "shared" / "data" / "bandai" / "dataset-1"
IN_PLACE = ("bow", "bye", "byebye", "call", "guide", "kick", "punch", "respond", "slash")
# Held-out styles: a fixed third of the 15, spread over the alphabet (every third style).
STYLES = ("active", "angry", "childish", "chimpira", "feminine", "giant", "happy", "masculinity",
          "musical", "normal", "not-confident", "old", "proud", "sad", "tired")
TEST_STYLES = STYLES[2::3]


def style_of(name: str) -> str:
    return name.split("_")[2]


def simulate_all(out: Path, seed: int) -> Path:
    from kinect_recon.simulator import simulate_paths

    pairs_dir = out / "pairs"
    clips = sorted(p for m in IN_PLACE for p in BANDAI.glob(f"dataset-1_{m}_*.bvh"))
    if not clips:
        sys.exit(f"error: no Bandai clips under {BANDAI}")
    stamp = pairs_dir / f".seed{seed}-{len(clips)}"
    if not stamp.exists():
        simulate_paths(clips, pairs_dir, seed=seed)
        stamp.touch()
    return pairs_dir


def table(rows: dict[str, dict[str, float]], cols: list[str], first: str) -> str:
    lines = [f"| {first} | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for name, vals in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{vals[c]:.2f}" for c in cols) + " |")
    return "\n".join(lines)


def evaluate(model, test: list[Pair], engine: str, extra: tuple[str, ...] = ()) -> tuple[dict, dict]:
    methods = {"raw": make_method("raw", model), "mean-offset": make_method("mean-offset", model)}
    for label, opts in ABLATION.items():
        methods[label] = make_method("gp", model, engine=engine, **opts)
    for name in extra:                  # --baselines: the tuned filters and the learned baselines
        methods[name] = make_method(name, model)
    return evaluate_methods(test, methods, progress=True, group=motion_of)


def train_gp(train: list[Pair], config: TrainConfig, select: str, group_by: str | None = None):
    """The gp model as ``kinect-recon train`` makes it: predictor selection by cross-validation
    over the training clips (``group_by``: whole motions instead of whole clips), or the paper's
    configuration (``select == "none"``)."""
    from kinect_recon.options import EnergyConfig
    from kinect_recon.select import select_predictor, selected_config

    if select == "none":
        return train_model(train, config), None
    sel = select_predictor(train, config, group_by=group_by)
    print(sel.format(top=6), flush=True)
    cfg, options = selected_config(config, sel)
    model = train_model(train, cfg, energy=EnergyConfig().replace(**options))
    model.summary["selection"] = sel.summary()
    return model, sel


def lomo(pairs: list[Pair], config: TrainConfig, engine: str, select: str,
         baselines: bool, motions: tuple[str, ...] = IN_PLACE) -> dict[str, dict[str, float]]:
    """Leave-one-motion-out: train without a motion (the selection's folds hold out whole
    motions of the training clips), test on every clip of it, against the floor and shen-rf."""
    out: dict[str, dict[str, float]] = {}
    for motion in motions:
        train = [p for p in pairs if motion_of(p.name) != motion]
        test = [p for p in pairs if motion_of(p.name) == motion]   # the whole motion is unseen
        model, _ = train_gp(train, config, select, group_by=r"^dataset-1_([a-z-]+)_")
        names = ["raw", "mean-offset", "gp"]
        if baselines:
            from kinect_recon.baselines.learned import fit_baselines
            fit_baselines(model, train, progress=False)
            names.append("shen-rf")
        overall, _ = evaluate_methods(test, {n: make_method(n, model, engine=engine) if n == "gp"
                                             else make_method(n, model) for n in names})
        out[motion] = {n: overall[n].mean_cm for n in names}
        print(motion, out[motion], flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tune", action="store_true", help="cross-validate the weights on the training styles")
    ap.add_argument("--tune-gp", action="store_true",
                    help="with --tune: also cross-validate the GP length-scale and noise multipliers")
    ap.add_argument("--lomo", nargs="?", const=",".join(IN_PLACE), metavar="MOTIONS",
                    help="also run leave-one-motion-out (gp against mean-offset, and shen-rf with --baselines), "
                         "for every in-place motion or the comma-separated MOTIONS (each takes one selection)")
    ap.add_argument("--select", choices=["auto", "none"], default="auto",
                    help="auto (default, as `kinect-recon train`): predictor selection on the training "
                         "clips; none: the paper's configuration")
    ap.add_argument("--engine", default="reference")
    ap.add_argument("--smooth-copies", action="store_true",
                    help="a study: give the ensemble smooth copies (select.SMOOTH_COPIES; docs/results.md)")
    ap.add_argument("--inducing", type=int, default=128)
    ap.add_argument("--fit-frames", type=int, default=2000)
    ap.add_argument("--baselines", action="store_true",
                    help="also fit shen-rf, shum-knn and the tuned filters on the training styles and "
                         "evaluate them beside gp")
    args = ap.parse_args()
    # --lomo's motions, checked before the training that comes first.
    motions = tuple(m.strip() for m in args.lomo.split(",") if m.strip()) if args.lomo else ()
    unknown = [m for m in motions if m not in IN_PLACE]
    if unknown:
        sys.exit(f"error: --lomo: unknown motion(s) {', '.join(unknown)} (in-place: {', '.join(IN_PLACE)})")
    lomo_flag = "" if not motions else " --lomo" if motions == IN_PLACE else " --lomo " + ",".join(motions)
    args.out.mkdir(parents=True, exist_ok=True)
    pairs = load_pairs(simulate_all(args.out, args.seed))
    train = [p for p in pairs if style_of(p.name) not in TEST_STYLES]
    test = [p for p in pairs if style_of(p.name) in TEST_STYLES]
    print(f"{len(train)} training clips, {len(test)} held-out clips (styles {', '.join(TEST_STYLES)})")
    from kinect_recon.select import SMOOTH_COPIES
    config = TrainConfig(inducing=args.inducing, fit_frames=args.fit_frames, seed=args.seed,
                         smooth_copies=SMOOTH_COPIES if args.smooth_copies else ())
    t0 = time.perf_counter()
    if args.tune:
        from kinect_recon.tune import HYPER_GRID, tune_and_train
        model = tune_and_train(train, config, hyper_grid=HYPER_GRID if args.tune_gp else None)
    else:
        model, _ = train_gp(train, config, args.select)
    print(f"gp trained{' with predictor selection' if args.select == 'auto' else ''} in "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    extra: tuple[str, ...] = ()
    if args.baselines:
        from kinect_recon.baselines.learned import fit_baselines, format_baselines
        print(format_baselines(fit_baselines(model, train, seed=args.seed)))
        extra = ("holt", "one-euro", "kalman", "shen-rf", "shum-knn")
    train_s = time.perf_counter() - t0
    save_model(model, args.out / "model.npz")
    overall, grouped = evaluate(model, test, args.engine, extra)
    cols = list(overall)
    per_motion = {m: {c: grouped[m][c].mean_cm for c in cols} for m in sorted(grouped)}
    per_motion["all"] = {c: overall[c].mean_cm for c in cols}
    result = {"data": "SIMULATED Kinect (kinect_recon simulator) from real Bandai-Namco mocap",
              "seed": args.seed, "test_styles": TEST_STYLES, "train_clips": len(train),
              "test_clips": len(test), "train_seconds": round(train_s, 1), "selection": model.summary.get("selection"),
              "energy": model.energy.to_dict(), "tuning": model.summary.get("tuning"),
              "baselines": {k: model.extras_meta[k] for k in ("filters", "shen-rf", "shum-knn")
                            if k in model.extras_meta} if args.baselines else None,
              "per_motion_cm": per_motion,
              "per_joint_cm": {c: overall[c].per_joint_cm() for c in cols},
              "per_state_cm": {c: overall[c].per_state_cm() for c in cols},
              "state_shares": overall["raw"].state_shares()}
    md = ["# Simulated benchmark (SIMULATED Kinect, real Bandai mocap; held-out styles)", "",
          f"Command: `python scripts/benchmark_sim.py{' --tune' if args.tune else ''}"
          f"{' --select none' if args.select == 'none' else ''}{lomo_flag}"
          f"{' --tune-gp' if args.tune and args.tune_gp else ''}"
          f"{' --baselines' if args.baselines else ''}` (seed {args.seed}, engine {args.engine}); "
          f"train {len(train)} clips, test {len(test)} clips of styles {', '.join(TEST_STYLES)}.", "",
          "Mean joint error (cm) per motion, raw sensor vs the energy ablation:", "",
          table(per_motion, cols, "motion"), "",
          "By the sensor's tracking state of the joint (shares: " + ", ".join(
              f"{k} {v:.1%}" for k, v in overall["raw"].state_shares().items()) + "):", "",
          table({c: overall[c].per_state_cm() for c in cols}, list(overall["raw"].per_state_cm()), "method")]
    if motions:
        lm = lomo(pairs, config, args.engine, args.select, args.baselines, motions)
        result["leave_one_motion_out_cm"] = lm
        md += ["", "Leave-one-motion-out (train on the other motions, test on every clip of the motion):", "",
               table(lm, list(next(iter(lm.values()))), "held-out motion")]
    (args.out / "results.json").write_text(json.dumps(result, indent=2))
    (args.out / "results.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
