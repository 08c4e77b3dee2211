"""Error metrics (the paper's equations 8-10) and the evaluation of methods on paired data."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import KinectReconError
from ..io.csv_npz import Pair
from ..sequence import NOT_TRACKED, Sequence


def joint_errors(positions: np.ndarray, truth: Sequence) -> np.ndarray:
    """Euclidean distance (T, J) in metres; NaN where the ground truth has no joint."""
    d = np.linalg.norm(positions - truth.positions, axis=2)
    return np.where(truth.states > NOT_TRACKED, d, np.nan)


#: Fewest valid frames a joint needs in a recording for its constant offset to be estimated
#: (with one frame the offset is that frame's whole error, so the remainder would be 0 by
#: construction).
DEFINITION_FREE_MIN_FRAMES = 2

#: How the definition-free error is labelled wherever it is shown.
DEFINITION_FREE_LABEL = "definition-free (each recording's constant offset per joint removed)"


def definition_free_errors(positions: np.ndarray, truth: Sequence) -> np.ndarray:
    """The error (T, J) in metres with the recording's constant offset per joint removed.

    For each joint, the mean of ``positions - truth`` over this recording's valid frames (the
    ground truth has the joint and the estimate is finite) is subtracted before taking the
    Euclidean norm. What is left is the pose-dependent error: a constant difference between two
    labs' joint definitions (a marker on the skin against the sensor's joint centre) does not
    count. NaN where the frame is not valid and for every frame of a joint with fewer than
    :data:`DEFINITION_FREE_MIN_FRAMES` valid frames. ``positions`` must be one whole recording:
    the offset is that recording's own, so pool the result over recordings (e.g.
    :meth:`ErrorStats.add`), never compute it over several recordings at once.
    """
    with np.errstate(invalid="ignore"):                            # inf - inf: left out below
        diff = np.asarray(positions, dtype=float) - truth.positions
    valid = (truth.states > NOT_TRACKED) & np.isfinite(diff).all(axis=2)
    diff = np.where(valid[..., None], diff, 0.0)
    n = valid.sum(axis=0)                                          # (J,) valid frames per joint
    offset = diff.sum(axis=0) / np.maximum(n, 1)[:, None]          # (J, 3)
    d = np.linalg.norm(diff - offset, axis=2)
    return np.where(valid & (n >= DEFINITION_FREE_MIN_FRAMES), d, np.nan)


#: The sensor's tracking states by code, as named in the per-state errors.
STATE_NAMES = ("not_tracked", "inferred", "tracked")


@dataclass
class ErrorStats:
    """Accumulates per-joint error sums so clips can be pooled (frames weigh equally), and the
    same by the sensor's tracking state of the joint in that frame (``states`` given to
    :meth:`add`). The definition-free error (:func:`definition_free_errors`) given to
    :meth:`add` as ``definition_free`` is pooled the same way into :attr:`definition_free`,
    which stays ``None`` (and out of :meth:`to_json`) until the first such call."""

    joints: tuple[str, ...]
    sums: np.ndarray = field(init=False)
    counts: np.ndarray = field(init=False)
    state_sums: np.ndarray = field(init=False)
    state_counts: np.ndarray = field(init=False)
    frames: int = 0
    definition_free: ErrorStats | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.sums = np.zeros(len(self.joints))
        self.counts = np.zeros(len(self.joints), dtype=np.int64)
        self.state_sums = np.zeros(len(STATE_NAMES))
        self.state_counts = np.zeros(len(STATE_NAMES), dtype=np.int64)

    def add(self, errors: np.ndarray, states: np.ndarray | None = None,
            definition_free: np.ndarray | None = None) -> None:
        """Pool a clip's errors (T, J); ``states`` (T, J): the sensor's states, for
        :meth:`per_state_cm`; ``definition_free`` (T, J): the clip's
        :func:`definition_free_errors`, for :attr:`definition_free_cm`."""
        if definition_free is not None:
            if self.definition_free is None:
                self.definition_free = ErrorStats(self.joints)
            self.definition_free.add(definition_free)
        ok = np.isfinite(errors)
        self.sums += np.where(ok, errors, 0.0).sum(0)
        self.counts += ok.sum(0)
        self.frames += errors.shape[0]
        if states is not None:
            for code in range(len(STATE_NAMES)):
                sel = ok & (states == code)
                self.state_sums[code] += float(errors[sel].sum())
                self.state_counts[code] += int(sel.sum())

    def per_state_cm(self) -> dict[str, float]:
        """Mean error by the sensor's state of the joint (states with no sample left out)."""
        return {n: float(100 * s / c) for n, s, c in zip(STATE_NAMES, self.state_sums, self.state_counts) if c}

    def state_shares(self) -> dict[str, float]:
        """The fraction of the scored joint-frames in each state."""
        total = int(self.state_counts.sum())
        return {n: float(c / total) for n, c in zip(STATE_NAMES, self.state_counts) if c} if total else {}

    @property
    def mean_cm(self) -> float:
        n = self.counts.sum()
        return float(100 * self.sums.sum() / n) if n else float("nan")

    def per_joint_cm(self) -> dict[str, float]:
        return {j: float(100 * s / c) for j, s, c in zip(self.joints, self.sums, self.counts) if c}

    @property
    def definition_free_cm(self) -> float:
        """The pooled definition-free error (cm); NaN where none was added."""
        return self.definition_free.mean_cm if self.definition_free is not None else float("nan")

    def definition_free_per_joint_cm(self) -> dict[str, float]:
        """The definition-free error per joint (cm), joints with no sample left out."""
        return self.definition_free.per_joint_cm() if self.definition_free is not None else {}

    def to_json(self) -> dict:
        doc = {"mean_error_cm": self.mean_cm, "per_joint_cm": self.per_joint_cm(), "frames": self.frames,
               "per_state_cm": self.per_state_cm(), "state_shares": self.state_shares()}
        if self.definition_free is not None:
            free = self.definition_free_cm                     # NaN (no joint with 2 frames) is not JSON
            doc.update({"definition_free_cm": free if np.isfinite(free) else None,
                        "definition_free_per_joint_cm": self.definition_free_per_joint_cm()})
        return doc


Method = Callable[[Sequence], np.ndarray]


def evaluate_methods(pairs: list[Pair], methods: dict[str, Method], progress: bool = False,
                     group: Callable[[str], str] | None = None) -> tuple[dict[str, ErrorStats], dict[str, dict[str, ErrorStats]]]:
    """Run every method on every pair's sensor sequence and pool the errors.

    Returns (overall stats per method, stats per group per method) where ``group(pair_name)``
    names the motion a clip belongs to (for the paper's per-motion table). Every stats object
    also carries the definition-free error (:attr:`ErrorStats.definition_free_cm`).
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
            out = fn(pair.kinect)
            err, free = joint_errors(out, pair.mocap), definition_free_errors(out, pair.mocap)
            overall[name].add(err, pair.kinect.states, definition_free=free)
            grouped.setdefault(g, {}).setdefault(name, ErrorStats(joints)).add(err, pair.kinect.states,
                                                                              definition_free=free)
    return overall, grouped


def motion_of(name: str) -> str:
    """The motion of a clip name: Bandai ``dataset-1_bow_angry_001`` -> ``bow``."""
    parts = name.split("_")
    return parts[1] if len(parts) >= 3 and parts[0].startswith("dataset") else name
