"""Mocap rigs onto Kinect v1: rig detection, the mapping rules, resampling, file listing, and the
real Bandai and CMU clips (plausible, constant and mutually consistent bone lengths, sides)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinect_recon.io.bvh import read_bvh
from kinect_recon.errors import FormatError, SkeletonError
from kinect_recon.io.mocap import (BANDAI, CMU, HAND_BEYOND_WRIST_M, RIGS, list_bvh, load_mocap,
                                mocap_to_kinect, resample)
from kinect_recon.sequence import TRACKED
from kinect_recon.skeletons import KINECT_V1

J = KINECT_V1.index
LIMBS = [(f"{a}{s}", f"{b}{s}") for s in ("Left", "Right")
         for a, b in (("Shoulder", "Elbow"), ("Elbow", "Wrist"), ("Wrist", "Hand"), ("Hip", "Knee"),
                      ("Knee", "Ankle"), ("Ankle", "Foot"))]


def bone_lengths(positions: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
    """``(T,)`` length of every kinect_v1 bone, by (parent, child) name."""
    return {(KINECT_V1.joints[p], KINECT_V1.joints[c]): np.linalg.norm(positions[:, c] - positions[:, p], axis=1)
            for p, c in KINECT_V1.bones}


def subject_left(positions: np.ndarray) -> np.ndarray:
    """``(T, 3)`` unit vector to the subject's left, from where the feet point (Y up).

    The feet give the facing direction without using any left/right label; left = up x forward.
    """
    forward = (positions[:, J("FootLeft")] + positions[:, J("FootRight")]
               - positions[:, J("AnkleLeft")] - positions[:, J("AnkleRight")])
    forward[:, 1] = 0.0
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    return np.cross([0.0, 1.0, 0.0], forward)


# ---------------------------------------------------------------- tables and rules

def test_tables_cover_every_kinect_joint_in_order() -> None:
    for rig in RIGS.values():
        assert tuple(s.kinect for s in rig.sources) == KINECT_V1.joints
        for s in rig.sources:
            assert s.why, f"{rig.name}: {s.kinect} has no reason"
            if s.rule == "blend":
                assert sum(s.weights) == pytest.approx(1.0)
            # Left maps to left: a Kinect ...Left joint never reads a right-side mocap joint.
            names = " ".join(s.joints)
            if s.kinect.endswith("Left"):
                assert "Right" not in names and "_R" not in names, s
            if s.kinect.endswith("Right"):
                assert "Left" not in names and "_L" not in names, s


SMALL_RIG = """HIERARCHY
ROOT Pelvis
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Tail
  {
    OFFSET 0 -10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -10 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.01
0 100 0 0 0 0 0 0 0
"""


def test_unknown_rig_lists_the_joints_it_saw(tmp_path: Path) -> None:
    path = tmp_path / "odd.bvh"
    path.write_text(SMALL_RIG)
    with pytest.raises(SkeletonError) as info:
        load_mocap(path)
    msg = str(info.value)
    assert str(path) in msg and "unknown mocap rig" in msg and "Pelvis, Tail, Tail_End" in msg
    with pytest.raises(SkeletonError, match="unknown rig 'vicon'"):
        load_mocap(path, rig="vicon")


def test_named_rig_must_fit_the_file(shared_data: Path) -> None:
    path = shared_data / "bandai" / "dataset-1" / "dataset-1_bye_normal_001.bvh"
    with pytest.raises(SkeletonError, match=r"rig 'cmu' needs joints \[.*'LeftElbow'"):
        load_mocap(path, rig="cmu")
    assert load_mocap(path, rig="bandai").n_frames == load_mocap(path).n_frames


def test_hand_and_foot_rules(shared_data: Path) -> None:
    for clip, rig in (("bandai/dataset-1/dataset-1_bye_normal_001.bvh", BANDAI), ("cmu/131_01.bvh", CMU)):
        bvh = read_bvh(shared_data / clip)
        kinect = mocap_to_kinect(bvh, rig=rig)
        assert kinect.shape == (bvh.n_frames, 20, 3)
        pos = bvh.world_positions()
        src = {s.kinect: s for s in rig.sources}
        # Joints taken as they are.
        for name in ("ElbowLeft", "KneeRight", "AnkleLeft", "FootRight"):
            np.testing.assert_array_equal(kinect[:, J(name)], pos[:, bvh.index(src[name].joints[0])])
        # The palm point is a fixed distance beyond the wrist.
        for side in ("Left", "Right"):
            reach = np.linalg.norm(kinect[:, J(f"Hand{side}")] - kinect[:, J(f"Wrist{side}")], axis=1)
            np.testing.assert_allclose(reach, HAND_BEYOND_WRIST_M, atol=1e-9)


def test_bandai_hand_continues_a_straight_wrist(shared_data: Path) -> None:
    """With the wrist straight (Hand_L's rotation undone), the palm point lies on the forearm's line."""
    bvh = read_bvh(shared_data / "bandai" / "dataset-1" / "dataset-1_bye_normal_001.bvh")
    hand = bvh.index("Hand_L")
    col = sum(len(c) for c in bvh.channels[:hand])
    bvh.motion[:, col + 3:col + 6] = 0.0  # Hand_L's Z, X, Y rotations
    kinect = mocap_to_kinect(bvh)
    forearm = kinect[:, J("WristLeft")] - kinect[:, J("ElbowLeft")]
    palm = kinect[:, J("HandLeft")] - kinect[:, J("WristLeft")]
    cos = np.einsum("tc,tc->t", forearm, palm) / np.linalg.norm(forearm, axis=1) / np.linalg.norm(palm, axis=1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)


# ---------------------------------------------------------------- resampling and time

def test_resample_is_linear_on_a_uniform_grid() -> None:
    time = np.array([0.0, 0.1, 0.3, 0.4])
    values = np.array([[0.0], [1.0], [3.0], [4.0]])[:, :, None] * np.ones((1, 1, 3))
    grid, out = resample(time, values, fps=20)
    np.testing.assert_allclose(grid, np.arange(9) / 20)
    np.testing.assert_allclose(out[:, 0, 0], np.arange(9) / 2, atol=1e-12)  # the value is 10 t


def test_resample_keeps_the_last_frame_of_a_rounded_frame_time() -> None:
    # 128 frames at Bandai's printed 0.0333333 s end 4e-6 s short of 127/30 s.
    time = np.arange(128) * 0.0333333
    grid, out = resample(time, np.zeros((128, 1, 3)), fps=30)
    assert grid.shape == (128,) and out.shape == (128, 1, 3)


def test_resample_one_frame() -> None:
    grid, out = resample(np.array([0.5]), np.ones((1, 20, 3)), fps=30)
    np.testing.assert_array_equal(grid, [0.5])
    assert out.shape == (1, 20, 3)


def test_load_mocap_sequence(shared_data: Path) -> None:
    path = shared_data / "cmu" / "131_01.bvh"
    bvh = read_bvh(path)
    native = load_mocap(path)
    assert native.skeleton is KINECT_V1 and native.n_frames == bvh.n_frames
    np.testing.assert_allclose(native.time, np.arange(bvh.n_frames) * bvh.frame_time)
    assert native.states.dtype == np.uint8 and np.all(native.states == TRACKED)
    at30 = load_mocap(path, fps=30)
    np.testing.assert_allclose(np.diff(at30.time), 1 / 30, atol=1e-12)
    assert at30.time[0] == 0.0 and at30.time[-1] <= native.time[-1] + 1e-6
    assert at30.n_frames == pytest.approx(bvh.n_frames / 4, abs=1)
    # 120 -> 30 fps lands (within the 0.0083333 rounding) on every fourth frame.
    np.testing.assert_allclose(at30.positions, native.positions[::4][: at30.n_frames], atol=2e-3)
    for bad in (0, -30, float("inf")):
        with pytest.raises(FormatError, match="fps must be a positive number"):
            load_mocap(path, fps=bad)


def test_list_bvh(tmp_path: Path) -> None:
    (tmp_path / "b" / "deep").mkdir(parents=True)
    for name in ("b/deep/z.bvh", "b/a.BVH", "c.bvh", "b/notes.txt"):
        (tmp_path / name).write_text("")
    found = list_bvh(tmp_path)
    assert found == sorted([tmp_path / "b" / "deep" / "z.bvh", tmp_path / "b" / "a.BVH", tmp_path / "c.bvh"])
    assert list_bvh([tmp_path / "c.bvh", tmp_path / "b", tmp_path / "c.bvh"]) == sorted(
        [tmp_path / "c.bvh", tmp_path / "b" / "a.BVH", tmp_path / "b" / "deep" / "z.bvh"])
    with pytest.raises(FormatError, match="no such file"):
        list_bvh([tmp_path / "missing"])
    with pytest.raises(FormatError, match="not a .bvh file"):
        list_bvh(str(tmp_path / "b" / "notes.txt"))


# ---------------------------------------------------------------- real data

def shared_folder(*parts: str) -> Path:
    """A folder of ../shared/data (module-scoped fixtures cannot use conftest's ``shared_data``)."""
    folder = Path(__file__).resolve().parents[2].joinpath("shared", "data", *parts)
    if not folder.is_dir():
        pytest.skip(f"shared data not found at {folder} (it lives beside the checkout in CI)")
    return folder


@pytest.fixture(scope="module")
def bandai_bye() -> dict[str, np.ndarray]:
    """Every Bandai 'bye' clip (15 styles, waving in place), mapped to kinect_v1."""
    clips = list_bvh(shared_folder("bandai", "dataset-1"))
    bye = [p for p in clips if p.name.startswith("dataset-1_bye_")]
    assert len(bye) == 15
    return {p.stem: load_mocap(p).positions for p in bye}


@pytest.fixture(scope="module")
def cmu_clips() -> dict[str, np.ndarray]:
    clips = list_bvh(shared_folder("cmu"))
    assert [p.name for p in clips] == ["131_01.bvh", "131_02.bvh", "131_03.bvh"]
    return {p.stem: load_mocap(p, fps=30).positions for p in clips}


def all_clips(bandai_bye: dict[str, np.ndarray], cmu_clips: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {**bandai_bye, **cmu_clips}


def test_bone_lengths_are_plausible(bandai_bye: dict[str, np.ndarray], cmu_clips: dict[str, np.ndarray]) -> None:
    for name, pos in all_clips(bandai_bye, cmu_clips).items():
        lengths = {bone: float(np.median(v)) for bone, v in bone_lengths(pos).items()}
        for side in ("Left", "Right"):
            assert 0.2 < lengths[(f"Shoulder{side}", f"Elbow{side}")] < 0.4, name
            assert 0.15 < lengths[(f"Elbow{side}", f"Wrist{side}")] < 0.35, name
            assert 0.3 < lengths[(f"Hip{side}", f"Knee{side}")] < 0.55, name
            assert 0.3 < lengths[(f"Knee{side}", f"Ankle{side}")] < 0.55, name
            assert 0.05 < lengths[(f"Ankle{side}", f"Foot{side}")] < 0.2, name
            assert 0.08 < lengths[("ShoulderCenter", f"Shoulder{side}")] < 0.25, name
        assert 0.15 < lengths[("ShoulderCenter", "Head")] < 0.3, name
        assert 0.3 < lengths[("HipCenter", "Spine")] + lengths[("Spine", "ShoulderCenter")] < 0.6, name


def test_figure_stands_upright(bandai_bye: dict[str, np.ndarray], cmu_clips: dict[str, np.ndarray]) -> None:
    for name, pos in all_clips(bandai_bye, cmu_clips).items():
        y = pos[..., 1]
        assert np.all(y[:, J("Head")] > y[:, J("ShoulderCenter")]), name
        assert np.all(y[:, J("ShoulderCenter")] > y[:, J("HipCenter")]), name
        # Kinect's Head is the head's centre, ~0.1 m below the crown: stature = that + 0.1 m.
        floor = np.minimum(y[0, J("FootLeft")], y[0, J("FootRight")])
        stature = y[0, J("Head")] - floor + 0.1
        assert 1.4 < stature < 2.0, (name, stature)


def test_left_joints_are_on_the_subjects_left(bandai_bye: dict[str, np.ndarray],
                                              cmu_clips: dict[str, np.ndarray]) -> None:
    hands_on_their_side = []
    for name, pos in all_clips(bandai_bye, cmu_clips).items():
        left = subject_left(pos)
        for joint in ("Hip", "Shoulder", "Elbow", "Knee"):
            across = np.einsum("tc,tc->t", pos[:, J(f"{joint}Left")] - pos[:, J(f"{joint}Right")], left)
            assert np.mean(across > 0) > 0.97, (name, joint)
        hands = np.einsum("tc,tc->t", pos[:, J("HandLeft")] - pos[:, J("HandRight")], left)
        hands_on_their_side.append(hands > 0)
    # Hands may cross (the 'not-confident' and 'old' styles wave in front of the chest), so they
    # are checked over all frames together.
    assert np.mean(np.concatenate(hands_on_their_side)) > 0.9


def test_bone_lengths_are_constant_over_time(bandai_bye: dict[str, np.ndarray],
                                             cmu_clips: dict[str, np.ndarray]) -> None:
    for name, pos in all_clips(bandai_bye, cmu_clips).items():
        for bone, lengths in bone_lengths(pos).items():
            # Limb bones are rigid segments of the rig; the spine and clavicle links bend a little.
            limit = 1e-4 if bone in LIMBS else 0.01
            assert lengths.std() < limit, (name, bone, lengths.std())


def test_bandai_and_cmu_agree_on_bone_lengths(bandai_bye: dict[str, np.ndarray],
                                              cmu_clips: dict[str, np.ndarray]) -> None:
    def mean_lengths(clips: dict[str, np.ndarray]) -> dict[tuple[str, str], float]:
        per_clip = [{b: float(np.median(v)) for b, v in bone_lengths(p).items()} for p in clips.values()]
        return {b: float(np.mean([c[b] for c in per_clip])) for b in per_clip[0]}

    bandai, cmu = mean_lengths(bandai_bye), mean_lengths(cmu_clips)
    for bone in bandai:
        ratio = bandai[bone] / cmu[bone]
        # Bandai's shoulders are narrow (0.11 m from the neck base vs CMU's 0.17 m); limbs agree
        # within 25 % (CMU's forearm is the shortest: 0.19 m vs 0.22 m).
        low, high = (0.8, 1.25) if bone in LIMBS else (0.55, 1.6)
        assert low < ratio < high, (bone, bandai[bone], cmu[bone])
