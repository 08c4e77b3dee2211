"""The evaluation report's data: the clips, their data source, and one pass that runs every
method on every clip and collects its errors, smoothness and wall time (:func:`collect`).

Split from :mod:`kinect_recon.apps.report` (issue 26), which writes the tables, JSON and figures
of a :class:`Collection`: the figures (:mod:`kinect_recon.viz.report_plots`) and the 3D viewer
read a :class:`Collection` too, so it sits below them, and the writer above.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import FormatError, KinectReconError
from ..io.csv_npz import SUFFIXES, Pair, comment_lines, find_pairs, read_pair, read_sequence
from ..method.model import Model
from ..options import ABLATION
from ..sequence import NOT_TRACKED, Sequence
from ..skeletons import Skeleton
from .evaluate import ErrorStats, definition_free_errors, joint_errors, motion_of
from .metrics import SmoothnessStats

MethodFn = Callable[[Sequence], np.ndarray]

#: Joints tried in order for ``--joint``'s default (the paper's Figure 6 shows a hand).
DEFAULT_JOINTS = ("HandRight", "WristRight", "RightHand", "HandLeft", "WristLeft", "LeftHand")
#: Label of the ground truth in the smoothness tables.
TRUTH = "ground truth"


# ---------------------------------------------------------------- input

@dataclass
class Clip:
    """One recording: the sensor's sequence, its ground truth if any, and the file it came from."""

    name: str
    kinect: Sequence
    truth: Sequence | None
    path: Path

    @property
    def motion(self) -> str:
        return motion_of(self.name)

    def pair(self) -> Pair:
        if self.truth is None:
            raise KinectReconError(f"{self.path}: no ground truth")
        return Pair(self.name, self.kinect, self.truth)


def _sequence_files(folder: Path) -> list[tuple[str, Path]]:
    """``(name, path)`` of every sequence file in ``folder`` that is not a pair's mocap half."""
    out = []
    for p in sorted(folder.iterdir()):
        if not p.is_file() or p.suffix.lower() not in SUFFIXES or p.name.startswith("."):
            continue
        stem = p.name[: -len(p.suffix)]
        if stem.endswith(".mocap"):
            continue
        out.append((stem[: -len(".kinect")] if stem.endswith(".kinect") else stem, p))
    return out


def load_clips(folder: str | Path, truth: bool = True) -> list[Clip]:
    """The clips of ``folder``: its pairs (``truth=True``), or every sequence file in it with no
    ground truth (``truth=False``; a pair's mocap file is ignored then). Sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"{folder}: not a directory")
    if not truth:
        files = _sequence_files(folder)
        if not files:
            raise FormatError(f"{folder}: no skeleton sequences (.csv or .npz) found")
        clips = [Clip(name, read_sequence(path), None, path) for name, path in files]
    else:
        clips = _load_pairs(folder)
    first = clips[0].kinect.skeleton.name
    for c in clips:
        if c.kinect.skeleton.name != first:
            raise FormatError(f"{c.path}: joint set {c.kinect.skeleton.name!r}, but "
                              f"{clips[0].path.name} has {first!r}; evaluate one joint set at a time")
    return clips


def _load_pairs(folder: Path) -> list[Clip]:
    try:
        found = find_pairs(folder)
    except FormatError as exc:
        msg = str(exc)
        if "no paired recordings" in msg and _sequence_files(folder):
            raise FormatError(f"{msg}; it holds skeleton sequences without ground truth: add "
                              "--no-truth to report their smoothness only") from None
        if "no matching" in msg and ".mocap." in msg:
            raise FormatError(f"{msg} (add --no-truth to evaluate the sequences without ground truth)") from None
        raise
    clips = []
    for name, kinect_path, mocap_path in found:
        pair = read_pair(name, kinect_path, mocap_path)
        clips.append(Clip(name, pair.kinect, pair.mocap, kinect_path))
    return clips


@dataclass(frozen=True)
class DataSource:
    """What the files say about where the data comes from."""

    label: str          # SIMULATED, REAL or UNLABELLED
    note: str           # the first comment line that says so (or why UNLABELLED)
    files: int          # how many files carry the label

    @property
    def title(self) -> str:
        return f"{self.label} data"


def data_source(paths: list[Path]) -> DataSource:
    """SIMULATED if any file's comments say SIMULATED; REAL if they say REAL; else UNLABELLED."""
    found: dict[str, list[str]] = {"SIMULATED": [], "REAL": []}
    for path in paths:
        for label in found:
            hit = next((c for c in comment_lines(path) if label in c), None)
            if hit is not None:
                found[label].append(hit)
                break
    for label in ("SIMULATED", "REAL"):
        if found[label]:
            return DataSource(label, found[label][0], len(found[label]))
    return DataSource("UNLABELLED", "the files carry no comment saying SIMULATED or REAL", 0)


def resolve_methods(spec: str, model: Model, engine: str = "rust") -> tuple[dict[str, MethodFn], dict[str, str]]:
    """``(name -> method, skipped name -> reason)`` for a ``--methods`` value.

    A comma-separated list builds exactly those methods (an unknown or unusable one is an error);
    ``all`` builds every method registered in :data:`kinect_recon.methods.METHODS` that this model
    supports and lists the others, with the reason, as skipped.
    """
    from . import methods as registry

    names = [m.strip() for m in spec.split(",") if m.strip()]
    if not names:
        raise KinectReconError("--methods names no method")
    if names == ["all"]:
        out: dict[str, MethodFn] = {}
        skipped: dict[str, str] = {}
        for name in registry.METHODS:
            try:
                out[name] = registry.make_method(name, model, engine=engine)
            except KinectReconError as exc:
                skipped[name] = str(exc)
        return out, skipped
    if len(set(names)) != len(names):
        raise KinectReconError(f"--methods names a method twice: {spec}")
    return {n: registry.make_method(n, model, engine=engine) for n in names}, {}


def choose_joint(skeleton: Skeleton, joint: str | None, truth: Sequence | None = None) -> str:
    """``joint`` if given (checked), else the first of :data:`DEFAULT_JOINTS` in the skeleton that
    has ground truth in ``truth`` (if given)."""
    if joint is not None:
        skeleton.index(joint)       # raises SkeletonError naming the joint set
        return joint
    for name in DEFAULT_JOINTS:
        if name in skeleton.joints:
            j = skeleton.index(name)
            if truth is None or np.any(truth.states[:, j] > NOT_TRACKED):
                return name
    return skeleton.joints[0]


# ---------------------------------------------------------------- collection

@dataclass
class MethodRun:
    """What one method produced over all clips."""

    errors: ErrorStats | None
    smooth: SmoothnessStats
    seconds: float = 0.0          # the runs on whole clips
    frames: int = 0
    clips: int = 0
    first_seconds: float = 0.0    # separate runs on each clip's first frame only: set-up + 1 frame

    @property
    def latency_us(self) -> float:
        """Wall time per frame of the offline runs, microseconds, per-clip set-up included."""
        return 1e6 * self.seconds / self.frames if self.frames else float("nan")

    @property
    def setup_ms(self) -> float:
        """Wall time of a one-frame run (set-up and one frame) per clip, milliseconds."""
        return 1e3 * self.first_seconds / self.clips if self.clips else float("nan")

    @property
    def frame_us(self) -> float:
        """Wall time per frame once set up, microseconds: (whole-clip runs - one-frame runs) /
        (frames - clips). A difference of two timings, so noisy for very cheap methods."""
        n = self.frames - self.clips
        return 1e6 * (self.seconds - self.first_seconds) / n if n > 0 else float("nan")


@dataclass
class Collection:
    """Everything :func:`collect` measured."""

    clips: list[Clip]
    methods: list[str]
    runs: dict[str, MethodRun]
    truth_smooth: SmoothnessStats | None
    grouped: dict[str, dict[str, ErrorStats]]            # motion -> method -> errors
    per_clip: dict[str, dict[str, ErrorStats]]           # clip -> method -> errors
    ablation: dict[str, ErrorStats]                      # label -> errors (raw included)
    ablation_grouped: dict[str, dict[str, ErrorStats]]   # motion -> label -> errors
    shown: Clip                                          # the clip of the figures
    shown_outputs: dict[str, np.ndarray]                 # method -> (T, J, 3) on that clip
    shown_errors: dict[str, np.ndarray] = field(default_factory=dict)   # method -> (T, J) m
    skipped: dict[str, str] = field(default_factory=dict)
    fit: dict[str, dict[str, float]] | None = None       # method -> with/without the skeleton fit
    fit_outputs: dict[str, np.ndarray] = field(default_factory=dict)    # method -> fitted, shown clip

    @property
    def has_truth(self) -> bool:
        return self.truth_smooth is not None

    @property
    def overall(self) -> dict[str, ErrorStats]:
        return {m: r.errors for m, r in self.runs.items() if r.errors is not None}

    @property
    def frames(self) -> int:
        return sum(c.kinect.n_frames for c in self.clips)


def ablation_methods(model: Model, engine: str = "rust") -> dict[str, MethodFn]:
    """``raw`` and the gp method under each energy ablation of :data:`ABLATION`."""
    from .methods import make_method

    out = {"raw": make_method("raw", model)}
    for label, options in ABLATION.items():
        out[label] = make_method("gp", model, engine=engine, **options)
    return out


def _pick_clip(clips: list[Clip], name: str | None) -> Clip:
    if name is None:
        return clips[0]
    for c in clips:
        if c.name == name:
            return c
    names = ", ".join(c.name for c in clips[:5]) + (", ..." if len(clips) > 5 else "")
    raise KinectReconError(f"--clip {name!r}: no such clip (clips: {names})")


def collect(clips: list[Clip], methods: dict[str, MethodFn], ablation: dict[str, MethodFn] | None = None,
            clip: str | None = None, progress: bool = False) -> Collection:
    """Run every method (and every ablation variant, where there is ground truth) on every clip.

    Smoothness is measured on the joints the sensor tracked or inferred in each frame (the same
    frames for every method, so raw's not-tracked placeholders never count), the ground truth's on
    those of them it has.
    """
    if not clips:
        raise KinectReconError("no clips to evaluate")
    if not methods:
        raise KinectReconError("no methods to evaluate")
    has_truth = clips[0].truth is not None
    if any((c.truth is not None) != has_truth for c in clips):
        raise KinectReconError("some clips have ground truth and some do not")
    shown = _pick_clip(clips, clip)
    skeleton = clips[0].kinect.skeleton
    joints = skeleton.joints
    runs = {m: MethodRun(ErrorStats(joints) if has_truth else None, SmoothnessStats(skeleton)) for m in methods}
    truth_smooth = SmoothnessStats(skeleton) if has_truth else None
    ablation = ablation if has_truth and ablation else {}
    abl = {label: ErrorStats(joints) for label in ablation}
    grouped: dict[str, dict[str, ErrorStats]] = {}
    abl_grouped: dict[str, dict[str, ErrorStats]] = {}
    per_clip: dict[str, dict[str, ErrorStats]] = {}
    shown_outputs: dict[str, np.ndarray] = {}
    shown_errors: dict[str, np.ndarray] = {}
    items: Any = clips
    if progress:
        from tqdm import tqdm
        items = tqdm(clips, desc="report", unit="clip")
    for c in items:
        seq = c.kinect
        present = seq.states > NOT_TRACKED
        if c.truth is not None and truth_smooth is not None:
            truth_smooth.add(c.truth.positions, c.truth.time, present & (c.truth.states > NOT_TRACKED))
        first = seq.slice(0, 1)
        for name, fn in methods.items():
            run = runs[name]
            t0 = time.perf_counter()
            fn(first)
            t1 = time.perf_counter()
            out = fn(seq)
            run.seconds += time.perf_counter() - t1
            run.first_seconds += t1 - t0
            run.frames += seq.n_frames
            run.clips += 1
            run.smooth.add(out, seq.time, present)
            if c is shown:
                shown_outputs[name] = out
            if c.truth is not None and run.errors is not None:
                err, free = joint_errors(out, c.truth), definition_free_errors(out, c.truth)
                run.errors.add(err, seq.states, definition_free=free)
                grouped.setdefault(c.motion, {}).setdefault(name, ErrorStats(joints)).add(
                    err, seq.states, definition_free=free)
                per_clip.setdefault(c.name, {}).setdefault(name, ErrorStats(joints)).add(
                    err, seq.states, definition_free=free)
                if c is shown:
                    shown_errors[name] = err
        for label, fn in ablation.items():
            assert c.truth is not None
            err = joint_errors(fn(seq), c.truth)
            abl[label].add(err)
            abl_grouped.setdefault(c.motion, {}).setdefault(label, ErrorStats(joints)).add(err)
    return Collection(clips=clips, methods=list(methods), runs=runs, truth_smooth=truth_smooth,
                      grouped=grouped, per_clip=per_clip, ablation=abl, ablation_grouped=abl_grouped,
                      shown=shown, shown_outputs=shown_outputs, shown_errors=shown_errors)


def add_skeleton_fit(col: Collection, methods: dict[str, MethodFn], model: Model) -> None:
    """Every method again with the constant-bone skeleton fitted to its output
    (:func:`kinect_recon.skeleton_fit.fit_sequence`: the rest skeleton from the whole clip; a
    model's output weighs the joints the model reconstructs, raw's all joints alike): error and
    bone-length sd with and without the fit, into ``col.fit`` (and the shown clip's fitted
    skeletons into ``col.fit_outputs``, for the GIF). Where the model's own output stage is the
    fit (``EnergyConfig.skeleton_fit``), gp's "without" is its free output (``skeleton_fit=False``)."""
    from .methods import make_method
    from ..method.skeleton_fit import fit_sequence, model_weights

    weights = model_weights(model)
    skeleton = col.clips[0].kinect.skeleton
    free_fn = dict(methods)
    if "gp" in free_fn and model.energy.skeleton_fit:
        free_fn["gp"] = make_method("gp", model, skeleton_fit=False)
    errors = {m: (ErrorStats(skeleton.joints), ErrorStats(skeleton.joints)) for m in col.methods}
    smooth = {m: (SmoothnessStats(skeleton), SmoothnessStats(skeleton)) for m in col.methods}
    for c in col.clips:
        seq = c.kinect
        for m in col.methods:
            free = free_fn[m](seq)
            fitted = fit_sequence(seq.with_positions(free), weights=None if m == "raw" else weights)
            for k, pos in enumerate((free, fitted.positions)):
                smooth[m][k].add(pos, seq.time, seq.states > NOT_TRACKED)
                if c.truth is not None:
                    errors[m][k].add(joint_errors(pos, c.truth))
            if c is col.shown:
                col.fit_outputs[m] = fitted.positions
    col.fit = {}
    for m in col.methods:
        row = {"bone_length_sd_cm": smooth[m][0].bone_sd_cm, "fit_bone_length_sd_cm": smooth[m][1].bone_sd_cm}
        if col.runs[m].errors is not None:
            row.update({"mean_error_cm": errors[m][0].mean_cm, "fit_mean_error_cm": errors[m][1].mean_cm,
                        "fit_change_cm": errors[m][1].mean_cm - errors[m][0].mean_cm})
        col.fit[m] = row
