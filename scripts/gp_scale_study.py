"""How the GP's length scale and noise carry to the next person: fold models on folds of whole people.

    python scripts/gp_scale_study.py --pairs PAIRS [--ensemble [--mixed]] [--folds 3] [--fit-frames N]

PAIRS: a folder written by ``kinect-recon import-uiprmd`` (REAL UI-PRMD; any pairs whose files
name their ``# subject:`` work). The people are dealt into ``--folds`` folds; per fold a model
(the default ``neighbours/iso``; ``--ensemble``: the selection's five-model ensemble) is trained
on the other people with the default training config, its posteriors rebuilt for every scale of
:data:`kinect_recon.select.GP_SCALES` (``t1`` and the noise variance times the scale, relative
to the marginal-likelihood fit; the same inducing inputs), and the held-out people reconstructed
with the default energy (no fallback beyond the config's). Prints the pooled mean joint error per
scale, its mean novelty on the held-out recordings (the GP's relative variance,
:attr:`Reconstructor.novelty`, what the fallback's gate reads), and the floors ``raw`` and
``mean-offset`` on the same folds. What ``train --tune-gp``
chooses from (its folds are the selection's). ``--mixed`` (with ``--ensemble``): also, per scale,
the ensemble of the five fitted models *and* their copies at that scale (ten models), the
smooth copies adding diversity rather than replacing. About 4 min (one model) or 15 min (the
ensemble) on 2 cores for the 588 imported pairs.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from kinect_recon.evaluation.evaluate import ErrorStats, joint_errors
from kinect_recon.evaluation.baselines.mean_offset import make_mean_offset
from kinect_recon.io import load_pairs
from kinect_recon.method.engine import Reconstructor
from kinect_recon.options import EnergyConfig
from kinect_recon.selection.select import ENSEMBLE, GP_SCALES, TRAINED
from kinect_recon.selection.tune import score_candidates
from kinect_recon.method.train import TrainConfig, rescaled_models, train_model


def mean_novelty(models: list, helds: list) -> float:
    """The mean per-frame novelty of every held-out recording under its fold's model."""
    values = []
    for model, held in zip(models, helds):
        for p in held:
            out = np.full(p.kinect.n_frames, np.nan)
            Reconstructor(model).run(p.kinect.positions, p.kinect.states, p.kinect.time, novelty=out)
            values.append(np.nanmean(out))
    return float(np.mean(values))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=Path, required=True, help="a folder of pairs naming their subject")
    ap.add_argument("--ensemble", action="store_true", help=f"the {ENSEMBLE[0]} of {len(TRAINED)} models")
    ap.add_argument("--mixed", action="store_true",
                    help="with --ensemble: also the fitted models and their copies at each scale, together")
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--fit-frames", type=int, default=None, help="frames per joint for the likelihood fit")
    args = ap.parse_args()
    pairs = load_pairs(args.pairs)
    people = sorted({p.tags.get("subject", "") for p in pairs} - {""})
    if len(people) < args.folds:
        sys.exit(f"error: {args.pairs} names {len(people)} people (# subject:), fewer than --folds {args.folds}")
    folds = [people[i::args.folds] for i in range(args.folds)]
    config = TrainConfig()
    if args.fit_frames:
        config = dataclasses.replace(config, fit_frames=args.fit_frames)
    if args.ensemble:
        config = dataclasses.replace(config, inputs=TRAINED[0][0], kernel=TRAINED[0][1], ensemble=TRAINED)
    per_scale: list[list] = [[] for _ in GP_SCALES]
    helds = []
    raw, floor = ErrorStats(pairs[0].kinect.skeleton.joints), ErrorStats(pairs[0].kinect.skeleton.joints)
    t0 = time.perf_counter()
    for f, held_people in enumerate(folds):
        rest = [p for p in pairs if p.tags.get("subject") not in held_people]
        held = [p for p in pairs if p.tags.get("subject") in held_people]
        helds.append(held)
        model = train_model(rest, config, energy=EnergyConfig(), progress=False)
        for k, scaled in enumerate(rescaled_models(model, rest, config, GP_SCALES)):
            per_scale[k].append(scaled)
        offset = make_mean_offset(model)
        for p in held:
            raw.add(joint_errors(p.kinect.positions, p.mocap), p.kinect.states)
            floor.add(joint_errors(offset(p.kinect), p.mocap), p.kinect.states)
        print(f"fold {f + 1}/{len(folds)} (held out {', '.join(held_people)}): {time.perf_counter() - t0:.0f} s",
              flush=True)
    what = f"{ENSEMBLE[0]} of {len(config.ensemble)}" if args.ensemble else f"{config.inputs}/{config.kernel}"
    print(f"\nREAL people held out ({len(folds)} folds), {what}, default energy; mean joint error, cm")
    print(f"floor raw {raw.mean_cm:.3f}, mean-offset {floor.mean_cm:.3f}")
    mixed = args.mixed and args.ensemble
    print("| t1 x | noise x | gp | novelty |" + (" fitted + scaled copies (10 models) |" if mixed else "")
          + "\n|---:|---:|---:|---:|" + ("---:|" if mixed else ""))
    for (t1, noise), models in zip(GP_SCALES, per_scale):
        ((err, _, _),) = score_candidates(models, helds, [{}])
        row = f"| {t1:g} | {noise:g} | {err.mean_cm:.3f} | {mean_novelty(models, helds):.3f} |"
        if mixed:
            both = [dataclasses.replace(fit, members=(*fit.members,
                                                      *(dataclasses.replace(m, members=()) for m in scaled.ensemble)))
                    for fit, scaled in zip(per_scale[0], models)]
            ((err2, _, _),) = score_candidates(both, helds, [{}])
            row += f" {err2.mean_cm:.3f} |"
        print(row, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
