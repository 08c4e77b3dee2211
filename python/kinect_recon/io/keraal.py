"""Importer of the KERAAL dataset (real Kinect v2 + Vicon/ART recordings) into paired folders.

KERAAL (Nguyen, Devanne et al.) group 3 holds simultaneous recordings of one healthy participant:
``group3/kinect/G3-Kinect-NAME.txt`` and ``group3/vicon/G3-Vicon-NAME.txt``. Both are plain text,
one row per frame, whitespace-separated, no time stamps:

- Kinect: 25 joints (SDK 2.0 ``JointType`` order = ``kinect_v2``) x ``x y z qx qy qz qw``, metres,
  camera space, about 30 fps, no tracking state (a joint at exactly ``0,0,0`` is not tracked).
- Vicon: 17 ART rigid-body targets x ``x y z qx qy qz qw``, millimetres, the lab's world frame,
  about twice as many rows over the same time window. A target at exactly ``0,0,0`` is taken as
  lost (seen in one recording).

:func:`import_keraal` writes, per recording, ``NAME.kinect.csv`` and ``NAME.mocap.csv``
(FORMATS.md, ``kinect_v2`` joint set, same rows and ``time`` column):

1. **Time**: ``time = frame index / 30.0`` s in both files. This is an *assumption* (the nominal
   Kinect v2 rate); the files carry no time stamps, and dropped Kinect frames cannot be detected.
2. **Synchronisation**: the Vicon rows are stretched linearly onto the Kinect frames (first row on
   frame 0, last row on the last frame), then a residual lag is estimated by cross-correlating a
   motion signal, the frame-to-frame speed summed over all mapped points (smoothed over 5
   frames; speed is rotation-invariant, so it needs no registration), over integer lags within
   +-0.5 s, refined to a fraction of a frame by a parabola through the peak. The Vicon rows are
   re-sampled shifted by that lag: ``mocap[t] = vicon_stretched(t + lag)``. Frames the shifted
   window does not cover get state 0 in the mocap file.
3. **Mapping** (quaternions of both files are not used). ART targets are rigid bodies strapped on
   body segments, not joint centres; a target stands for a joint only where it sits on or next to
   that joint. Measured on the 9 recordings after registration, mean distance target -> joint:

   ======  ================  ==================  =========================================
   ART id  target            Kinect v2 joint     why
   ======  ================  ==================  =========================================
   14      Head              Head                on the head; 8-10 cm (18 cm in ELK)
   7       Right Shoulder    ShoulderRight       on the shoulder; 7-14 cm
   8       Left Shoulder     ShoulderLeft        on the shoulder; 8-11 cm
   4       Chest             SpineMid            10-14 cm from SpineMid, 14-18 cm from
                                                 SpineShoulder, offset nearly constant
   13      Hips              SpineBase           4-7 cm
   9       Right Hand        HandRight           8-12 cm (Kinect hand tracking is poor in ELK)
   10      Left Hand         HandLeft            12-25 cm
   11      Right Foot        AnkleRight          7-18 cm; nearer and far steadier than the
                                                 Kinect FootRight joint (std 1 vs 5 cm, RTK)
   12      Left Foot         AnkleLeft           as AnkleRight
   0, 1    Forearms          (none)              mid-segment; the elbow/wrist are not there
   2, 3    Arms (upper)      (none)              mid-segment
   5, 6    Thighs            (none)              mid-segment; not a hip or knee centre
   15, 16  Tibias            (none)              mid-segment; not a knee or ankle centre
   ======  ================  ==================  =========================================

   Every other joint (Neck, SpineShoulder, elbows, wrists, hand tips, thumbs, hips, knees, feet)
   has state 0 and position 0 in every mocap row. No midpoint of two segment targets is used as a
   joint (the midpoint of arm and forearm targets is not an elbow).
4. **Registration**: one rigid transform (Kabsch, rotation + translation, no scale) from the
   Vicon frame (converted to metres) onto the Kinect camera space, estimated on the torso points
   only (Head, ShoulderLeft, ShoulderRight, SpineMid/Chest, SpineBase/Hips) over every frame where
   both the Kinect joint and the target are valid. By default (``--registration session``) one
   transform is fitted to the torso points of *every recording of a group folder together*: the
   group is one recording session, the two systems do not move between takes, and a single
   recording's fit absorbs part of its posture's surface-to-centre offsets into the transform.
   Measured on group 3: each recording's own fit lowers its residual by only 0.1-0.4 cm, yet sits
   1.7-5.7 degrees and 1.1-3.3 cm away from the session's, so the ground truth of each take would
   be in a slightly different frame. ``--registration recording`` fits one per recording. The
   RMS residual over the torso points (cm) is reported with the recording's own fit for
   comparison; it includes the target-to-joint-centre offsets (surface vs. centre), so it is a few
   centimetres even for perfect data.

Source and licence: the KERAAL project (Nguyen, Devanne et al.); the code repository is BSD-2,
no separate data licence is stated; research use.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FormatError
from .csv_npz import read_number_rows, write_pair
from ..sequence import NOT_TRACKED, TRACKED, Sequence
from ..skeletons import get_skeleton
from .sync import estimate_lag

FPS = 30.0
MAX_LAG_S = 0.5
SMOOTH_FRAMES = 5
KINECT_JOINTS = 25
VICON_TARGETS = 17
VALUES = 7  # x y z qx qy qz qw

TARGET_NAMES = ("Right Forearm", "Left Forearm", "Right Arm", "Left Arm", "Chest", "Right Thigh",
                "Left Thigh", "Right Shoulder", "Left Shoulder", "Right Hand", "Left Hand",
                "Right Foot", "Left Foot", "Hips", "Head", "Right Tibia", "Left Tibia")

#: ART target index -> the Kinect v2 joint it stands for (see the module docstring).
TARGET_TO_JOINT: dict[int, str] = {14: "Head", 7: "ShoulderRight", 8: "ShoulderLeft", 4: "SpineMid",
                                   13: "SpineBase", 9: "HandRight", 10: "HandLeft",
                                   11: "AnkleRight", 12: "AnkleLeft"}
#: Targets used for the rigid registration (torso only).
TORSO_TARGETS: tuple[int, ...] = (14, 7, 8, 4, 13)

LICENCE = ("source: KERAAL project (Nguyen, Devanne et al.), group 3; code repository BSD-2, "
           "no separate data licence stated; research use")


@dataclass
class KeraalReport:
    """What the importer measured on one recording."""

    name: str
    frames: int
    lag_frames: float
    lag_seconds: float
    correlation: float
    registration_rms_cm: float
    joints_with_truth: tuple[str, ...]
    vicon_rows: int = 0
    kinect_file: Path | None = None
    vicon_file: Path | None = None
    #: Vicon (metres) -> Kinect camera space: ``kinect ~= rotation @ vicon + translation``.
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3), repr=False)
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)
    #: How many recordings the transform was fitted on (1: this recording alone).
    session_recordings: int = 1
    #: This recording's own Kabsch fit, for comparison: its residual (cm), and how far its
    #: rotation (degrees) and its placement of the torso centroid (cm) are from the transform used.
    own_registration_rms_cm: float = float("nan")
    own_rotation_deg: float = 0.0
    own_translation_cm: float = 0.0


# ---------------------------------------------------------------- reading

def read_keraal_txt(path: Path, items: int) -> np.ndarray:
    """``(rows, items, 7)`` float64 from a KERAAL text file; :class:`FormatError` on bad input."""
    path = Path(path)
    ncol = items * VALUES
    rows = read_number_rows(path, ncol, f"{ncol} values ({items} x 7)")
    if len(rows) < 2:
        raise FormatError(f"{path}: only one data row; a recording needs at least 2")
    return np.array([r for _, r in rows], dtype=np.float64).reshape(-1, items, VALUES)


def find_keraal_pairs(src_dir: Path) -> list[tuple[str, Path, Path]]:
    """``(name, kinect_txt, vicon_txt)`` under the dataset root or a group folder, sorted."""
    src_dir = Path(src_dir)
    if not src_dir.is_dir():
        raise FormatError(f"{src_dir}: not a directory")
    groups = [src_dir] if (src_dir / "kinect").is_dir() else sorted(
        p for p in src_dir.iterdir() if (p / "kinect").is_dir() or (p / "vicon").is_dir())
    out: list[tuple[str, Path, Path]] = []
    for g in groups:
        kin = {p.name[len("G3-Kinect-"):-4]: p for p in sorted((g / "kinect").glob("G3-Kinect-*.txt"))}
        vic = {p.name[len("G3-Vicon-"):-4]: p for p in sorted((g / "vicon").glob("G3-Vicon-*.txt"))}
        for name, p in kin.items():
            if name not in vic:
                raise FormatError(f"{p}: no matching {g / 'vicon' / f'G3-Vicon-{name}.txt'}")
        for name, p in vic.items():
            if name not in kin:
                raise FormatError(f"{p}: no matching {g / 'kinect' / f'G3-Kinect-{name}.txt'}")
        out.extend((name, kin[name], vic[name]) for name in sorted(kin))
    if not out:
        raise FormatError(f"{src_dir}: no KERAAL recordings found (expected group3/kinect/G3-Kinect-*.txt "
                          "and group3/vicon/G3-Vicon-*.txt, or kinect/ and vicon/ directly)")
    names = [n for n, _, _ in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise FormatError(f"{src_dir}: recording name {dup[0]!r} found in more than one group")
    return out


# ---------------------------------------------------------------- numerics

def kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R, t`` minimising ``sum |R src_i + t - dst_i|^2`` (proper rotation, no scale)."""
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cd - R @ cs


def resample(vicon: np.ndarray, frames: int, lag: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Vicon positions ``(N, n, 3)`` stretched onto ``frames`` rows, shifted by ``lag`` frames.

    Returns ``(positions (frames, n, 3), valid (frames, n))``. A row is invalid where the shifted
    source falls outside the recording or either neighbouring Vicon row has the target at 0,0,0.
    """
    n_rows = vicon.shape[0]
    scale = (n_rows - 1) / (frames - 1) if frames > 1 else 0.0
    src = (np.arange(frames) + lag) * scale
    inside = (src >= -1e-9) & (src <= n_rows - 1 + 1e-9)
    s = np.clip(src, 0, n_rows - 1)
    i0 = np.minimum(np.floor(s).astype(int), n_rows - 2) if n_rows > 1 else np.zeros(frames, int)
    i1 = np.minimum(i0 + 1, n_rows - 1)
    w = (s - i0)[:, None, None]
    pos = (1 - w) * vicon[i0] + w * vicon[i1]
    ok_row = np.any(vicon != 0, axis=2)
    valid = inside[:, None] & ok_row[i0] & ok_row[i1]
    return pos, valid


def _motion_signal(pos: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Frame-to-frame speed summed over points (invalid steps count 0), smoothed."""
    step = np.linalg.norm(np.diff(pos, axis=0), axis=2)
    ok = valid[1:] & valid[:-1]
    s = np.where(ok, step, 0.0).sum(axis=1)
    if SMOOTH_FRAMES > 1 and s.size >= SMOOTH_FRAMES:
        s = np.convolve(s, np.ones(SMOOTH_FRAMES) / SMOOTH_FRAMES, mode="same")
    return s


# ---------------------------------------------------------------- import

REGISTRATIONS = ("session", "recording")


@dataclass
class _Synced:
    """One recording read and synchronised, before registration."""

    name: str
    kinect: np.ndarray          # (T, 25, 3) camera space, metres
    kvalid: np.ndarray          # (T, 25)
    vicon: np.ndarray           # (T, 17, 3) lab frame, metres, resampled onto the Kinect frames
    vvalid: np.ndarray          # (T, 17)
    lag: float
    peak: float
    vicon_rows: int
    kinect_file: Path
    vicon_file: Path
    torso_vicon: np.ndarray     # (n, 3) torso points valid in both files, for the registration
    torso_kinect: np.ndarray    # (n, 3) the Kinect joints they stand for


def _synchronise(name: str, kinect_file: Path, vicon_file: Path) -> _Synced:
    """Read one recording, stretch the Vicon rows onto the Kinect frames and remove the lag."""
    skel = get_skeleton("kinect_v2")
    k = read_keraal_txt(kinect_file, KINECT_JOINTS)[:, :, :3]
    v = read_keraal_txt(vicon_file, VICON_TARGETS)[:, :, :3] / 1000.0
    T = k.shape[0]
    kvalid = np.any(k != 0, axis=2)
    targets = list(TARGET_TO_JOINT)
    jidx = [skel.index(TARGET_TO_JOINT[t]) for t in targets]
    v0, ok0 = resample(v, T, 0.0)
    sig_k = _motion_signal(k[:, jidx], kvalid[:, jidx])
    sig_v = _motion_signal(v0[:, targets], ok0[:, targets])
    lag, peak = estimate_lag(sig_k, sig_v, int(round(MAX_LAG_S * FPS)))
    vr, vok = resample(v, T, lag)
    tj = [skel.index(TARGET_TO_JOINT[t]) for t in TORSO_TARGETS]
    tt = list(TORSO_TARGETS)
    both = kvalid[:, tj] & vok[:, tt]
    if both.sum() < 3:
        raise FormatError(f"{vicon_file}: fewer than 3 torso points valid in both files; cannot register")
    return _Synced(name, k, kvalid, vr, vok, lag, peak, v.shape[0], Path(kinect_file), Path(vicon_file),
                   vr[:, tt][both], k[:, tj][both])


def _rms_cm(src: np.ndarray, dst: np.ndarray, R: np.ndarray, t: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((src @ R.T + t - dst) ** 2, axis=1)))) * 100.0


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1.0) / 2.0, -1.0, 1.0))))


def _assemble(s: _Synced, R: np.ndarray, t: np.ndarray, session: int) -> tuple[Sequence, Sequence, KeraalReport]:
    """The pair of sequences and the report of one recording registered with ``R, t``."""
    skel = get_skeleton("kinect_v2")
    T = s.kinect.shape[0]
    kstates = np.where(s.kvalid, TRACKED, NOT_TRACKED).astype(np.uint8)
    mocap = np.zeros((T, skel.n_joints, 3))
    mstates = np.zeros((T, skel.n_joints), np.uint8)
    for target, joint in TARGET_TO_JOINT.items():
        j = skel.index(joint)
        ok = s.vvalid[:, target]
        mocap[ok, j] = s.vicon[ok, target] @ R.T + t
        mstates[ok, j] = TRACKED
    src, dst = s.torso_vicon, s.torso_kinect
    R_own, t_own = kabsch(src, dst)
    time = np.arange(T) / FPS
    report = KeraalReport(
        name=s.name, frames=T, lag_frames=s.lag, lag_seconds=s.lag / FPS, correlation=s.peak,
        registration_rms_cm=_rms_cm(src, dst, R, t),
        joints_with_truth=tuple(j for j in skel.joints if np.any(mstates[:, skel.index(j)])),
        vicon_rows=s.vicon_rows, kinect_file=s.kinect_file, vicon_file=s.vicon_file,
        rotation=R, translation=t, session_recordings=session,
        own_registration_rms_cm=_rms_cm(src, dst, R_own, t_own),
        own_rotation_deg=_angle_deg(R_own, R), own_translation_cm=float(np.linalg.norm(
            (src.mean(0) @ R_own.T + t_own) - (src.mean(0) @ R.T + t))) * 100.0)
    return Sequence(time, s.kinect, kstates, skel), Sequence(time, mocap, mstates, skel), report


def convert_recordings(found: list[tuple[str, Path, Path]], registration: str = "session"
                       ) -> list[tuple[Sequence, Sequence, KeraalReport]]:
    """Read, synchronise, map and register recordings (``(name, kinect_txt, vicon_txt)``).

    ``registration="session"`` (default) fits one Kabsch transform to the torso points of every
    recording of a group folder together (one recording session: the cameras do not move between
    takes); ``"recording"`` fits one per recording. The report gives both residuals and how far
    the recording's own transform is from the one used.
    """
    if registration not in REGISTRATIONS:
        raise FormatError(f"unknown registration {registration!r} (known: {', '.join(REGISTRATIONS)})")
    synced = [_synchronise(name, kf, vf) for name, kf, vf in found]
    groups: dict[Path | int, list[int]] = {}
    for i, s in enumerate(synced):
        groups.setdefault(s.vicon_file.parent.parent if registration == "session" else i, []).append(i)
    out: list[tuple[Sequence, Sequence, KeraalReport] | None] = [None] * len(synced)
    for members in groups.values():
        R, t = kabsch(np.concatenate([synced[i].torso_vicon for i in members]),
                      np.concatenate([synced[i].torso_kinect for i in members]))
        for i in members:
            out[i] = _assemble(synced[i], R, t, len(members))
    return [o for o in out if o is not None]


def convert_pair(name: str, kinect_file: Path, vicon_file: Path) -> tuple[Sequence, Sequence, KeraalReport]:
    """Read, synchronise, map and register one recording on its own (``registration="recording"``)."""
    return convert_recordings([(name, Path(kinect_file), Path(vicon_file))], "recording")[0]


def _fitted_on(r: KeraalReport) -> str:
    n = r.session_recordings
    return "this recording alone" if n == 1 else f"the {n} recordings of its session together"


def name_tags(name: str) -> tuple[str | None, str | None]:
    """``(subject, motion)`` of a KERAAL recording name such as ``CTK-P1T1-Unknown-C-0``: the
    exercise (CTK, ELK, RTK) and the participant (``P1`` of ``P1T1``), ``None`` where the name
    does not show them."""
    parts = name.split("-")
    motion = parts[0] if len(parts) > 1 and parts[0].isalpha() else None
    m = re.match(r"(P\d+)", parts[1]) if len(parts) > 1 else None
    return (m.group(1) if m else None), motion


def _comments(r: KeraalReport) -> list[str]:
    mapping = ", ".join(f"{TARGET_NAMES[t]}->{j}" for t, j in TARGET_TO_JOINT.items())
    subject, motion = name_tags(r.name)
    assert r.kinect_file is not None and r.vicon_file is not None   # convert_recordings sets them
    return [
        "REAL data: KERAAL dataset, Kinect v2 and Vicon/ART recorded simultaneously (not simulated)",
        *([f"subject: {subject}"] if subject else []),
        *([f"motion: {motion}"] if motion else []),
        f"source kinect file: {r.kinect_file.parent.parent.name}/{r.kinect_file.parent.name}/{r.kinect_file.name}",
        f"source vicon file: {r.vicon_file.parent.parent.name}/{r.vicon_file.parent.name}/{r.vicon_file.name}",
        "time: frame index / 30.0 s (assumed 30 fps; the source files carry no time stamps)",
        "kinect: positions as recorded (metres, camera space); state 0 where a joint is exactly 0,0,0, else 2",
        f"mocap: ART targets (mm -> m) mapped as {mapping}; every other joint state 0",
        f"sync: {r.vicon_rows} Vicon rows stretched linearly onto {r.frames} Kinect frames, then shifted by "
        f"lag {r.lag_frames:+.2f} frames ({r.lag_seconds:+.4f} s); motion-speed correlation peak {r.correlation:.3f}",
        "registration: one rigid transform (Kabsch, no scale) Vicon -> Kinect on torso points "
        f"(Head, shoulders, Chest->SpineMid, Hips->SpineBase) of {_fitted_on(r)}; "
        f"RMS residual {r.registration_rms_cm:.2f} cm (this recording's own fit: {r.own_registration_rms_cm:.2f} cm, "
        f"rotated {r.own_rotation_deg:.2f} deg and shifted {r.own_translation_cm:.2f} cm from it)",
        LICENCE,
    ]


def import_keraal(src_dir: Path, out_dir: Path, progress: bool = True,
                  registration: str = "session") -> list[KeraalReport]:
    """Import every KERAAL recording under ``src_dir`` into the paired folder ``out_dir``
    (``registration``: see :func:`convert_recordings`)."""
    found = find_keraal_pairs(Path(src_dir))
    out_dir = Path(out_dir)
    reports = []
    for kinect, mocap, report in convert_recordings(found, registration):
        write_pair(out_dir, report.name, kinect, mocap, ".csv", _comments(report))
        reports.append(report)
        if progress:
            print(f"keraal: {report.name}: {report.frames} frames, lag {report.lag_frames:+.2f} frames, "
                  f"corr {report.correlation:.3f}, registration {report.registration_rms_cm:.2f} cm "
                  f"(own fit {report.own_registration_rms_cm:.2f} cm, {report.own_rotation_deg:.1f} deg away)",
                  file=sys.stderr)
    return reports


def format_reports(reports: list[KeraalReport]) -> str:
    """A Markdown table of the reports."""
    lines = ["| recording | frames | lag (frames) | lag (s) | correlation | registered on | registration RMS (cm) "
             "| own fit RMS (cm) | own fit rotated (deg) | own fit shifted (cm) | joints with truth |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in reports:
        lines.append(f"| {r.name} | {r.frames} | {r.lag_frames:+.2f} | {r.lag_seconds:+.4f} | "
                     f"{r.correlation:.3f} | {r.session_recordings} | {r.registration_rms_cm:.2f} | "
                     f"{r.own_registration_rms_cm:.2f} | {r.own_rotation_deg:.2f} | {r.own_translation_cm:.2f} | "
                     f"{len(r.joints_with_truth)} |")
    return "\n".join(lines) + "\n"
