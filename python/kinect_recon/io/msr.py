"""Reader and importer of the MSR Action3D skeleton files (REAL depth-sensor skeletons, no ground truth).

MSR Action3D (Li, Zhang, Liu 2010) holds 20 actions performed by 10 subjects two or three times,
recorded with a Kinect-type depth sensor at 15 fps; the skeletons come from the Shotton et al.
tracker. One file per recording, ``aXX_sYY_eZZ_skeleton3D.txt`` (action, subject, execution):
plain text, one row ``x y z c`` per joint, 20 rows per frame, no header, no time stamps.

The files do not say which row is which joint. ``docs/msr_action3d.md`` establishes it from the
data (``scripts/msr_joint_order.py`` prints the evidence, ``tests/test_msr.py`` checks it):

======  ==============  ====================================================================
row     kinect_v1       evidence (all 387 files of subjects 1-7)
======  ==============  ====================================================================
1, 2    ShoulderLeft,   upper-torso block (rows 1-4 keep their distances to 0.2 cm);
        ShoulderRight   outermost points at shoulder height, the arms hang from them
3       ShoulderCenter  midline, 5 cm above the shoulder line, below the head
4       Spine           midline, between the shoulder line and the hip centre
5, 6    HipLeft/Right   hip block (rows 5-7 rigid); the legs hang from them
7       HipCenter       midline of the hip block, the body's lowest midline point
8, 9    ElbowLeft/Right 27 cm from the shoulders (1.9 % length sd), 29 cm to the wrists
10, 11  WristLeft/Right 1.9 % length sd to the elbows
12, 13  HandLeft/Right  6.97 cm from the wrists, constant (the tracker fixes it)
14, 15  KneeLeft/Right  54 cm from the hips (1.5-1.9 % length sd)
16, 17  AnkleLeft/Right 42.1 cm from the knees, constant
18, 19  FootLeft/Right  17.1 cm from the ankles, constant, 13 cm nearer the sensor (toes forward)
20      Head            highest point, 23 cm above the shoulder centre
======  ==============  ====================================================================

Right is the side that moves in the one-arm actions a01-a09 (its hand travels further in all 166
files of those actions) and kicks in a14/a15 (31 of 32 files), as the data set's description
(subjects used the right arm or leg for one-limb actions) leads one to expect.

**Coordinates**: metres, camera space, used as recorded: ``z`` is the depth (1.4-3.9 m, always
positive), ``y`` points up (the head is above the hip centre in 99.6 % of the frames), and
``x`` completes a right-handed frame: with the right side found as above and the facing direction
taken from the feet (the toes point at the sensor), the subject's right lies along ``+x`` as in
the Kinect SDK's skeleton space (``x`` to the sensor's left). So the transform to FORMATS.md camera
space is the identity.

**Tracking state** from the confidence ``c`` (:func:`states_from_confidence`):

- a frame whose 20 rows are all ``0 0 0`` has no skeleton: every joint is not tracked (0);
- the 15 joints the tracker measures: ``c >= 0.5`` tracked (2), otherwise inferred (1); below
  0.5 their frame-to-frame acceleration is 2.5 times higher (median over the joints; 1.0 for the
  hips, 13 for the knees);
- the 5 joints the tracker derives from others (ShoulderCenter, Spine, HipCenter, FootLeft,
  FootRight; ``c`` is 0 in 79-97 % of their rows and their positions keep a fixed distance to the
  joints they come from) take the lowest state of those source joints: the shoulders for
  ShoulderCenter and Spine, the hips for HipCenter, the ankle for a foot;
- a single joint at exactly ``0 0 0`` in a frame with a skeleton is not tracked (never seen here).

**Time**: ``frame index / 15`` s (the nominal rate; the files carry no time stamps).

Source: Microsoft Research / University of Wollongong (W. Li); research use.
"""

from __future__ import annotations

import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FormatError
from .csv_npz import SUFFIXES, read_number_rows, write_sequence
from ..sequence import INFERRED, NOT_TRACKED, TRACKED, Sequence
from ..skeletons import KINECT_V1

FPS = 15.0
ROWS_PER_FRAME = 20
#: Confidence at and above which a measured joint counts as tracked (below: inferred).
TRACKED_CONFIDENCE = 0.5
#: Coordinates beyond this many metres are not a skeleton in metres (e.g. the pixel-space files).
MAX_ABS_METRES = 10.0

#: The kinect_v1 joint of each MSR row (row 1 first), established in docs/msr_action3d.md.
MSR_JOINTS: tuple[str, ...] = (
    "ShoulderLeft", "ShoulderRight", "ShoulderCenter", "Spine", "HipLeft", "HipRight", "HipCenter",
    "ElbowLeft", "ElbowRight", "WristLeft", "WristRight", "HandLeft", "HandRight", "KneeLeft",
    "KneeRight", "AnkleLeft", "AnkleRight", "FootLeft", "FootRight", "Head")
#: For each kinect_v1 joint (FORMATS.md order), the MSR row (0-based) that holds it.
MSR_ROW_OF_V1: tuple[int, ...] = tuple(MSR_JOINTS.index(j) for j in KINECT_V1.joints)
#: Joints the tracker derives from others, and the joints whose states they take.
DERIVED_FROM: dict[str, tuple[str, ...]] = {
    "ShoulderCenter": ("ShoulderLeft", "ShoulderRight"), "Spine": ("ShoulderLeft", "ShoulderRight"),
    "HipCenter": ("HipLeft", "HipRight"), "FootLeft": ("AnkleLeft",), "FootRight": ("AnkleRight",)}

ACTIONS: tuple[str, ...] = (
    "high arm wave", "horizontal arm wave", "hammer", "hand catch", "forward punch", "high throw",
    "draw x", "draw tick", "draw circle", "hand clap", "two hand wave", "side-boxing", "bend",
    "forward kick", "side kick", "jogging", "tennis swing", "tennis serve", "golf swing",
    "pick up & throw")

_NAME = re.compile(r"^a(\d+)_s(\d+)_e(\d+)_skeleton3D\.txt$", re.IGNORECASE)

SOURCE = ("REAL data: MSR Action3D (Microsoft Research / W. Li), Kinect-type depth sensor, "
          "Shotton et al. tracker; no ground truth; research use")


@dataclass(frozen=True)
class MsrName:
    """What a file name says: ``a01_s02_e03_skeleton3D.txt`` -> action 1, subject 2, execution 3."""

    action: int
    subject: int
    execution: int

    @property
    def stem(self) -> str:
        return f"a{self.action:02d}_s{self.subject:02d}_e{self.execution:02d}"

    @property
    def action_name(self) -> str:
        return ACTIONS[self.action - 1] if 1 <= self.action <= len(ACTIONS) else f"action {self.action}"


def parse_msr_name(path: str | os.PathLike[str]) -> MsrName | None:
    """The action, subject and execution in an MSR file name, or None if it is not one."""
    m = _NAME.match(Path(path).name)
    return MsrName(*(int(g) for g in m.groups())) if m else None


# ---------------------------------------------------------------- reading

def read_msr_rows(path: str | os.PathLike[str]) -> np.ndarray:
    """The raw rows of an MSR skeleton file as ``(frames, 20, 4)`` float64 (``x y z c``, file order).

    Raises :class:`FormatError` naming the file (and line) on a row without exactly 4 numbers, a
    non-numeric, NaN or infinite cell, a confidence outside [0, 1], coordinates that are not
    metres, or a row count that is not a positive multiple of 20. Blank lines are skipped.
    """
    path = Path(path)
    numbered = read_number_rows(path, 4, "4 values (x y z c)", names="xyzc")
    for lineno, row in numbered:
        if not 0.0 <= row[3] <= 1.0:
            raise FormatError(f"{path}:{lineno}: confidence c = {row[3]:g} is outside [0, 1]")
        if max(abs(row[0]), abs(row[1]), abs(row[2])) > MAX_ABS_METRES:
            raise FormatError(f"{path}:{lineno}: coordinates {row[0]:g} {row[1]:g} {row[2]:g} are "
                              f"not metres (|value| > {MAX_ABS_METRES:g}); the screen-space "
                              "(pixel) skeleton files are not supported")
    rows = [r for _, r in numbered]
    if len(rows) % ROWS_PER_FRAME:
        raise FormatError(f"{path}: {len(rows)} data rows is not a multiple of {ROWS_PER_FRAME} "
                          f"(one row per joint); the last frame has {len(rows) % ROWS_PER_FRAME} rows")
    return np.array(rows, dtype=np.float64).reshape(-1, ROWS_PER_FRAME, 4)


def states_from_confidence(confidence: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Tracking states ``(T, 20)`` in kinect_v1 order from MSR confidences in kinect_v1 order.

    ``present`` ``(T, 20)`` is False where a joint has no position (its row is ``0 0 0``). The
    rule is the module docstring's: measured joints ``c >= 0.5`` tracked, else inferred; derived
    joints take the lowest state of their source joints; no position means not tracked.
    """
    conf = np.asarray(confidence, dtype=np.float64)
    present = np.asarray(present, dtype=bool)
    states = np.where(conf >= TRACKED_CONFIDENCE, TRACKED, INFERRED).astype(np.uint8)
    for joint, sources in DERIVED_FROM.items():
        j = KINECT_V1.index(joint)
        states[:, j] = np.min(states[:, [KINECT_V1.index(s) for s in sources]], axis=1)
    states[~present] = NOT_TRACKED
    # A derived joint needs its sources: a missing source makes it not tracked as well.
    for joint, sources in DERIVED_FROM.items():
        j = KINECT_V1.index(joint)
        missing = ~np.all(present[:, [KINECT_V1.index(s) for s in sources]], axis=1)
        states[missing, j] = NOT_TRACKED
    return states


def read_msr_action3d(path: str | os.PathLike[str]) -> Sequence:
    """Read one MSR Action3D ``*_skeleton3D.txt`` file as a ``kinect_v1`` :class:`Sequence`.

    Rows are reordered into kinect_v1 order (:data:`MSR_ROW_OF_V1`), positions kept as recorded
    (metres, camera space, y up, z depth), states from the confidences
    (:func:`states_from_confidence`), ``time = frame / 15`` s. Frames without a skeleton (all
    rows ``0 0 0``) are kept, every joint not tracked at position 0, as the Kinect SDK reports.
    """
    raw = read_msr_rows(path)[:, MSR_ROW_OF_V1]
    positions, conf = raw[:, :, :3].copy(), raw[:, :, 3]
    present = np.any(positions != 0.0, axis=2)
    states = states_from_confidence(conf, present)
    time = np.arange(raw.shape[0], dtype=np.float64) / FPS
    return Sequence(time, positions, states, KINECT_V1)


# ---------------------------------------------------------------- import

@dataclass(frozen=True)
class MsrReport:
    """What the importer wrote for one recording."""

    name: str
    source: Path
    output: Path
    frames: int
    empty_frames: int
    tracked: float   # fractions of the joints in frames with a skeleton
    inferred: float
    not_tracked: float


def find_msr_files(src_dir: str | os.PathLike[str]) -> list[Path]:
    """Every ``aXX_sYY_eZZ_skeleton3D.txt`` file directly in ``src_dir``, sorted by name."""
    src_dir = Path(src_dir)
    if not src_dir.is_dir():
        raise FormatError(f"{src_dir}: not a directory")
    files = sorted(p for p in src_dir.iterdir() if p.is_file() and parse_msr_name(p) is not None)
    if not files:
        raise FormatError(f"{src_dir}: no MSR Action3D files (aXX_sYY_eZZ_skeleton3D.txt) found")
    return files


def _comments(src: Path, name: MsrName) -> list[str]:
    return [
        SOURCE,
        f"source file: msr_action3d/{src.name} (action {name.action} '{name.action_name}', "
        f"subject {name.subject}, execution {name.execution})",
        "joints: MSR rows reordered to kinect_v1 as established in docs/msr_action3d.md",
        "positions: as recorded (metres, camera space: y up, z depth, right-handed); identity transform",
        f"time: frame index / {FPS:g} s (nominal rate; the source carries no time stamps)",
        f"state: measured joints c >= {TRACKED_CONFIDENCE:g} -> 2, else 1; ShoulderCenter/Spine/HipCenter/"
        "feet take the lowest state of the shoulders/hips/ankle; frames of zeros -> 0",
    ]


def import_msr(src_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str], ext: str = ".csv",
               progress: bool = False) -> list[MsrReport]:
    """Convert every MSR Action3D file in ``src_dir`` into ``out_dir/aXX_sYY_eZZ{ext}`` (FORMATS.md)."""
    if ext not in SUFFIXES:
        raise FormatError(f"{out_dir}: unknown output format {ext!r}; use .csv or .npz")
    files = find_msr_files(src_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    reports = []
    for k, src in enumerate(files, start=1):
        name = parse_msr_name(src)
        assert name is not None  # find_msr_files keeps only parsable names
        seq = read_msr_action3d(src)
        out = out_dir / f"{name.stem}{ext}"
        write_sequence(seq, out, _comments(src, name))
        empty = int(np.sum(np.all(seq.states == NOT_TRACKED, axis=1)))
        with_skeleton = seq.states[np.any(seq.states != NOT_TRACKED, axis=1)]
        n = max(with_skeleton.size, 1)
        reports.append(MsrReport(name.stem, src, out, seq.n_frames, empty,
                                 float(np.sum(with_skeleton == TRACKED)) / n,
                                 float(np.sum(with_skeleton == INFERRED)) / n,
                                 float(np.sum(with_skeleton == NOT_TRACKED)) / n))
        if progress:
            print(f"\rmsr: {k}/{len(files)} {src.name}", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    return reports


def format_summary(reports: list[MsrReport]) -> str:
    """A few lines on what was imported."""
    frames = sum(r.frames for r in reports)
    empty = sum(r.empty_frames for r in reports)
    weights = np.array([r.frames - r.empty_frames for r in reports], dtype=np.float64)
    w = weights / max(weights.sum(), 1.0)
    tracked, inferred, not_tracked = (float(np.dot(w, [getattr(r, k) for r in reports])) * 100
                                      for k in ("tracked", "inferred", "not_tracked"))
    out = reports[0].output.parent if reports else Path(".")
    return (f"wrote {len(reports)} REAL MSR Action3D sequences (kinect_v1, {frames} frames at {FPS:g} fps, "
            f"{empty} without a skeleton) to {out}\n"
            f"joint states in frames with a skeleton: {tracked:.1f} % tracked, {inferred:.1f} % inferred, "
            f"{not_tracked:.1f} % not tracked\n")
