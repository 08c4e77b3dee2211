"""The skeleton sequence: times, joint positions and tracking states of one recording."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import FormatError
from .skeletons import Skeleton

TRACKED, INFERRED, NOT_TRACKED = 2, 1, 0


def _numbers(name: str, value: object, what: str) -> np.ndarray:
    """``np.asarray(value)``; a :class:`FormatError` unless it holds real numbers (not strings,
    objects, complex or a ragged nested list)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:   # ragged nested lists
        raise FormatError(f"{name} must be an array of numbers ({exc})") from None
    if arr.dtype.kind not in "biuf":
        raise FormatError(f"{name} must be {what}, got dtype {arr.dtype}")
    return arr


def real_array(name: str, value: object) -> np.ndarray:
    """``value`` as a C-contiguous float64 array; a :class:`FormatError` for anything that is
    not real numbers (strings, objects, complex)."""
    arr = _numbers(name, value, "real numbers")
    # astype, not ascontiguousarray: that would turn a scalar into shape (1,).
    return arr.astype(np.float64, order="C", copy=False)


def state_array(name: str, value: object) -> np.ndarray:
    """``value`` as a C-contiguous uint8 array of tracking states; a :class:`FormatError` for
    anything but the numbers 0, 1 and 2 (strings, NaN, 1.5, 3, -1, ...)."""
    arr = _numbers(name, value, "numbers 0, 1 or 2")
    if arr.dtype != np.uint8 and arr.size and not np.all(np.isin(arr, (0, 1, 2))):
        bad = arr[~np.isin(arr, (0, 1, 2))].flat[0]
        raise FormatError(f"{name} must be 0 (not tracked), 1 (inferred) or 2 (tracked), got {bad.item()!r}")
    return np.ascontiguousarray(arr, dtype=np.uint8)


@dataclass
class Sequence:
    """One recording of one skeleton.

    Attributes:
        time: ``(T,)`` float64 seconds, strictly increasing.
        positions: ``(T, J, 3)`` float64 metres (camera space: y up, z depth). Not-tracked joints
            may hold any value, NaN included.
        states: ``(T, J)`` uint8, 2 tracked, 1 inferred, 0 not tracked.
        skeleton: the joint set; ``J == skeleton.n_joints``.
    """

    time: np.ndarray
    positions: np.ndarray
    states: np.ndarray
    skeleton: Skeleton

    def __post_init__(self) -> None:
        self.time = real_array("time", self.time)
        self.positions = real_array("positions", self.positions)
        states = _numbers("states", self.states, "numbers 0, 1 or 2")
        j = self.skeleton.n_joints
        t = self.time.shape[0] if self.time.ndim == 1 else -1
        if self.time.ndim != 1:
            raise FormatError(f"time must be 1-D, got shape {self.time.shape}")
        if self.positions.shape != (t, j, 3):
            raise FormatError(f"positions must have shape ({t}, {j}, 3) for {self.skeleton.name}, "
                              f"got {self.positions.shape}")
        if states.shape != (t, j):
            raise FormatError(f"states must have shape ({t}, {j}), got {states.shape}")
        if states.dtype == np.uint8:   # the readers' dtype: only values above 2 can be wrong
            if states.size and states.max() > 2:
                raise FormatError("states must be 0 (not tracked), 1 (inferred) or 2 (tracked)")
        elif states.size:
            f = states.astype(np.float64)
            if not np.all(np.isfinite(f)) or f.min() < 0 or f.max() > 2 or np.any(f != np.round(f)):
                raise FormatError("states must be 0 (not tracked), 1 (inferred) or 2 (tracked)")
        self.states = np.ascontiguousarray(states, dtype=np.uint8)
        if not np.isfinite(self.time).all():
            raise FormatError("time contains NaN or infinite values")
        if t > 1:
            steps = np.diff(self.time)
            if not (steps > 0).all():
                k = int(np.flatnonzero(steps <= 0)[0])
                raise FormatError(f"time must be strictly increasing: frame {k + 1} has time "
                                  f"{float(self.time[k + 1])!r} after {float(self.time[k])!r}")
        # A tracked or inferred joint needs a finite position: a non-finite one anywhere is
        # looked at only then (one pass over the positions in the common case).
        finite = np.isfinite(self.positions).all(axis=2)
        if not finite.all():
            bad = (self.states > NOT_TRACKED) & ~finite
            if bad.any():
                k = int(np.argwhere(bad)[0][0])
                raise FormatError(f"frame {k}: a tracked or inferred joint has a NaN or infinite position")

    @classmethod
    def checked(cls, time: np.ndarray, positions: np.ndarray, states: np.ndarray,
                skeleton: Skeleton) -> "Sequence":
        """A Sequence of arrays a reader has already checked as ``__init__`` does (C-contiguous
        float64 ``time`` and ``positions``, uint8 ``states``, shapes, finite strictly increasing
        times, finite tracked positions), without checking them again."""
        seq = cls.__new__(cls)
        seq.time, seq.positions, seq.states, seq.skeleton = time, positions, states, skeleton
        return seq

    @property
    def n_frames(self) -> int:
        return int(self.time.shape[0])

    @property
    def joints(self) -> tuple[str, ...]:
        return self.skeleton.joints

    def __len__(self) -> int:
        return self.n_frames

    def slice(self, start: int, stop: int) -> "Sequence":
        return Sequence(self.time[start:stop].copy(), self.positions[start:stop].copy(),
                        self.states[start:stop].copy(), self.skeleton)

    def with_positions(self, positions: np.ndarray) -> "Sequence":
        """A copy with new positions and the same times, states and skeleton."""
        return Sequence(self.time.copy(), positions, self.states.copy(), self.skeleton)
