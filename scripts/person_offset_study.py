"""Does a new person's own offset show in what the sensor gives? (REAL UI-PRMD, leave one person out.)

    python scripts/person_offset_study.py PAIRS_DIR      # a folder written by kinect-recon import-uiprmd

Per joint, the training targets of ``kinect_recon.train`` (the body-frame offset mocap - Kinect,
over the subject's size) are predicted for each held-out person by:

- ``const``: the mean offset of the other people (the floor ``mean-offset``);
- ``ridge L``: a ridge regression of the offset on the recording's own sensor bone lengths
  (relative to the reference skeleton, standardised; penalty ``L``), fitted on the other people;
- ``oracle``: the held-out person's own mean offset (what no method that sees only the sensor
  can beat with a constant per person).

Prints the mean Euclidean error of each (cm), over every frame of every held-out person. This
measures the constant part of a person's error only (no GP, no energy).
"""

from __future__ import annotations

import sys

import numpy as np

from kinect_recon.io import load_pairs
from kinect_recon.reference import normalize as nz
from kinect_recon.train import TrainConfig, build_training_set

PENALTIES = (1.0, 10.0, 100.0)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        sys.exit(__doc__)
    pairs = load_pairs(argv[0])
    skel = pairs[0].kinect.skeleton
    ts = build_training_set(pairs, TrainConfig())
    subj = np.array([p.tags.get("subject", "?") for p in pairs])
    rel = np.array([nz.robust_bone_lengths(p.kinect.positions, p.kinect.states, skel, fallback=ts.ref_lengths)
                    / np.maximum(ts.ref_lengths, 1e-6) for p in pairs])
    cols = [j for j in range(skel.n_joints) if skel.parents[j] >= 0 and rel[:, j].std() > 1e-6]
    F = (rel[:, cols] - rel[:, cols].mean(0)) / rel[:, cols].std(0)
    res: dict[str, list[np.ndarray]] = {"const": [], **{f"ridge {lam:g}": [] for lam in PENALTIES}, "oracle": []}
    for j in range(skel.n_joints):
        Y, rec, sc = ts.targets[j], ts.recordings[j], ts.scales[j]
        if len(Y) < 100:
            continue
        for held in sorted(set(subj)):
            te = subj[rec] == held
            tr = ~te
            if not te.any() or not tr.any():
                continue

            def err(pred: np.ndarray) -> np.ndarray:
                return np.linalg.norm((Y[te] - pred) * sc[te, None], axis=1)

            res["const"].append(err(Y[tr].mean(0)))
            res["oracle"].append(err(Y[te].mean(0)))
            Xtr = np.column_stack([np.ones(tr.sum()), F[rec[tr]]])
            Xte = np.column_stack([np.ones(te.sum()), F[rec[te]]])
            for lam in PENALTIES:
                A = Xtr.T @ Xtr + lam * len(Xtr) / 1000 * np.diag([0.0] + [1.0] * F.shape[1])
                res[f"ridge {lam:g}"].append(err(Xte @ np.linalg.solve(A, Xtr.T @ Y[tr])))
    for k, v in res.items():
        print(f"{k:<10} {100 * float(np.mean(np.concatenate(v))):.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
