"""Importer of UI-PRMD (real Kinect v2 + Vicon recordings) into paired folders.

UI-PRMD (Vakanski et al., Data 3(1):2, 2018; ODC-PDDL 1.0, public domain) holds simultaneous
Kinect and Vicon recordings of 10 rehabilitation movements ``m01``-``m10`` x 10 repetitions
``e01``-``e10`` by healthy subjects ``s01``-``s10`` (``s01``-``s07`` in ``../shared``), each repetition
cut separately by each system (``Segmented Movements/``), in files ``mNN_sNN_eNN_{positions,angles}.txt``
as distributed, or the same gzip'ed (``.txt.gz``). Every convention below was measured on the data; the figures, and the
alternatives that fit worse, are in ``docs/uiprmd.md``.

1. **Kinect skeleton** (``Kinect/Positions`` + ``Kinect/Angles``, 66 columns each): 22 joints,
   triplet 0 the absolute waist position (cm), triplet ``j > 0`` the offset from the parent in the
   parent's local frame (cm), angles per joint (x, y, z degrees). Forward kinematics with
   ``L_j = Rz(z) Rx(x) Ry(y)``, ``G_j = G_parent L_j`` from the root, ``p_j = p_parent +
   G_parent offset_j`` (:func:`forward_kinematics`; the other five Euler orders fit the Vicon
   wrists 9-10 cm and the legs 2-12 cm worse). Then ``x -> -x, z -> -z`` (camera convention).
   Joint mapping (distance to the Vicon-derived points): waist -> SpineBase, spine -> SpineMid,
   chest -> SpineShoulder, "neck" (0.7 cm above chest) unused, "head" -> Neck, "head tip" ->
   Head, the two collars (1-2 cm from chest) unused, upper arm / forearm / hand -> Shoulder /
   Elbow / Wrist, upper leg / lower leg / foot / toes -> Hip / Knee / Ankle / Foot. HandLeft,
   HandRight, hand tips and thumbs are absent: state 0. No tracking states: state 2 elsewhere.
2. **Vicon joint centres** from the 39 Plug-in Gait markers (mm, z up; a marker at exactly 0,0,0
   is missing and makes the joints that use it state 0): see :func:`joint_centres`.
3. **Time**: ``frame index / 30`` s (an *assumption*: the files carry no time stamps).
4. **Synchronisation**: per repetition, the Vicon rows are stretched onto the Kinect frames and a
   residual lag is found by cross-correlating the frame-to-frame speed of the most moving points
   (``|lag| <= 0.5 s``, sub-frame by a parabola). Two stretches are tried, the repetition's own
   (first row on first frame, last on last) and its session's median (the movement's 10
   repetitions), and the one with the higher correlation kept: each system cut each repetition by
   itself, so a single repetition's durations can differ by 5-10 %. A session whose median
   duration ratio (Kinect frames / 30 over Vicon rows / 100) is more than 5 % off 1 had a system
   off its nominal rate; it is reported (the stretch absorbs it; the time column stays index / 30).
5. **Registration**: both systems are floor-levelled (Vicon z up, Kinect y up with y = 0 at the
   floor), so the transform is a rotation about the vertical plus a translation (4 degrees of
   freedom), fitted on the torso points (SpineBase, SpineMid, SpineShoulder, Neck, Head,
   shoulders). One transform per (subject, movement) is fitted first; movements of a subject
   whose transforms agree (yaw within 3 degrees, torso placed within 6 cm) form one sensor set-up
   and get one transform fitted on all of them.
6. **Quality check**: a take is dropped (and the summary says why) when it has no Vicon file, its
   Kinect legs are swapped left/right (the knees, ankles and feet are nearer the other side's
   mocap joints), a Kinect arm failed (elbow or wrist on average more than 25 cm from the mocap
   joint), or its two motion signals do not correlate (peak below 0.5).
"""

from __future__ import annotations

import gzip
import re
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FormatError
from .csv_npz import write_pair
from ..sequence import NOT_TRACKED, TRACKED, Sequence
from ..skeletons import get_skeleton
from .sync import estimate_lag

KINECT_FPS = 30.0
VICON_HZ = 100.0
MAX_LAG_S = 0.5
SMOOTH_FRAMES = 5
MIN_CORRELATION = 0.5
MAX_ARM_CM = 25.0
MAX_LEG_CM = 30.0
RATE_TOLERANCE = 0.05
SETUP_YAW_DEG = 3.0
SETUP_SHIFT_CM = 6.0

#: UI-PRMD's 22 Kinect joints, in file order, and the parent of each.
UI_JOINTS = ("Waist", "Spine", "Chest", "Neck", "Head", "HeadTip",
             "LeftCollar", "LeftUpperArm", "LeftForearm", "LeftHand",
             "RightCollar", "RightUpperArm", "RightForearm", "RightHand",
             "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftLegToes",
             "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightLegToes")
UI_PARENT = (-1, 0, 1, 2, 3, 4, 2, 6, 7, 8, 2, 10, 11, 12, 0, 14, 15, 16, 0, 18, 19, 20)
#: UI-PRMD joint index -> the kinect_v2 joint it is (measured; see the module docstring).
UI_TO_KINECT_V2: dict[int, str] = {
    0: "SpineBase", 1: "SpineMid", 2: "SpineShoulder", 4: "Neck", 5: "Head",
    7: "ShoulderLeft", 8: "ElbowLeft", 9: "WristLeft", 11: "ShoulderRight", 12: "ElbowRight", 13: "WristRight",
    14: "HipLeft", 15: "KneeLeft", 16: "AnkleLeft", 17: "FootLeft",
    18: "HipRight", 19: "KneeRight", 20: "AnkleRight", 21: "FootRight"}
KINECT_COLUMNS = 66
VICON_COLUMNS = 117

#: The 39 Plug-in Gait markers in file order.
MARKERS = ("LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAK LSHO LUPA LELB LFRM LWRA LWRB LFIN "
           "RSHO RUPA RELB RFRM RWRA RWRB RFIN LASI RASI LPSI RPSI LTHI LKNE LTIB LANK LHEE LTOE "
           "RTHI RKNE RTIB RANK RHEE RTOE").split()
_M = {m: i for i, m in enumerate(MARKERS)}

#: Standard body measures (mm) in place of the subject measurements UI-PRMD does not ship.
MARKER_RADIUS_MM = 7.0
KNEE_WIDTH_MM = 105.0
ANKLE_WIDTH_MM = 70.0
ELBOW_WIDTH_MM = 70.0
#: The glenohumeral centre below the acromion marker, along the thorax's long axis.
SHOULDER_DROP_MM = 50.0
#: Neck = SpineShoulder + NECK_FRACTION * (head centre - SpineShoulder).
NECK_FRACTION = 0.5

#: Joints of the registration (torso), of the sync signal, of the quality checks.
TORSO = ("SpineBase", "SpineMid", "SpineShoulder", "Neck", "Head", "ShoulderLeft", "ShoulderRight")
SYNC_POINTS = ("SpineBase", "SpineShoulder", "Head", "ElbowLeft", "WristLeft", "ElbowRight", "WristRight",
               "KneeLeft", "AnkleLeft", "KneeRight", "AnkleRight")
SYNC_TOP = 4
LEG_JOINTS = ("Knee", "Ankle", "Foot")
ARM_JOINTS = ("Elbow", "Wrist")

LICENCE = ("source: UI-PRMD, University of Idaho Physical Rehabilitation Movement Data (Vakanski et al., "
           "Data 3(1):2, 2018); licence: Open Data Commons Public Domain Dedication and License 1.0")

_NAME = re.compile(r"^(m\d\d)_(s\d\d)_(e\d\d)_positions(\.txt(?:\.gz)?)$")
#: The file suffixes read: as distributed (plain text) and gzip'ed (as ``../shared`` keeps them).
SUFFIXES = (".txt.gz", ".txt")


# ---------------------------------------------------------------- reading

def read_csv_table(path: Path, ncols: int) -> np.ndarray:
    """``(rows, ncols)`` float64 from a comma-separated file, gzip'ed where its name ends in
    ``.gz``; :class:`FormatError` on bad input."""
    path = Path(path)
    packed = path.name.endswith(".gz")
    try:
        if packed:
            with gzip.open(path, "rb") as fh:
                raw = fh.read()
        else:
            raw = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{path}: no such file") from None
    except (OSError, EOFError, zlib.error) as exc:
        raise FormatError(f"{path}: not a readable {'gzip' if packed else 'text'} file ({exc})") from None
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a text file{' inside the gzip' if packed else ''}") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if len(lines) < 2:
        raise FormatError(f"{path}: {len(lines)} data row(s); a repetition needs at least 2")
    try:
        data = np.array(",".join(lines).split(","), dtype=np.float64)
    except ValueError:
        data = None
    if data is None or data.size != len(lines) * ncols:
        for lineno, ln in enumerate(text.splitlines(), start=1):
            cells = ln.split(",")
            if not ln.strip():
                continue
            if len(cells) != ncols:
                raise FormatError(f"{path}:{lineno}: expected {ncols} comma-separated values, got {len(cells)}")
            for cell in cells:
                try:
                    float(cell)
                except ValueError:
                    raise FormatError(f"{path}:{lineno}: {cell.strip()!r} is not a number") from None
        raise FormatError(f"{path}: unreadable rows")  # pragma: no cover - the scan finds the row
    data = data.reshape(len(lines), ncols)
    if not np.all(np.isfinite(data)):
        row = int(np.argwhere(~np.isfinite(data))[0, 0])
        raise FormatError(f"{path}: data row {row + 1} holds a value that is not finite")
    return data


@dataclass
class Take:
    """One repetition's files."""

    name: str               # mNN_sNN_eNN
    motion: str
    subject: str
    repetition: str
    kinect_positions: Path
    kinect_angles: Path
    vicon: Path | None


def find_takes(src_dir: Path) -> list[Take]:
    """Every repetition under the ``Segmented Movements`` folder (or its parent), sorted by name."""
    src_dir = Path(src_dir)
    if not src_dir.is_dir():
        raise FormatError(f"{src_dir}: not a directory")
    root = src_dir / "Segmented Movements" if (src_dir / "Segmented Movements").is_dir() else src_dir
    kpos, kang, vpos = root / "Kinect" / "Positions", root / "Kinect" / "Angles", root / "Vicon" / "Positions"
    if not kpos.is_dir():
        raise FormatError(f"{src_dir}: no Kinect/Positions folder (expected the UI-PRMD 'Segmented Movements' "
                          "folder or its parent)")

    def first(folder: Path, stem: str) -> Path | None:
        return next((folder / f"{stem}{x}" for x in SUFFIXES if (folder / f"{stem}{x}").is_file()), None)

    takes = []
    seen: set[str] = set()
    for p in sorted(kpos.iterdir()):
        m = _NAME.match(p.name)
        if not m:
            continue
        name = f"{m[1]}_{m[2]}_{m[3]}"
        if name in seen:          # both a plain and a gzip'ed copy: the first of SUFFIXES is read
            continue
        seen.add(name)
        pos = first(kpos, f"{name}_positions") or p     # p matched, so first() finds it or its preferred copy
        ang = first(kang, f"{name}_angles")
        if ang is None:
            raise FormatError(f"{p}: no matching angles file {kang / f'{name}_angles{m[4]}'}")
        takes.append(Take(name, m[1], m[2], m[3], pos, ang, first(vpos, f"{name}_positions")))
    if not takes:
        raise FormatError(f"{kpos}: no mNN_sNN_eNN_positions.txt (or .txt.gz) files")
    return takes


# ---------------------------------------------------------------- Kinect forward kinematics

def _rot(axis: int, a: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` rotations by ``a`` radians about axis 0 (x), 1 (y) or 2 (z)."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def local_rotations(angles_deg: np.ndarray, order: str = "zxy") -> np.ndarray:
    """``(..., 3, 3)`` local rotations from ``(..., 3)`` Euler angles (x, y, z degrees), composed as
    ``R_order[0] R_order[1] R_order[2]`` (``"zxy"``: ``Rz(z) Rx(x) Ry(y)``, UI-PRMD's convention)."""
    a = np.radians(angles_deg)
    axes = ["xyz".index(c) for c in order]
    R = _rot(axes[0], a[..., axes[0]])
    for ax in axes[1:]:
        R = R @ _rot(ax, a[..., ax])
    return R


def forward_kinematics(offsets: np.ndarray, angles_deg: np.ndarray, parent: tuple[int, ...] = UI_PARENT,
                       order: str = "zxy") -> np.ndarray:
    """Absolute joint positions ``(T, J, 3)`` from UI-PRMD's relative skeleton.

    ``offsets[:, 0]`` is the root's absolute position, ``offsets[:, j]`` joint ``j``'s offset from
    its parent in the parent's local frame; ``G_j = G_parent(j) L_j`` with ``L_j`` from
    :func:`local_rotations`, ``p_j = p_parent + G_parent offset_j``. Joints must follow their
    parents in the order. Same units as ``offsets``, in the recording's own frame."""
    L = local_rotations(angles_deg, order)
    T, J = offsets.shape[:2]
    G = np.empty((T, J, 3, 3))
    pos = np.empty((T, J, 3))
    pos[:, 0], G[:, 0] = offsets[:, 0], L[:, 0]
    for j in range(1, J):
        p = parent[j]
        pos[:, j] = pos[:, p] + np.einsum("tik,tk->ti", G[:, p], offsets[:, j])
        G[:, j] = G[:, p] @ L[:, j]
    return pos


def kinect_to_camera(pos_cm: np.ndarray) -> np.ndarray:
    """UI-PRMD Kinect frame (cm) -> the project's camera space (m): ``x -> -x, z -> -z``."""
    out = pos_cm / 100.0
    out[..., 0] *= -1.0
    out[..., 2] *= -1.0
    return out


def kinect_joints(positions: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``(T, 22, 3)`` camera-space positions (m) of the 22 UI-PRMD joints from the two 66-column tables."""
    T = positions.shape[0]
    return kinect_to_camera(forward_kinematics(positions.reshape(T, 22, 3), angles.reshape(T, 22, 3)))


# ---------------------------------------------------------------- Vicon joint centres

def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1, keepdims=True)


def chord(proximal: np.ndarray, wand: np.ndarray, lateral: np.ndarray, distance: float,
          medial: np.ndarray) -> np.ndarray:
    """Plug-in Gait's chord function: the joint centre at ``distance`` from the ``lateral`` marker,
    in the plane of (``proximal`` centre, ``wand``, ``lateral``), seen from the proximal centre at a
    right angle to the lateral marker, on the side ``medial`` points to."""
    u = proximal - lateral
    length = np.linalg.norm(u, axis=-1, keepdims=True)
    u = u / np.where(length > 0, length, 1.0)
    w = wand - lateral
    v = _unit(w - _dot(w, u) * u)
    sign = np.where(_dot(v, medial) < 0, -1.0, 1.0)
    c = np.clip(distance / np.where(length > 0, length, np.inf), -1.0, 1.0)
    return lateral + distance * (c * u + sign * np.sqrt(1.0 - c * c) * v)


def elbow_centre(shoulder: np.ndarray, elbow_marker: np.ndarray, wrist: np.ndarray, distance: float,
                 side: float) -> np.ndarray:
    """The elbow centre ``E`` at ``distance`` from the lateral-epicondyle marker ``M`` with ``M - E``
    at right angles to both the upper arm ``S - E`` and the forearm ``W - E`` (the flexion axis).

    With ``x = E - M``: ``x.(S - M) = x.(W - M) = d^2`` and ``|x| = d``; ``x`` is the in-plane
    solution plus the part along ``(S - M) x (W - M)`` on the medial side (``side = -1`` for the
    left arm, ``+1`` for the right; it vanishes as the arm straightens). Where no exact solution
    exists the in-plane part is cut to length ``d``."""
    a, b = shoulder - elbow_marker, wrist - elbow_marker
    d2 = distance * distance
    aa, bb, ab = _dot(a, a), _dot(b, b), _dot(a, b)
    det = aa * bb - ab * ab
    det = np.where(np.abs(det) > 1e-12, det, 1e-12)
    x0 = (d2 * (bb - ab) / det) * a + (d2 * (aa - ab) / det) * b
    n = np.cross(a, b)
    nn = np.linalg.norm(n, axis=-1, keepdims=True)
    x00 = _dot(x0, x0)
    t = np.sqrt(np.clip(d2 - x00, 0.0, None)) / np.where(nn > 0, nn, 1.0)
    # no exact solution (|x0| > d: markers not quite where the model puts them): x0 cut to length d
    x = np.where(x00 > d2, x0 * distance / np.sqrt(np.where(x00 > 0, x00, 1.0)), x0 + side * t * n)
    return elbow_marker + x


def leg_length_mm(markers: np.ndarray) -> float:
    """Leg length (mm) estimated from the markers: median over frames of ASIS -> knee marker ->
    ankle marker, both legs averaged (a stand-in for the measured ASIS-to-malleolus length)."""
    g = {m: markers[:, _M[m]] for m in ("LASI", "RASI", "LKNE", "RKNE", "LANK", "RANK")}
    ok = [np.any(markers[:, _M[m]] != 0, axis=1) for m in ("LASI", "LKNE", "LANK", "RASI", "RKNE", "RANK")]
    left = np.linalg.norm(g["LASI"] - g["LKNE"], axis=1) + np.linalg.norm(g["LKNE"] - g["LANK"], axis=1)
    right = np.linalg.norm(g["RASI"] - g["RKNE"], axis=1) + np.linalg.norm(g["RKNE"] - g["RANK"], axis=1)
    vals = np.concatenate([left[ok[0] & ok[1] & ok[2]], right[ok[3] & ok[4] & ok[5]]])
    return float(np.median(vals)) if vals.size else 850.0


#: Which markers each mocap joint centre needs (it is state 0 in a frame where one is missing).
CENTRE_MARKERS: dict[str, tuple[str, ...]] = {
    "SpineBase": ("LASI", "RASI", "LPSI", "RPSI"),
    "SpineMid": ("T10", "STRN"),
    "SpineShoulder": ("C7", "CLAV"),
    "Neck": ("C7", "CLAV", "LFHD", "RFHD", "LBHD", "RBHD"),
    "Head": ("LFHD", "RFHD", "LBHD", "RBHD"),
    "ShoulderLeft": ("LSHO", "C7", "CLAV", "T10", "STRN"),
    "ElbowLeft": ("LSHO", "C7", "CLAV", "T10", "STRN", "LELB", "LWRA", "LWRB"),
    "WristLeft": ("LWRA", "LWRB"),
    "ShoulderRight": ("RSHO", "C7", "CLAV", "T10", "STRN"),
    "ElbowRight": ("RSHO", "C7", "CLAV", "T10", "STRN", "RELB", "RWRA", "RWRB"),
    "WristRight": ("RWRA", "RWRB"),
    "HipLeft": ("LASI", "RASI", "LPSI", "RPSI"),
    "KneeLeft": ("LASI", "RASI", "LPSI", "RPSI", "LTHI", "LKNE"),
    "AnkleLeft": ("LASI", "RASI", "LPSI", "RPSI", "LTHI", "LKNE", "LTIB", "LANK"),
    "FootLeft": ("LTOE",),
    "HipRight": ("LASI", "RASI", "LPSI", "RPSI"),
    "KneeRight": ("LASI", "RASI", "LPSI", "RPSI", "RTHI", "RKNE"),
    "AnkleRight": ("LASI", "RASI", "LPSI", "RPSI", "RTHI", "RKNE", "RTIB", "RANK"),
    "FootRight": ("RTOE",),
}


def joint_centres(markers: np.ndarray, leg_length: float | None = None) -> tuple[dict[str, np.ndarray],
                                                                                 dict[str, np.ndarray]]:
    """Plug-in-Gait-style joint centres from ``(T, 39, 3)`` markers (mm, Vicon frame).

    Returns ``(centres, valid)``: per kinect_v2 joint name ``(T, 3)`` positions in metres (Vicon
    frame) and ``(T,)`` booleans (every marker it needs present). Definitions:

    - hips: Hara et al. (2016) regression on the leg length ``LL`` (mm) in the pelvis frame (origin
      mid-ASIS, y to LASI, x forward in the ASIS/PSIS plane, z up): ``x = 11 - 0.063 LL``,
      ``y = +-(8 + 0.086 LL)``, ``z = -9 - 0.078 LL``; SpineBase = midpoint of the hip centres;
    - knee: :func:`chord` from the hip centre, THI and KNE at knee width / 2 + marker radius;
      ankle: chord from the knee centre, TIB and ANK at ankle width / 2 + marker radius;
      foot: the TOE marker;
    - SpineMid = midpoint of T10 and STRN; SpineShoulder = midpoint of C7 and CLAV;
      Head = centroid of the four head markers; Neck = halfway from SpineShoulder to Head;
    - shoulder: the SHO marker moved 50 mm down the thorax's long axis (mid T10/STRN -> mid
      C7/CLAV); wrist: midpoint of WRA and WRB; elbow: :func:`elbow_centre` from the shoulder
      centre, ELB and the wrist centre at elbow width / 2 + marker radius.
    """
    X = np.asarray(markers, dtype=np.float64)
    present = np.any(X != 0, axis=2)

    def g(name: str) -> np.ndarray:
        return X[:, _M[name]]

    LL = leg_length_mm(X) if leg_length is None else leg_length
    lasi, rasi, lpsi, rpsi = g("LASI"), g("RASI"), g("LPSI"), g("RPSI")
    origin = (lasi + rasi) / 2
    y = _unit(lasi - rasi)
    fwd = origin - (lpsi + rpsi) / 2
    x = _unit(fwd - _dot(fwd, y) * y)
    z = np.cross(x, y)
    ap, ml, si = 11.0 - 0.063 * LL, 8.0 + 0.086 * LL, -9.0 - 0.078 * LL
    lhjc = origin + ap * x + ml * y + si * z
    rhjc = origin + ap * x - ml * y + si * z
    kd, ad, ed = (KNEE_WIDTH_MM / 2 + MARKER_RADIUS_MM, ANKLE_WIDTH_MM / 2 + MARKER_RADIUS_MM,
                  ELBOW_WIDTH_MM / 2 + MARKER_RADIUS_MM)
    lkjc = chord(lhjc, g("LTHI"), g("LKNE"), kd, rhjc - lhjc)
    rkjc = chord(rhjc, g("RTHI"), g("RKNE"), kd, lhjc - rhjc)
    lajc = chord(lkjc, g("LTIB"), g("LANK"), ad, lkjc - g("LKNE"))
    rajc = chord(rkjc, g("RTIB"), g("RANK"), ad, rkjc - g("RKNE"))
    upper, lower = (g("C7") + g("CLAV")) / 2, (g("T10") + g("STRN")) / 2
    up = _unit(upper - lower)
    lsjc, rsjc = g("LSHO") - SHOULDER_DROP_MM * up, g("RSHO") - SHOULDER_DROP_MM * up
    lwjc, rwjc = (g("LWRA") + g("LWRB")) / 2, (g("RWRA") + g("RWRB")) / 2
    head = (g("LFHD") + g("RFHD") + g("LBHD") + g("RBHD")) / 4
    centres = {
        "SpineBase": (lhjc + rhjc) / 2, "SpineMid": lower, "SpineShoulder": upper,
        "Neck": upper + NECK_FRACTION * (head - upper), "Head": head,
        "ShoulderLeft": lsjc, "ElbowLeft": elbow_centre(lsjc, g("LELB"), lwjc, ed, -1.0), "WristLeft": lwjc,
        "ShoulderRight": rsjc, "ElbowRight": elbow_centre(rsjc, g("RELB"), rwjc, ed, +1.0), "WristRight": rwjc,
        "HipLeft": lhjc, "KneeLeft": lkjc, "AnkleLeft": lajc, "FootLeft": g("LTOE"),
        "HipRight": rhjc, "KneeRight": rkjc, "AnkleRight": rajc, "FootRight": g("RTOE"),
    }
    valid = {j: np.all(present[:, [_M[m] for m in CENTRE_MARKERS[j]]], axis=1) for j in centres}
    return {j: np.nan_to_num(c) / 1000.0 for j, c in centres.items()}, valid


# ---------------------------------------------------------------- synchronisation

def resample(values: np.ndarray, frames: int, scale: float, lag: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``values`` (``(N, ...)``) at source rows ``(k + lag) * scale``, ``k < frames``, by
    linear interpolation; returns ``(resampled, inside)``."""
    n = values.shape[0]
    src = (np.arange(frames) + lag) * scale
    inside = (src >= -1e-9) & (src <= n - 1 + 1e-9)
    s = np.clip(src, 0.0, n - 1)
    i0 = np.minimum(np.floor(s).astype(int), max(n - 2, 0))
    i1 = np.minimum(i0 + 1, n - 1)
    w = (s - i0).reshape((-1,) + (1,) * (values.ndim - 1))
    return (1 - w) * values[i0] + w * values[i1], inside


def motion_signal(points: np.ndarray) -> np.ndarray:
    """``(T - 1, P)`` frame-to-frame speed of each point, smoothed over a few frames."""
    step = np.linalg.norm(np.diff(points, axis=0), axis=2)
    if SMOOTH_FRAMES > 1 and step.shape[0] >= SMOOTH_FRAMES:
        k = np.ones(SMOOTH_FRAMES) / SMOOTH_FRAMES
        step = np.stack([np.convolve(step[:, p], k, mode="same") for p in range(step.shape[1])], axis=1)
    return step


def sync_signals(kinect: np.ndarray, mocap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The summed speed of the ``SYNC_TOP`` points that move most in the mocap (``(T, P, 3)`` each,
    the same points in the same order): a repetition moves few joints, and the Kinect's jitter on
    the still ones would drown them."""
    sk, sm = motion_signal(kinect), motion_signal(mocap)
    top = np.argsort(-sm.std(axis=0))[:SYNC_TOP]
    return sk[:, top].sum(axis=1), sm[:, top].sum(axis=1)


# ---------------------------------------------------------------- registration

#: Vicon (x forward, y left, z up) -> a y-up frame, before the fitted yaw: ``(x, y, z) -> (y, z, x)``.
_UP = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def yaw_registration(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R, t`` minimising ``sum |R src_i + t - dst_i|^2`` over rotations about the vertical
    (``R = Ry(theta) @ _UP``: Vicon z up onto camera y up) and translations."""
    S = src @ _UP.T
    A, B = S - S.mean(0), dst - dst.mean(0)
    theta = np.arctan2((A[:, 2] * B[:, 0] - A[:, 0] * B[:, 2]).sum(), (A[:, 0] * B[:, 0] + A[:, 2] * B[:, 2]).sum())
    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ _UP
    return R, dst.mean(0) - R @ src.mean(0)


def _yaw_deg(R: np.ndarray) -> float:
    M = R @ _UP.T
    return float(np.degrees(np.arctan2(M[0, 2], M[0, 0])))


def _rms_cm(src: np.ndarray, dst: np.ndarray, R: np.ndarray, t: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((src @ R.T + t - dst) ** 2, axis=1)))) * 100.0 if len(src) else float("nan")


# ---------------------------------------------------------------- import

@dataclass
class UiprmdReport:
    """What the importer measured on one repetition, and whether it was written."""

    name: str
    subject: str
    motion: str
    frames: int = 0
    vicon_rows: int = 0
    lag_frames: float = 0.0
    correlation: float = float("nan")
    stretch: str = ""                 # "own" or "session"
    duration_ratio: float = float("nan")
    setup: int = 0
    registration_rms_cm: float = float("nan")
    dropped: str = ""                 # why the take was not written; "" if written
    per_joint_cm: dict[str, float] = field(default_factory=dict)
    per_joint_sd_cm: dict[str, float] = field(default_factory=dict)
    leg_length_mm: float = float("nan")


@dataclass
class _Loaded:
    take: Take
    kinect: np.ndarray      # (T, 25, 3) camera space
    kvalid: np.ndarray      # (T, 25)
    markers: np.ndarray | None  # (N, 39, 3) mm


@dataclass
class _Synced:
    take: Take
    kinect: np.ndarray
    kvalid: np.ndarray
    mocap: np.ndarray       # (T, 25, 3) Vicon frame, m
    mvalid: np.ndarray      # (T, 25)
    report: UiprmdReport


@dataclass
class Setup:
    """One sensor set-up of a subject: the movements it covers and its transform."""

    subject: str
    index: int
    motions: list[str]
    rotation: np.ndarray
    translation: np.ndarray
    rms_cm: float
    yaw_deg: float


def _load(take: Take) -> _Loaded:
    skel = get_skeleton("kinect_v2")
    pos = read_csv_table(take.kinect_positions, KINECT_COLUMNS)
    ang = read_csv_table(take.kinect_angles, KINECT_COLUMNS)
    if pos.shape[0] != ang.shape[0]:
        raise FormatError(f"{take.kinect_angles}: {ang.shape[0]} rows, but {take.kinect_positions.name} has "
                          f"{pos.shape[0]}")
    ui = kinect_joints(pos, ang)
    T = ui.shape[0]
    k = np.zeros((T, skel.n_joints, 3))
    kvalid = np.zeros((T, skel.n_joints), bool)
    for u, name in UI_TO_KINECT_V2.items():
        k[:, skel.index(name)] = ui[:, u]
        kvalid[:, skel.index(name)] = True
    markers = None
    if take.vicon is not None:
        markers = read_csv_table(take.vicon, VICON_COLUMNS).reshape(-1, 39, 3)
    return _Loaded(take, k, kvalid, markers)


def _synchronise(ld: _Loaded, leg_length: float, session_scale: float) -> _Synced:
    skel = get_skeleton("kinect_v2")
    take = ld.take
    assert ld.markers is not None
    T, N = ld.kinect.shape[0], ld.markers.shape[0]
    centres, cvalid = joint_centres(ld.markers, leg_length)
    mc = np.zeros((N, skel.n_joints, 3))
    mv = np.zeros((N, skel.n_joints), bool)
    for j, c in centres.items():
        mc[:, skel.index(j)] = c
        mv[:, skel.index(j)] = cvalid[j]
    idx = [skel.index(j) for j in SYNC_POINTS]
    best = (-2.0, 0.0, "own", 1.0)
    own = (N - 1) / (T - 1) if T > 1 else 1.0
    for label, scale in (("own", own), ("session", session_scale)):
        m0, _ = resample(mc[:, idx], T, scale)
        sk, sm = sync_signals(ld.kinect[:, idx], m0)
        lag, peak = estimate_lag(sk, sm, int(round(MAX_LAG_S * KINECT_FPS)), min_overlap=4)
        if peak > best[0]:
            best = (peak, lag, label, scale)
    peak, lag, label, scale = best
    mocap, inside = resample(mc, T, scale, lag)
    # a joint is valid where the shifted source is inside and both neighbouring rows have it
    vsrc = np.clip((np.arange(T) + lag) * scale, 0, N - 1)
    i0 = np.minimum(np.floor(vsrc).astype(int), max(N - 2, 0))
    mvalid = inside[:, None] & mv[i0] & mv[np.minimum(i0 + 1, N - 1)]
    ratio = (T / KINECT_FPS) / (N / VICON_HZ)
    rep = UiprmdReport(take.name, take.subject, take.motion, frames=T, vicon_rows=N, lag_frames=lag,
                       correlation=peak, stretch=label, duration_ratio=ratio, leg_length_mm=leg_length)
    return _Synced(take, ld.kinect, ld.kvalid, mocap, mvalid, rep)


def _torso_points(s: _Synced) -> tuple[np.ndarray, np.ndarray]:
    skel = get_skeleton("kinect_v2")
    idx = [skel.index(j) for j in TORSO]
    ok = s.mvalid[:, idx] & s.kvalid[:, idx]
    return s.mocap[:, idx][ok], s.kinect[:, idx][ok]


def _mirror(name: str) -> str:
    return name.replace("Left", "#").replace("Right", "Left").replace("#", "Right")


def _mean_dist_cm(s: _Synced, R: np.ndarray, t: np.ndarray, kj: str, mj: str) -> float:
    skel = get_skeleton("kinect_v2")
    a, b = skel.index(kj), skel.index(mj)
    ok = s.mvalid[:, b] & s.kvalid[:, a]
    if not ok.any():
        return float("nan")
    return float(np.linalg.norm(s.kinect[ok, a] - (s.mocap[ok, b] @ R.T + t), axis=1).mean()) * 100.0


def _quality(s: _Synced, R: np.ndarray, t: np.ndarray) -> str:
    """Why the take is unusable, or ""."""
    if not s.report.correlation >= MIN_CORRELATION:
        return f"the two motion signals do not correlate (peak {s.report.correlation:.2f} < {MIN_CORRELATION})"
    same = swapped = 0.0
    for side in ("Left", "Right"):
        for j in LEG_JOINTS:
            same += _mean_dist_cm(s, R, t, j + side, j + side)
            swapped += _mean_dist_cm(s, R, t, j + side, j + _mirror(side))
    if swapped < same:
        return (f"Kinect legs swapped left/right (knees, ankles, feet {same / 6:.0f} cm from their mocap joints, "
                f"{swapped / 6:.0f} cm from the other side's)")
    for side in ("Left", "Right"):
        worst = max(_mean_dist_cm(s, R, t, j + side, j + side) for j in ARM_JOINTS)
        if worst > MAX_ARM_CM:
            return f"Kinect {side.lower()} arm failed (elbow/wrist {worst:.0f} cm from the mocap joint on average)"
    for side in ("Left", "Right"):
        worst = max(_mean_dist_cm(s, R, t, j + side, j + side) for j in ("Knee", "Ankle"))
        if worst > MAX_LEG_CM:
            return f"Kinect {side.lower()} leg failed (knee/ankle {worst:.0f} cm from the mocap joint on average)"
    return ""


def _cluster_setups(subject: str, per_motion: dict[str, list[_Synced]]) -> list[Setup]:
    """Group the movements of one subject into sensor set-ups by their own transforms."""
    fits = {}
    for motion, lst in per_motion.items():
        pts = [_torso_points(s) for s in lst]
        src = np.concatenate([p[0] for p in pts])
        dst = np.concatenate([p[1] for p in pts])
        if len(src) < 3:
            continue
        R, t = yaw_registration(src, dst)
        fits[motion] = (R, t, src, dst)
    groups: list[list[str]] = []
    for motion in sorted(fits):
        R, t, src, _ = fits[motion]
        for grp in groups:
            R0, t0, _, _ = fits[grp[0]]
            c = src.mean(0)
            if (abs((_yaw_deg(R) - _yaw_deg(R0) + 180) % 360 - 180) < SETUP_YAW_DEG
                    and np.linalg.norm((R @ c + t) - (R0 @ c + t0)) * 100 < SETUP_SHIFT_CM):
                grp.append(motion)
                break
        else:
            groups.append([motion])
    setups = []
    for i, grp in enumerate(groups, start=1):
        src = np.concatenate([fits[m][2] for m in grp])
        dst = np.concatenate([fits[m][3] for m in grp])
        R, t = yaw_registration(src, dst)
        setups.append(Setup(subject, i, grp, R, t, _rms_cm(src, dst, R, t), _yaw_deg(R)))
    return setups


def _assemble(s: _Synced, R: np.ndarray, t: np.ndarray) -> tuple[Sequence, Sequence]:
    skel = get_skeleton("kinect_v2")
    T = s.kinect.shape[0]
    time = np.arange(T) / KINECT_FPS
    kst = np.where(s.kvalid, TRACKED, NOT_TRACKED).astype(np.uint8)
    mocap = np.where(s.mvalid[..., None], s.mocap @ R.T + t, 0.0)
    mst = np.where(s.mvalid, TRACKED, NOT_TRACKED).astype(np.uint8)
    kin = np.where(s.kvalid[..., None], s.kinect, 0.0)
    for j in range(skel.n_joints):
        ok = s.mvalid[:, j] & s.kvalid[:, j]
        if ok.any():
            off = kin[ok, j] - mocap[ok, j]
            s.report.per_joint_cm[skel.joints[j]] = float(np.linalg.norm(off, axis=1).mean()) * 100.0
            s.report.per_joint_sd_cm[skel.joints[j]] = float(np.linalg.norm(off.std(axis=0))) * 100.0
    return Sequence(time, kin, kst, skel), Sequence(time, mocap, mst, skel)


def _comments(r: UiprmdReport, setup: Setup | None) -> list[str]:
    mapping = ", ".join(f"{UI_JOINTS[u]}->{j}" for u, j in UI_TO_KINECT_V2.items())
    lines = [
        f"subject: {r.subject}",
        f"motion: {r.motion}",
        f"repetition: {r.name[-3:]}",
        "REAL data: UI-PRMD, Kinect v2 and Vicon recorded simultaneously (not simulated)",
        f"source files: Segmented Movements/{{Kinect/Positions,Kinect/Angles,Vicon/Positions}}/{r.name}_*",
        "time: frame index / 30.0 s (assumed 30 fps; the source files carry no time stamps)",
        "kinect: forward kinematics L=Rz(z)Rx(x)Ry(y) of the relative skeleton, cm -> m, x -> -x, z -> -z; "
        f"joints {mapping}; HandLeft, HandRight, hand tips and thumbs absent (state 0); state 2 elsewhere",
        "mocap: Plug-in Gait joint centres from the 39 Vicon markers (Hara 2016 hips, leg length "
        f"{r.leg_length_mm:.0f} mm from the markers; chord knees and ankles; see docs/uiprmd.md); "
        "state 0 where a marker is missing and for joints with no centre",
        f"sync: {r.vicon_rows} Vicon rows stretched ({r.stretch} stretch) onto {r.frames} Kinect frames, then shifted "
        f"by lag {r.lag_frames:+.2f} frames ({r.lag_frames / KINECT_FPS:+.4f} s); motion-speed correlation peak "
        f"{r.correlation:.3f}; duration ratio kinect/vicon {r.duration_ratio:.3f}",
    ]
    if setup is not None:
        lines.append(f"registration: rotation about the vertical + translation, Vicon -> Kinect, set-up {setup.index} "
                     f"of {r.subject} (movements {','.join(setup.motions)}), yaw {setup.yaw_deg:.1f} deg; torso RMS "
                     f"residual {setup.rms_cm:.2f} cm over the set-up, {r.registration_rms_cm:.2f} cm on this take")
    lines.append(LICENCE)
    return lines


@dataclass
class UiprmdImport:
    """The result of :func:`import_uiprmd`."""

    reports: list[UiprmdReport]
    setups: list[Setup]
    rate_warnings: list[str]


def import_uiprmd(src_dir: Path, out_dir: Path | None, progress: bool = True,
                  subjects: tuple[str, ...] | None = None, ext: str = ".csv") -> UiprmdImport:
    """Import every UI-PRMD repetition under ``src_dir`` into the paired folder ``out_dir``
    (``None``: measure only). ``subjects`` restricts to those subjects."""
    takes = find_takes(Path(src_dir))
    if subjects:
        takes = [t for t in takes if t.subject in subjects]
        if not takes:
            raise FormatError(f"{src_dir}: no repetitions of {', '.join(subjects)}")
    from tqdm import tqdm  # type: ignore[import-untyped]

    loaded = [_load(t) for t in tqdm(takes, desc="uiprmd: reading", unit="take", disable=not progress)]
    reports: list[UiprmdReport] = []
    by_subject: dict[str, list[_Loaded]] = {}
    for ld in loaded:
        if ld.markers is None:
            reports.append(UiprmdReport(ld.take.name, ld.take.subject, ld.take.motion, frames=ld.kinect.shape[0],
                                        dropped="no Vicon file"))
        else:
            by_subject.setdefault(ld.take.subject, []).append(ld)
    synced: list[_Synced] = []
    rate_warnings: list[str] = []
    for subject, lds in sorted(by_subject.items()):
        ll = float(np.median([leg_length_mm(ld.markers) for ld in lds if ld.markers is not None]))
        sessions: dict[str, list[_Loaded]] = {}
        for ld in lds:
            sessions.setdefault(ld.take.motion, []).append(ld)
        for motion, group in sorted(sessions.items()):
            scales = [((g.markers.shape[0] - 1) / (g.kinect.shape[0] - 1)) for g in group if g.markers is not None]
            ratios = [(g.kinect.shape[0] / KINECT_FPS) / (g.markers.shape[0] / VICON_HZ)
                      for g in group if g.markers is not None]
            r = float(np.median(ratios))
            if abs(r - 1.0) > RATE_TOLERANCE:
                rate_warnings.append(
                    f"{motion}_{subject}: median duration ratio kinect/vicon {r:.3f}: a system ran off its nominal "
                    f"rate (Kinect at about {KINECT_FPS / r:.1f} fps, or Vicon at about {VICON_HZ * r:.0f} Hz)")
            synced.extend(_synchronise(g, ll, float(np.median(scales))) for g in group)
    setups: list[Setup] = []
    for subject in sorted(by_subject):
        mine = [s for s in synced if s.take.subject == subject]
        # first pass: per-movement fits, quality check against them, then set-ups on the good takes
        per_motion: dict[str, list[_Synced]] = {}
        for s in mine:
            per_motion.setdefault(s.take.motion, []).append(s)
        first = {st.motions[0]: st for st in
                 (_cluster_setups(subject, {m: lst}) [0] for m, lst in per_motion.items()
                  if len(np.concatenate([_torso_points(x)[0] for x in lst])) >= 3)}
        for m, lst in per_motion.items():
            for s in lst:
                st = first.get(m)
                s.report.dropped = _quality(s, st.rotation, st.translation) if st else "cannot register (no torso)"
        good = {m: [s for s in lst if not s.report.dropped] for m, lst in per_motion.items()}
        good = {m: lst for m, lst in good.items() if lst}
        subj_setups = _cluster_setups(subject, good)
        setups.extend(subj_setups)
        for st in subj_setups:
            for m in st.motions:
                for s in good[m]:
                    src, dst = _torso_points(s)
                    s.report.setup = st.index
                    s.report.registration_rms_cm = _rms_cm(src, dst, st.rotation, st.translation)
                    # re-check under the set-up's transform (arms, legs)
                    s.report.dropped = _quality(s, st.rotation, st.translation)
    setup_of = {(st.subject, m): st for st in setups for m in st.motions}
    bar = tqdm(total=len(synced), desc="uiprmd: writing", unit="take", disable=not progress)
    for s in synced:
        st = setup_of.get((s.take.subject, s.take.motion))
        if st is not None and not s.report.dropped:
            kin, moc = _assemble(s, st.rotation, st.translation)
            if out_dir is not None:
                write_pair(out_dir, s.take.name, kin, moc, ext, _comments(s.report, st))
        reports.append(s.report)
        bar.update()
    bar.close()
    reports.sort(key=lambda r: (r.subject, r.motion, r.name))
    return UiprmdImport(reports, setups, rate_warnings)


def format_summary(result: UiprmdImport) -> str:
    """The per-subject summary: takes written / dropped, every dropped take and why, the set-ups,
    the off-rate sessions, and the per-joint distance Kinect -> mocap over the written takes."""
    lines = []
    subjects = sorted({r.subject for r in result.reports})
    total_w = sum(1 for r in result.reports if not r.dropped)
    lines.append(f"uiprmd: {total_w} takes written, {len(result.reports) - total_w} dropped")
    for subj in subjects:
        rs = [r for r in result.reports if r.subject == subj]
        w = [r for r in rs if not r.dropped]
        lines.append(f"{subj}: {len(w)} written, {len(rs) - len(w)} dropped")
        for st in (s for s in result.setups if s.subject == subj):
            lines.append(f"  set-up {st.index}: movements {','.join(st.motions)}, yaw {st.yaw_deg:.1f} deg, "
                         f"torso RMS {st.rms_cm:.2f} cm")
        for r in rs:
            if r.dropped:
                lines.append(f"  dropped {r.name}: {r.dropped}")
    for wline in result.rate_warnings:
        lines.append(f"rate: {wline}")
    joints = [j for j in get_skeleton("kinect_v2").joints
              if any(j in r.per_joint_cm for r in result.reports)]
    if joints:
        lines.append("per joint over the written takes: mean distance Kinect -> mocap (cm) | sd of the offset "
                     "within a take (cm), medians over takes")
        for j in joints:
            d = [r.per_joint_cm[j] for r in result.reports if j in r.per_joint_cm]
            sd = [r.per_joint_sd_cm[j] for r in result.reports if j in r.per_joint_sd_cm]
            lines.append(f"  {j:<14} {np.median(d):6.2f} | {np.median(sd):5.2f}")
        good = [r for r in result.reports if not r.dropped]
        lines.append(f"sync: median |lag| {np.median([abs(r.lag_frames) for r in good]):.2f} frames, median "
                     f"correlation {np.median([r.correlation for r in good]):.3f}; session stretch kept on "
                     f"{sum(r.stretch == 'session' for r in good)} of {len(good)} takes")
    return "\n".join(lines) + "\n"
