"""Capture sources: NiTE2 frame parsing, the OpenNI2 library path, replay and the simulator source."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from kinect_recon.capture import (CaptureError, NiteMapper, OpenNISource, ReplaySource,
                                  SyntheticSource, open_source)
from kinect_recon.capture import openni as oni
from kinect_recon.io import write_sequence
from kinect_recon.sequence import INFERRED, NOT_TRACKED, TRACKED, Sequence
from kinect_recon.skeletons import KINECT_V1, NITE2

# A NiTE2 skeleton as NiTE reports it by default (mirrored): a user facing the sensor 2.5 m away,
# millimetres; the user's anatomical right side is labelled Left and has x < 0.
_MIRRORED_MM = {
    "Head": (0, 650, 2500), "Neck": (0, 450, 2500), "Torso": (0, 200, 2500),
    "LeftShoulder": (-180, 430, 2500), "RightShoulder": (180, 430, 2500),
    "LeftElbow": (-260, 170, 2480), "RightElbow": (260, 170, 2480),
    "LeftHand": (-300, -110, 2450), "RightHand": (300, -110, 2450),
    "LeftHip": (-100, -50, 2500), "RightHip": (100, -50, 2500),
    "LeftKnee": (-110, -480, 2490), "RightKnee": (110, -480, 2490),
    "LeftFoot": (-115, -880, 2520), "RightFoot": (115, -880, 2520),
}


def _nite_arrays(conf: dict[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    mm = np.array([_MIRRORED_MM[j] for j in NITE2.joints], dtype=np.float64)
    c = np.array([(conf or {}).get(j, 1.0) for j in NITE2.joints])
    return mm, c


def _fake_user(uid: int, state: int, skeleton_state: int, conf: dict[str, float] | None = None):
    """An object with the attributes of openni.nite2.UserData (id, state, skeleton.joints[...])."""
    mm, c = _nite_arrays(conf)
    joints = [SimpleNamespace(position=SimpleNamespace(x=p[0], y=p[1], z=p[2]), positionConfidence=k)
              for p, k in zip(mm, c)]
    return SimpleNamespace(id=uid, state=state, skeleton=SimpleNamespace(state=skeleton_state, joints=joints))


# ---------------------------------------------------------------- NiTE2 frames

def test_nite2_mapping_undoes_the_mirror_and_converts_units():
    mapper = NiteMapper("nite2")
    mm, conf = _nite_arrays({"Head": 0.5, "LeftHand": 0.2, "RightFoot": 0.0})
    pos, st = mapper.map(mm, conf)
    j = NITE2.index
    # NiTE's "Left" joints are the user's right side: relabelled Right, x negated, metres.
    np.testing.assert_allclose(pos[j("RightHand")], [0.3, -0.11, 2.45])
    np.testing.assert_allclose(pos[j("LeftShoulder")], [-0.18, 0.43, 2.5])
    assert pos[j("RightHip"), 0] > pos[j("LeftHip"), 0]          # FORMATS: facing user's right at +x
    assert st[j("Head")] == TRACKED                                # >= 0.5 tracked
    assert st[j("RightHand")] == INFERRED                          # NiTE LeftHand, 0.2: inferred
    assert st[j("LeftFoot")] == NOT_TRACKED and np.all(np.isnan(pos[j("LeftFoot")]))  # NiTE RightFoot
    unmirrored, _ = NiteMapper("nite2", mirrored=False).map(mm, conf)
    np.testing.assert_allclose(unmirrored[j("LeftHand")], [-0.3, -0.11, 2.45])


def test_nite2_onto_kinect_v1_derives_the_missing_joints():
    mapper = NiteMapper("kinect_v1")
    pos, st = mapper.map(*_nite_arrays())
    k = KINECT_V1.index
    np.testing.assert_allclose(pos[k("Spine")], [0.0, 0.2, 2.5])                # NiTE Torso
    np.testing.assert_allclose(pos[k("ShoulderCenter")], [0.0, 0.45, 2.5])      # NiTE Neck
    np.testing.assert_allclose(pos[k("AnkleRight")], [0.115, -0.88, 2.52])      # NiTE foot = ankle
    np.testing.assert_allclose(pos[k("HipCenter")], [0.0, -0.05, 2.5])          # hip midpoint
    elbow, hand = pos[k("ElbowRight")], pos[k("HandRight")]
    np.testing.assert_allclose(pos[k("WristRight")], elbow + oni.WRIST_FRACTION * (hand - elbow))
    foot = pos[k("FootLeft")] - pos[k("AnkleLeft")]
    np.testing.assert_allclose(foot, [0.0, -oni.FOOT_DOWN_M, -oni.FOOT_FORWARD_M], atol=1e-12)  # towards the sensor
    derived = [k(n) for n in ("HipCenter", "WristLeft", "WristRight", "FootLeft", "FootRight")]
    assert np.all(st[derived] == INFERRED)
    assert np.all(np.delete(st, derived) == TRACKED)


def test_derived_joints_are_not_tracked_when_a_source_joint_is_missing():
    pos, st = NiteMapper("kinect_v1").map(*_nite_arrays({"LeftElbow": 0.0, "RightHip": 0.0}))
    k = KINECT_V1.index
    # NiTE LeftElbow is the user's right elbow; NiTE RightHip the user's left hip.
    for name in ("ElbowRight", "WristRight", "HipLeft", "HipCenter", "FootLeft", "FootRight"):
        assert st[k(name)] == NOT_TRACKED, name
        assert np.all(np.isnan(pos[k(name)])), name
    assert st[k("WristLeft")] == INFERRED


def test_parse_frame_users_new_lost_and_untracked_skeletons():
    mapper = NiteMapper("kinect_v1")
    frame = SimpleNamespace(timestamp=1_234_567, frameIndex=41, users=[
        _fake_user(1, 1, 2),          # visible, skeleton tracked
        _fake_user(2, 3, 1),          # new, calibrating: start tracking, no skeleton yet
        _fake_user(3, 4, 2),          # lost
    ])
    out, new = mapper.parse(frame)
    assert out.time == pytest.approx(1.234567) and out.index == 41
    assert [u.user_id for u in out.users] == [1] and out.lost == (3,) and new == [2]
    assert out.users[0].positions.shape == (20, 3) and out.users[0].states.dtype == np.uint8


def test_parse_real_openni_structures():
    """The same parsing on the openni package's own ctypes structures (NiteUserData)."""
    pytest.importorskip("openni", reason="the openni package (test extra) is not installed")
    from openni import _nite2 as c_api
    from openni import nite2

    data = c_api.NiteUserData()
    data.id, data.state = 7, 3                                      # NITE_USER_STATE_NEW
    data.skeleton.state = c_api.NiteSkeletonState.NITE_SKELETON_TRACKED
    mm, conf = _nite_arrays({"Torso": 0.0})
    for j in range(NITE2.n_joints):
        joint = data.skeleton.joints[j]
        joint.position.x, joint.position.y, joint.position.z = mm[j]
        joint.positionConfidence = conf[j]
    user = nite2.UserData(data)
    assert user.is_new()
    frame = SimpleNamespace(timestamp=2_000_000, frameIndex=0, users=[user])
    out, new = NiteMapper("kinect_v1").parse(frame)
    assert new == [7] and out.users[0].user_id == 7
    k = KINECT_V1.index
    assert out.users[0].states[k("Spine")] == NOT_TRACKED
    np.testing.assert_allclose(out.users[0].positions[k("HandRight")], [0.3, -0.11, 2.45], atol=1e-6)


def test_mapper_refuses_other_joint_sets():
    with pytest.raises(CaptureError, match="kinect_v2"):
        NiteMapper("kinect_v2")


# ---------------------------------------------------------------- the OpenNI2 library path

def _system_has_openni2() -> bool:
    return any((Path(d) / "libOpenNI2.so").is_file() for d in oni.openni2_dirs())


def test_openni_source_fails_with_the_documented_error(monkeypatch):
    """For real, as far as this machine allows: with Debian's libOpenNI2 present, it loads and
    finds no device; without it, the error names the library and the package that provides it."""
    pytest.importorskip("openni", reason="the openni package (test extra) is not installed")
    for var in ("OPENNI2_REDIST64", "OPENNI2_REDIST"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(CaptureError) as info:
        OpenNISource("kinect_v1")
    msg = str(info.value)
    if _system_has_openni2():
        assert "no device found" in msg
    else:
        assert msg.startswith("libOpenNI2.so: not found in /usr/lib/")
        assert "libopenni2-dev" in msg and "OPENNI2_REDIST64" in msg


def test_library_search_order(monkeypatch, tmp_path):
    monkeypatch.setenv("OPENNI2_REDIST64", str(tmp_path))
    dirs = oni.openni2_dirs(["/opt/x"])
    assert dirs[:2] == ["/opt/x", str(tmp_path)]
    assert any(d.endswith("-linux-gnu") for d in dirs)          # Debian's multiarch folder
    monkeypatch.delenv("NITE2_REDIST64", raising=False)
    monkeypatch.delenv("NITE2_REDIST", raising=False)
    assert oni.nite2_dirs() == []
    monkeypatch.setenv("NITE2_REDIST64", "/opt/nite")
    assert oni.nite2_dirs() == ["/opt/nite"]


def test_missing_nite2_names_the_variable(monkeypatch):
    pytest.importorskip("openni", reason="the openni package (test extra) is not installed")
    monkeypatch.delenv("NITE2_REDIST64", raising=False)
    monkeypatch.delenv("NITE2_REDIST", raising=False)
    with pytest.raises(CaptureError, match="NITE2_REDIST64 is not set"):
        OpenNISource._open_tracker(None, [])


def test_missing_openni_package(monkeypatch):
    monkeypatch.setitem(sys.modules, "openni", None)      # makes `import openni` fail
    with pytest.raises(CaptureError, match=r"pip install 'kinect_recon\[capture\]'"):
        oni.initialize_openni2()
    assert not oni.openni_available()


def test_missing_oni_recording(tmp_path):
    pytest.importorskip("openni", reason="the openni package (test extra) is not installed")
    if not _system_has_openni2():
        with pytest.raises(CaptureError, match="libOpenNI2.so"):
            OpenNISource("kinect_v1", uri=tmp_path / "take.oni")
    else:
        with pytest.raises(CaptureError, match="no such .oni recording"):
            OpenNISource("kinect_v1", uri=tmp_path / "take.oni")


# ---------------------------------------------------------------- replay and simulation

def _seq(times: list[float], offset: float = 0.0) -> Sequence:
    T = len(times)
    pos = np.tile(KINECT_V1_POSE, (T, 1, 1)) + offset
    pos += 0.01 * np.arange(T)[:, None, None]
    return Sequence(np.array(times), pos, np.full((T, 20), TRACKED, np.uint8), KINECT_V1)


KINECT_V1_POSE = np.random.default_rng(0).normal(0, 0.3, size=(20, 3)) + [0, 0, 2.5]


def test_replay_merges_users_and_reports_them_lost():
    a = _seq([0.0, 1 / 30, 2 / 30, 3 / 30])
    b = _seq([2 / 30, 3 / 30, 4 / 30, 5 / 30], offset=1.0)
    frames = list(ReplaySource([a, b], user_ids=[5, 9], realtime=False))
    assert [f.time for f in frames] == pytest.approx([k / 30 for k in range(6)])
    assert [tuple(u.user_id for u in f.users) for f in frames] == [(5,), (5,), (5, 9), (5, 9), (9,), (9,)]
    assert frames[4].lost == (5,) and all(f.lost == () for i, f in enumerate(frames) if i != 4)
    np.testing.assert_array_equal(frames[3].user(9).positions, b.positions[1])


def test_replay_paces_frames_at_the_recorded_rate():
    now = [100.0]
    slept: list[float] = []

    def sleep(s: float) -> None:
        slept.append(s)
        now[0] += s

    src = ReplaySource(_seq([0.0, 0.5, 1.5]), clock=lambda: now[0], sleep=sleep)
    dues = [f.extra["due"] for f in src]
    assert dues == pytest.approx([100.0, 100.5, 101.5]) and slept == pytest.approx([0.5, 1.0])
    fast = ReplaySource(_seq([0.0, 0.5, 1.5]), speed=2.0, clock=lambda: now[0], sleep=sleep)
    slept.clear()
    list(fast)
    assert slept == pytest.approx([0.25, 0.5])


def test_replay_from_files_and_open_source(tmp_path):
    seq = _seq([0.0, 0.1, 0.2])
    write_sequence(seq, tmp_path / "a.csv")
    write_sequence(seq, tmp_path / "b.npz")
    src = open_source(f"replay:{tmp_path / 'a.csv'},{tmp_path / 'b.npz'}", KINECT_V1, fast=True)
    frames = list(src)
    assert len(frames) == 3 and [u.user_id for u in frames[0].users] == [1, 2]
    with pytest.raises(CaptureError, match="unknown source"):
        open_source("kinect2", KINECT_V1)
    with pytest.raises(CaptureError, match="give a file"):
        open_source("replay:", KINECT_V1)
    with pytest.raises(CaptureError, match="the model is for nite2"):
        open_source(f"replay:{tmp_path / 'a.csv'}", NITE2)


def test_synthetic_source_matches_the_simulator(shared_data):
    from kinect_recon.io.mocap import load_mocap
    from kinect_recon.simulator import file_seed, simulate

    bvh = shared_data / "bandai" / "dataset-1" / "dataset-1_bow_tired_001.bvh"
    src = SyntheticSource(bvh, seed=3, realtime=False)
    kinect, mocap, _ = simulate(load_mocap(bvh, fps=30.0), seed=file_seed(3, bvh.name), name=bvh.stem)
    frames = list(src)
    assert len(frames) == kinect.n_frames and "SIMULATED" in src.name
    np.testing.assert_array_equal(np.stack([f.users[0].positions for f in frames]), kinect.positions)
    np.testing.assert_array_equal(src.truth.positions, mocap.positions)
