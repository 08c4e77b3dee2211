"""Where gp loses on a movement it never saw: per joint, raw / mean-offset / gp fitted / gp free.

    python scripts/uiprmd_movement_study.py --pairs PAIRS --hold m03,m08 [--model M | --save M]

PAIRS: a folder written by ``kinect-recon import-uiprmd`` (REAL UI-PRMD). The movements of
``--hold`` are kept out of training: the model is trained on the others as ``kinect-recon
train`` trains by default, no flags (the fold of ``scripts/benchmark_uiprmd.py --protocol
movements --movement-folds 5`` that holds out the same movements; about 12 min on 2 cores), or
read from ``--model`` (a model trained so; ``--save`` writes the one trained here). Then, per
held-out movement and joint, the mean joint error (cm) of the sensor (``raw``), the floor
(``mean-offset``), the model's output (``gp``, its skeleton fit where it chose it) and the same
model's free output (``gp free``), and how much the ground truth's own knee-ankle distance
changes within a recording (5th-95th percentile range, cm, both legs; a rigid shin: 0): a
constant-bone output cannot follow a shin whose length changes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from benchmark_uiprmd import train_default  # noqa: E402

from kinect_recon.evaluation.evaluate import ErrorStats, joint_errors  # noqa: E402
from kinect_recon.evaluation.methods import make_method  # noqa: E402
from kinect_recon.io import load_pairs  # noqa: E402
from kinect_recon.method.model import load_model, save_model  # noqa: E402

SHIN = (("KneeLeft", "AnkleLeft"), ("KneeRight", "AnkleRight"))


def shin_spread(pairs: list) -> float:
    """The ground truth's knee-ankle distance, how much it changes within a recording: its 5th to
    95th percentile range (cm) per recording and leg, averaged (a rigid shin: 0)."""
    spreads = []
    for p in pairs:
        sk = p.mocap.skeleton
        for a, b in SHIN:
            i, j = sk.index(a), sk.index(b)
            ok = (p.mocap.states[:, i] > 0) & (p.mocap.states[:, j] > 0)
            if ok.sum() >= 10:
                length = 100 * np.linalg.norm(p.mocap.positions[ok, j] - p.mocap.positions[ok, i], axis=-1)
                spreads.append(np.subtract(*np.percentile(length, [95, 5])))
    return float(np.mean(spreads)) if spreads else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=Path, required=True)
    ap.add_argument("--hold", required=True, help="movements kept out of training, comma-separated (m01-m10)")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--model", type=Path, help="a model trained without the --hold movements")
    src.add_argument("--save", type=Path, help="write the model trained here")
    args = ap.parse_args()
    pairs = load_pairs(args.pairs)
    hold = sorted(set(args.hold.split(",")))
    known = sorted({p.tags.get("motion", "") for p in pairs})
    unknown = [m for m in hold if m not in known]
    if unknown:
        sys.exit(f"error: no pairs of movement {', '.join(unknown)} in {args.pairs} (it has {', '.join(known)})")
    train = [p for p in pairs if p.tags.get("motion") not in hold]
    if args.model:
        model = load_model(args.model)
    else:
        model, secs = train_default(train, baselines=False)
        print(f"trained on {len(train)} pairs in {secs['total_s']:.0f} s", flush=True)
        if args.save:
            save_model(model, args.save)
    methods = {"raw": make_method("raw", model), "mean-offset": make_method("mean-offset", model),
               "gp": make_method("gp", model), "gp free": make_method("gp", model, skeleton_fit=False)}
    joints = model.skeleton.joints
    print(f"ground-truth knee-ankle distance, 5-95% range within a recording: {shin_spread(train):.1f} cm "
          f"on the training movements; " + ", ".join(f"{m} {shin_spread([p for p in train if p.tags.get('motion') == m]):.1f}"
                                                       for m in sorted({p.tags.get('motion') for p in train})))
    for movement in hold:
        test = [p for p in pairs if p.tags.get("motion") == movement]
        stats = {n: ErrorStats(joints) for n in methods}
        for p in test:
            for n, run in methods.items():
                stats[n].add(joint_errors(run(p.kinect), p.mocap), p.kinect.states)
        print(f"\n{movement} ({len(test)} pairs, never trained on): " + ", ".join(
            f"{n} {s.mean_cm:.3f}" for n, s in stats.items()) + f" cm; knee-ankle range {shin_spread(test):.1f} cm")
        per = {n: s.per_joint_cm() for n, s in stats.items()}
        print(f"| joint | {' | '.join(methods)} | gp - floor |\n|---" + "|---:" * (len(methods) + 1) + "|")
        for j in joints:
            if j in per["raw"]:
                print(f"| {j} | " + " | ".join(f"{per[n][j]:.2f}" for n in methods)
                      + f" | {per['gp'][j] - per['mean-offset'][j]:+.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
