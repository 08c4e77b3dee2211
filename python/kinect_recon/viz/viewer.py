"""The interactive 3D viewer: raw, corrected and ground-truth skeletons in Rerun.

``kinect-recon view FILE...`` (:func:`view_clips`), ``kinect-recon live ... --view``
(:class:`LiveView`) and ``kinect-recon evaluate --report DIR --rrd`` (:func:`save_worst`) log
the same entities (docs/viewer.md) through the Rerun SDK, the optional extra
``kinect_recon[viewer]`` (``rerun-sdk`` 0.41):

- ``raw/joints``, ``raw/bones``: the sensor's skeleton; a joint's colour is its tracking state
  (grey tracked, amber inferred, red not tracked, the latter only where the file gives a
  position that is not the SDK's ``0,0,0``); its class id is the state and its keypoint id the
  joint index, so hovering names both.
- ``METHOD/joints``, ``METHOD/bones`` (``gp``, ``holt``, ...): each method's output in its own
  colour; ``truth/joints``, ``truth/bones``: the ground truth (joints it has only).
- ``plots/error_cm/METHOD``: per frame, the mean joint error against the truth, cm;
  ``plots/novelty/gp``: the GP's novelty (:mod:`kinect_recon.novelty`);
  ``plots/joint_states/{tracked,inferred,not_tracked}``: how many joints the sensor gave so.
- ``floor`` (a grid at the height of the lowest joints), ``sensor`` (the camera, the origin),
  ``about`` (what the data are: SIMULATED / REAL from the files' comments, the model).

The timeline ``time`` is the files' ``time`` column as a duration; a dropped frame (a step over
1.5 times the median) is a gap: everything is cleared until the next frame.

Several recordings (a paired folder, several files) go into one recording under one prefix
each (``CLIP/raw/joints``...), one tab per clip. Offline data are sent as whole columns
(``send_columns``, one call per entity rather than one per frame and entity): ``kinect-recon
view`` on the bundled 10 s sample writes its ``.rrd`` in 1.0-1.7 s, Python start and imports
included, 0.2 s of it reading, reconstructing and logging (docs/viewer.md, "Measured").
"""

from __future__ import annotations

import os
import queue
import re
import sys
import threading
import time as _time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping

import numpy as np

from ..errors import FormatError, KinectReconError
from ..sequence import INFERRED, NOT_TRACKED, TRACKED, Sequence
from ..skeletons import Skeleton

if TYPE_CHECKING:
    from ..capture.base import Frame
    from ..method.model import Model
    from ..evaluation.collect import Clip, Collection

__all__ = ["COLOURS", "LiveView", "ViewClip", "import_rerun", "load_view_clips", "prepare_clips",
           "save_worst", "view_clips", "write_recording"]

APP_ID = "kinect_recon"
TIMELINE = "time"
#: A step between frames longer than this many times the median step is a dropped-frame gap.
GAP_FACTOR = 1.5

Colour = tuple[int, int, int]
#: One colour per skeleton; methods not listed take PALETTE's colours in order.
COLOURS: dict[str, Colour] = {"raw": (150, 150, 150), "gp": (40, 90, 220), "truth": (40, 170, 80),
                              "holt": (150, 80, 200), "one-euro": (230, 120, 30), "kalman": (0, 160, 170),
                              "shen-rf": (200, 60, 120), "shum-knn": (120, 110, 40),
                              "mean-offset": (90, 90, 160)}
PALETTE: tuple[Colour, ...] = ((140, 86, 75), (188, 189, 34), (23, 190, 207), (127, 127, 127))
INFERRED_COLOUR: Colour = (240, 170, 0)
NOT_TRACKED_COLOUR: Colour = (220, 40, 40)
STATE_NAMES = {TRACKED: "tracked", INFERRED: "inferred", NOT_TRACKED: "not tracked"}
STATE_COLOURS = {TRACKED: COLOURS["raw"], INFERRED: INFERRED_COLOUR, NOT_TRACKED: NOT_TRACKED_COLOUR}
JOINT_RADIUS, LOST_RADIUS, BONE_RADIUS = 0.02, 0.012, 0.008


# ---------------------------------------------------------------- the SDK

def import_rerun() -> Any:
    """The ``rerun`` module; one clear error where the optional extra is not installed."""
    try:
        import rerun
    except ImportError:
        raise KinectReconError("the viewer needs the Rerun SDK, which is not installed: "
                               "pip install 'kinect_recon[viewer]' (rerun-sdk 0.41, Python >= 3.11)") from None
    return rerun


def check_display() -> None:
    """An error where a viewer window cannot open (Linux without X11 or Wayland)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise KinectReconError("no display to open the viewer on (neither DISPLAY nor WAYLAND_DISPLAY is set): "
                               "add --save OUT.rrd and open the file where there is one (rerun OUT.rrd)")


def _check_rrd_path(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if p.suffix.lower() != ".rrd":
        raise FormatError(f"{p}: a Rerun recording is written as .rrd; name a .rrd file")
    if not p.parent.is_dir():
        raise FormatError(f"{p}: folder {p.parent} does not exist")
    if p.is_dir():
        raise FormatError(f"{p}: is a directory")
    return p


def colour_of(name: str, order: int = 0) -> Colour:
    return COLOURS.get(name, PALETTE[order % len(PALETTE)])


def _rgba(colour: Colour) -> np.ndarray:
    return np.array([*colour, 255], dtype=np.uint8)


def _part(name: str) -> str:
    """``name`` as one entity-path part (letters, digits, ``_.-``)."""
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", name) or "_"


# ---------------------------------------------------------------- the data

@dataclass
class ViewClip:
    """One recording ready to log: the sensor's sequence, its truth, each method's output."""

    name: str
    kinect: Sequence
    truth: Sequence | None
    path: Path
    outputs: dict[str, np.ndarray]         # method -> (T, J, 3), raw left out
    novelty: np.ndarray | None = None      # (T,) the gp method's, where it ran


def _mocap_beside(path: Path) -> Path | None:
    """``NAME.mocap.EXT`` beside ``NAME.kinect.EXT`` (a pair's other half), if there is one."""
    m = re.fullmatch(r"(.*)\.kinect\.(csv|npz)", path.name, flags=re.IGNORECASE)
    if m is None:
        return None
    for ext in ("csv", "npz"):
        other = path.with_name(f"{m.group(1)}.mocap.{ext}")
        if other.is_file():
            return other
    return None


def _clip_name(path: Path) -> str:
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    return stem[: -len(".kinect")] if stem.endswith(".kinect") else stem


def _check_truth(seq: Sequence, truth: Sequence, kinect_path: Path, truth_path: Path) -> None:
    if truth.skeleton.name != seq.skeleton.name:
        raise FormatError(f"{truth_path}: joint set {truth.skeleton.name!r}, but {kinect_path.name} has "
                          f"{seq.skeleton.name!r}")
    if truth.n_frames != seq.n_frames:
        raise FormatError(f"{truth_path}: {truth.n_frames} frames, but {kinect_path.name} has {seq.n_frames} "
                          "(ground truth must be synchronised frame for frame: docs/formats.md)")
    if not np.allclose(truth.time, seq.time, rtol=0, atol=1e-6):
        k = int(np.flatnonzero(~np.isclose(truth.time, seq.time, rtol=0, atol=1e-6))[0])
        raise FormatError(f"{truth_path}: frame {k} has time {truth.time[k]!r}, {kinect_path.name} "
                          f"{seq.time[k]!r} (the two files must share their time column)")


def load_view_clips(inputs: list[str], truth: str | None = None) -> list["Clip"]:
    """The recordings named on the command line: sequence files (with ``truth``, or the
    ``.mocap`` file beside a ``.kinect`` one), paired folders, folders of sequences."""
    from ..io.csv_npz import find_pairs, read_sequence
    from ..evaluation.collect import Clip, load_clips

    if truth is not None and (len(inputs) != 1 or Path(inputs[0]).is_dir()):
        raise KinectReconError("--truth goes with one sequence file, not with a folder or several files")
    clips: list[Clip] = []
    for arg in inputs:
        path = Path(arg)
        if path.is_dir():
            try:
                has_pairs = bool(find_pairs(path))
            except FormatError:
                has_pairs = False
            clips += load_clips(path, truth=has_pairs)
            continue
        if not path.exists():
            raise FormatError(f"{path}: no such file or folder")
        seq = read_sequence(path)
        mocap = Path(truth) if truth is not None else _mocap_beside(path)
        gt = read_sequence(mocap) if mocap is not None else None
        if gt is not None and mocap is not None:
            _check_truth(seq, gt, path, mocap)
        clips.append(Clip(_clip_name(path), seq, gt, path))
    first = clips[0]
    for c in clips:
        if c.kinect.skeleton.name != first.kinect.skeleton.name:
            raise FormatError(f"{c.path}: joint set {c.kinect.skeleton.name!r}, but {first.path.name} has "
                              f"{first.kinect.skeleton.name!r}; view one joint set at a time")
    seen: set[str] = set()
    for c in clips:       # clips of the same name in different folders keep apart
        base, k = c.name, 2
        while c.name in seen:
            c.name, k = f"{base}_{k}", k + 1
        seen.add(c.name)
    return clips


def prepare_clips(clips: list["Clip"], methods: Mapping[str, Callable[[Sequence], np.ndarray]],
                  model: "Model | None" = None) -> list[ViewClip]:
    """Run every method (but ``raw``, the input itself) on every clip, and the gp's novelty."""
    out = []
    for c in clips:
        outputs = {name: np.asarray(fn(c.kinect), dtype=np.float64) for name, fn in methods.items() if name != "raw"}
        nov = None
        if model is not None and "gp" in methods:
            from ..method.novelty import novelty
            nov = novelty(model, c.kinect)
        out.append(ViewClip(c.name, c.kinect, c.truth, Path(c.path), outputs, nov))
    return out


# ---------------------------------------------------------------- logging

def _annotation_context(rr: Any, skeleton: Skeleton) -> Any:
    """Class id = the sensor's tracking state, keypoint id = the joint: hovering names both."""
    keypoints = [rr.AnnotationInfo(id=j, label=name) for j, name in enumerate(skeleton.joints)]
    return rr.AnnotationContext([
        rr.ClassDescription(info=rr.AnnotationInfo(id=state, label=label, color=STATE_COLOURS[state]),
                            keypoint_annotations=keypoints)
        for state, label in STATE_NAMES.items()])


def usable_raw(positions: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(…, J) joints of the sensor worth drawing: tracked or inferred, or not tracked but with
    a finite position that is not the SDK's placeholder ``0,0,0``."""
    finite = np.isfinite(positions).all(axis=-1)
    placeholder = np.all(positions == 0.0, axis=-1)
    return finite & ((states > NOT_TRACKED) | ~placeholder)


def _raw_colours(states: np.ndarray) -> np.ndarray:
    """(…, J, 4) RGBA by tracking state."""
    out = np.empty(states.shape + (4,), dtype=np.uint8)
    out[...] = _rgba(COLOURS["raw"])
    out[states == INFERRED] = _rgba(INFERRED_COLOUR)
    out[states == NOT_TRACKED] = _rgba(NOT_TRACKED_COLOUR)
    return out


def _bone_index(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    bones = np.array(skeleton.bones, dtype=np.intp).reshape(-1, 2)
    return bones[:, 0], bones[:, 1]


def _send_skeleton(rr: Any, rec: Any, path: str, skeleton: Skeleton, time: np.ndarray, positions: np.ndarray,
                   class_ids: np.ndarray, present: np.ndarray, colours: np.ndarray, radii: np.ndarray,
                   bone_present: np.ndarray, colour: Colour) -> None:
    """``path/joints`` and ``path/bones`` of a whole sequence as columns, one row per frame."""
    index = [rr.TimeColumn(TIMELINE, duration=time)]
    rec.log(path, _annotation_context(rr, skeleton), static=True)
    frames, joints = np.nonzero(present)
    rec.send_columns(f"{path}/joints", indexes=index, columns=rr.Points3D.columns(
        positions=positions[frames, joints], colors=colours[frames, joints], radii=radii[frames, joints],
        class_ids=class_ids[frames, joints].astype(np.uint16), keypoint_ids=joints.astype(np.uint16),
    ).partition(present.sum(axis=1)))
    parent, child = _bone_index(skeleton)
    ok = bone_present[:, parent] & bone_present[:, child]
    strips = np.stack([positions[:, parent], positions[:, child]], axis=2)[ok]       # (n, 2, 3)
    rec.log(f"{path}/bones", rr.LineStrips3D.from_fields(colors=[_rgba(colour)], radii=[BONE_RADIUS]), static=True)
    rec.send_columns(f"{path}/bones", indexes=index,
                     columns=rr.LineStrips3D.columns(strips=np.ascontiguousarray(strips)).partition(ok.sum(axis=1)))


def _send_series(rr: Any, rec: Any, path: str, time: np.ndarray, values: np.ndarray, colour: Colour,
                 name: str) -> None:
    """One time series (frames with a NaN value left out)."""
    ok = np.isfinite(values)
    if not ok.any():
        return
    rec.log(path, rr.SeriesLines(colors=[_rgba(colour)], names=[name], widths=[1.5]), static=True)
    rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=time[ok])],
                     columns=rr.Scalars.columns(scalars=values[ok]))


def frame_errors_cm(positions: np.ndarray, truth: Sequence) -> np.ndarray:
    """(T,) mean joint error against ``truth`` per frame, cm, over the joints the truth has
    (NaN for a frame where it has none)."""
    from ..evaluation.evaluate import joint_errors

    err = joint_errors(positions, truth)
    ok = np.isfinite(err)
    n = ok.sum(axis=1)
    total = np.where(ok, err, 0.0).sum(axis=1)
    return np.where(n > 0, 100.0 * total / np.maximum(n, 1), np.nan)


def gap_times(time: np.ndarray) -> np.ndarray:
    """Where dropped frames leave a gap: one median step after each frame followed by a step
    longer than :data:`GAP_FACTOR` median steps."""
    if time.shape[0] < 3:
        return np.zeros(0)
    dt = np.diff(time)
    med = float(np.median(dt))
    return time[:-1][dt > GAP_FACTOR * med] + med


def floor_height(positions: np.ndarray, present: np.ndarray) -> float | None:
    """The floor's height (camera y): the 5th percentile over frames of the lowest joint."""
    low = np.where(present, positions[..., 1], np.inf).min(axis=1)
    low = low[np.isfinite(low)]
    return float(np.percentile(low, 5)) if low.size else None


def _floor_grid(rr: Any, height: float, centre: tuple[float, float], half: float = 2.0, step: float = 0.5) -> Any:
    cx, cz = (round(c / step) * step for c in centre)
    ticks = np.arange(-half, half + step / 2, step)
    lines = [[(cx + t, height, cz - half), (cx + t, height, cz + half)] for t in ticks]
    lines += [[(cx - half, height, cz + t), (cx + half, height, cz + t)] for t in ticks]
    return rr.LineStrips3D(lines, colors=[(170, 170, 170, 255)], radii=[0.003])


def _centre(positions: np.ndarray, present: np.ndarray) -> tuple[float, float, float]:
    if not present.any():
        return (0.0, 1.0, 2.5)
    p = positions[present]
    return (float(np.median(p[:, 0])), float(np.median(p[:, 1])), float(np.median(p[:, 2])))


def _about(vc: ViewClip, label: str, model_name: str) -> str:
    names = ["raw"] + list(vc.outputs)
    legend = "\n".join(f"- `{_part(n)}/`: {n}, RGB {colour_of(n, k - 1)}" for k, n in enumerate(names))
    truth = ("- `truth/`: the ground truth, RGB " + str(COLOURS["truth"])) if vc.truth is not None else \
        "- no ground truth: no error plot"
    return (f"# {vc.name}\n\n**Data source: {label}.** File: `{vc.path}`. {vc.kinect.n_frames} frames, "
            f"{vc.kinect.time[-1] - vc.kinect.time[0]:.2f} s, joint set {vc.kinect.skeleton.name}.\n\n"
            f"Model: {model_name}.\n\n{legend}\n{truth}\n\nThe sensor's joints by tracking state: "
            f"tracked RGB {COLOURS['raw']}, inferred RGB {INFERRED_COLOUR}, not tracked RGB {NOT_TRACKED_COLOUR} "
            "(drawn only where the file gives a position that is not 0,0,0). Timeline `time`: the file's "
            "time column; a dropped frame is a gap. docs/viewer.md says what each entity shows.\n")


def log_clip(rr: Any, rec: Any, vc: ViewClip, root: str, label: str, model_name: str) -> None:
    """Every entity of one recording under ``root`` (``""`` or ``/CLIP``)."""
    seq = vc.kinect
    sk, T, J = seq.skeleton, seq.n_frames, seq.skeleton.n_joints
    raw_present = usable_raw(seq.positions, seq.states)
    radii = np.where(seq.states > NOT_TRACKED, JOINT_RADIUS, LOST_RADIUS).astype(np.float32)
    _send_skeleton(rr, rec, f"{root}/raw", sk, seq.time, seq.positions, seq.states, raw_present,
                   _raw_colours(seq.states), radii, raw_present & (seq.states > NOT_TRACKED), COLOURS["raw"])
    skeletons = [f"{root}/raw"]
    full = np.full((T, J), JOINT_RADIUS, dtype=np.float32)
    for k, (name, out) in enumerate(vc.outputs.items()):
        present = np.isfinite(out).all(axis=2)
        colour = colour_of(name, k)
        path = f"{root}/{_part(name)}"
        _send_skeleton(rr, rec, path, sk, seq.time, out, seq.states, present,
                       np.broadcast_to(_rgba(colour), (T, J, 4)), full, present, colour)
        skeletons.append(path)
    if vc.truth is not None:
        gt = vc.truth
        present = (gt.states > NOT_TRACKED) & np.isfinite(gt.positions).all(axis=2)
        _send_skeleton(rr, rec, f"{root}/truth", sk, gt.time, gt.positions, gt.states, present,
                       np.broadcast_to(_rgba(COLOURS["truth"]), (T, J, 4)), full, present, COLOURS["truth"])
        skeletons.append(f"{root}/truth")
        for k, (name, out) in enumerate([("raw", seq.positions), *vc.outputs.items()]):
            _send_series(rr, rec, f"{root}/plots/error_cm/{_part(name)}", seq.time, frame_errors_cm(out, gt),
                         colour_of(name, k - 1), name)
    if vc.novelty is not None:
        _send_series(rr, rec, f"{root}/plots/novelty/gp", seq.time, vc.novelty, COLOURS["gp"], "gp novelty")
    for state, colour in ((TRACKED, COLOURS["raw"]), (INFERRED, INFERRED_COLOUR), (NOT_TRACKED, NOT_TRACKED_COLOUR)):
        name = STATE_NAMES[state]
        _send_series(rr, rec, f"{root}/plots/joint_states/{_part(name)}", seq.time,
                     (seq.states == state).sum(axis=1).astype(np.float64), colour, name)
    ground = vc.truth.positions if vc.truth is not None else seq.positions
    ground_present = (vc.truth.states > NOT_TRACKED) if vc.truth is not None else (seq.states > NOT_TRACKED)
    height = floor_height(ground, ground_present)
    cx, _, cz = _centre(ground, ground_present)
    if height is not None:
        rec.log(f"{root}/floor", _floor_grid(rr, height, (cx, cz)), static=True)
    rec.log(f"{root}/sensor", rr.Points3D([[0.0, 0.0, 0.0]], labels=["sensor"], colors=[(60, 60, 60, 255)],
                                          radii=[0.03], show_labels=True), static=True)
    rec.log(f"{root}/about", rr.TextDocument(_about(vc, label, model_name), media_type="text/markdown"),
            static=True)
    for t in gap_times(seq.time):
        rec.set_time(TIMELINE, duration=float(t))
        for path in skeletons + [f"{root}/plots"]:
            rec.log(path, rr.Clear(recursive=True))
    rec.reset_time()


def _clip_view(rrb: Any, vc: ViewClip, root: str, label: str) -> Any:
    seq = vc.kinect
    ground = vc.truth if vc.truth is not None else seq
    present = ground.states > NOT_TRACKED
    cx, cy, cz = _centre(ground.positions, present)
    base = root or "/"
    space = rrb.Spatial3DView(
        name=f"{vc.name} ({label})", origin=base,
        contents=[f"+ {root}/**", f"- {root}/plots/**", f"- {root}/about"],
        line_grid=rrb.LineGrid3D(visible=False),
        # From beside the sensor, a little higher, towards the person.
        eye_controls=rrb.EyeControls3D(position=(cx + 1.2, cy + 0.8, cz - 2.8), look_target=(cx, cy, cz),
                                       eye_up=(0.0, 1.0, 0.0)))
    side = [rrb.TimeSeriesView(name="error against the truth (cm)", origin=f"{root}/plots/error_cm")] \
        if vc.truth is not None else []
    if vc.novelty is not None:
        side.append(rrb.TimeSeriesView(name="gp novelty (0 training data .. 1 unknown)",
                                       origin=f"{root}/plots/novelty"))
    side += [rrb.TimeSeriesView(name="sensor joint states (joints)", origin=f"{root}/plots/joint_states"),
             rrb.TextDocumentView(name="about", origin=f"{root}/about")]
    return rrb.Horizontal(space, rrb.Vertical(*side), column_shares=[3, 2], name=vc.name)


def blueprint(rrb: Any, vclips: list[ViewClip], roots: list[str], label: str) -> Any:
    views = [_clip_view(rrb, vc, root, label) for vc, root in zip(vclips, roots)]
    return rrb.Blueprint(views[0] if len(views) == 1 else rrb.Tabs(*views), collapse_panels=False)


def write_recording(vclips: list[ViewClip], label: str, save: str | os.PathLike[str] | None = None,
                    model_name: str = "the model") -> Path | None:
    """Log ``vclips`` into one recording: into ``save`` (a ``.rrd`` file), or into a viewer
    spawned for it (``save=None``: needs a display). The file is complete on return."""
    rr = import_rerun()
    import rerun.blueprint as rrb

    target = _check_rrd_path(save) if save is not None else None
    if target is None:
        check_display()
    roots = [""] if len(vclips) == 1 else [f"/{_part(vc.name)}" for vc in vclips]
    bp = blueprint(rrb, vclips, roots, label)
    rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
    if target is not None:
        rec.save(target, default_blueprint=bp)
    else:
        rec.spawn(default_blueprint=bp)
    title = vclips[0].name if len(vclips) == 1 else f"{len(vclips)} recordings"
    rec.send_recording_name(f"{title} ({label})")
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    for vc, root in zip(vclips, roots):
        log_clip(rr, rec, vc, root, label, model_name)
    rec.flush()
    if target is not None:
        rec.disconnect()          # closes the file (its footer written)
    return target


def view_clips(clips: list["Clip"], methods: Mapping[str, Callable[[Sequence], np.ndarray]], model: "Model",
               save: str | os.PathLike[str] | None = None, model_name: str = "the model") -> Path | None:
    """``kinect-recon view``: run the methods on the clips and log them (a file or a viewer)."""
    from ..evaluation.collect import data_source

    import_rerun()
    if save is None:
        check_display()          # before the work, not after
    else:
        _check_rrd_path(save)
    label = data_source([Path(c.path) for c in clips]).label
    return write_recording(prepare_clips(clips, methods, model), label, save=save, model_name=model_name)


def save_worst(col: "Collection", methods: Mapping[str, Callable[[Sequence], np.ndarray]], model: "Model",
               out_dir: str | os.PathLike[str], label: str, model_name: str = "the model") -> tuple[Path, str]:
    """``evaluate --report DIR --rrd``: DIR/worst_recording.rrd of the clip where gp (or the
    first method other than raw) has the highest mean error; without ground truth, the
    figures' clip. Returns the path and a few words on the clip chosen."""
    clip, why = col.shown, "the figures' clip (no ground truth)"
    if col.has_truth and col.per_clip:
        scored = [m for m in col.methods if m != "raw"] or list(col.methods)
        method = "gp" if "gp" in scored else scored[0]
        errors = {name: row[method].mean_cm for name, row in col.per_clip.items() if method in row}
        worst = max(errors, key=lambda n: errors[n])
        clip = next(c for c in col.clips if c.name == worst)
        why = f"{worst}: the highest mean error of {method}, {errors[worst]:.2f} cm"
    path = Path(out_dir) / "worst_recording.rrd"
    write_recording(prepare_clips([clip], methods, model), label, save=path, model_name=model_name)
    return path, why


# ---------------------------------------------------------------- live

class LiveView:
    """``live --view``: each frame's users (raw with states, gp, gp's novelty) streamed to Rerun.

    The loop only copies the frame into a bounded queue (about 10 us for two users); a background
    thread logs it :attr:`DEFER_S` later, when the loop has finished the frame and waits for the
    next one, so the loop's latency does not carry the logging (about 1 ms a user a frame here:
    what stays the same, colours and radii, is logged once per user as static data, a raw joint's
    colour comes from its class, the tracking state, through the annotation context). Where the
    queue is full (the viewer cannot keep up) a frame is left out of the view, never out of the
    loop, and counted in :attr:`skipped`.

    ``target``: ``"spawn"`` (a viewer on this machine, which needs a display), a
    ``rerun+http://HOST:PORT/proxy`` address (a viewer already running: ``rerun``), or a ``.rrd``
    file (written as it comes). Entities: ``user<ID>/raw/…``, ``user<ID>/gp/…``,
    ``plots/novelty/user<ID>`` (docs/viewer.md).
    """

    #: How long after a frame was queued the thread logs it (s): after the loop's work on it.
    DEFER_S = 0.004

    def __init__(self, target: str, skeleton: Skeleton, label: str = "UNLABELLED", source: str = "live",
                 queue_frames: int = 256) -> None:
        rr = import_rerun()
        import rerun.blueprint as rrb

        self.rr, self.skeleton, self.skipped = rr, skeleton, 0
        bp = rrb.Blueprint(rrb.Horizontal(
            rrb.Spatial3DView(name=f"live ({label})", origin="/", contents=["+ /**", "- /plots/**"],
                              line_grid=rrb.LineGrid3D(visible=False),
                              eye_controls=rrb.EyeControls3D(position=(1.2, 0.8, -0.5), look_target=(0.0, 0.0, 2.5),
                                                             eye_up=(0.0, 1.0, 0.0))),
            rrb.TimeSeriesView(name="gp novelty", origin="/plots/novelty"), column_shares=[3, 1]))
        self.rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
        if target == "spawn":
            check_display()
            self.rec.spawn(default_blueprint=bp)
        elif target.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            self.rec.connect_grpc(target, default_blueprint=bp)
        elif target.lower().endswith(".rrd"):
            self.rec.save(_check_rrd_path(target), default_blueprint=bp)
        else:
            raise KinectReconError(f"--view {target!r}: give nothing (a viewer opens here), the address of a "
                                   "running viewer (rerun+http://HOST:9876/proxy) or a .rrd file to write")
        self.rec.send_recording_name(f"live from {source} ({label})")
        self.rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        self.rec.log("/sensor", rr.Points3D([[0.0, 0.0, 0.0]], labels=["sensor"], colors=[(60, 60, 60, 255)],
                                            radii=[0.03], show_labels=True), static=True)
        self._parent, self._child = _bone_index(skeleton)
        self._users: set[int] = set()
        self._known: set[int] = set()
        self._steps: list[float] = []
        self._last_time: float | None = None
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_frames)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="kinect_recon-view", daemon=True)
        self._thread.start()

    def write(self, frame: "Frame", results: Mapping[int, np.ndarray], novelty: Mapping[int, float]) -> None:
        """Queue one frame (copies: the loop may reuse its arrays)."""
        users = [(u.user_id, np.array(u.positions, dtype=np.float64), np.array(u.states, dtype=np.uint8),
                  np.array(results[u.user_id], dtype=np.float64), float(novelty.get(u.user_id, np.nan)))
                 for u in frame.users if u.user_id in results]
        try:
            self._queue.put_nowait((_time.perf_counter(), float(frame.time), users))
        except queue.Full:
            self.skipped += 1

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            queued, time, users = item
            wait = self.DEFER_S - (_time.perf_counter() - queued)
            if wait > 0:
                _time.sleep(wait)
            if self._error is None:
                try:
                    self._log(time, users)
                except Exception as exc:          # reported at close, the loop goes on
                    self._error = exc

    def _new_user(self, uid: int) -> None:
        rr, rec = self.rr, self.rec
        rec.log(f"user{uid}", _annotation_context(rr, self.skeleton), static=True)
        rec.log(f"user{uid}/raw/joints", rr.Points3D.from_fields(radii=[JOINT_RADIUS]), static=True)
        rec.log(f"user{uid}/gp/joints", rr.Points3D.from_fields(colors=[_rgba(COLOURS["gp"])], radii=[JOINT_RADIUS]),
                static=True)
        for name in ("raw", "gp"):
            rec.log(f"user{uid}/{name}/bones", rr.LineStrips3D.from_fields(
                colors=[_rgba(COLOURS[name])], radii=[BONE_RADIUS]), static=True)
        rec.log(f"plots/novelty/user{uid}", rr.SeriesLines(colors=[_rgba(COLOURS["gp"])], names=[f"user {uid}"]),
                static=True)
        self._known.add(uid)

    def _log(self, time: float, users: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, float]]) -> None:
        rr, rec = self.rr, self.rec
        if self._last_time is not None:
            step = time - self._last_time
            typical = float(np.median(self._steps)) if self._steps else step
            if len(self._steps) >= 3 and step > GAP_FACTOR * typical:      # dropped frames: a gap
                rec.set_time(TIMELINE, duration=self._last_time + typical)
                for uid in self._users:
                    rec.log(f"user{uid}", rr.Clear(recursive=True))
                    rec.log(f"plots/novelty/user{uid}", rr.Clear(recursive=True))
            self._steps = (self._steps + [step])[-30:]
        self._last_time = time
        rec.set_time(TIMELINE, duration=time)
        now = {u[0] for u in users}
        for uid in self._users - now:                 # a user gone: off the view
            rec.log(f"user{uid}", rr.Clear(recursive=True))
        parent, child = self._parent, self._child
        for uid, raw, states, fixed, nov in users:
            if uid not in self._known:
                self._new_user(uid)
            ok = usable_raw(raw, states)
            rec.log(f"user{uid}/raw/joints", rr.Points3D.from_fields(
                positions=raw[ok], class_ids=states[ok].astype(np.uint16),
                keypoint_ids=np.flatnonzero(ok).astype(np.uint16)))
            seen = ok & (states > NOT_TRACKED)
            rec.log(f"user{uid}/raw/bones", rr.LineStrips3D.from_fields(
                strips=np.stack([raw[parent], raw[child]], axis=1)[seen[parent] & seen[child]]))
            fine = np.isfinite(fixed).all(axis=1)
            rec.log(f"user{uid}/gp/joints", rr.Points3D.from_fields(
                positions=fixed[fine], class_ids=states[fine].astype(np.uint16),
                keypoint_ids=np.flatnonzero(fine).astype(np.uint16)))
            rec.log(f"user{uid}/gp/bones", rr.LineStrips3D.from_fields(
                strips=np.stack([fixed[parent], fixed[child]], axis=1)[fine[parent] & fine[child]]))
            if np.isfinite(nov):
                rec.log(f"plots/novelty/user{uid}", rr.Scalars(nov))
        self._users = now

    def close(self) -> None:
        """Log what is queued, then close the stream (a file is complete after this)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self.rec.flush()
        self.rec.disconnect()
        if self._error is not None:
            err, self._error = self._error, None
            raise KinectReconError(f"the viewer stream failed: {err}") from err
