"""The Kinect v1 simulator: geometry, visibility, noise statistics, determinism, files.

Statistics, not snapshots: every test asserts a property the sensor model must have (a hand behind
the back is inferred, jitter grows with depth, ...), so that recalibrating the defaults does not
break them.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kinect_recon.errors import FormatError, KinectReconError, SkeletonError
from kinect_recon.io import load_pairs
from kinect_recon.sequence import INFERRED, NOT_TRACKED, TRACKED, Sequence
from kinect_recon.simulator import (CameraConfig, CameraSpecError, SimulatorConfig,
                                    SubjectOutOfRangeError, file_seed, simulate, simulate_paths)
from kinect_recon.simulator.body import build_body, cast_rays
from kinect_recon.simulator.camera import place_camera
from kinect_recon.skeletons import KINECT_V1, KINECT_V2

J = KINECT_V1.n_joints
IDX = {n: i for i, n in enumerate(KINECT_V1.joints)}

# A standing subject, world Y up, facing +Z (so its left side is +X in a right-handed world).
_STANDING = {
    "HipCenter": (0.0, 0.95, 0.0), "Spine": (0.0, 1.15, 0.0), "ShoulderCenter": (0.0, 1.42, 0.0),
    "Head": (0.0, 1.62, 0.0),
    "ShoulderLeft": (0.18, 1.40, 0.0), "ElbowLeft": (0.22, 1.12, -0.02), "WristLeft": (0.24, 0.88, 0.0),
    "HandLeft": (0.25, 0.81, 0.01),
    "HipLeft": (0.09, 0.90, 0.0), "KneeLeft": (0.10, 0.50, 0.02), "AnkleLeft": (0.10, 0.08, 0.0),
    "FootLeft": (0.10, 0.03, 0.12),
}
for _n, (_x, _y, _z) in list(_STANDING.items()):
    if _n.endswith("Left"):
        _STANDING[_n.replace("Left", "Right")] = (-_x, _y, _z)


def standing(n_frames: int) -> np.ndarray:
    """``(T, J, 3)`` the standing pose repeated."""
    pose = np.array([_STANDING[n] for n in KINECT_V1.joints])
    return np.repeat(pose[None], n_frames, axis=0)


def make_sequence(world: np.ndarray, yaw_deg: float = 0.0, shift: tuple[float, float, float] = (0, 0, 0),
                  fps: float = 30.0) -> Sequence:
    """A ground-truth sequence, turned by ``yaw_deg`` about Y and moved, as a BVH world frame might be."""
    a = math.radians(yaw_deg)
    rot = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    pos = world @ rot.T + np.asarray(shift)
    T = pos.shape[0]
    return Sequence(np.arange(T) / fps, pos, np.full((T, J), TRACKED, np.uint8), KINECT_V1)


def hand_behind_back() -> tuple[np.ndarray, slice, slice]:
    """The right arm hangs at the side for 1 s, swings behind the back, stays there 0.8 s.

    Returns the world positions and the frame ranges of the two still phases.
    """
    side, behind, T = 30, 24, 30 + 15 + 24
    world = standing(T)
    targets = {"ElbowRight": (-0.20, 1.12, -0.14), "WristRight": (-0.08, 1.00, -0.19),
               "HandRight": (-0.02, 0.98, -0.20)}
    for name, goal in targets.items():
        j = IDX[name]
        start = world[0, j].copy()
        w = np.clip((np.arange(T) - side) / 15.0, 0.0, 1.0)[:, None]
        world[:, j] = (1 - w) * start + w * np.asarray(goal)
    return world, slice(3, side - 3), slice(T - behind + 3, T)


QUIET = SimulatorConfig(drop_probability=0.0, twitch_rate=0.0, not_tracked_after=1.0, low_confidence=())


# ---------------------------------------------------------------- camera

def test_camera_places_subject_in_front_whatever_the_world_frame() -> None:
    for yaw in (0.0, 73.0, -140.0):
        seq = make_sequence(standing(10), yaw_deg=yaw, shift=(3.0, 0.1, -7.0))
        kinect, mocap, _ = simulate(seq, QUIET, seed=1)
        hip = mocap.positions[0, IDX["HipCenter"]]
        np.testing.assert_allclose(hip[[0, 2]], (0.0, 2.5), atol=1e-9)
        # The floor is 0.8 m below the optical centre (the feet stand a few cm above the floor).
        floor_y = mocap.positions[0, [IDX["FootLeft"], IDX["FootRight"]], 1].min()
        assert floor_y == pytest.approx(-0.8, abs=1e-9)
        # Right-handed camera space: the subject's left shoulder has the smaller x (FORMATS.md).
        assert mocap.positions[0, IDX["ShoulderLeft"], 0] < mocap.positions[0, IDX["ShoulderRight"], 0]


def test_camera_yaw_and_distance() -> None:
    seq = make_sequence(standing(10))
    _, mocap, _ = simulate(seq, SimulatorConfig(camera=CameraConfig(distance=3.0, yaw=90.0)), seed=0)
    hip = mocap.positions[0, IDX["HipCenter"]]
    np.testing.assert_allclose(hip[[0, 2]], (0.0, 3.0), atol=1e-9)
    # Seen from the subject's left, the left hip is nearer the camera than the right one.
    assert mocap.positions[0, IDX["HipLeft"], 2] < mocap.positions[0, IDX["HipRight"], 2] - 0.1


def test_camera_spec_parsing() -> None:
    cam = CameraConfig.parse("distance=3.1, height=1.2,yaw=30,pitch=-5,follow=yes")
    assert (cam.distance, cam.height, cam.yaw, cam.pitch, cam.follow) == (3.1, 1.2, 30.0, -5.0, True)
    assert CameraConfig.parse("") == CameraConfig()
    bad = ["distance", "distanse=2", "distance=far", "distance=0.1", "pitch=40", "follow=maybe",
           "yaw=nan", "distance=2,distance=3", "=2", "placement_frames=1.5"]
    for spec in bad:
        with pytest.raises(ValueError) as info:
            CameraConfig.parse(spec)
        assert isinstance(info.value, CameraSpecError) and isinstance(info.value, KinectReconError)
        assert "camera" in str(info.value)


# ---------------------------------------------------------------- visibility

def test_ray_casting_hides_a_hand_behind_the_torso_only() -> None:
    world, side, behind = hand_behind_back()
    seq = make_sequence(world)
    cfg = SimulatorConfig()
    pose = place_camera(seq.positions, KINECT_V1, cfg.camera, 30.0)
    cam = pose.to_camera(seq.positions)
    vis = cast_rays(cam, build_body(KINECT_V1, cfg.radii(), 1.0), margin=0.0)
    hand = IDX["HandRight"]
    assert not vis.occluded[side, hand].any()
    assert vis.occluded[behind, hand].all()
    assert np.all(vis.hit_depth[behind, hand] < np.linalg.norm(cam[behind, hand], axis=1))
    # Nothing else is hidden in the plain standing pose.
    others = np.ones(J, dtype=bool)
    others[[IDX["HandRight"], IDX["WristRight"], IDX["ElbowRight"]]] = False
    assert not vis.occluded[:, others].any()


def test_hand_behind_back_becomes_inferred_and_has_larger_error() -> None:
    world, side, behind = hand_behind_back()
    seq = make_sequence(world, yaw_deg=25.0, shift=(1.0, 0.0, 2.0))
    kinect, mocap, report = simulate(seq, QUIET, seed=3)
    hand = IDX["HandRight"]
    assert np.mean(kinect.states[side, hand] == TRACKED) > 0.9
    assert np.all(kinect.states[behind, hand] != TRACKED)
    assert np.mean(kinect.states[behind, hand] == INFERRED) > 0.5
    assert report.inferred_fraction > 0
    assert report.occluded_error_cm > report.visible_error_cm
    err = np.linalg.norm(kinect.positions[:, hand] - mocap.positions[:, hand], axis=1)
    assert err[behind].mean() > 2 * err[side].mean()


def test_long_occlusion_becomes_not_tracked_and_freezes() -> None:
    world, _, _ = hand_behind_back()
    world = np.concatenate([world, np.repeat(world[-1:], 60, axis=0)])  # 2 s more behind the back
    # bone_fit=0: the skeleton fit would carry the frozen hand along with its parent.
    kinect, _, _ = simulate(make_sequence(world), replace(QUIET, not_tracked_drift=0.0, bone_fit=0.0), seed=2)
    hand = IDX["HandRight"]
    lost = kinect.states[:, hand] == NOT_TRACKED
    assert lost[-30:].all()
    frozen = kinect.positions[lost, hand]
    np.testing.assert_allclose(frozen - frozen[0], 0.0, atol=1e-12)


def test_crossing_forearms_can_swap_left_and_right() -> None:
    T = 60
    world = standing(T)
    # The wrists (and hands, elbows) cross in front of the chest and back.
    for name, k in (("Wrist", 1.0), ("Hand", 1.1), ("Elbow", 0.6)):
        phase = np.sin(np.linspace(0, 2 * np.pi, T))
        for side, sign in (("Left", 1.0), ("Right", -1.0)):
            j = IDX[name + side]
            world[:, j, 0] = sign * k * (0.2 - 0.3 * phase.clip(0))
            world[:, j, 1] = 1.15
            world[:, j, 2] = 0.25 * k
    cfg = replace(QUIET, swap_probability_arms=1.0)
    kinect, mocap, report = simulate(make_sequence(world), cfg, seed=0)
    assert report.swapped_fraction > 0
    off = replace(cfg, swap_probability_arms=0.0)
    assert simulate(make_sequence(world), off, seed=0)[2].swapped_fraction == 0


# ---------------------------------------------------------------- noise statistics

def _static_shake(distance: float) -> float:
    """Frame-to-frame spread along z of the torso joints of a subject standing still."""
    cfg = replace(QUIET, camera=CameraConfig(distance=distance), floor_lost_fraction=0.0,
                  pose_error_torso=0.0, pose_error_head=0.0, pose_error_arm=0.0, pose_error_hand=0.0,
                  pose_error_leg=0.0, pose_error_foot=0.0)
    kinect, _, _ = simulate(make_sequence(standing(600)), cfg, seed=7)
    # (the shoulder centre leaves the picture at 1.2 m)
    torso = [IDX[n] for n in ("HipCenter", "Spine")]
    return float(np.diff(kinect.positions[:, torso, 2], axis=0).std())


def test_jitter_grows_with_distance() -> None:
    near, far = _static_shake(1.2), _static_shake(3.8)
    # Depth noise ~ 2.5 mm + 0.8 mm z^2: about four times larger at 3.8 m than at 1.2 m.
    assert 2.5 < far / near < 6.0


def test_jitter_is_heavier_along_depth_and_temporally_correlated() -> None:
    cfg = replace(QUIET, floor_lost_fraction=0.0, pose_error_torso=0.0, pose_error_head=0.0,
                  pose_error_arm=0.0, pose_error_hand=0.0, pose_error_leg=0.0, pose_error_foot=0.0,
                  bone_fit=0.0)
    kinect, mocap, _ = simulate(make_sequence(standing(900)), cfg, seed=5)
    noise = kinect.positions - mocap.positions
    noise -= noise.mean(axis=0)  # remove the constant bias of a still pose
    sd = noise.std(axis=0)
    assert np.all(sd[:, 2] > 1.5 * sd[:, 0])
    lag1 = np.mean([np.corrcoef(noise[1:, j, 2], noise[:-1, j, 2])[0, 1] for j in range(J)])
    assert lag1 > 0.5


def test_visible_error_is_a_few_centimetres_and_bias_is_subject_specific() -> None:
    seq = make_sequence(standing(90))
    reports = [simulate(seq, QUIET, seed=s)[2] for s in range(4)]
    for r in reports:
        assert 2.0 < r.bias_cm < 12.0
        assert 0.5 < r.jitter_cm < 3.0
    assert len({round(r.bias_cm, 6) for r in reports}) == 4


# ---------------------------------------------------------------- outputs and determinism

def test_outputs_are_aligned_and_valid() -> None:
    world, _, _ = hand_behind_back()
    cfg = SimulatorConfig(drop_probability=0.1)
    kinect, mocap, report = simulate(make_sequence(world), cfg, seed=11)
    assert report.dropped > 0 and kinect.n_frames == world.shape[0] - report.dropped
    np.testing.assert_array_equal(kinect.time, mocap.time)
    assert kinect.positions.shape == mocap.positions.shape
    assert np.all(np.diff(kinect.time) > 0)
    assert set(np.round(np.diff(kinect.time) * 30).astype(int).tolist()) > {1}  # steps vary
    assert set(np.unique(kinect.states).tolist()) <= {NOT_TRACKED, INFERRED, TRACKED}
    assert np.all(mocap.states == TRACKED)
    assert np.all(np.isfinite(kinect.positions)) and np.all(np.isfinite(mocap.positions))
    assert report.frames == kinect.n_frames


def test_same_seed_same_output_other_seed_other_output() -> None:
    world, _, _ = hand_behind_back()
    seq = make_sequence(world)
    a = simulate(seq, seed=4)
    b = simulate(seq, seed=4)
    c = simulate(seq, seed=5)
    for x, y in zip(a[:2], b[:2]):
        np.testing.assert_array_equal(x.positions, y.positions)
        np.testing.assert_array_equal(x.states, y.states)
        np.testing.assert_array_equal(x.time, y.time)
    assert a[2] == b[2]
    assert not np.array_equal(a[0].positions[: min(len(a[0]), len(c[0]))],
                              c[0].positions[: min(len(a[0]), len(c[0]))])


def test_file_seed_is_stable_and_depends_on_both_inputs() -> None:
    assert file_seed(0, "a.bvh") == file_seed(0, "a.bvh")
    assert len({file_seed(0, "a.bvh"), file_seed(1, "a.bvh"), file_seed(0, "b.bvh")}) == 3
    assert 0 <= file_seed(123, "x") < 2**63


def test_bad_input_is_refused() -> None:
    with pytest.raises(SkeletonError):
        simulate(Sequence(np.arange(3.0), np.zeros((3, 25, 3)), np.full((3, 25), 2), KINECT_V2))
    world = standing(5)
    with pytest.raises(FormatError):
        simulate(make_sequence(world[:1]))
    states = np.full((5, J), TRACKED)
    states[2, 3] = NOT_TRACKED
    with pytest.raises(FormatError):
        simulate(Sequence(np.arange(5) / 30, world, states, KINECT_V1))
    with pytest.raises(ValueError):
        SimulatorConfig(drop_probability=1.5)


def test_locomotion_is_refused_unless_the_camera_follows() -> None:
    T = 150
    world = standing(T)
    world[:, :, 2] += np.linspace(0, 4.0, T)[:, None]  # walks 4 m toward the camera and past it
    seq = make_sequence(world)
    with pytest.raises(SubjectOutOfRangeError, match="follow=1"):
        simulate(seq, name="walk")
    kinect, mocap, _ = simulate(seq, SimulatorConfig(camera=CameraConfig(follow=True)), seed=0)
    depth = mocap.positions[:, IDX["HipCenter"], 2]
    assert depth.min() > 2.0 and depth.max() < 3.0


def test_a_long_clip_is_fast() -> None:
    T = 3000
    t = np.arange(T) / 30.0
    world = standing(T)
    # The arms swing back and forth, in front of and behind the body.
    for name in ("ElbowRight", "WristRight", "HandRight", "ElbowLeft", "WristLeft", "HandLeft"):
        world[:, IDX[name], 2] += 0.3 * np.sin(2 * np.pi * 0.5 * t)
    seq = make_sequence(world)
    start = time.perf_counter()
    simulate(seq, seed=0)
    # A couple of seconds at most (about 0.6 s on a laptop core); generous for slow CI machines.
    assert time.perf_counter() - start < 6.0


# ---------------------------------------------------------------- real mocap

BANDAI_CLIP = "bandai/dataset-1/dataset-1_guide_normal_001.bvh"


def test_real_bandai_clip_error_is_plausible(shared_data: Path) -> None:
    from kinect_recon.io.mocap import load_mocap

    gt = load_mocap(shared_data / BANDAI_CLIP, fps=30)
    kinect, mocap, report = simulate(gt, seed=file_seed(0, Path(BANDAI_CLIP).name))
    assert 8.0 < report.raw_error_cm < 20.0
    assert report.occluded_error_cm > report.visible_error_cm
    assert 0.0 < report.inferred_fraction < 0.4
    assert 2.0 < report.mean_depth_m < 3.0


def test_simulate_paths_writes_attributed_reproducible_pairs(shared_data: Path, tmp_path: Path) -> None:
    clip = shared_data / BANDAI_CLIP
    walk = shared_data / "bandai/dataset-1/dataset-1_walk_normal_001.bvh"
    reports = simulate_paths([clip, walk], tmp_path / "a", seed=3, progress=False)
    assert [r.name for r in reports] == [clip.stem]  # the walk leaves the range and is skipped
    simulate_paths([clip], tmp_path / "b", seed=3, progress=False)
    for role in ("kinect", "mocap"):
        a = (tmp_path / "a" / f"{clip.stem}.{role}.csv").read_bytes()
        b = (tmp_path / "b" / f"{clip.stem}.{role}.csv").read_bytes()
        assert a == b
    text = (tmp_path / "a" / f"{clip.stem}.kinect.csv").read_text()
    head = [line for line in text.splitlines() if line.startswith("#")]
    assert head[0] == "# skeleton: kinect_v1"
    assert any("SIMULATED" in line for line in head)
    assert any(clip.name in line for line in head)
    assert any("seed: 3" in line for line in head)
    assert any("CC BY-NC 4.0" in line and "Bandai" in line for line in head)
    (pair,) = load_pairs(tmp_path / "a")
    assert pair.kinect.n_frames == pair.mocap.n_frames == reports[0].frames
    other = simulate_paths([clip], tmp_path / "c", seed=4, progress=False)
    assert other[0].raw_error_cm != reports[0].raw_error_cm


def test_cmu_clip_is_resampled_and_simulated_with_a_following_camera(shared_data: Path,
                                                                     tmp_path: Path) -> None:
    cfg = SimulatorConfig(camera=CameraConfig(follow=True))
    (report,) = simulate_paths([shared_data / "cmu/131_01.bvh"], tmp_path, config=cfg, progress=False)
    (pair,) = load_pairs(tmp_path)
    steps = np.diff(pair.kinect.time)
    assert np.median(steps) == pytest.approx(1 / 30, rel=1e-6)
    assert 5.0 < report.raw_error_cm < 25.0
