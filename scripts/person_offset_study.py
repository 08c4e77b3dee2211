"""Does a new person's own offset show in what the sensor gives? (REAL UI-PRMD, leave one person out.)

    python scripts/person_offset_study.py PAIRS_DIR [--camera]   # PAIRS_DIR: written by kinect-recon import-uiprmd

Per joint, the training targets of ``kinect_recon.train`` (the body-frame offset mocap - Kinect,
over the subject's size) are predicted for each held-out person by:

- ``const``: the mean offset of the other people (the floor ``mean-offset``);
- ``ridge L``: a ridge regression of the offset on the recording's own sensor bone lengths
  (relative to the reference skeleton, standardised; penalty ``L``), fitted on the other people;
- ``oracle``: the held-out person's own mean offset (what no method that sees only the sensor
  can beat with a constant per person).

Prints the mean Euclidean error of each (cm), over every frame of every held-out person. This
measures the constant part of a person's error only (no GP, no energy).

``--camera``: also, per frame, the camera's position in the body frame (its direction, distance
and height: the Kinect measures the body's surface facing it) as ridge features (penalty 100,
standardised), alone (``camera``) and beside a linear model of the joint's own GP inputs, the
retargeted positions of the joint and its neighbours (``posture``, ``posture + camera``,
``posture + yaw``: the camera's direction across the floor only).
"""

from __future__ import annotations

import sys

import numpy as np

from kinect_recon.io import load_pairs
from kinect_recon.reference import normalize as nz
from kinect_recon.method.train import pair_body_frames
from kinect_recon.sequence import TRACKED
from kinect_recon.train import TrainConfig, build_training_set

PENALTIES = (1.0, 10.0, 100.0)
CAMERA_PENALTY = 100.0


def ridge(Ftr: np.ndarray, Ytr: np.ndarray, Fte: np.ndarray, lam: float) -> np.ndarray:
    """Ridge regression with an unpenalised intercept (penalty ``lam`` per 1000 rows)."""
    Xtr = np.column_stack([np.ones(len(Ftr)), Ftr])
    A = Xtr.T @ Xtr + lam * len(Xtr) / 1000 * np.diag([0.0] + [1.0] * Ftr.shape[1])
    return np.column_stack([np.ones(len(Fte)), Fte]) @ np.linalg.solve(A, Xtr.T @ Ytr)


def standardised(F: np.ndarray) -> np.ndarray:
    return (F - F.mean(0)) / np.maximum(F.std(0), 1e-9)


def camera_frames(pairs: list, skel, up: str) -> list[np.ndarray]:
    """Per pair, per frame of its body frames (:func:`pair_body_frames`' order): the camera's
    unit direction (3), distance and height in that frame's body frame."""
    out = []
    for p in pairs:
        idx, _, _ = pair_body_frames(p, up)
        vertical = nz.estimate_up(p.kinect.positions, p.kinect.states, skel) if up == "auto" else nz.CAMERA_UP
        rows = []
        for t in idx:
            R, o = nz.body_frame(p.kinect.positions[t], p.kinect.states[t], skel, vertical)
            c = nz.to_local(np.zeros(3), R, o)
            d = float(np.linalg.norm(c))
            rows.append([*(c / d), d, c[1]])
        out.append(np.array(rows).reshape(-1, 5))
    return out


def camera_rows(pairs: list, cams: list[np.ndarray], up: str, j: int) -> np.ndarray:
    """``cams`` (:func:`camera_frames`) at the training rows of joint ``j`` (those of
    ``build_training_set``: the frames whose ground truth tracks the joint)."""
    out = []
    for p, cam in zip(pairs, cams):
        idx, _, Ml = pair_body_frames(p, up)
        if idx.size:
            out.append(cam[(p.mocap.states[idx][:, j] == TRACKED) & np.all(np.isfinite(Ml[:, j]), axis=1)])
    return np.concatenate(out) if out else np.zeros((0, 5))


def main(argv: list[str]) -> int:
    camera = "--camera" in argv
    argv = [a for a in argv if a != "--camera"]
    if len(argv) != 1:
        sys.exit(__doc__)
    pairs = load_pairs(argv[0])
    config = TrainConfig()
    skel = pairs[0].kinect.skeleton
    ts = build_training_set(pairs, config)
    subj = np.array([p.tags.get("subject", "?") for p in pairs])
    rel = np.array([nz.robust_bone_lengths(p.kinect.positions, p.kinect.states, skel, fallback=ts.ref_lengths)
                    / np.maximum(ts.ref_lengths, 1e-6) for p in pairs])
    cols = [j for j in range(skel.n_joints) if skel.parents[j] >= 0 and rel[:, j].std() > 1e-6]
    F = standardised(rel[:, cols])
    res: dict[str, list[np.ndarray]] = {"const": [], **{f"ridge {lam:g}": [] for lam in PENALTIES}, "oracle": []}
    views = {"camera": (False, [0, 1, 2, 3, 4]), "posture": (True, []), "posture + camera": (True, [0, 1, 2, 3, 4]),
             "posture + yaw": (True, [0, 2])} if camera else {}
    res.update({k: [] for k in views})
    cams = camera_frames(pairs, skel, config.up) if views else []
    for j in range(skel.n_joints):
        Y, rec, sc = ts.targets[j], ts.recordings[j], ts.scales[j]
        if len(Y) < 100:
            continue
        if views:
            C, P = standardised(camera_rows(pairs, cams, config.up, j)), standardised(ts.inputs[j])
        for held in sorted(set(subj)):
            te = subj[rec] == held
            tr = ~te
            if not te.any() or not tr.any():
                continue

            def err(pred: np.ndarray) -> np.ndarray:
                return np.linalg.norm((Y[te] - pred) * sc[te, None], axis=1)

            res["const"].append(err(Y[tr].mean(0)))
            res["oracle"].append(err(Y[te].mean(0)))
            for lam in PENALTIES:
                res[f"ridge {lam:g}"].append(err(ridge(F[rec[tr]], Y[tr], F[rec[te]], lam)))
            for name, (posture, cam_cols) in views.items():
                G = np.column_stack([P] * posture + [C[:, cam_cols]]) if cam_cols else P
                res[name].append(err(ridge(G[tr], Y[tr], G[te], CAMERA_PENALTY)))
    for k, v in res.items():
        print(f"{k:<10} {100 * float(np.mean(np.concatenate(v))):.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
