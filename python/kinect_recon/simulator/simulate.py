"""Entry points: turn a mocap clip into a paired (SIMULATED Kinect, ground truth) recording.

:func:`simulate` works on one :class:`~kinect_recon.sequence.Sequence` of kinect_v1 ground-truth
joints (metres, Y up, any world frame); :func:`simulate_paths` loads BVH files, simulates them and
writes ``NAME.kinect.csv`` + ``NAME.mocap.csv`` pairs. Every number the model uses is a field of
:class:`SimulatorConfig` (and its :class:`~kinect_recon.simulator.camera.CameraConfig`), with the
reason for its default beside it.

The pipeline, per clip: place the camera and map the mocap into camera space; build the subject's
capsule body; ray-cast every joint; add the joint-definition bias and the depth-dependent jitter to
what the tracker sees; run hidden joints through the inferred / not-tracked state machine; apply
the tracker's glitches (left/right swaps, twitches); drop frames.
"""

from __future__ import annotations

import hashlib
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import FormatError, SkeletonError
from ..io.csv_npz import write_pair
from ..sequence import INFERRED, NOT_TRACKED, TRACKED, Sequence
from . import noise
from .joint_sets import v1_as
from .body import build_body, cast_rays, subject_scale, surface_distance
from .config import KINECT_V2_CHANGES, SimulatorConfig
from .camera import (SubjectOutOfRangeError, check_range, clamp_to_view, in_view,
                     place_camera)


@dataclass(frozen=True)
class SimReport:
    """Summary of one simulated clip (errors over the kept frames, all joints, reported as is).

    Attributes:
        name: the clip's name ("" for :func:`simulate` on a bare sequence).
        seed: the seed the clip was simulated with.
        frames: frames in the outputs (after dropped frames).
        dropped: frames dropped.
        inferred_fraction, not_tracked_fraction: fractions of joint-frames with state 1 / 0.
        raw_error_cm: mean Euclidean distance of the simulated Kinect joints to the ground truth.
        visible_error_cm: the same over tracked (state 2) joint-frames.
        occluded_error_cm: the same over inferred and not-tracked joint-frames (NaN if none).
        bias_cm: mean size of the systematic joint-definition offset alone.
        jitter_cm: mean size of the jitter alone.
        pose_error_cm: mean size of the classifier's pose error on visible joints alone.
        swapped_fraction: fraction of frames with a left/right label swap.
        mean_depth_m: mean depth of the hip centre.
    """

    name: str
    seed: int
    frames: int
    dropped: int
    inferred_fraction: float
    not_tracked_fraction: float
    raw_error_cm: float
    visible_error_cm: float
    occluded_error_cm: float
    bias_cm: float
    jitter_cm: float
    pose_error_cm: float
    swapped_fraction: float
    mean_depth_m: float

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent random streams per effect, so that changing one effect's parameters (and thus
    how many numbers it draws) leaves the others' draws unchanged."""
    names = ("bias", "jitter", "inferred", "drift", "swap", "twitch", "drop", "pose", "floor", "confidence",
             "joint_set")
    children = np.random.SeedSequence(int(seed) & (2**63 - 1)).spawn(len(names))
    return {n: np.random.default_rng(c) for n, c in zip(names, children)}


def _frame_rate(time: np.ndarray) -> float:
    if time.shape[0] < 2:
        return 30.0
    step = float(np.median(np.diff(time)))
    return 1.0 / step if step > 0 else 30.0


def _mean(x: np.ndarray) -> float:
    return float(x.mean()) if x.size else float("nan")


def simulate(gt: Sequence, config: SimulatorConfig | None = None, seed: int = 0,
             name: str = "") -> tuple[Sequence, Sequence, SimReport]:
    """Simulate a Kinect recording of the ground-truth motion ``gt`` (joint set ``config.joint_set``).

    Args:
        gt: kinect_v1 ground-truth joints in metres, Y up, any world frame (as returned by
            ``kinect_recon.mocap.load_mocap``), all joints present.
        config: the model's parameters (defaults: :class:`SimulatorConfig`).
        seed: random seed; the same inputs and seed give identical outputs.
        name: the clip's name, used in messages and the report.

    Returns:
        ``(kinect, mocap, report)``: the simulated sensor recording and the ground truth, in
        ``config.joint_set`` (kinect_v1 by default), both in
        the camera space of FORMATS.md with identical time columns (dropped frames removed from
        both), and a :class:`SimReport`.

    Raises:
        SkeletonError: ``gt`` is not a kinect_v1 sequence.
        FormatError: ``gt`` lacks a joint position (the simulator needs every joint).
        SubjectOutOfRangeError: the subject leaves the sensor's range (see ``CameraConfig.follow``).
    """
    config = config or SimulatorConfig()
    skel = gt.skeleton
    if skel.name != "kinect_v1":
        raise SkeletonError(f"{name or 'sequence'}: the simulator needs kinect_v1 joints, got {skel.name!r}")
    if gt.n_frames < 2:
        raise FormatError(f"{name or 'sequence'}: needs at least 2 frames, got {gt.n_frames}")
    world = gt.positions
    if np.any(gt.states == NOT_TRACKED) or not np.all(np.isfinite(world)):
        raise FormatError(f"{name or 'sequence'}: every ground-truth joint must be present and finite")
    rng = _streams(seed)
    fps = _frame_rate(gt.time)
    cam_cfg = config.camera

    pose = place_camera(world, skel, cam_cfg, fps)
    cam = pose.to_camera(world)
    check_range(cam[:, skel.root], cam_cfg, name or "sequence")

    scale = subject_scale(cam, skel, config.reference_height)
    body = build_body(skel, config.radii(), scale)
    vis = cast_rays(cam, body, config.occlusion_margin * scale)

    # What the tracker would report for a joint it sees.
    near_floor = noise.near_floor_weight(pose.height_above_floor(cam), skel, config)
    axes = noise.body_axes(cam, skel)
    subject_body, subject_bone = noise.draw_subject_bias(config, skel, rng["bias"])
    offset = noise.systematic_offset(cam, axes, body, skel, config, subject_body, subject_bone)
    offset += (config.floor_lift * near_floor)[..., None] * pose.up_cam
    base = noise.upright_prior(cam, skel, pose.up_cam, config)
    gap, surface = surface_distance(cam, cam, body)
    base = base + noise.contact_shift(cam, gap, surface, skel, config)
    base = noise.lag(base, config.tracker_lag * fps)
    shake = noise.jitter(cam, near_floor, skel, config, rng["jitter"], fps)
    miss = noise.tracker_error(cam, gap, skel, config, rng["pose"], fps, axes, scale)
    measured = base + offset + shake + miss

    # Hidden joints: occluded by another body part, outside the picture, lost in the floor or
    # pressed into another body part; the tracker infers them, then gives up on them.
    occluded = noise.remove_blips(vis.occluded, config.min_occlusion_frames)
    out_of_view = ~in_view(cam, cam_cfg)
    lost = noise.floor_lost(near_floor, cam, skel, config, rng["floor"], fps)
    pressed = noise.remove_blips(noise.contact_lost(gap, skel, config), config.min_occlusion_frames)
    hidden = occluded | out_of_view | lost | pressed
    rest = noise.rest_pose(cam, axes, skel)
    target = noise.hidden_targets(cam, base, offset, rest, occluded, vis, out_of_view,
                                  clamp_to_view(base, cam_cfg), lost, pose.up_cam, config,
                                  rng["inferred"], fps)
    reported, states = noise.track_hidden(measured, hidden, target, config, rng["drift"], fps)
    unsure = noise.low_confidence(skel, gt.n_frames, config, rng["confidence"], fps)
    states = np.where(unsure & (states == TRACKED), INFERRED, states).astype(np.uint8)
    # The tracker's skeleton fit: limb lengths held near this subject's (as the sensor sees them).
    lengths = np.median(np.linalg.norm(
        measured[:, [c for _, c in skel.bones]] - measured[:, [p for p, _ in skel.bones]], axis=2), axis=0)
    reported = noise.fit_bone_lengths(reported, skel, lengths, config.bone_fit)

    # Glitches of the tracker.
    arms, legs = noise.swap_mask(cam, skel, config, scale, rng["swap"])
    mirrored = noise.facing_away(cam, skel, pose.up_cam, config, fps)
    reported, states = noise.apply_swaps(reported, states, skel, arms, legs, mirrored)
    jumps = noise.twitches(states, config, rng["twitch"], fps)
    reported = reported + np.where((states > NOT_TRACKED)[..., None], jumps, 0.0)

    keep = ~noise.dropped_frames(gt.n_frames, config, rng["drop"])
    time = gt.time[keep]
    kinect = Sequence(time.copy(), reported[keep], states[keep], skel)
    mocap = Sequence(time.copy(), cam[keep], np.full((int(keep.sum()), skel.n_joints), TRACKED, np.uint8), skel)
    kinect = v1_as(config.joint_set, kinect, rng["joint_set"], config.hand_tip_jitter, config.thumb_jitter)
    mocap = v1_as(config.joint_set, mocap)

    err = np.linalg.norm(kinect.positions - mocap.positions, axis=2)
    st = kinect.states
    report = SimReport(
        name=name, seed=int(seed), frames=kinect.n_frames, dropped=int((~keep).sum()),
        inferred_fraction=float((st == INFERRED).mean()),
        not_tracked_fraction=float((st == NOT_TRACKED).mean()),
        raw_error_cm=100.0 * _mean(err), visible_error_cm=100.0 * _mean(err[st == TRACKED]),
        occluded_error_cm=100.0 * _mean(err[st != TRACKED]),
        bias_cm=100.0 * _mean(np.linalg.norm(offset[keep], axis=2)),
        jitter_cm=100.0 * _mean(np.linalg.norm(shake[keep], axis=2)),
        pose_error_cm=100.0 * _mean(np.linalg.norm(miss[keep], axis=2)),
        swapped_fraction=float((arms | legs | mirrored)[keep].mean()),
        mean_depth_m=float(cam[keep, skel.root, 2].mean()),
    )
    return kinect, mocap, report


# ---------------------------------------------------------------- files

_BANDAI_ATTRIBUTION = (
    "derived from the Bandai-Namco-Research-Motiondataset: Bandai Namco Research Inc., \"Motion "
    "Capture Dataset for Practical Use of AI-based Motion Editing and Stylization\" (Kobayashi et "
    "al., 2023); licence CC BY-NC 4.0 (attribution, non-commercial use only)")
_CMU_ATTRIBUTION = ("derived from the CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu); "
                    "free for research, not for resale of the data itself")


def file_seed(seed: int, name: str) -> int:
    """The seed of one file: a stable hash of the run's seed and the file name.

    ``hashlib`` rather than ``hash()``, which Python salts per process, so that a file gets the
    same simulation in every run, whatever other files are simulated with it.
    """
    digest = hashlib.blake2b(f"{int(seed)}\0{name}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") >> 1


def _attribution(path: Path) -> str | None:
    low = str(path).lower()
    if "bandai" in low or path.name.startswith(("dataset-1_", "dataset-2_")):
        return _BANDAI_ATTRIBUTION
    if "cmu" in low:
        return _CMU_ATTRIBUTION
    return None


def _comments(path: Path, seed: int, fseed: int, config: SimulatorConfig) -> list[str]:
    c = config.camera
    lines = [
        f"SIMULATED data: a {config.joint_set} skeleton recording simulated by kinect_recon.simulator from "
        "motion capture, paired with that mocap as ground truth; not a real sensor recording",
        f"source: {path.name}",
        f"seed: {seed} (file seed {fseed})",
        f"camera: distance={c.distance:g},height={c.height:g},yaw={c.yaw:g},pitch={c.pitch:g},"
        f"follow={int(c.follow)}",
    ]
    credit = _attribution(path)
    if credit:
        lines.append(credit)
    return lines


def simulate_paths(inputs: list[Path], out_dir: Path, seed: int = 0,
                   config: SimulatorConfig | None = None, ext: str = ".csv",
                   progress: bool = True) -> list[SimReport]:
    """Simulate every BVH in ``inputs`` and write ``NAME.kinect{ext}`` + ``NAME.mocap{ext}``.

    Each clip is loaded with ``kinect_recon.mocap.load_mocap`` at ``config.fps`` (30 Hz, the
    Kinect's rate; CMU's 120 fps is resampled), simulated with :func:`file_seed` ``(seed, name)``
    and written with :func:`kinect_recon.io.write_pair`, with comment lines saying the data are
    SIMULATED, naming the source clip, the seeds and the camera, and crediting the mocap source.
    Clips whose subject leaves the sensor's range (locomotion) are skipped with a message on
    stderr unless the camera follows the subject (``CameraConfig.follow``).

    Returns the reports of the clips written, in input order.
    """
    from tqdm import tqdm

    from ..io.mocap import load_mocap

    config = config or SimulatorConfig()
    paths = [Path(p) for p in inputs]
    if ext not in (".csv", ".npz"):
        raise FormatError(f"unknown output format {ext!r}; use .csv or .npz")
    names: dict[str, Path] = {}
    for p in paths:
        if p.stem in names:
            raise FormatError(f"{p}: same name as {names[p.stem]}; their pairs would overwrite each other")
        names[p.stem] = p
    out_dir = Path(out_dir)
    reports: list[SimReport] = []
    bar = tqdm(paths, desc="simulate", unit="clip", disable=not progress, file=sys.stderr)
    for path in bar:
        gt = load_mocap(path, fps=config.fps)
        fseed = file_seed(seed, path.name)
        try:
            kinect, mocap, report = simulate(gt, config, seed=fseed, name=path.stem)
        except SubjectOutOfRangeError as exc:
            tqdm.write(f"skipped {exc}", file=sys.stderr)
            continue
        write_pair(out_dir, path.stem, kinect, mocap, ext=ext,
                   comments=_comments(path, seed, fseed, config))
        reports.append(report)
    return reports
