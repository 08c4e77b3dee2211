"""The NumPy reference method: normalisation, reliability, solvers, model file, Reconstructor."""

from __future__ import annotations

import json
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import BASE, synthetic_pair  # noqa: E402

from kinect_recon.errors import FormatError, ModelError  # noqa: E402
from kinect_recon.evaluation.evaluate import joint_errors  # noqa: E402
from kinect_recon.method.model import load_model, save_model  # noqa: E402
from kinect_recon.options import EnergyConfig, ReliabilityConfig  # noqa: E402
from kinect_recon.reference import normalize as nz  # noqa: E402
from kinect_recon.reference.reconstructor import Reconstructor  # noqa: E402
from kinect_recon.reference.reliability import behaviour, kinematics, reliability, tracking  # noqa: E402
from kinect_recon.reference.solver import FrameProblem, solve_closed, solve_gauss_newton  # noqa: E402
from kinect_recon.skeletons import KINECT_V1  # noqa: E402
from kinect_recon.method.train import TrainConfig, train_model  # noqa: E402


def rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


@pytest.fixture(scope="module")
def model():
    pairs = [synthetic_pair(f"p{i}", i) for i in range(5)]
    return train_model(pairs, TrainConfig(inducing=24, fit_frames=300, max_iter=30), progress=False)


def test_body_frame_removes_translation_and_vertical_rotation() -> None:
    states = np.full(20, 2, np.uint8)
    R0, o0 = nz.body_frame(BASE, states, KINECT_V1)
    np.testing.assert_allclose(R0, np.eye(3), atol=1e-12)
    turned = BASE @ rot_y(37).T + np.array([0.3, 0.9, 2.4])
    R, o = nz.body_frame(turned, states, KINECT_V1)
    local = nz.to_local(turned, R, o)
    np.testing.assert_allclose(local, BASE, atol=1e-12)
    np.testing.assert_allclose(nz.to_camera(local, R, o), turned, atol=1e-12)   # round trip
    assert np.isclose(np.linalg.det(R), 1.0)
    states[[12, 16, 4, 8]] = 0
    assert nz.body_frame(turned, states, KINECT_V1) is None


def test_body_frame_falls_back_to_shoulders() -> None:
    states = np.full(20, 2, np.uint8)
    states[12] = 0
    R, _ = nz.body_frame(BASE, states, KINECT_V1)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)


def test_retarget_keeps_directions_and_sets_reference_lengths() -> None:
    rng = np.random.default_rng(0)
    ref = nz.bone_lengths(BASE, KINECT_V1)
    noisy = BASE * 1.2 + rng.normal(scale=0.01, size=BASE.shape)
    out = nz.retarget(noisy - noisy[0], KINECT_V1, ref, BASE)
    np.testing.assert_allclose(nz.bone_lengths(out, KINECT_V1), ref, atol=1e-12)
    for p, c in KINECT_V1.bones:
        d_in, d_out = noisy[c] - noisy[p], out[c] - out[p]
        np.testing.assert_allclose(d_out / np.linalg.norm(d_out), d_in / np.linalg.norm(d_in), atol=1e-12)
    # batched over frames gives the same answer
    both = nz.retarget(np.stack([noisy - noisy[0]] * 2), KINECT_V1, ref, BASE)
    np.testing.assert_allclose(both[1], out)


def test_estimate_up_recovers_a_tilted_sensor() -> None:
    tilt = np.radians(12)
    Rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    frames = np.stack([BASE @ Rx.T] * 20)
    up = nz.estimate_up(frames, np.full((20, 20), 2, np.uint8), KINECT_V1)
    np.testing.assert_allclose(up, Rx @ [0, 1, 0], atol=1e-12)


def test_reliability_hand_cases() -> None:
    x2 = np.zeros((20, 3))
    x1 = x2 + [0.02, 0, 0]
    straight, reverse, tiny = x1 + [0.02, 0, 0], x1 - [0.02, 0, 0], x1 - [0.001, 0, 0]
    np.testing.assert_allclose(behaviour(straight, x1, x2, 0.005), 1.0)
    np.testing.assert_allclose(behaviour(reverse, x1, x2, 0.005), 0.0)
    np.testing.assert_allclose(behaviour(tiny, x1, x2, 0.005), 1.0)           # dead zone
    perp = x1 + [0, 0.02, 0]
    np.testing.assert_allclose(behaviour(perp, x1, x2, 0.005), 0.5)
    L = nz.bone_lengths(BASE, KINECT_V1)
    np.testing.assert_allclose(kinematics(BASE, KINECT_V1, L, 0.15), 1.0)
    stretched = BASE.copy()
    stretched[7] = BASE[6] + 1.15 * (BASE[7] - BASE[6])                 # hand bone +15 %
    rk = kinematics(stretched, KINECT_V1, L, 0.15)
    assert np.isclose(rk[7], np.exp(-0.5)) and np.isclose(rk[6], np.exp(-0.5)) and rk[0] == 1.0
    np.testing.assert_array_equal(tracking(np.array([2, 1, 0]), 0.3), [1.0, 0.3, 0.0])
    st = np.full(20, 2, np.uint8)
    st[3] = 1
    r_prod = reliability(stretched, st, None, None, KINECT_V1, L, ReliabilityConfig())
    r_min = reliability(stretched, st, None, None, KINECT_V1, L, ReliabilityConfig(combine="min"))
    assert np.isclose(r_prod[3], 0.3) and np.isclose(r_prod[7], np.exp(-0.5))
    assert np.all(r_min <= 1) and np.isclose(r_min[3], 0.3)
    with pytest.raises(ValueError, match="combine"):
        ReliabilityConfig(combine="mean")


def test_closed_form_equals_gauss_newton_on_the_quadratic_case() -> None:
    rng = np.random.default_rng(5)
    J = 20
    X = rng.normal(size=(J, 3))
    pb = FrameProblem(X=X, mu=rng.normal(scale=0.05, size=(J, 3)), var=rng.uniform(1e-4, 1e-3, J),
                      P=X + rng.normal(scale=0.02, size=(J, 3)), a=0.3, b=rng.uniform(0, 50, J),
                      c=rng.uniform(0, 100, J), r=rng.uniform(0, 1, J), e=rng.uniform(0, 80, J),
                      D=rng.normal(scale=0.05, size=(J, 3)))
    closed = X + solve_closed(pb)
    gn = solve_gauss_newton(pb, X + 0.3, KINECT_V1, None, None, iterations=5, tol=1e-12)
    np.testing.assert_allclose(gn.M, closed, atol=1e-9)
    # the closed form is the minimiser: its gradient vanishes
    Y = closed - X
    grad = 2 * pb.a / pb.var[:, None] * (Y - pb.mu) + 2 * pb.b[:, None] * (closed - pb.P) \
        + 2 * (pb.c * pb.r ** 2)[:, None] * Y + 2 * pb.e[:, None] * (Y - pb.D)
    np.testing.assert_allclose(grad, 0, atol=1e-9)


@pytest.mark.parametrize("engine", ["reference", "rust"])
def test_continuity_keeps_the_camera_space_correction_slow(model, engine) -> None:
    """E_C pulls each frame's correction (output minus observation, camera space) towards the
    previous frame's: the larger w_continuity, the less it changes from frame to frame, and far
    more than the observation's own jitter is not added back."""
    from kinect_recon.method.engine import reconstruct_recording
    test = synthetic_pair("t", 78, frames=120).kinect
    change = []
    for w in (0.0, 3.0, 100.0):
        out = reconstruct_recording(model, test, engine=engine, w_continuity=w, w_temporal=0.0)
        corr = out - test.positions
        change.append(float(np.nanmean(np.linalg.norm(np.diff(corr[5:], axis=0), axis=-1))))
    assert change[0] > change[1] > change[2] and change[2] < 0.5 * change[0], change


def test_model_file_round_trip_and_refusals(model, tmp_path: Path) -> None:
    path = tmp_path / "m.npz"
    save_model(model, path)
    back = load_model(path, skeleton="kinect_v1")
    test = synthetic_pair("t", 77, frames=40)
    a = Reconstructor(model).run(test.kinect.positions, test.kinect.states, test.kinect.time)
    b = Reconstructor(back).run(test.kinect.positions, test.kinect.states, test.kinect.time)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ModelError, match="skeleton 'kinect_v1', the input is 'kinect_v2'"):
        load_model(path, skeleton="kinect_v2")
    # tampered: change one array, keep the stored checksum
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["ref_lengths"] = data["ref_lengths"] * 1.01
    np.savez(tmp_path / "t.npz", **data)
    with pytest.raises(ModelError, match="checksum"):
        load_model(tmp_path / "t.npz")
    meta = json.loads(str(data["meta"]))
    meta["version"] = 99
    data["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "v.npz", **data)
    with pytest.raises(ModelError, match="version 99"):
        load_model(tmp_path / "v.npz")
    raw = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelError, match="not a readable model"):
        load_model(tmp_path / "trunc.npz")
    assert zipfile.is_zipfile(path)


def test_gp_reduces_error_on_held_out_synthetic_data(model) -> None:
    test = synthetic_pair("t", 123)
    raw = np.nanmean(joint_errors(test.kinect.positions, test.mocap))
    out = Reconstructor(model, w_temporal=0.0, w_reliability=0.0).run(
        test.kinect.positions, test.kinect.states, test.kinect.time)
    assert np.nanmean(joint_errors(out, test.mocap)) < 0.85 * raw


@pytest.mark.parametrize("options", [
    {}, {"form": "paper"}, {"solver": "gauss-newton"}, {"solver": "gauss-newton", "coupled_inputs": True},
    {"solver": "gauss-newton", "w_bone": 0.5},
    {"combine": "min"}, {"scale_offsets": False},
])
def test_every_mode_gives_finite_output_with_gaps_and_missing_joints(model, options) -> None:
    test = synthetic_pair("t", 9, frames=60)
    pos, st, t = test.kinect.positions.copy(), test.kinect.states.copy(), test.kinect.time.copy()
    st[10:20, 7] = 0
    pos[10:20, 7] = np.nan
    t[30:] += 1.0                      # a long gap: the temporal history resets
    rec = Reconstructor(model, **options)
    out = rec.run(pos, st, t)
    assert np.all(np.isfinite(out))
    assert rec.info.iterations >= 1


def test_step_refuses_bad_input(model) -> None:
    rec = Reconstructor(model)
    test = synthetic_pair("t", 1, frames=3)
    rec.step(test.kinect.positions[0], test.kinect.states[0], 0.0)
    with pytest.raises(FormatError, match="time must increase"):
        rec.step(test.kinect.positions[1], test.kinect.states[1], 0.0)
    with pytest.raises(FormatError, match=r"positions \(20, 3\)"):
        rec.step(np.zeros((19, 3)), np.zeros(19), 1.0)
    with pytest.raises(FormatError, match="states must be 0"):
        rec.step(test.kinect.positions[2], np.full(20, 3), 2.0)
    with pytest.raises(TypeError, match="unknown reconstruction options"):
        Reconstructor(model, w_spacial=1.0)
    with pytest.raises(ValueError, match="solver"):
        EnergyConfig(solver="newton")


def test_extended_inputs_reach_two_bones_away() -> None:
    from kinect_recon.method.model import gp_input_joints
    e = KINECT_V1.index("ElbowLeft")
    assert gp_input_joints(KINECT_V1, e) == (e, KINECT_V1.index("ShoulderLeft"), KINECT_V1.index("WristLeft"))
    ext = gp_input_joints(KINECT_V1, e, "extended")
    assert ext[:3] == gp_input_joints(KINECT_V1, e)
    assert set(ext[3:]) == {KINECT_V1.index("ShoulderCenter"), KINECT_V1.index("HandLeft")}
    pairs = [synthetic_pair(f"p{i}", i, frames=60) for i in range(2)]
    m = train_model(pairs, TrainConfig(inducing=8, fit_frames=60, max_iter=5, inputs="extended"), progress=False)
    assert m.gps[e].input_dim == 3 * len(ext)
    test = synthetic_pair("t", 3, frames=10)
    assert np.all(np.isfinite(Reconstructor(m).run(test.kinect.positions, test.kinect.states, test.kinect.time)))


@pytest.mark.parametrize("engine", ["reference", "rust"])
def test_a_posture_far_outside_training_stays_finite_and_close_to_the_input(model, engine) -> None:
    """A persistent posture no training frame resembles (every joint but the root moved by
    ~0.5 m at random): the GP falls back to its far-field mean, so the correction stays a few
    centimetres (its offsets') instead of following the garbage or blowing up."""
    from kinect_recon.method.engine import Reconstructor as Fast
    rec = (Reconstructor if engine == "reference" else Fast)(model)
    seq = synthetic_pair("ood", 3).kinect
    rec.run(seq.positions[:10], seq.states[:10], seq.time[:10])
    X = seq.positions[10].copy()
    X[1:] += np.random.default_rng(0).normal(scale=0.5, size=(19, 3))
    far = max(float(np.abs(gp.prior + gp.t2 * gp.alpha.sum(0)).max()) for gp in model.gps if gp)
    for k in range(40):
        out = rec.step(X, np.full(20, 2), seq.time[9] + (k + 1) / 30)
        assert np.all(np.isfinite(out))
        # The input jumped by ~0.5 m a joint (up to 1.5 m): the first frames' correction is the
        # GP's uncertain guess and the temporal term's damping of the jump, as for a glitch;
        # once the user's bone lengths have followed, the output settles beside the input.
        assert np.abs(out - X).max() < (0.6 if k < 10 else 0.1), k
    assert np.abs(out - X).max() < nz.SCALE_RANGE[1] * far + 0.05


def test_collapsed_and_huge_joints_do_not_poison_the_user_state(model) -> None:
    """Glitch frames with every joint at one point (zero bone lengths: once a user size of 0
    and NaN ever after) and a coordinate of 1e150 m: the first are no bone samples, the second
    is a joint not tracked. The rest equals a clean run (teleports off: the jump from the
    collapsed frames would reset the user, which hides the first)."""
    seq = synthetic_pair("glitch", 4).kinect
    pos, st = seq.positions[:40].copy(), seq.states[:40].copy()
    pos[:3] = 0.0
    st[:3] = 2
    pos[12, 7, 0] = 1e150
    for engine in ("reference", "rust"):
        from kinect_recon.method.engine import Reconstructor as Fast
        make = Reconstructor if engine == "reference" else Fast
        out = make(model, teleport_min=np.inf).run(pos, st, seq.time[:40])
        clean_st = st[3:].copy()
        clean_st[9, 7] = 0
        want = make(model, teleport_min=np.inf).run(seq.positions[3:40], clean_st, seq.time[3:40])
        assert np.all(np.isfinite(out))
        np.testing.assert_array_equal(out[3:], want)
