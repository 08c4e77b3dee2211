"""Replay of recorded skeleton sequences (CSV/NPZ, FORMATS.md) as a live source.

One sequence is one user. Several sequences replay together as several users on the union of
their time stamps (a user is in the frames where its sequence has that time, and is reported
lost after its last one). Frames come at the recorded rate (``realtime=True``, the default; a
frame that comes due while the caller is busy is delivered late, never skipped) or as fast as
the caller takes them.
"""

from __future__ import annotations

import os
import time as _time
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from ..errors import SkeletonError
from ..io.csv_npz import read_sequence
from ..sequence import Sequence
from .base import Frame, Source, UserSkeleton

__all__ = ["ReplaySource"]

_TIME_DECIMALS = 6   # time stamps equal to the microsecond are the same frame


class ReplaySource(Source):
    """Replay ``sequences`` (one per user) as frames.

    Args:
        sequences: one :class:`~kinect_recon.sequence.Sequence` or several, of one joint set.
        user_ids: the id of each sequence's user (default 1, 2, ...).
        realtime: deliver each frame at its recorded time (relative to the first frame), or at
            once when False (``--fast``).
        speed: playback rate for ``realtime`` (2.0: twice as fast).
        name: a description for messages.
        clock, sleep: the wall clock and the sleep used for pacing (tests replace them).

    Each frame's ``extra["due"]`` is the wall-clock time (``clock()``) it was due at, so a
    caller can measure its end-to-end latency; with ``realtime=False`` it is the time the frame
    was produced.
    """

    def __init__(self, sequences: Sequence | Iterable[Sequence], user_ids: Iterable[int] | None = None,
                 realtime: bool = True, speed: float = 1.0, name: str = "replay",
                 clock: Callable[[], float] = _time.perf_counter,
                 sleep: Callable[[float], None] = _time.sleep) -> None:
        seqs = [sequences] if isinstance(sequences, Sequence) else list(sequences)
        if not seqs:
            raise SkeletonError("replay needs at least one sequence")
        skeletons = {s.skeleton.name for s in seqs}
        if len(skeletons) != 1:
            raise SkeletonError(f"replayed sequences must share one joint set, got {sorted(skeletons)}")
        ids = list(user_ids) if user_ids is not None else list(range(1, len(seqs) + 1))
        if len(ids) != len(seqs) or len(set(ids)) != len(ids):
            raise ValueError("user_ids must give one distinct id per sequence")
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed!r}")
        self.sequences = seqs
        self.user_ids = [int(i) for i in ids]
        self.skeleton = seqs[0].skeleton
        self.realtime = realtime
        self.speed = float(speed)
        self.name = name
        self._clock, self._sleep = clock, sleep
        self._closed = False

    @classmethod
    def from_files(cls, paths: Iterable[str | os.PathLike[str]], **options: object) -> "ReplaySource":
        """Replay the sequence files ``paths`` (``.csv``/``.npz``), one user each."""
        files = [Path(p) for p in paths]
        name = "replay:" + ",".join(p.name for p in files)
        return cls([read_sequence(p) for p in files], name=name, **options)  # type: ignore[arg-type]

    @property
    def n_frames(self) -> int:
        """Frames this source yields (the union of the sequences' time stamps)."""
        return len(self._timeline()[0])

    def _timeline(self) -> tuple[np.ndarray, list[np.ndarray]]:
        keys = [np.round(s.time, _TIME_DECIMALS) for s in self.sequences]
        union = np.unique(np.concatenate(keys))
        # rows[k][i]: the row of sequence k at union time i, or -1
        rows = []
        for key in keys:
            pos = np.searchsorted(key, union)
            pos_c = np.minimum(pos, len(key) - 1)
            rows.append(np.where(key[pos_c] == union, pos_c, -1))
        return union, rows

    def frames(self) -> Iterator[Frame]:
        union, rows = self._timeline()
        last = [int(np.flatnonzero(r >= 0)[-1]) for r in rows]
        t_first = float(union[0]) if union.size else 0.0
        start = self._clock()
        for i, t in enumerate(union.tolist()):
            if self._closed:
                return
            due = start + (t - t_first) / self.speed if self.realtime else self._clock()
            if self.realtime:
                wait = due - self._clock()
                if wait > 0:
                    self._sleep(wait)
            users = []
            lost = []
            for k, seq in enumerate(self.sequences):
                r = int(rows[k][i])
                if r >= 0:
                    users.append(UserSkeleton(self.user_ids[k], seq.positions[r], seq.states[r]))
                elif i == last[k] + 1:
                    lost.append(self.user_ids[k])
            k0 = next(k for k in range(len(rows)) if rows[k][i] >= 0)
            exact = float(self.sequences[k0].time[int(rows[k0][i])])   # not the rounded key
            yield Frame(time=exact, users=tuple(users), lost=tuple(lost), index=i,
                        extra={"due": due})

    def close(self) -> None:
        self._closed = True
