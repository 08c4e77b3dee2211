"""Error metrics (the paper's equations 8-10) and the evaluation of methods on paired data."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import KinectReconError
from .io import Pair
from .sequence import NOT_TRACKED, Sequence


def joint_errors(positions: np.ndarray, truth: Sequence) -> np.ndarray:
    """Euclidean distance (T, J) in metres; NaN where the ground truth has no joint."""
    d = np.linalg.norm(positions - truth.positions, axis=2)
    return np.where(truth.states > NOT_TRACKED, d, np.nan)


@dataclass
class ErrorStats:
    """Accumulates per-joint error sums so clips can be pooled (frames weigh equally)."""

    joints: tuple[str, ...]
    sums: np.ndarray = field(init=False)
    counts: np.ndarray = field(init=False)
    frames: int = 0

    def __post_init__(self) -> None:
        self.sums = np.zeros(len(self.joints))
        self.counts = np.zeros(len(self.joints), dtype=np.int64)

    def add(self, errors: np.ndarray) -> None:
        ok = np.isfinite(errors)
        self.sums += np.where(ok, errors, 0.0).sum(0)
        self.counts += ok.sum(0)
        self.frames += errors.shape[0]

    @property
    def mean_cm(self) -> float:
        n = self.counts.sum()
        return float(100 * self.sums.sum() / n) if n else float("nan")

    def per_joint_cm(self) -> dict[str, float]:
        return {j: float(100 * s / c) for j, s, c in zip(self.joints, self.sums, self.counts) if c}

    def to_json(self) -> dict:
        return {"mean_error_cm": self.mean_cm, "per_joint_cm": self.per_joint_cm(), "frames": self.frames}


Method = Callable[[Sequence], np.ndarray]


def evaluate_methods(pairs: list[Pair], methods: dict[str, Method], progress: bool = False,
                     group: Callable[[str], str] | None = None) -> tuple[dict[str, ErrorStats], dict[str, dict[str, ErrorStats]]]:
    """Run every method on every pair's sensor sequence and pool the errors.

    Returns (overall stats per method, stats per group per method) where ``group(pair_name)``
    names the motion a clip belongs to (for the paper's per-motion table).
    """
    if not pairs:
        raise KinectReconError("no pairs to evaluate")
    joints = pairs[0].kinect.skeleton.joints
    overall = {m: ErrorStats(joints) for m in methods}
    grouped: dict[str, dict[str, ErrorStats]] = {}
    items = pairs
    if progress:
        from tqdm import tqdm
        items = tqdm(pairs, desc="evaluating clips", unit="clip")
    for pair in items:
        g = group(pair.name) if group else "all"
        for name, fn in methods.items():
            err = joint_errors(fn(pair.kinect), pair.mocap)
            overall[name].add(err)
            grouped.setdefault(g, {}).setdefault(name, ErrorStats(joints)).add(err)
    return overall, grouped


def motion_of(name: str) -> str:
    """The motion of a clip name: Bandai ``dataset-1_bow_angry_001`` -> ``bow``."""
    parts = name.split("_")
    return parts[1] if len(parts) >= 3 and parts[0].startswith("dataset") else name
