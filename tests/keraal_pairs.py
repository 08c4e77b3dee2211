"""A minimal KERAAL (real Kinect v2 + Vicon) -> paired-folder conversion for tests only.

Not the importer (that is the evaluation issue's `import-keraal`, with lag estimation and a
torso-only registration): rows are stretched linearly onto the Kinect rows, eight ART targets
stand for the Kinect joint they sit nearest, every other joint has no ground truth (state 0), and
one rigid transform (Kabsch over all mapped points) registers Vicon onto the Kinect frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinect_recon.io import Pair
from kinect_recon.sequence import Sequence
from kinect_recon.skeletons import KINECT_V2

# ART target index -> Kinect v2 joint (readme_files_format.txt order).
TARGETS = {14: "Head", 10: "HandLeft", 9: "HandRight", 12: "FootLeft", 11: "FootRight",
           8: "ShoulderLeft", 7: "ShoulderRight", 13: "SpineBase"}


def _kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising |R src + t - dst| over rows."""
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cd - R @ cs


def keraal_pair(kinect_file: Path, vicon_file: Path) -> Pair:
    k = np.loadtxt(kinect_file).reshape(-1, 25, 7)[:, :, :3]
    v = np.loadtxt(vicon_file).reshape(-1, 17, 7)[:, :, :3] / 1000.0
    T = k.shape[0]
    src = np.linspace(0, v.shape[0] - 1, T)
    v_rows = np.stack([[np.interp(src, np.arange(v.shape[0]), v[:, i, c]) for c in range(3)]
                       for i in range(17)], axis=0).transpose(2, 0, 1)              # (T, 17, 3)
    kstates = np.where(np.all(k == 0, axis=2), 0, 2).astype(np.uint8)
    mocap = np.zeros((T, 25, 3))
    mstates = np.zeros((T, 25), np.uint8)
    for target, joint in TARGETS.items():
        j = KINECT_V2.index(joint)
        mocap[:, j] = v_rows[:, target]
        mstates[:, j] = 2
    mapped = [KINECT_V2.index(j) for j in TARGETS.values()]
    ok = kstates[:, mapped] == 2
    R, t = _kabsch(mocap[:, mapped][ok], k[:, mapped][ok])
    mocap = mocap @ R.T + t
    mocap[mstates == 0] = 0.0
    time = np.arange(T) / 30.0
    name = kinect_file.stem.replace("G3-Kinect-", "")
    return Pair(name, Sequence(time, k, kstates, KINECT_V2), Sequence(time, mocap, mstates, KINECT_V2))


def keraal_pairs(shared_data: Path) -> list[Pair]:
    root = shared_data / "keraal" / "group3"
    return [keraal_pair(kf, root / "vicon" / kf.name.replace("Kinect", "Vicon"))
            for kf in sorted((root / "kinect").glob("G3-Kinect-*.txt"))]
