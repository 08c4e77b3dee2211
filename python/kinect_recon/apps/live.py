"""The real-time loop: capture -> reconstruct -> output, one :class:`Reconstructor` per user.

:class:`LiveLoop` reads :class:`~kinect_recon.capture.Frame` objects from a source, runs each
tracked user's skeleton through that user's own Reconstructor (a new user id gets a fresh one;
an id the source reports lost, or that has not been seen for ``drop_after`` seconds, is
dropped), and passes the results on: to a recording (:class:`Recorder`, the interchange CSV,
flushed row by row so a crash or Ctrl-C loses at most the frame being written), to an image
sequence (:class:`~kinect_recon._live_view.FrameWriter`), to a callback, and to a status line
on stderr (fps, reconstruction latency p50/p99, users) refreshed in place.

Recording names: with one user the file is ``OUT`` itself; as soon as a second user id
appears, every user gets ``OUT`` with a ``.user<ID>`` suffix before the extension (the first
user's file is renamed then), so a take with several users never mixes them in one file.
"""

from __future__ import annotations

import os
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

import numpy as np

from ..capture.base import Frame, Source
from ..method.engine import Reconstructor
from ..errors import FormatError
from ..io.csv_npz import csv_header, format_csv_row
from ..method.model import Model
from ..skeletons import Skeleton

__all__ = ["LiveLoop", "LiveStats", "Recorder", "StreamingCSVWriter", "user_path"]


# ---------------------------------------------------------------- recording

def user_path(path: str | os.PathLike[str], user_id: int) -> Path:
    """``OUT`` with the ``.user<ID>`` suffix before its extension: ``take.csv`` -> ``take.user2.csv``."""
    p = Path(path)
    return p.with_name(f"{p.stem}.user{int(user_id)}{p.suffix}")


class StreamingCSVWriter:
    """Writes a skeleton sequence (FORMATS.md CSV) one frame at a time, flushing every row.

    The header and rows are :func:`kinect_recon.io.csv_header` / :func:`~kinect_recon.io.format_csv_row`,
    so the file reads back with :func:`kinect_recon.io.read_sequence` exactly as a batch-written one.
    """

    def __init__(self, path: str | os.PathLike[str], skeleton: Skeleton, comments: list[str] | None = None) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() != ".csv":
            raise FormatError(f"{self.path}: a live recording is written as it comes, in CSV; "
                              "name a .csv file (convert afterwards if you need .npz)")
        self.skeleton = skeleton
        self.rows = 0
        self._fh: Any = open(self.path, "w", encoding="utf-8", newline="\n")
        self._fh.write(f"# skeleton: {skeleton.name}\n")
        for c in comments or []:
            for line in str(c).splitlines() or [""]:
                self._fh.write(f"# {line}\n")
        self._fh.write(csv_header(skeleton) + "\n")
        self._fh.flush()

    def write(self, time: float, positions: np.ndarray, states: np.ndarray) -> None:
        """Append one frame and flush it to the operating system."""
        self._fh.write(format_csv_row(time, positions, states) + "\n")
        self._fh.flush()
        self.rows += 1

    def move_to(self, path: str | os.PathLike[str]) -> None:
        """Rename the file (closed, renamed, reopened for appending: portable to Windows)."""
        self._fh.close()
        os.replace(self.path, path)
        self.path = Path(path)
        self._fh = open(self.path, "a", encoding="utf-8", newline="\n")

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


class Recorder:
    """Per-user recordings under one name (``OUT`` for one user, ``OUT.user<ID>`` for several)."""

    def __init__(self, path: str | os.PathLike[str], skeleton: Skeleton, comments: list[str] | None = None) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() != ".csv":
            raise FormatError(f"{self.path}: a live recording is written as it comes, in CSV; name a .csv file")
        if not self.path.parent.is_dir():
            raise FormatError(f"{self.path}: folder {self.path.parent} does not exist")
        self.skeleton = skeleton
        self.comments = list(comments or [])
        self.writers: dict[int, StreamingCSVWriter] = {}

    @property
    def paths(self) -> dict[int, Path]:
        """The file of each user recorded so far."""
        return {uid: w.path for uid, w in self.writers.items()}

    def write(self, user_id: int, time: float, positions: np.ndarray, states: np.ndarray) -> None:
        w = self.writers.get(user_id)
        if w is None:
            if len(self.writers) == 1:          # a second user: both get .user<ID> names
                (first, fw), = self.writers.items()
                fw.move_to(user_path(self.path, first))
            target = self.path if not self.writers else user_path(self.path, user_id)
            w = self.writers[user_id] = StreamingCSVWriter(
                target, self.skeleton, self.comments + [f"user id: {user_id}"])
        w.write(time, positions, states)

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


# ---------------------------------------------------------------- statistics

@dataclass
class LiveStats:
    """What a run of the loop did.

    ``recon_us``: per frame, the time spent reconstructing every user of the frame (microseconds).
    ``new_user_us``: per new user id, building its Reconstructor (once, before its first step).
    ``latency_us``: per frame, from the time the frame was due (a replay's schedule; for a sensor
    the time it was read) until its outputs were written.
    ``dropped``: frames the source delivered that the loop did not reconstruct (time not
    increasing for a user); it is 0 unless the source's clock misbehaves.
    """

    frames: int = 0
    user_frames: int = 0
    dropped: int = 0
    users_seen: set[int] = field(default_factory=set)
    recon_us: list[float] = field(default_factory=list)
    new_user_us: list[float] = field(default_factory=list)
    latency_us: list[float] = field(default_factory=list)
    wall_s: float = 0.0

    @staticmethod
    def _pct(values: list[float], q: float) -> float:
        return float(np.percentile(values, q)) if values else float("nan")

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else float("nan")

    def recon_p(self, q: float) -> float:
        return self._pct(self.recon_us, q)

    def latency_p(self, q: float) -> float:
        return self._pct(self.latency_us, q)

    def summary(self) -> str:
        return (f"{self.frames} frames ({self.user_frames} user frames, {len(self.users_seen)} users) "
                f"in {self.wall_s:.1f} s, {self.fps:.1f} fps; reconstruction per frame p50 "
                f"{self.recon_p(50):.0f} us, p99 {self.recon_p(99):.0f} us; frame latency p50 "
                f"{self.latency_p(50) / 1000:.2f} ms, p99 {self.latency_p(99) / 1000:.2f} ms; "
                f"dropped {self.dropped}")


class StatusLine:
    """The status line on a terminal, rewritten in place at most ``rate`` times a second."""

    def __init__(self, stream: TextIO, rate: float = 4.0, window: int = 300) -> None:
        self.stream, self.period, self.window = stream, 1.0 / rate, window
        self._last = 0.0
        self._tty = bool(getattr(stream, "isatty", lambda: False)())
        self._frames: list[float] = []

    def update(self, stats: LiveStats, users: int, now: float) -> None:
        self._frames = (self._frames + [now])[-self.window:]
        if not self._tty or now - self._last < self.period:
            return
        self._last = now
        span = self._frames[-1] - self._frames[0]
        fps = (len(self._frames) - 1) / span if span > 0 else 0.0
        recent = stats.recon_us[-self.window:]
        self.stream.write(f"\r{stats.frames:>7} frames {fps:5.1f} fps  reconstruction p50 "
                          f"{LiveStats._pct(recent, 50):6.0f} us p99 {LiveStats._pct(recent, 99):6.0f} us"
                          f"  users {users}   ")
        self.stream.flush()

    def finish(self, stats: LiveStats) -> None:
        if self._tty:
            self.stream.write("\n")
        self.stream.write(f"live: {stats.summary()}\n")
        self.stream.flush()


# ---------------------------------------------------------------- the loop

FrameCallback = Callable[[Frame, dict[int, np.ndarray]], None]


class LiveLoop:
    """Run ``source`` through ``model``, one Reconstructor per user id.

    Args:
        model: the trained model (the source must deliver its joint set).
        source: a :class:`~kinect_recon.capture.Source`.
        record: write the reconstructed frames here (CSV; see :class:`Recorder`).
        record_raw: write the source's frames here (same naming).
        status: the stream for the status line (None: quiet).
        show: a folder to write an image per frame (raw vs reconstructed), or None.
        view: an object whose ``write(frame, results, novelty)`` gets each frame's outputs and
            each user's novelty, and whose ``close()`` ends it: :class:`kinect_recon.viewer.LiveView`.
        drop_after: seconds (source time) after which an unseen user is dropped.
        options: energy options for every Reconstructor (see :class:`kinect_recon.Reconstructor`).
    """

    def __init__(self, model: Model, source: Source, record: str | os.PathLike[str] | None = None,
                 record_raw: str | os.PathLike[str] | None = None, status: TextIO | None = sys.stderr,
                 show: str | os.PathLike[str] | None = None, drop_after: float = 1.0,
                 view: Any = None, **options: Any) -> None:
        if source.skeleton.name != model.skeleton.name:
            raise FormatError(f"{source.name}: delivers {source.skeleton.name} joints, the model is "
                              f"for {model.skeleton.name}")
        self.model, self.source, self.options = model, source, options
        self.drop_after = float(drop_after)
        self.reconstructors: dict[int, Reconstructor] = {}
        self._last_seen: dict[int, float] = {}
        self._last_time: dict[int, float] = {}
        note = [f"live capture from {source.name} by kinect-recon"]
        self.recorder = Recorder(record, model.skeleton, note + ["reconstructed (gp)"]) if record else None
        self.raw_recorder = Recorder(record_raw, model.skeleton, note + ["raw (as the source gave it)"]) \
            if record_raw else None
        self.status = StatusLine(status) if status is not None else None
        self.viewer = None
        if show is not None:
            from ..viz.live_view import FrameWriter
            self.viewer = FrameWriter(Path(show), model.skeleton)
        self.view = view
        self.stats = LiveStats()
        self._early: dict[int, list[tuple[float, np.ndarray, np.ndarray]]] = {}

    #: Frames of each user kept (the first ones) for the end-of-run novelty check.
    NOVELTY_FRAMES = 90

    def novelty_warning(self) -> str | None:
        """One line when the users' first frames lie mostly outside the model's training data
        (:mod:`kinect_recon.novelty`), else None; ``run`` writes it to the status stream."""
        from ..method.novelty import WARN_FRAMES, novelty, warning
        from ..sequence import Sequence

        values = []
        for frames in self._early.values():
            if len(frames) < 3:
                continue
            seq = Sequence(np.array([f[0] for f in frames]), np.array([f[1] for f in frames]),
                           np.array([f[2] for f in frames]), self.model.skeleton)
            values.append(novelty(self.model, seq, max_frames=WARN_FRAMES))
        return warning(self.model, np.concatenate(values), f"live input from {self.source.name}") \
            if values else None

    def _reconstructor(self, user_id: int) -> Reconstructor:
        rec = self.reconstructors.get(user_id)
        if rec is None:
            rec = self.reconstructors[user_id] = Reconstructor(self.model, **self.options)
            self.stats.users_seen.add(user_id)
        return rec

    def _forget(self, user_id: int) -> None:
        self.reconstructors.pop(user_id, None)
        self._last_seen.pop(user_id, None)
        self._last_time.pop(user_id, None)

    def process(self, frame: Frame) -> dict[int, np.ndarray]:
        """Reconstruct every user of one frame: ``{user_id: positions (J, 3)}``."""
        for uid in frame.lost:
            self._forget(uid)
        for uid in [u for u, t in self._last_seen.items() if frame.time - t > self.drop_after]:
            self._forget(uid)
        out: dict[int, np.ndarray] = {}
        todo = []
        for user in frame.users:
            uid = user.user_id
            if uid in self._last_time and frame.time <= self._last_time[uid]:
                self.stats.dropped += 1          # the Reconstructor needs increasing time
                continue
            if uid not in self.reconstructors:   # a new user: built outside the timed steps
                t_new = _time.perf_counter_ns()
                self._reconstructor(uid)
                self.stats.new_user_us.append((_time.perf_counter_ns() - t_new) / 1000.0)
            todo.append((self.reconstructors[uid], user))
        t0 = _time.perf_counter_ns()
        for rec, user in todo:
            out[user.user_id] = rec.step(user.positions, user.states, frame.time)
        self.stats.recon_us.append((_time.perf_counter_ns() - t0) / 1000.0)
        for _, user in todo:
            self._last_seen[user.user_id] = self._last_time[user.user_id] = frame.time
            early = self._early.setdefault(user.user_id, [])
            if len(early) < self.NOVELTY_FRAMES:
                early.append((frame.time, np.array(user.positions, dtype=np.float64),
                              np.array(user.states, dtype=np.uint8)))
        self.stats.user_frames += len(out)
        return out

    def _emit(self, frame: Frame, results: dict[int, np.ndarray]) -> None:
        for user in frame.users:
            fixed = results.get(user.user_id)
            if fixed is None:
                continue
            if self.recorder is not None:
                self.recorder.write(user.user_id, frame.time, fixed, user.states)
            if self.raw_recorder is not None:
                self.raw_recorder.write(user.user_id, frame.time, user.positions, user.states)
        if self.viewer is not None:
            self.viewer.write(frame, results)
        if self.view is not None:
            self.view.write(frame, results, {uid: self.reconstructors[uid].novelty for uid in results})

    def run(self, duration: float | None = None, max_frames: int | None = None,
            on_frame: FrameCallback | None = None) -> LiveStats:
        """Run until the source ends, ``duration`` seconds (wall clock) or ``max_frames`` frames."""
        start = _time.perf_counter()
        try:
            for frame in self.source:
                results = self.process(frame)
                self._emit(frame, results)
                if on_frame is not None:
                    on_frame(frame, results)
                now = _time.perf_counter()
                due = frame.extra.get("due") if frame.extra else None
                self.stats.latency_us.append(1e6 * (now - (due if due is not None else now)))
                self.stats.frames += 1
                if self.status is not None:
                    self.status.update(self.stats, len(results), now)
                if (max_frames is not None and self.stats.frames >= max_frames) or \
                        (duration is not None and now - start >= duration):
                    break
        finally:
            self.stats.wall_s = _time.perf_counter() - start
            self.close()
            if self.status is not None:
                self.status.finish(self.stats)
                line = self.novelty_warning()
                if line:
                    self.status.stream.write(line + "\n")
        return self.stats

    def close(self) -> None:
        """Close the recordings and the source."""
        for r in (self.recorder, self.raw_recorder):
            if r is not None:
                r.close()
        self.source.close()
        if self.view is not None:
            self.view.close()
