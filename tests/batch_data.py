"""A generated dataset for the batch tests and benchmark (SIMULATED: the stick figures of
``synthetic.py``, not the project's simulator): many short files in a two-level tree, cut from a
few base recordings with small perturbations, so writing hundreds takes about a second."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from synthetic import synthetic_pair

from kinect_recon.io import write_sequence
from kinect_recon.method.model import Model
from kinect_recon.sequence import Sequence
from kinect_recon.method.train import TrainConfig, train_model


def small_model(inducing: int = 16, seed: int = 0) -> Model:
    """A quick kinect_v1 model (about a second) trained on SIMULATED synthetic pairs."""
    pairs = [synthetic_pair(f"train{i}", seed + i, frames=200) for i in range(4)]
    return train_model(pairs, TrainConfig(inducing=inducing, fit_frames=300, max_iter=20, seed=seed),
                       progress=False)


def write_dataset(root: Path, n_files: int, frames: tuple[int, int] = (30, 60), seed: int = 0,
                  ext: str = ".csv", subjects: int = 5) -> list[Path]:
    """``n_files`` kinect_v1 sequences of ``frames`` (min, max) frames under
    ``root/subjectNN/takeKKKK.kinect{ext}``; returns their paths in order."""
    rng = np.random.default_rng(seed)
    longest = frames[1]
    bases = [synthetic_pair(f"base{i}", 500 + seed + i, frames=longest + 30).kinect for i in range(4)]
    paths = []
    for k in range(n_files):
        base = bases[k % len(bases)]
        T = int(rng.integers(frames[0], frames[1] + 1))
        start = int(rng.integers(0, base.n_frames - T + 1))
        cut = base.slice(start, start + T)
        positions = cut.positions + rng.normal(scale=0.003, size=cut.positions.shape)
        seq = Sequence(cut.time - cut.time[0], positions, cut.states, cut.skeleton)
        path = root / f"subject{k % subjects:02d}" / f"take{k:04d}.kinect{ext}"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_sequence(seq, path, comments=["SIMULATED (tests/batch_data.py)"])
        paths.append(path)
    return paths


def tree_bytes(root: Path, summary: str = "_summary.json") -> dict[str, bytes]:
    """Every file under ``root`` by relative path, hidden ones included (a leftover temporary file
    shows), the batch summary (timings differ from run to run) left out."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != summary}
