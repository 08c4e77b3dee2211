"""The constant-bone skeleton fit (issue 16): Rust against the NumPy reference, constant bones,
rotations that rebuild the positions, and BVH export read back by our reader and by ``bvhio``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinect_recon import SkeletonFit, fit_sequence, read_bvh, write_bvh
from kinect_recon.io.bvh import euler_zxy, frame_slots
from kinect_recon.errors import FormatError
from kinect_recon.reference.skeleton_fit import quat_to_matrix
from kinect_recon.sequence import Sequence
from kinect_recon.method.skeleton_fit import bone_lengths, fill_missing
from kinect_recon.skeletons import KINECT_V1, KINECT_V2, NITE2, Skeleton

SKELETONS = [KINECT_V1, KINECT_V2, NITE2]


def _rot(axis_angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3) (Rodrigues)."""
    theta = np.linalg.norm(axis_angle, axis=-1, keepdims=True)
    k = np.where(theta > 1e-12, axis_angle / np.maximum(theta, 1e-12), 0.0)
    kx = np.zeros(axis_angle.shape[:-1] + (3, 3))
    kx[..., 0, 1], kx[..., 0, 2], kx[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    kx[..., 1, 0], kx[..., 2, 0], kx[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    s, c = np.sin(theta)[..., None], np.cos(theta)[..., None]
    return np.eye(3) + s * kx + (1 - c) * (kx @ kx)


def moving_figure(sk: Skeleton, frames: int, seed: int, noise: float = 0.0,
                  length_wobble: float = 0.0) -> np.ndarray:
    """(T, J, 3) a random rigid-boned figure turning its joints smoothly (SIMULATED), with bone
    lengths scaled by ``1 + length_wobble * N(0, 1)`` per frame and position noise in metres."""
    rng = np.random.default_rng(seed)
    J = sk.n_joints
    offsets = rng.normal(size=(J, 3)) * 0.1
    offsets[:, 1] -= 0.15
    t = np.arange(frames) / 30.0
    amp, freq, phase = rng.uniform(0.1, 0.6, (J, 3)), rng.uniform(0.2, 1.0, (J, 3)), rng.uniform(0, 6, (J, 3))
    rv = amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None])   # (T, J, 3)
    local = _rot(rv)
    world = np.zeros((frames, J, 3, 3))
    pos = np.zeros((frames, J, 3))
    for j in sk.topological_order:
        p = sk.parents[j]
        if p == -1:
            world[:, j] = local[:, j]
            pos[:, j] = np.array([0.0, 0.9, 2.5]) + 0.1 * np.sin(t)[:, None]
        else:
            scale = 1.0 + length_wobble * rng.normal(size=(frames, 1))
            pos[:, j] = pos[:, p] + scale * np.einsum("tab,b->ta", world[:, p], offsets[j])
            world[:, j] = world[:, p] @ local[:, j]
    return pos + rng.normal(scale=noise, size=pos.shape) if noise else pos


def seq_of(sk: Skeleton, positions: np.ndarray, time: np.ndarray | None = None) -> Sequence:
    T = positions.shape[0]
    t = np.arange(T) / 30.0 if time is None else time
    return Sequence(t, positions, np.full((T, sk.n_joints), 2, dtype=np.uint8), sk)


def fk(sk: Skeleton, root: np.ndarray, quats: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Forward kinematics from local quaternions (T, J, 4) and rest offsets (J, 3)."""
    T, J = quats.shape[:2]
    R = quat_to_matrix(quats)
    world = np.zeros((T, J, 3, 3))
    pos = np.zeros((T, J, 3))
    for j in sk.topological_order:
        p = sk.parents[j]
        if p == -1:
            world[:, j], pos[:, j] = R[:, j], root
        else:
            pos[:, j] = pos[:, p] + np.einsum("tab,b->ta", world[:, p], offsets[j])
            world[:, j] = world[:, p] @ R[:, j]
    return pos


@pytest.mark.parametrize("sk", SKELETONS, ids=lambda s: s.name)
def test_rust_matches_reference(sk: Skeleton) -> None:
    """Online (calibrating over the first 10 frames, then frozen) and offline, to 1e-9."""
    X = moving_figure(sk, 40, seed=3, noise=0.01, length_wobble=0.05)
    rust, refr = SkeletonFit(sk, calib_frames=10, knee_limit=None), SkeletonFit(sk, calib_frames=10, engine="reference", knee_limit=None)
    pr, qr = rust.run(X)
    pf, qf = refr.run(X)
    np.testing.assert_allclose(pr, pf, rtol=0, atol=1e-9)
    np.testing.assert_allclose(qr, qf, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rust.offsets, refr.offsets, rtol=0, atol=1e-12)
    a, b = fit_sequence(seq_of(sk, X), knee_limit=None), fit_sequence(seq_of(sk, X), engine="reference", knee_limit=None)
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.rotations, b.rotations, rtol=0, atol=1e-9)
    # One step at a time into given arrays is the same as run.
    rust.reset()
    out, oq = np.zeros((sk.n_joints, 3)), np.zeros((sk.n_joints, 4))
    for f in range(12):
        p, q = rust.step(X[f], out=out, out_quats=oq)
        assert p is out and q is oq
        np.testing.assert_array_equal(out, pr[f])


@pytest.mark.parametrize("sk", SKELETONS, ids=lambda s: s.name)
def test_refinement_rust_matches_reference_and_moves_bones_only_on_schedule(sk: Skeleton) -> None:
    """Refined from tracked frames (every fourth frame not tracked) up to 40: Rust = reference to
    1e-9, and the bone lengths change only at the re-estimates (collected 2, 4, 8, 10, 20, 40)."""
    X = moving_figure(sk, 80, seed=5, noise=0.01, length_wobble=0.05)
    tracked = np.arange(80) % 4 != 3
    rust = SkeletonFit(sk, calib_frames=10, refine_frames=40, knee_limit=None)
    refr = SkeletonFit(sk, calib_frames=10, refine_frames=40, engine="reference", knee_limit=None)
    pr, qr = rust.run(X, tracked=tracked)
    pf, qf = refr.run(X, tracked=tracked)
    np.testing.assert_allclose(pr, pf, rtol=0, atol=1e-9)
    np.testing.assert_allclose(qr, qf, rtol=0, atol=1e-9)
    assert rust.frozen and refr.frozen
    collected = np.cumsum(tracked | (np.arange(80) == 0))
    moved = np.flatnonzero(np.abs(np.diff(bone_lengths(sk, pr), axis=0)).max(axis=1) > 1e-12) + 1
    assert sorted(set(collected[moved])) == [2, 4, 8, 10, 20, 40]
    # Without refinement the skeleton is frozen after the window, as before.
    plain = SkeletonFit(sk, calib_frames=10, knee_limit=None)
    p0, _ = plain.run(X, tracked=tracked)
    assert np.abs(np.diff(bone_lengths(sk, p0[12:]), axis=0)).max() < 1e-12
    with pytest.raises(FormatError, match="refine_frames"):
        SkeletonFit(sk, calib_frames=10, refine_frames=5, knee_limit=None)
    with pytest.raises(FormatError, match="tracked"):
        rust.run(X, tracked=tracked[:5])


def test_weights_rust_matches_reference_and_zero_weight_joints_follow() -> None:
    sk = KINECT_V2
    X = moving_figure(sk, 30, seed=4, noise=0.01, length_wobble=0.05)
    w = np.ones(sk.n_joints)
    thumbs = [sk.index("ThumbLeft"), sk.index("ThumbRight")]
    w[thumbs] = 0.0
    X[:, thumbs] += 0.2                        # wild thumbs: with weight 0 they change nothing else
    a = fit_sequence(seq_of(sk, X), weights=w, knee_limit=None)
    b = fit_sequence(seq_of(sk, X), weights=w, engine="reference", knee_limit=None)
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.rotations, b.rotations, rtol=0, atol=1e-9)
    uniform = fit_sequence(seq_of(sk, X), knee_limit=None)
    others = [j for j in range(sk.n_joints) if j not in thumbs]
    err_w = np.linalg.norm(a.positions - X, axis=-1)[:, others].mean()
    err_u = np.linalg.norm(uniform.positions - X, axis=-1)[:, others].mean()
    assert err_w < err_u
    with pytest.raises(FormatError, match="weights"):
        SkeletonFit(sk, weights=np.zeros(sk.n_joints), knee_limit=None)
    with pytest.raises(FormatError, match="weights"):
        SkeletonFit(sk, weights=-np.ones(sk.n_joints), knee_limit=None)


@pytest.mark.parametrize("sk", SKELETONS, ids=lambda s: s.name)
def test_constant_bones_and_rotations_rebuild_positions(sk: Skeleton) -> None:
    X = moving_figure(sk, 60, seed=5, noise=0.01, length_wobble=0.05)
    raw_sd = bone_lengths(sk, X).std(axis=0).mean()
    fitted = fit_sequence(seq_of(sk, X), knee_limit=None)
    sd = bone_lengths(sk, fitted.positions).std(axis=0)
    assert raw_sd > 0.003 and sd.max() < 1e-12
    np.testing.assert_allclose(bone_lengths(sk, fitted.positions)[0], fitted.lengths[[c for _, c in sk.bones]],
                               rtol=1e-12)
    rebuilt = fk(sk, fitted.positions[:, sk.root], fitted.rotations, fitted.offsets)
    np.testing.assert_allclose(rebuilt, fitted.positions, rtol=0, atol=1e-9)
    # The fit stays close to what it was given: within the noise and the bone wobble.
    err = np.linalg.norm(fitted.positions - X, axis=-1).mean()
    assert err < 0.03
    np.testing.assert_allclose(np.linalg.norm(fitted.rotations, axis=-1), 1.0, atol=1e-12)
    assert np.all(fitted.rotations[..., 0] >= 0)


def test_rigid_figure_is_reproduced_exactly() -> None:
    """Without noise or wobble the figure is a constant-bone skeleton: the fit is exact up to
    the descent's convergence (micrometres after 4 sweeps, less with more)."""
    X = moving_figure(KINECT_V1, 30, seed=9)
    err4 = np.abs(fit_sequence(seq_of(KINECT_V1, X), knee_limit=None).positions - X).max()
    err16 = np.abs(fit_sequence(seq_of(KINECT_V1, X), sweeps=16, knee_limit=None).positions - X).max()
    assert err4 < 2e-5 and err16 < err4


def test_given_offsets_and_bad_input() -> None:
    sk = KINECT_V1
    X = moving_figure(sk, 20, seed=1)
    off = fit_sequence(seq_of(sk, X), knee_limit=None).offsets
    fit = SkeletonFit(sk, offsets=off, knee_limit=None)
    assert fit.calibrated
    np.testing.assert_allclose(fit.offsets, off)
    fit.step(X[0])
    fit.reset()
    assert fit.calibrated  # a given skeleton survives reset
    with pytest.raises(FormatError, match="finite"):
        fit.step(np.full((20, 3), np.nan))
    with pytest.raises(FormatError, match=r"\(20, 3\)"):
        fit.step(np.zeros((19, 3)))
    with pytest.raises(FormatError, match="offsets"):
        SkeletonFit(sk, offsets=np.zeros((3, 3)), knee_limit=None)
    with pytest.raises(FormatError, match="calib_frames"):
        SkeletonFit(sk, calib_frames=0, knee_limit=None)
    online = SkeletonFit(sk, calib_frames=5, knee_limit=None)
    online.run(X[:4])
    assert not online.calibrated
    online.run(X[4:6])
    assert online.calibrated


def test_fill_missing_holds_last_seen() -> None:
    X = np.arange(4 * 2 * 3, dtype=float).reshape(4, 2, 3)
    X[0, 1] = np.nan
    X[2, 1] = np.nan
    F = fill_missing(X)
    np.testing.assert_array_equal(F[0, 1], X[1, 1])
    np.testing.assert_array_equal(F[2, 1], X[1, 1])
    X[:, 0] = np.nan
    with pytest.raises(FormatError, match="joint 0"):
        fill_missing(X)


def test_euler_zxy_round_trip() -> None:
    rng = np.random.default_rng(0)
    R = _rot(rng.normal(size=(200, 3)))
    z, x, y = np.radians(euler_zxy(R)).T
    def axis(a, i):
        c, s = np.cos(a), np.sin(a)
        m = np.zeros(a.shape + (3, 3))
        j, k = [(1, 2), (2, 0), (0, 1)][i]
        m[..., i, i] = 1
        m[..., j, j], m[..., k, k], m[..., j, k], m[..., k, j] = c, c, -s, s
        return m
    np.testing.assert_allclose(axis(z, 2) @ axis(x, 0) @ axis(y, 1), R, atol=1e-12)


def test_frame_slots_fill_dropped_frames() -> None:
    t = np.array([0.0, 1, 2, 5, 6, 6.6, 7]) / 30.0
    dt, slots = frame_slots(t)
    assert dt == pytest.approx(1 / 30)
    np.testing.assert_array_equal(slots, [0, 1, 2, 5, 6, 7, 8])


@pytest.mark.parametrize("sk", SKELETONS, ids=lambda s: s.name)
@pytest.mark.parametrize("units", ["cm", "m"])
def test_bvh_round_trip_own_reader_and_bvhio(tmp_path: Path, sk: Skeleton, units: str) -> None:
    bvhio = pytest.importorskip("bvhio", reason="bvhio (test extra) is not installed")
    X = moving_figure(sk, 25, seed=2, noise=0.01, length_wobble=0.03)
    time = np.arange(25) / 30.0
    time[10:] += 2 / 30.0           # two dropped frames after frame 9
    path = tmp_path / "take.bvh"
    fitted = write_bvh(path, seq_of(sk, X, time), units=units)
    text = path.read_text()
    for name in sk.joints:
        assert f"ROOT {name}\n" in text or f"JOINT {name}\n" in text
    assert "Frames: 27" in text and "Frame Time: 0.0333333" in text
    bvh = read_bvh(path, units=units)
    held = np.r_[np.arange(10), 9, 9, np.arange(10, 25)]     # output frame -> input frame
    idx = [bvh.index(n) for n in sk.joints]
    mine = bvh.world_positions()[:, idx]
    np.testing.assert_allclose(mine, fitted.positions[held], rtol=0, atol=1e-6)
    root = bvhio.readAsHierarchy(str(path))
    k = 100.0 if units == "cm" else 1.0
    by_name = {entry[0].Name: entry[0] for entry in root.layout()}
    assert set(sk.joints) <= set(by_name)
    for f in (0, 9, 11, 26):
        root.loadPose(f)
        theirs = np.array([np.array(by_name[n].PositionWorld, dtype=np.float64) for n in sk.joints]) / k
        # bvhio computes in float32: in metres, 2.7 m away, one float32 step is 2.4e-7 m and a
        # chain of 8 joints adds them up; in centimetres (the default) it keeps 1e-6 m.
        np.testing.assert_allclose(theirs, fitted.positions[held[f]], rtol=0,
                                   atol=1e-6 if units == "cm" else 3e-6)


@pytest.mark.parametrize("sk", SKELETONS, ids=lambda s: s.name)
def test_knee_limit_rust_matches_reference_and_keeps_knees_from_bending_backwards(sk: Skeleton) -> None:
    """The random figure's knees point every way: with the limit (default 10 degrees) no fitted
    shin points more than 10 degrees ahead of its thigh line; Rust = reference to 1e-9; bones
    stay constant; without the limit some do."""
    from kinect_recon.method.skeleton_fit import DEFAULT_KNEE_LIMIT, knee_joints
    X = moving_figure(sk, 60, seed=11, noise=0.01)
    a = fit_sequence(seq_of(sk, X))
    b = fit_sequence(seq_of(sk, X), engine="reference")
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.rotations, b.rotations, rtol=0, atol=1e-9)
    free = fit_sequence(seq_of(sk, X), knee_limit=None)
    kids = sk.children
    root_kids = kids[sk.root]

    def ahead(P: np.ndarray, k: int) -> np.ndarray:
        u = P[:, k] - P[:, sk.parents[k]]
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        # The root cluster's left-to-right axis, orthogonal to its first child's (the spine's).
        y = P[:, root_kids[0]] - P[:, sk.root]
        y /= np.linalg.norm(y, axis=1, keepdims=True)
        x = P[:, root_kids[-1]] - P[:, root_kids[1]]
        x -= np.sum(x * y, axis=1, keepdims=True) * y
        n = x - np.sum(x * u, axis=1, keepdims=True) * u
        g = np.cross(n / np.linalg.norm(n, axis=1, keepdims=True), u)
        d = P[:, kids[k][0]] - P[:, k]
        return np.sum(d / np.linalg.norm(d, axis=1, keepdims=True) * g, axis=1)

    sin_m = np.sin(np.radians(DEFAULT_KNEE_LIMIT))
    knees = knee_joints(sk)
    assert len(knees) == 2
    # The fit takes x from the root's rotation, whose rest frame is the data frame of medians:
    # it follows the fitted hips only approximately, hence the small slack.
    assert max(ahead(a.positions, k).max() for k in knees) <= sin_m + 0.02
    assert max(ahead(free.positions, k).max() for k in knees) > sin_m + 0.1
    L = bone_lengths(sk, a.positions)
    assert np.abs(L - L[0]).max() < 1e-9
    with pytest.raises(FormatError, match="knee_limit"):
        SkeletonFit(sk, knee_limit=95)
