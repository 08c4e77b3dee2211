"""The Rust engine (kinect_recon.engine, kinect_recon._gpcore) against the NumPy reference, and
the bindings' input checks and thread behaviour.

Tolerances. Rust and NumPy agree to ``atol=1e-9`` m on every model, also one trained to
convergence (``max_iter=30``). That holds because training caps the signal variance t0 at 100x
the targets' second moment (``sparse_gp._T0_RANGE``): without the cap some joints reached
t0 = 0.55 m^2 against offsets of a few cm, ``t0 + t2 - k W k`` cancelled 6 digits and the
reference moved 1e-8..2e-7 m with the summation order of ``predict_one`` alone. The trained-model
test still measures that spread (the reference against itself, another summation order) and
allows that spread where it exceeds the tolerance: with the bone term five Gauss-Newton
iterations do not converge and amplify round-off to a few 1e-9 m (measured 3e-9 for the reference
against itself, 2e-9 for Rust against the reference). The GP agreement is checked against the forward
round-off bound of the formulas.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

import kinect_recon  # noqa: E402
from kinect_recon import _gpcore  # noqa: E402
from kinect_recon.method.engine import Reconstructor, build_core, reconstruct_recording, run_many  # noqa: E402
from kinect_recon.errors import FormatError  # noqa: E402
from kinect_recon.evaluation.methods import make_method  # noqa: E402
from kinect_recon.reference import normalize as nz  # noqa: E402
from kinect_recon.reference import reconstructor as ref_rec  # noqa: E402
from kinect_recon.reference.reconstructor import Reconstructor as Reference  # noqa: E402
from kinect_recon.reference.sparse_gp import SparseGPModel, kernel_matrix  # noqa: E402
from kinect_recon.method.train import TrainConfig, train_model  # noqa: E402

ATOL = 1e-9                   # metres
REFERENCE_NOISE_FACTOR = 4.0  # trained model: Rust vs reference <= this x reference vs itself
EPS = float(np.finfo(np.float64).eps)

OPTIONS = [
    pytest.param({}, id="closed"),
    pytest.param({"combine": "min"}, id="closed-min"),
    pytest.param({"scale_offsets": False}, id="closed-noscale"),
    pytest.param({"form": "paper"}, id="closed-paper"),
    pytest.param({"w_continuity": 2.0}, id="closed-continuity"),
    pytest.param({"w_continuity": 1.0, "form": "paper"}, id="closed-paper-continuity"),
    pytest.param({"solver": "gauss-newton", "coupled_inputs": True}, id="gn-coupled"),
    pytest.param({"solver": "gauss-newton", "coupled_inputs": False}, id="gn-uncoupled"),
    pytest.param({"solver": "gauss-newton", "coupled_inputs": True, "w_bone": 1.0}, id="gn-coupled-bone"),
    pytest.param({"solver": "gauss-newton", "coupled_inputs": False, "w_bone": 1.0},
                 id="gn-uncoupled-bone"),
    pytest.param({"solver": "gauss-newton", "coupled_inputs": True, "form": "paper", "w_bone": 0.5, "inferred": 0.5},
                 id="gn-paper-bone"),
    pytest.param({"solver": "gauss-newton", "coupled_inputs": True, "w_bone": 1.0, "w_continuity": 2.0},
                 id="gn-coupled-bone-continuity"),
]


def _pairs():
    return [synthetic_pair(f"p{i}", i) for i in range(5)]


@pytest.fixture(scope="module")
def trained():
    """The model of the issue: TrainConfig(inducing=24, fit_frames=300, max_iter=30)."""
    return train_model(_pairs(), TrainConfig(inducing=24, fit_frames=300, max_iter=30),
                       progress=False)


@pytest.fixture(scope="module")
def well_conditioned():
    """Same data and inducing inputs, hyper-parameters at the optimiser's starting point."""
    return train_model(_pairs(), TrainConfig(inducing=24, fit_frames=300, max_iter=0),
                       progress=False)


def hard_sequence(seed: int = 77, frames: int = 120) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A test recording with every special case: no body frame at the start (pass-through),
    random drops, a missing root (hip-midpoint origin), missing hips and shoulders (previous
    body frame), NaN/inf in tracked joints, a dropped frame (irregular dt), a gap > max_gap and,
    in longer recordings, frames with nothing tracked (held) and another person (a teleport)."""
    pair = synthetic_pair("test", seed, frames=frames)
    pos, st, tm = pair.kinect.positions.copy(), pair.kinect.states.copy(), pair.kinect.time.copy()
    rng = np.random.default_rng(seed)
    st[rng.random(st.shape) < 0.08] = 0
    st[:3, [0, 12, 16, 4, 8]] = 0
    st[20:25, 0] = 0
    st[40:44, [12, 16, 4, 8]] = 0
    pos[st == 0] += rng.normal(scale=0.5, size=pos[st == 0].shape)   # never to be used
    pos[5:8, 9] = np.nan                                              # not tracked anyway
    st[50:53, [7, 11, 3]] = 2
    pos[50, 7] = np.nan
    pos[51, 11, 1] = np.inf
    pos[52, 3] = -np.inf
    tm[70:] += 2 / 30
    tm[90:] += 1.0
    if frames > 110:
        st[100:104] = 0
        pos[102] = np.nan
        pos[110:] += np.array([1.5, 0.0, 0.3])
    return pos, st, tm


def tilted(pos: np.ndarray, degrees: float = 12.0) -> np.ndarray:
    a = np.radians(degrees)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    with np.errstate(invalid="ignore"):           # inf * 0 in the deliberately broken joints
        return pos @ rx.T


def alternative_order_predict_one(self: SparseGPModel, x, *, include_noise: bool = False):
    """``SparseGPModel.predict_one`` with the same formulas summed in another order."""
    xq = np.reshape(np.asarray(x, dtype=np.float64), (1, -1))
    k = kernel_matrix(xq, self.Z, self.t0, self.t1, self.t2)[0]
    mean = self.prior + (k[:, None] * self.alpha).sum(axis=0)
    latent = (self.t0 + self.t2) - float(np.sum(np.outer(k, k) * self.W))
    return mean, float(self._variance(np.array([latent]), include_noise)[0])


# ------------------------------------------------------------------------------------------------
# Reconstructions


@pytest.mark.parametrize("options", OPTIONS)
def test_matches_reference_to_1e_9_m(well_conditioned, options) -> None:
    pos, st, tm = hard_sequence()
    want, want_status = Reference(well_conditioned, **options).run(pos, st, tm, return_status=True)
    got, got_status = Reconstructor(well_conditioned, **options).run(pos, st, tm, return_status=True)
    np.testing.assert_allclose(got[3:], want[3:], atol=ATOL, rtol=0)
    # The first frames have no body frame: both pass the input through.
    np.testing.assert_array_equal(got[:3], want[:3])
    np.testing.assert_array_equal(got_status, want_status)
    assert np.all(np.isfinite(got))
    # Nothing tracked: the last output is held; another person 1.5 m away: a reset.
    assert list(got_status[100:104]) == [1] * 4 and got_status[110] == 2 and got_status[90] == 2
    np.testing.assert_array_equal(got[100:104], np.broadcast_to(got[99], (4, 20, 3)))
    assert np.all(got_status[[0, 50, 99, 105, 119]] == 0)


def test_skeleton_fit_stage_matches_reference_and_keeps_bones(well_conditioned) -> None:
    """``skeleton_fit=True`` on the hard sequence (pass-through, held frames, a reset): Rust =
    reference to 1e-9 m; step by step = run; bones constant wherever the rest skeleton is frozen
    (within each user, after the refinement); a different rest skeleton after the reset."""
    from kinect_recon.method.skeleton_fit import bone_lengths
    pos, st, tm = hard_sequence()
    opts = {"skeleton_fit": True, "fit_calib_frames": 5, "fit_refine_frames": 20}
    want, want_status = Reference(well_conditioned, **opts).run(pos, st, tm, return_status=True)
    rec = Reconstructor(well_conditioned, **opts)
    got, got_status = rec.run(pos, st, tm, return_status=True)
    np.testing.assert_allclose(got, want, atol=ATOL, rtol=0)
    np.testing.assert_array_equal(got_status, want_status)
    free = Reconstructor(well_conditioned).run(pos, st, tm)
    assert np.all(np.isfinite(got)) and np.abs(got - free).max() > 1e-3
    sk = well_conditioned.skeleton
    L = bone_lengths(sk, got)
    # The first user: constant bones from the frame its rest skeleton froze to the first reset.
    resets = [int(t) for t in np.flatnonzero(got_status == 2)]
    frozen_from = next(t for t in range(resets[0]) if rec_frozen_at(well_conditioned, opts, pos, st, tm, t))
    assert np.abs(L[frozen_from:resets[0]] - L[frozen_from]).max() < 1e-12
    assert rec.rotations is not None and rec.rotations.shape == (sk.n_joints, 4)
    step = Reconstructor(well_conditioned, **opts)
    for t in range(len(tm)):
        np.testing.assert_allclose(step.step(pos[t], st[t], tm[t]), got[t], atol=1e-12, rtol=0)
    np.testing.assert_allclose(step.rotations, rec.rotations, atol=1e-12, rtol=0)
    assert Reconstructor(well_conditioned).rotations is None
    seqs = [synthetic_pair(f"m{i}", 20 + i).kinect for i in range(3)]
    many = run_many(well_conditioned, seqs, threads=2, **opts)   # whole recordings: the offline fit
    for s_, m in zip(seqs, many):
        np.testing.assert_array_equal(m, reconstruct_recording(well_conditioned, s_, **opts))
        assert np.abs(np.diff(bone_lengths(sk, m), axis=0)).max() < 1e-12
    # A whole recording (reconstruct, evaluate): the offline fit, Rust = reference, one skeleton
    # per user (constant bones within each, a new one after the reset).
    from kinect_recon.method.skeleton_fit import fit_reconstruction
    free, free_status = Reconstructor(well_conditioned).run(pos, st, tm, return_status=True)
    whole = fit_reconstruction(well_conditioned, free, free_status)
    np.testing.assert_allclose(whole, fit_reconstruction(well_conditioned, free, free_status, engine="reference"),
                               atol=ATOL, rtol=0)
    Lw = bone_lengths(sk, whole)
    assert np.abs(Lw[:resets[0]] - Lw[0]).max() < 1e-12 and np.abs(Lw[resets[0]] - Lw[0]).max() > 1e-6
    from kinect_recon.evaluation.methods import make_method
    np.testing.assert_allclose(make_method("gp", well_conditioned, **opts)(seqs[0]),
                               make_method("gp", well_conditioned, engine="reference", **opts)(seqs[0]),
                               atol=ATOL, rtol=0)
    with pytest.raises(ValueError, match="fit_calib_frames"):
        Reconstructor(well_conditioned, skeleton_fit=True, fit_calib_frames=10, fit_refine_frames=5)


def test_a_partial_fit_mixes_the_free_positions_back_in_on_every_path(well_conditioned) -> None:
    """``fit_blend``: the output is ``fit + share (free - fit)`` exactly, streaming (both engines,
    step by step and run) and offline (``reconstruct_recording``, ``run_many``); the rotations
    are the fit's; the bones vary, by the share of the free output's variation; out of [0, 1] it
    is refused."""
    from kinect_recon.method.skeleton_fit import bone_lengths
    pos, st, tm = hard_sequence()
    opts = {"skeleton_fit": True, "fit_calib_frames": 5, "fit_refine_frames": 20}
    free = Reconstructor(well_conditioned).run(pos, st, tm)
    fit = Reconstructor(well_conditioned, **opts)
    fitted = fit.run(pos, st, tm)
    for share in (0.25, 0.5):
        want = fitted + share * (free - fitted)
        rec = Reconstructor(well_conditioned, fit_blend=share, **opts)
        np.testing.assert_allclose(rec.run(pos, st, tm), want, atol=1e-12, rtol=0)
        np.testing.assert_allclose(rec.rotations, fit.rotations, atol=1e-12, rtol=0)
        np.testing.assert_allclose(Reference(well_conditioned, fit_blend=share, **opts).run(pos, st, tm), want,
                                   atol=ATOL, rtol=0)
        step = Reconstructor(well_conditioned, fit_blend=share, **opts)
        stepped = np.array([step.step(pos[t], st[t], tm[t]).copy() for t in range(len(tm))])
        np.testing.assert_allclose(stepped, want, atol=1e-12, rtol=0)
    seq = synthetic_pair("blend", 31).kinect
    whole_fit = reconstruct_recording(well_conditioned, seq, **opts)
    whole_free = reconstruct_recording(well_conditioned, seq)
    half = reconstruct_recording(well_conditioned, seq, fit_blend=0.5, **opts)
    np.testing.assert_allclose(half, whole_fit + 0.5 * (whole_free - whole_fit), atol=1e-12, rtol=0)
    np.testing.assert_array_equal(run_many(well_conditioned, [seq], fit_blend=0.5, **opts)[0], half)
    sk = well_conditioned.skeleton
    sd = [bone_lengths(sk, x).std(axis=0).mean() for x in (whole_fit, half, whole_free)]
    assert sd[0] < 1e-12 < sd[1] < sd[2]
    # A joint the free output lost (NaN) keeps the fit's position, held at its last one.
    from kinect_recon.method.skeleton_fit import blend
    lost = whole_free.copy()
    lost[5:9, 3] = np.nan
    mixed = blend(whole_fit.copy(), lost, 0.5)
    assert np.all(np.isfinite(mixed))
    np.testing.assert_array_equal(mixed[5:9, 3], whole_fit[5:9, 3])
    np.testing.assert_allclose(mixed[:5], half[:5], atol=1e-12, rtol=0)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="fit_blend"):
            Reconstructor(well_conditioned, fit_blend=bad, **opts)


def rec_frozen_at(model, opts, pos, st, tm, t: int) -> bool:
    """Whether the fit of a fresh reconstructor is frozen after frames ``0..t``."""
    r = Reconstructor(model, **opts)
    r.run(pos[:t + 1], st[:t + 1], tm[:t + 1])
    return r._fit.fit.frozen


@pytest.mark.parametrize("options", [pytest.param({}, id="closed"),
                                     pytest.param({"solver": "gauss-newton", "coupled_inputs": True, "w_bone": 1.0},
                                                  id="gn-coupled-bone")])
def test_up_auto_on_a_tilted_sensor(well_conditioned, options) -> None:
    model = dataclasses.replace(well_conditioned, up="auto")
    pos, st, tm = hard_sequence(seed=5)
    pos = tilted(pos)
    want = Reference(model, **options).run(pos, st, tm)
    got = Reconstructor(model, **options).run(pos, st, tm)
    np.testing.assert_allclose(got[3:], want[3:], atol=ATOL, rtol=0)


@pytest.mark.parametrize("inputs", ["extended", "posture"])
@pytest.mark.parametrize("options", [OPTIONS[0], OPTIONS[6], OPTIONS[8]])
def test_wider_gp_inputs(options, inputs) -> None:
    """GP inputs two bones away or the whole posture (``TrainConfig(inputs=...)``): wider (for
    the posture, full) Jacobian blocks in the coupled solve."""
    model = train_model(_pairs()[:3], TrainConfig(inducing=16, fit_frames=200, max_iter=0,
                                                  inputs=inputs), progress=False)
    assert len(model.input_joints(2)) > 1 + len(model.skeleton.neighbours[2])
    assert inputs != "posture" or len(model.input_joints(2)) == model.skeleton.n_joints
    pos, st, tm = hard_sequence(frames=80)
    want = Reference(model, **options).run(pos, st, tm)
    got = Reconstructor(model, **options).run(pos, st, tm)
    np.testing.assert_allclose(got[3:], want[3:], atol=ATOL, rtol=0)


def test_frame_diagnostics_match_step_by_step(well_conditioned) -> None:
    pos, st, tm = hard_sequence()
    ref = Reference(well_conditioned, solver="gauss-newton", coupled_inputs=True, w_bone=1.0)
    fast = Reconstructor(well_conditioned, solver="gauss-newton", coupled_inputs=True, w_bone=1.0)
    out = np.empty((20, 3))
    for t in range(len(tm)):
        want = ref.step(pos[t], st[t], tm[t])
        got = fast.step(pos[t], st[t], tm[t], out=out)
        assert got is out
        np.testing.assert_allclose(got, want, atol=ATOL, rtol=0)
        a, b = ref.info, fast.info
        assert (a.reset, a.passthrough, a.iterations) == (b.reset, b.passthrough, b.iterations), t
        assert (a.held, a.teleport, ref.last_status) == (b.held, b.teleport, fast.last_status), t
        assert b.scale == pytest.approx(a.scale, rel=1e-14)
        if not (a.passthrough or a.held):
            np.testing.assert_allclose(b.reliability, a.reliability, atol=1e-12)
        np.testing.assert_allclose(fast.user_lengths(), ref.user_lengths(), rtol=1e-14)
    assert ref.info.iterations > 1


@pytest.mark.parametrize("options", [OPTIONS[0], OPTIONS[6], OPTIONS[8], OPTIONS[3], OPTIONS[4]])
def test_trained_model_matches_reference_to_1e_9_m(trained, options,
                                                                  monkeypatch) -> None:
    pos, st, tm = hard_sequence()
    want = Reference(trained, **options).run(pos, st, tm)
    got = Reconstructor(trained, **options).run(pos, st, tm)
    monkeypatch.setattr(SparseGPModel, "predict_one", alternative_order_predict_one)
    again = Reference(trained, **options).run(pos, st, tm)
    monkeypatch.undo()
    noise = float(np.nanmax(np.abs(again - want)))
    err = float(np.nanmax(np.abs(got - want)))
    # Within 1e-9 m; where the reference's own round-off spread is larger (the bone term: five
    # iterations do not converge and amplify round-off to a few 1e-9 m), within that spread.
    assert err <= max(ATOL, REFERENCE_NOISE_FACTOR * noise), (err, noise)
    assert err <= 1e-8, err


def test_default_method_engine_is_rust(well_conditioned) -> None:
    seq = synthetic_pair("t", 78, frames=60).kinect
    got = make_method("gp", well_conditioned)(seq)
    want = make_method("gp", well_conditioned, engine="reference")(seq)
    np.testing.assert_allclose(got, want, atol=ATOL, rtol=0)
    assert kinect_recon.Reconstructor is Reconstructor
    assert kinect_recon.load_model is not None


def test_real_keraal_sequence_if_available() -> None:
    """Real Kinect v2 data (25 joints, no inferred states, joints without a GP).

    The bone term is left out here: on these hands and thumbs (short, noisy bones, no GP) five
    damped Gauss-Newton iterations do not converge and the result is round-off chaotic in the
    reference itself (replacing its LU solve by a Cholesky solve moves ThumbLeft by 0.7 m within
    150 frames), so no implementation can match it frame for frame.
    """
    shared = Path(__file__).resolve().parents[2] / "shared" / "data"
    if not (shared / "keraal").is_dir():
        pytest.skip(f"KERAAL data not found under {shared}")
    try:
        from keraal_pairs import keraal_pairs
    except ImportError:
        pytest.skip("tests/keraal_pairs.py (KERAAL conversion helper) not present")
    pairs = keraal_pairs(shared)
    if len(pairs) < 2:
        pytest.skip("fewer than two KERAAL pairs")
    model = train_model(pairs[:-1], TrainConfig(inducing=24, fit_frames=300, max_iter=0),
                        progress=False)
    k = pairs[-1].kinect
    n = min(k.n_frames, 150)
    for options in ({}, {"solver": "gauss-newton", "coupled_inputs": False}):
        want = Reference(model, **options).run(k.positions[:n], k.states[:n], k.time[:n])
        got = Reconstructor(model, **options).run(k.positions[:n], k.states[:n], k.time[:n])
        np.testing.assert_allclose(got, want, atol=ATOL, rtol=0)


def test_real_keraal_coupled_gauss_newton_within_the_references_round_off(monkeypatch) -> None:
    """Coupled Gauss-Newton on real data: where five iterations do not converge (joints without
    a GP beside ones with), round-off is amplified in the reference itself (measured 7e-8 m
    against another summation order), so Rust is held to that spread instead of 1e-9."""
    shared = Path(__file__).resolve().parents[2] / "shared" / "data"
    if not (shared / "keraal").is_dir():
        pytest.skip(f"KERAAL data not found under {shared}")
    from keraal_pairs import keraal_pairs
    pairs = keraal_pairs(shared)
    model = train_model(pairs[:-1], TrainConfig(inducing=24, fit_frames=300, max_iter=0),
                        progress=False)
    k = pairs[-1].kinect
    n = min(k.n_frames, 150)
    options = {"solver": "gauss-newton", "coupled_inputs": True}
    want = Reference(model, **options).run(k.positions[:n], k.states[:n], k.time[:n])
    got = Reconstructor(model, **options).run(k.positions[:n], k.states[:n], k.time[:n])
    monkeypatch.setattr(SparseGPModel, "predict_one", alternative_order_predict_one)
    again = Reference(model, **options).run(k.positions[:n], k.states[:n], k.time[:n])
    noise = float(np.nanmax(np.abs(again - want)))
    err = float(np.nanmax(np.abs(got - want)))
    assert err <= max(ATOL, REFERENCE_NOISE_FACTOR * noise), (err, noise)
    assert err <= 1e-6, err


# ------------------------------------------------------------------------------------------------
# GP prediction


def _queries(gp: SparseGPModel, rng: np.random.Generator, n: int = 40) -> np.ndarray:
    near = gp.Z[rng.integers(0, gp.n_inducing, n)] + rng.normal(scale=0.05, size=(n, gp.input_dim))
    far = rng.normal(scale=1.0, size=(5, gp.input_dim))
    return np.ascontiguousarray(np.vstack([near, far]))


@pytest.mark.parametrize("which", ["well_conditioned", "trained"])
def test_gp_mean_variance_and_gradient(which, request) -> None:
    model = request.getfixturevalue(which)
    rng = np.random.default_rng(3)
    for gp in model.gps:
        assert gp is not None
        rgp = _gpcore.SparseGP(gp.t0, gp.t1, gp.t2, gp.beta, gp.Z, gp.alpha, gp.W, gp.prior)
        assert (rgp.n_inducing, rgp.input_dim) == gp.Z.shape
        xq = _queries(gp, rng)
        for include_noise in (True, False):
            mean, var = rgp.predict(xq, include_noise=include_noise)
            for i, x in enumerate(xq):
                m_ref, v_ref = gp.predict_one(x, include_noise=include_noise)
                k = kernel_matrix(x[None], gp.Z, gp.t0, gp.t1, gp.t2)[0]
                # forward round-off bounds of k.alpha and k W k (16 M eps, generous)
                bound_m = 16 * gp.n_inducing * EPS * (np.abs(k) @ np.abs(gp.alpha))
                bound_v = 16 * gp.n_inducing * EPS * (np.abs(k) @ np.abs(gp.W) @ np.abs(k))
                assert np.all(np.abs(mean[i] - m_ref) <= 1e-10 * np.abs(m_ref) + bound_m)
                assert abs(var[i] - v_ref) <= 1e-10 * v_ref + bound_v
                if which == "well_conditioned":
                    np.testing.assert_allclose(mean[i], m_ref, rtol=1e-10, atol=1e-14)
                    assert var[i] == pytest.approx(v_ref, rel=1e-10)
        x = xq[0]
        np.testing.assert_allclose(rgp.mean_gradient(x), ref_rec.mean_gradient(gp, x),
                                   rtol=1e-9, atol=1e-9 * np.abs(ref_rec.mean_gradient(gp, x)).max())


def test_frame_prediction_matches_reference_predict(well_conditioned) -> None:
    pos, st, tm = hard_sequence()
    ref = Reference(well_conditioned)
    core = build_core(well_conditioned, well_conditioned.energy)
    R, o = nz.body_frame(pos[30], st[30], well_conditioned.skeleton)
    F = nz.retarget(nz.to_local(pos[30], R, o), well_conditioned.skeleton,
                    well_conditioned.ref_lengths, well_conditioned.ref_pose)
    mu_ref, var_ref = ref._predict(F, 1.0)
    mu, var = core.predict(np.ascontiguousarray(F))
    np.testing.assert_allclose(mu, mu_ref, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(var, var_ref, rtol=1e-10)


# ------------------------------------------------------------------------------------------------
# Batch


def test_run_many_equals_one_by_one(well_conditioned) -> None:
    seqs = []
    for seed in (11, 12, 13):
        p = synthetic_pair(f"s{seed}", seed, frames=60 + seed)
        seqs.append(p.kinect)
    one = [Reconstructor(well_conditioned, solver="gauss-newton", coupled_inputs=True).run(s.positions, s.states, s.time)
           for s in seqs]
    for threads in (0, 2):
        many = run_many(well_conditioned, seqs, threads=threads, solver="gauss-newton", coupled_inputs=True)
        assert len(many) == 3
        for a, b in zip(one, many):
            np.testing.assert_array_equal(a, b)


def test_run_many_reports_the_failing_sequence(well_conditioned) -> None:
    core = build_core(well_conditioned, well_conditioned.energy)
    p = synthetic_pair("s", 1, frames=10).kinect
    times = p.time.copy()
    times[4] = times[3]
    with pytest.raises(ValueError, match=r"sequence 1, frame 4: time must increase"):
        _gpcore.run_many(core, [p.positions, p.positions], [p.states, p.states], [p.time, times])
    with pytest.raises(ValueError, match=r"positions\[1\] must have shape"):
        _gpcore.run_many(core, [p.positions, p.positions[:, :5]], [p.states] * 2, [p.time] * 2)
    with pytest.raises(ValueError, match="as many states and times"):
        _gpcore.run_many(core, [p.positions], [], [p.time])


# ------------------------------------------------------------------------------------------------
# Bad input: ValueError or TypeError, never a crash


@pytest.fixture(scope="module")
def core(well_conditioned):
    return build_core(well_conditioned, well_conditioned.energy)


def test_step_rejects_bad_arrays(core) -> None:
    pos, st = np.zeros((20, 3)), np.full(20, 2, np.uint8)
    for bad in (np.zeros((19, 3)), np.zeros((20, 2)), np.zeros(60), np.zeros((20, 3, 1))):
        with pytest.raises(ValueError, match=r"positions must have shape \(20, 3\)"):
            core.step(bad, st, 0.0)
    with pytest.raises(ValueError, match="C-contiguous"):
        core.step(np.zeros((20, 6))[:, ::2], st, 0.0)
    with pytest.raises(TypeError):
        core.step(pos.astype(np.float32), st, 0.0)
    with pytest.raises(TypeError):
        core.step(pos, st.astype(np.int64), 0.0)
    with pytest.raises(TypeError):
        core.step(pos.tolist(), st, 0.0)
    with pytest.raises(ValueError, match=r"states must have shape \(20,\)"):
        core.step(pos, np.full(19, 2, np.uint8), 0.0)
    bad_state = st.copy()
    bad_state[4] = 3
    with pytest.raises(_gpcore.CoreValueError, match="joint 4 has tracking state 3"):
        core.step(pos, bad_state, 0.0)
    with pytest.raises(ValueError, match="time must be finite"):
        core.step(pos, st, float("nan"))
    with pytest.raises(ValueError, match=r"out must have shape \(20, 3\)"):
        core.step(pos, st, 0.0, out=np.zeros((20, 2)))
    with pytest.raises(ValueError, match="out must be a C-contiguous"):
        core.step(pos, st, 0.0, out=np.zeros((3, 20)).T)
    with pytest.raises(ValueError, match="positions must be a C-contiguous"):
        core.step(np.asfortranarray(np.arange(60.0).reshape(20, 3)), st, 0.0)   # not read as rows
    with pytest.raises(TypeError):
        core.step(pos, st, 0.0, out=np.zeros((20, 3), np.float32))
    frozen = np.zeros((20, 3))
    frozen.flags.writeable = False
    with pytest.raises(ValueError, match="writeable"):
        core.step(pos, st, 0.0, out=frozen)
    with pytest.raises(ValueError, match="not an input"):
        core.step(pos, st, 0.0, out=pos)
    with pytest.raises(ValueError, match=r"times must have shape"):
        core.run(np.zeros((4, 20, 3)), np.zeros((4, 20), np.uint8), np.zeros((4, 1)))
    with pytest.raises(ValueError, match=r"positions must have shape \(4, 20, 3\)"):
        core.run(np.zeros((5, 20, 3)), np.zeros((4, 20), np.uint8), np.arange(4.0))
    with pytest.raises(ValueError, match=r"features must have shape"):
        core.predict(np.zeros((20, 2)))
    with pytest.raises(ValueError, match="C-contiguous"):      # Fortran order is not rows
        _gpcore.kernel_matrix(np.asfortranarray(np.ones((4, 3))), np.ones((2, 3)), 1.0, 1.0, 0.0)


def test_errors_leave_the_state_untouched(well_conditioned) -> None:
    pos, st, tm = hard_sequence()
    ref, fast = Reference(well_conditioned), Reconstructor(well_conditioned)
    for t in range(10):
        ref.step(pos[t], st[t], tm[t])
        fast.step(pos[t], st[t], tm[t])
    with pytest.raises(FormatError, match="time must increase"):
        fast.step(pos[10], st[10], tm[9])
    with pytest.raises(FormatError, match=r"step expects positions \(20, 3\)"):
        fast.step(pos[10][:5], st[10], tm[10])
    with pytest.raises(FormatError, match="time must be finite"):
        fast.step(pos[10], st[10], float("inf"))
    with pytest.raises(FormatError, match=r"run expects positions"):
        fast.run(pos[10:12], st[10:12], tm[10:13])
    np.testing.assert_allclose(fast.step(pos[10], st[10], tm[10]), ref.step(pos[10], st[10], tm[10]),
                               atol=ATOL, rtol=0)
    fast.reset()
    ref.reset()
    np.testing.assert_allclose(fast.run(pos[:20], st[:20], tm[:20]), ref.run(pos[:20], st[:20], tm[:20]),
                               atol=ATOL, rtol=0, equal_nan=True)


def test_constructor_rejects_bad_models(well_conditioned) -> None:
    m = well_conditioned
    good = dict(parents=list(m.skeleton.parents), inputs=[list(m.input_joints(j)) for j in range(20)],
                root=0, hip_left=12, hip_right=16, spine_top=2, shoulders=(4, 8),
                ref_lengths=m.ref_lengths, ref_pose=m.ref_pose, gps=[None] * 20,
                var_temporal=m.var_temporal, var_offset=m.var_offset)
    _gpcore.RustReconstructor(**good)
    cases = [
        ({"parents": [-1, 2, 1] + list(m.skeleton.parents[3:])}, "cycle"),
        ({"hip_left": 40}, "out of range"),
        ({"inputs": good["inputs"][:-1]}, "number of GP input lists"),
        ({"inputs": [[j, 25] for j in range(20)]}, "input joint index out of range"),
        ({"ref_lengths": m.ref_lengths[:-1]}, r"ref_lengths must have shape \(20,\)"),
        ({"var_offset": np.zeros(20)}, "var_offset must be finite and > 0"),
        ({"gps": [None] * 19}, "number of joint GPs"),
        ({"solver": "newton"}, "solver must be"),
        ({"form": "cm"}, "energy form must be"),
        ({"combine": "mean"}, "combine must be"),
        ({"up": "down"}, "up must be"),
        ({"w_spatial": -1.0}, "w_spatial"),
        ({"gn_iterations": 0}, "gn_iterations"),
        ({"inferred": 2.0}, "inferred in"),
    ]
    for change, msg in cases:
        with pytest.raises(ValueError, match=msg):
            _gpcore.RustReconstructor(**{**good, **change})
    gp = m.gps[3]
    rgp = _gpcore.SparseGP(gp.t0, gp.t1, gp.t2, gp.beta, gp.Z, gp.alpha, gp.W, gp.prior)
    with pytest.raises(ValueError, match="GP input dimension"):
        _gpcore.RustReconstructor(**{**good, "gps": [rgp] * 20})
    with pytest.raises(ValueError, match="finite and > 0"):
        _gpcore.SparseGP(0.0, gp.t1, gp.t2, gp.beta, gp.Z, gp.alpha, gp.W, gp.prior)
    with pytest.raises(ValueError, match="columns of GP alpha"):
        _gpcore.SparseGP(gp.t0, gp.t1, gp.t2, gp.beta, gp.Z, gp.Z, gp.W, gp.prior)
    bad_w = gp.W.copy()
    bad_w[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        _gpcore.SparseGP(gp.t0, gp.t1, gp.t2, gp.beta, gp.Z, gp.alpha, bad_w, gp.prior)
    with pytest.raises(ValueError, match=r"x must have shape"):
        rgp.predict(np.zeros((3, gp.input_dim + 1)))


# ------------------------------------------------------------------------------------------------
# Threads


def _long_sequence(frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = synthetic_pair("long", 9, frames=frames).kinect
    return p.positions, p.states, p.time


def test_one_object_from_two_threads_is_refused_clearly(well_conditioned) -> None:
    fast = Reconstructor(well_conditioned, solver="gauss-newton", coupled_inputs=True)
    pos, st, tm = _long_sequence(3000)
    errors: list[BaseException] = []
    started = threading.Event()

    def worker() -> None:
        started.set()
        try:
            fast.run(pos, st, tm)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    th = threading.Thread(target=worker)
    th.start()
    started.wait()
    refused = 0
    deadline = time.monotonic() + 30
    while th.is_alive() and time.monotonic() < deadline:
        try:
            fast.core.iterations          # a shared borrow: refused while run() holds the object
            fast.step(pos[0], st[0], -1e9)   # time far in the past: harmless if it gets in first
        except RuntimeError as exc:
            assert "in use by another thread" in str(exc)
            refused += 1
        except FormatError:
            pass                          # got in after the worker's run: time not increasing
        time.sleep(0.001)
    th.join()
    assert not errors, errors
    assert refused > 0


def test_separate_objects_run_concurrently_with_the_gil_released(well_conditioned) -> None:
    pos, st, tm = _long_sequence(1500)
    want = Reconstructor(well_conditioned, solver="gauss-newton", coupled_inputs=True).run(pos, st, tm)
    results: dict[int, np.ndarray] = {}

    def worker(i: int) -> None:
        results[i] = Reconstructor(well_conditioned, solver="gauss-newton", coupled_inputs=True).run(pos, st, tm)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(2)]
    for th in threads:
        th.start()
    ticks = 0
    while any(th.is_alive() for th in threads):
        ticks += 1                        # Python runs here only because run() released the GIL
        time.sleep(0.0005)
    for th in threads:
        th.join()
    assert ticks > 20
    for i in range(2):
        np.testing.assert_array_equal(results[i], want)


def test_default_gauss_newton_is_the_closed_form_unless_coupled(well_conditioned) -> None:
    """The GP inputs stay the observation by default (what the GP was trained on), so without the
    bone term the Gauss-Newton solve is the closed form; the paper's coupling changes it."""
    pos, st, tm = hard_sequence()
    closed = Reconstructor(well_conditioned).run(pos, st, tm)
    gn = Reconstructor(well_conditioned, solver="gauss-newton").run(pos, st, tm)
    np.testing.assert_allclose(gn, closed, atol=1e-9, rtol=0)
    coupled = Reconstructor(well_conditioned, solver="gauss-newton", coupled_inputs=True).run(pos, st, tm)
    assert np.nanmax(np.abs(coupled - closed)) > 1e-4


def test_novelty_of_the_core_matches_the_reference_and_step_matches_run(well_conditioned) -> None:
    """The Rust reconstructor's per-frame novelty (a by-product of its GP predictions) against
    the NumPy :func:`kinect_recon.novelty.novelty` on the hard recording (lost joints, no body
    frame at first, a gap, held frames, a teleport), and ``step``'s against ``run``'s."""
    from kinect_recon.method.novelty import novelty
    from kinect_recon.sequence import Sequence
    pos, st, tm = hard_sequence()
    st[~np.isfinite(pos).all(axis=2)] = 0    # a Sequence's non-finite joints are not tracked
    seq = Sequence(tm, pos, st, well_conditioned.skeleton)
    fast = novelty(well_conditioned, seq, engine="rust")
    slow = novelty(well_conditioned, seq, engine="reference")
    # Frames with nothing tracked (held) are NaN in the core, which predicts nothing there; the
    # reference normalises them from the previous body frame, all joints imputed.
    held = (st == 0).all(axis=1)
    assert held.sum() == 4
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(slow) | held)
    ok = np.isfinite(fast)
    assert ok.sum() > 80 and 0.0 <= fast[ok].min() and fast[ok].max() <= 1.0
    # From frame 110 another person (a teleport): the core forgets the user, the NumPy
    # normalisation does not model it.
    before = ok & (np.arange(len(tm)) < 110)
    np.testing.assert_allclose(fast[before], slow[before], atol=1e-9, rtol=0)
    rec = Reconstructor(well_conditioned)
    stepped = []
    for t in range(len(tm)):
        rec.step(pos[t], st[t], tm[t])
        stepped.append(rec.novelty)
    np.testing.assert_array_equal(np.array(stepped), fast)
    with pytest.raises(ValueError, match="novelty must have shape"):
        rec.run(pos, st, tm, novelty=np.zeros(3))
