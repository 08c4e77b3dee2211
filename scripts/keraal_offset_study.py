"""Where the gp method's error on REAL KERAAL comes from: offset predictors side by side.

    python scripts/keraal_offset_study.py [--json FILE]      (about 5 min on 2 cores)

An exploration, not a benchmark of the shipped methods (that is ``scripts/benchmark_keraal.py``).
It isolates the learned offset: per joint with ground truth, each predictor's offset is added to
the sensor's body-frame position (``E_S`` alone, no temporal or reliability term) and the error
is taken against the Vicon target, on the same two protocols as the benchmark (held-out
repetition C-2; leave one exercise out). The predictors, all fitted on the training recordings
only:

- ``constant``: the mean training offset of the joint (a pose-independent correction);
- ``gp``: the joint's sparse GP on the paper's inputs (the joint and its bone neighbours), as
  ``kinect-recon train`` fits it;
- ``gp posture``: the same with the whole posture as input (``train --inputs posture``);
- ``gp shrunk``: ``gp``'s mean pulled toward ``constant`` by its own posterior variance,
  ``m + (1 - v / v_prior)^4 (mu - m)`` (``v_prior = t0 + t2``);
- ``gPoE``: the generalised product of experts of ``gp``, ``gp posture`` and ``constant``
  (weights: the inverse variances, the prior's ``t0 + t2``).

And, as a floor rather than a method, ``own mean``: each *test* recording's own mean offset
(what the best constant correction could reach, knowing the test recording). Every figure is
REAL data. The variants were compared on the test recordings, so none is adopted from them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "scripts"))

from benchmark_keraal import protocols  # noqa: E402
from keraal_pairs import keraal_pairs  # noqa: E402

from kinect_recon.io import Pair  # noqa: E402
from kinect_recon.train import MIN_FRAMES, TrainConfig, _fit_joint, build_training_set  # noqa: E402

PREDICTORS = ("constant", "gp", "gp posture", "gp shrunk", "gPoE", "own mean")
SHRINK_POWER = 4


def _errors(ts, j: int, offset: np.ndarray) -> np.ndarray:
    """Per-row error (m) of sensor + s * offset against the ground truth, rows of joint j."""
    return ts.scales[j] * np.linalg.norm(offset - ts.targets[j], axis=1)


def study(train: list[Pair], test: list[Pair]) -> dict[str, float]:
    """Mean error (cm) of every predictor over the test rows of the joints with ground truth, and
    the gp's mean posterior variance over its prior variance there (``gp variance / prior``)."""
    out: dict[str, list[np.ndarray]] = {k: [] for k in PREDICTORS}
    ratio: list[np.ndarray] = []
    sets = {}
    for mode in ("neighbours", "posture"):
        cfg = TrainConfig(inputs=mode)
        tr = build_training_set(train, cfg)
        sets[mode] = (cfg, tr, build_training_set(test, cfg, reference=(tr.ref_lengths, tr.ref_pose)))
    (cfg_n, tr_n, te_n), (cfg_p, tr_p, te_p) = sets["neighbours"], sets["posture"]
    for j in range(tr_n.skeleton.n_joints):
        if len(tr_n.targets[j]) < MIN_FRAMES or len(te_n.targets[j]) == 0:
            continue
        if len(te_p.targets[j]) != len(te_n.targets[j]):
            raise SystemExit(f"joint {j}: the two input modes keep different test frames")
        m = tr_n.targets[j].mean(0)
        gp_n = _fit_joint(j, tr_n.inputs[j], tr_n.targets[j], cfg_n)
        gp_p = _fit_joint(j, tr_p.inputs[j], tr_p.targets[j], cfg_p)
        mu_n, v_n = gp_n.predict(te_n.inputs[j])
        mu_p, v_p = gp_p.predict(te_p.inputs[j])
        prior_n, prior_p = gp_n.t0 + gp_n.t2, gp_p.t0 + gp_p.t2
        ratio.append(v_n / prior_n)
        kappa = np.clip(1.0 - v_n / prior_n, 0.0, 1.0) ** SHRINK_POWER
        w = np.stack([1 / v_n, 1 / v_p, np.full_like(v_n, 2 / (prior_n + prior_p))])
        w /= w.sum(0)
        rec = te_n.recordings[j]
        own = np.empty_like(te_n.targets[j])
        for i in np.unique(rec):
            own[rec == i] = te_n.targets[j][rec == i].mean(0)
        preds = {"constant": np.broadcast_to(m, mu_n.shape), "gp": mu_n, "gp posture": mu_p,
                 "gp shrunk": m + kappa[:, None] * (mu_n - m),
                 "gPoE": w[0][:, None] * mu_n + w[1][:, None] * mu_p + w[2][:, None] * m, "own mean": own}
        for k, off in preds.items():
            out[k].append(_errors(te_n, j, off))
    table = {k: float(100 * np.concatenate(v).mean()) for k, v in out.items()}
    table["gp variance / prior"] = float(np.concatenate(ratio).mean())
    return table


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the table to FILE")
    args = ap.parse_args()
    shared = ROOT.parent / "shared" / "data"
    if not (shared / "keraal").is_dir():
        sys.exit(f"error: no KERAAL data under {shared / 'keraal'}")
    pairs = keraal_pairs(shared)
    table = {}
    for name, (train, test) in protocols(pairs).items():
        table[name] = study(train, test)
        print(f"  {name}: " + ", ".join(f"{k} {v:.2f}" for k, v in table[name].items()), flush=True)
    print("\nREAL KERAAL, offset predictors (E_S alone), mean error over the 9 joints with ground truth, cm")
    print("| predictor | " + " | ".join(table) + " |")
    print("|---" * (len(table) + 1) + "|")
    for k in PREDICTORS:
        print(f"| {k} | " + " | ".join(f"{table[s][k]:.2f}" for s in table) + " |")
    print("| gp variance / prior | " + " | ".join(f"{table[s]['gp variance / prior']:.3f}" for s in table) + " |")
    if args.json:
        args.json.write_text(json.dumps(table, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
