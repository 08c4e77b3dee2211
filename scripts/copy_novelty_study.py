"""Does a smooth copy's relative variance track novelty? (REAL UI-PRMD; docs/method.md, "What
carries from one person to the next")

    python scripts/copy_novelty_study.py --pairs DIR [--test s06,s07] [--reps 4]

Trains the default single predictor (``TrainConfig()``, no selection) on the people not in
``--test`` (repetitions e01 to ``--reps`` of each take, to keep it short), then rebuilds its GPs
at ``t1`` x 2^-3, 2^-6 and 2^-11 (noise x 4: a smooth copy, ``train.rescaled_model``) and
prints per joint: the fitted GP's and the copy's median relative variance on the training inputs
and on the held-out people's, their rank correlation on the held-out people, and the share of
the held-out people's frames beyond each GP's 95th percentile on its training inputs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from kinect_recon.io import load_pairs
from kinect_recon.method.train import build_training_set, rescaled_model
from kinect_recon.train import TrainConfig, train_model

SCALES = (2.0 ** -3, 2.0 ** -6, 2.0 ** -11)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=Path, required=True, help="a folder written by kinect-recon import-uiprmd")
    ap.add_argument("--test", default="s06,s07", help="the people held out (default s06,s07)")
    ap.add_argument("--reps", type=int, default=4, help="repetitions e01..eNN of each take (default 4)")
    args = ap.parse_args()
    held = set(args.test.split(","))
    pairs = [p for p in load_pairs(args.pairs) if int(p.name.split("_e")[1][:2]) <= args.reps]
    train = [p for p in pairs if p.tags.get("subject") not in held]
    test = [p for p in pairs if p.tags.get("subject") in held]
    if not train or not test:
        raise SystemExit(f"error: {len(train)} training and {len(test)} held-out pairs (need both)")
    config = TrainConfig()
    print(f"REAL UI-PRMD: {len(train)} training pairs, {len(test)} of {', '.join(sorted(held))}; "
          f"{config.inputs}/{config.kernel}", flush=True)
    model = train_model(train, config, progress=False)
    ts, te = build_training_set(train, config), build_training_set(test, config)
    for t1_scale in SCALES:
        copy = rescaled_model(model, ts, config, t1_scale, 4.0)
        print(f"\nt1 x 2^{np.log2(t1_scale):.0f}, noise x 4 | fitted r: train, held-out median | copy r: train, "
              "held-out median | rank corr. (held-out) | held-out beyond train q95: fitted, copy")
        for j, (fitted, smooth) in enumerate(zip(model.gps, copy.gps)):
            if fitted is None or smooth is None:
                continue
            Xa, Xb = ts.inputs[j][::7], te.inputs[j][::3]
            r = {(name, part): gp.relative_variance(gp.predict(X)[1])
                 for name, gp in (("fit", fitted), ("copy", smooth)) for part, X in (("a", Xa), ("b", Xb))}
            rho = float(spearmanr(r["fit", "b"], r["copy", "b"]).statistic)
            beyond = [float(np.mean(r[n, "b"] > np.quantile(r[n, "a"], 0.95))) for n in ("fit", "copy")]
            print(f"{model.skeleton.joints[j]:14s} {np.median(r['fit', 'a']):.3g} {np.median(r['fit', 'b']):.3g} | "
                  f"{np.median(r['copy', 'a']):.3g} {np.median(r['copy', 'b']):.3g} | {rho:.2f} | "
                  f"{beyond[0]:.0%} {beyond[1]:.0%}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
