"""Predictor selection (kinect_recon.select), the ARD kernel and the fallback to the mean offset
(both engines, GPy), lost joints in training, the mean-offset floor, per-state errors.

The data are the small SIMULATED stick figures of ``tests/synthetic.py``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon import _gpcore  # noqa: E402
from kinect_recon.cli import main  # noqa: E402
from kinect_recon.method.engine import Reconstructor, _gp  # noqa: E402
from kinect_recon.errors import KinectReconError  # noqa: E402
from kinect_recon.evaluation.evaluate import ErrorStats, evaluate_methods  # noqa: E402
from kinect_recon.io import write_pair, write_sequence  # noqa: E402
from kinect_recon.evaluation.methods import make_method  # noqa: E402
from kinect_recon.method.model import load_model, save_model  # noqa: E402
from kinect_recon.reference.reconstructor import Reconstructor as Reference  # noqa: E402
from kinect_recon.reference.reconstructor import mean_gradient  # noqa: E402
from kinect_recon.reference.sparse_gp import (GPParams, _evaluate, build_sparse_gp,  # noqa: E402
                                              fit_sparse_gp, kmeans_inducing)
from kinect_recon.selection.select import (SHRINKS, SOLVERS, TOLERANCE, TRAINED, Candidate, candidate_order,  # noqa: E402
                                 group_keys, grouped_folds, select_predictor, with_shrink)
from kinect_recon.method.train import PASS_THROUGH, TrainConfig, build_training_set, train_model  # noqa: E402

SMALL = TrainConfig(inducing=16, fit_frames=200, max_iter=15)


def _pairs(n: int = 4, frames: int = 90):
    return [synthetic_pair(f"take{i}_{'ab'[i % 2]}", i, frames=frames) for i in range(n)]


@pytest.fixture(scope="module")
def ard_model():
    """An ARD model with a fallback, trained on lost joints too."""
    pairs = _pairs()
    for p in pairs:
        p.kinect.states[::7, 7] = 0                       # the left hand lost every 7th frame
    return train_model(pairs, dataclasses.replace(SMALL, kernel="ard", shrink=2.0), progress=False)


def _data(seed: int = 3, n: int = 150, d: int = 4):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d)) * np.array([1.0, 3.0, 0.1, 2.0])[:d]
    Y = np.column_stack([np.sin(2 * X[:, 0]), 0.3 * X[:, 1], np.cos(X[:, 3])]) + 0.05 * rng.normal(size=(n, 3))
    return X, Y


# ------------------------------------------------------------------------------------------------
# ARD kernel: gradient, GPy, Rust


@pytest.mark.parametrize("method", ["fitc", "vfe"])
def test_ard_scale_gradient_matches_finite_differences(method: str) -> None:
    X, Y = _data()
    Z = kmeans_inducing(X, 12)
    s = np.array([0.7, 0.3, 5.0, 0.5])
    params = GPParams(1.2, 1.0, 0.1, 20.0)

    def lml(scale: np.ndarray):
        return _evaluate(X * scale, Y - Y.mean(0), Z * scale, params, method, need_grad=True,
                         need_grad_Z=False, need_grad_scale=True).lml

    h = 1e-6
    fd = [(lml(s * np.exp(h * e)).value - lml(s * np.exp(-h * e)).value) / (2 * h) for e in np.eye(4)]
    np.testing.assert_allclose(lml(s).grad_scale, fd, rtol=1e-6)


def test_ard_agrees_with_gpy() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        import GPy  # type: ignore[import-untyped]
    X, Y = _data()
    Y1 = Y[:, :1] - Y[:, :1].mean()
    Z = kmeans_inducing(X, 12)
    lengthscale = np.array([0.8, 2.5, 0.3, 1.7])
    s = 1.0 / lengthscale
    params = GPParams(0.9, 1.0, 0.05, 1.0 / 0.02)
    ours = build_sparse_gp(X, Y1, Z * s, params, "vfe", prior_mean=False, input_scale=s)
    grad = _evaluate(X * s, Y1, Z * s, params, "vfe", need_grad=True, need_grad_Z=False,
                     need_grad_scale=True).lml.grad_scale
    kern = GPy.kern.RBF(4, variance=0.9, lengthscale=lengthscale, ARD=True) + GPy.kern.Bias(4, variance=0.05)
    gpy = GPy.models.SparseGPRegression(X, Y1, kernel=kern, Z=Z.copy())
    gpy.inference_method.const_jitter = ours.jitter
    gpy.likelihood.variance = 0.02
    np.testing.assert_allclose(ours.lml, float(np.asarray(gpy.log_likelihood()).reshape(())), rtol=1e-9)
    Xq = np.random.default_rng(1).normal(size=(20, 4))
    mean, var = ours.predict(Xq)
    g_mean, g_var = gpy.predict(Xq, include_likelihood=False)
    np.testing.assert_allclose(mean, g_mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(var, g_var[:, 0], rtol=1e-7)
    # d/dlog s = -d/dlog l = -l dF/dl
    np.testing.assert_allclose(grad, -lengthscale * np.asarray(gpy.kern.rbf.lengthscale.gradient), rtol=1e-7)


def test_ard_fit_beats_isotropic_on_dimensions_of_different_scales() -> None:
    X, Y = _data(n=200)
    iso = fit_sparse_gp(X, Y, M=15, max_iter=40)
    ard = fit_sparse_gp(X, Y, M=15, max_iter=40, kernel="ard")
    assert ard.t1 == 1.0 and ard.input_scale.shape == (4,)
    assert ard.lml > iso.lml
    # the irrelevant-ish dimension 2 (sd 0.1, no effect) gets a long length scale relative to its spread
    assert ard.input_scale[2] * 0.1 < ard.input_scale[0] * 1.0


@pytest.mark.parametrize("reach,knee,gate_scale", [(1.0, 1.0, 1.0), (0.3, 1.0, 1.0), (0.3, 2.0, 1.0),
                                                  (1.0, 2.0, 0.3), (0.5, 1.0, 0.6)])
def test_rust_gp_with_scale_and_shrink_matches_the_reference(reach: float, knee: float, gate_scale: float) -> None:
    X, Y = _data()
    gp = dataclasses.replace(fit_sparse_gp(X, Y, M=15, max_iter=20, kernel="ard"), shrink=3.0, reach=reach,
                             knee=knee, gate_scale=gate_scale)
    reach *= gate_scale                      # the gate reads r / gate_scale: the same as this reach
    rust = _gp(gp)
    assert rust is not None
    Xq = np.random.default_rng(5).normal(size=(25, 4)) * 3
    for include_noise in (False, True):
        want = np.array([gp.predict_one(x, include_noise=include_noise)[0] for x in Xq])
        got_m, got_v = rust.predict(Xq, include_noise=include_noise)
        np.testing.assert_allclose(got_m, want, atol=1e-10)
        np.testing.assert_allclose(got_v, gp.predict(Xq, include_noise=include_noise)[1], atol=1e-10)
    gates = []
    for x in Xq[:5]:
        _, _, g = gp.predict_gated(x)
        gates.append(g)
        np.testing.assert_allclose(rust.mean_gradient(x), mean_gradient(gp, x, g), atol=1e-9)
    assert min(gates) < 0.99                 # the queries reach where the fallback acts
    r = gp.relative_variance(gp.predict(Xq)[1])
    np.testing.assert_allclose(gp.gate(gp.predict(Xq)[1]), np.maximum(1 - (r / reach) ** knee, 0) ** 3.0)
    if reach < 1:                            # beyond the reach the mean is the prior exactly
        far = r >= reach
        assert far.any() and np.all(got_m[far] == gp.prior)


def test_gradient_in_the_original_space_matches_finite_differences_without_shrink() -> None:
    X, Y = _data()
    gp = fit_sparse_gp(X, Y, M=15, max_iter=20, kernel="ard")
    x = X[3] + 0.1
    h, e = 1e-6, np.eye(4)
    fd = np.column_stack([(gp.predict_one(x + h * e[d])[0] - gp.predict_one(x - h * e[d])[0]) / (2 * h)
                          for d in range(4)])
    np.testing.assert_allclose(mean_gradient(gp, x), fd, atol=1e-6)


# ------------------------------------------------------------------------------------------------
# The fallback: never worse than the floor far from the data


def test_far_from_the_data_the_mean_is_the_mean_offset_exactly() -> None:
    X, Y = _data()
    gp = fit_sparse_gp(X, Y, M=15, max_iter=20)
    far = np.full((3, 4), 40.0) * np.array([[1], [-1], [2]])
    plain = gp.predict(far)[0]
    shrunk = dataclasses.replace(gp, shrink=1.0)
    np.testing.assert_allclose(shrunk.predict(far)[0], np.broadcast_to(gp.prior, (3, 3)), atol=1e-12)
    assert not np.allclose(plain, gp.prior, atol=1e-6)        # the paper's GP extrapolates t2 sum(alpha)
    # near the data the fallback changes little
    m0, _ = gp.predict(X[:20])
    m1, _ = shrunk.predict(X[:20])
    assert np.max(np.abs(m1 - m0)) < 0.5 * np.max(np.abs(m0 - gp.prior))
    r = gp.relative_variance(gp.predict(X[:20])[1])
    assert np.all(r >= 0) and np.median(r) < 0.3 and np.all(gp.relative_variance(gp.predict(far)[1]) > 0.999)


@pytest.fixture(scope="module")
def iso_model():
    return train_model(_pairs(), dataclasses.replace(SMALL, shrink=2.0), progress=False)


@pytest.mark.parametrize("engine", [Reconstructor, Reference])
def test_out_of_distribution_postures_move_toward_the_mean_offset(iso_model, engine) -> None:
    """Postures unlike any training one (arms up, legs splayed): the output with the fallback lies
    between the paper's GP output and the floor (the mean training offset, scaled) for every
    joint and frame, and the more unfamiliar the input, the closer to the floor; in both engines.
    (Retargeting keeps only bone directions, so a posture is never farther than about two bone
    lengths from the training data in GP input space; how strongly the fallback acts there
    depends on the fitted length scale, which is why its exponent is chosen by cross-validation.)"""
    from kinect_recon.evaluation.baselines.mean_offset import make_mean_offset
    from kinect_recon.sequence import Sequence

    pair = synthetic_pair("ood", 11, frames=40)
    pos = pair.kinect.positions.copy()
    root = pos[:, :1]
    pos[:, 4:12] = root + (pos[:, 4:12] - root) * np.array([1.0, -3.0, 1.0])   # arms up
    pos[:, 12:] = root + (pos[:, 12:] - root) * np.array([4.0, 0.3, 1.0])      # legs splayed
    seq = Sequence(pair.kinect.time, pos, pair.kinect.states, pair.kinect.skeleton)
    floor = make_mean_offset(iso_model)(seq)[5:]
    opts = {"w_temporal": 0.0, "w_reliability": 0.0}      # the spatial term alone: Y = the GP mean
    out = engine(iso_model, **opts).run(seq.positions, seq.states, seq.time)[5:]
    paper = engine(with_shrink(iso_model, 0.0), **opts).run(seq.positions, seq.states, seq.time)[5:]
    normal = synthetic_pair("normal", 12, frames=40).kinect
    out_n = engine(iso_model, **opts).run(normal.positions, normal.states, normal.time)[5:]
    paper_n = engine(with_shrink(iso_model, 0.0), **opts).run(normal.positions, normal.states, normal.time)[5:]
    floor_n = make_mean_offset(iso_model)(normal)[5:]
    for o, p, f in ((out, paper, floor), (out_n, paper_n, floor_n)):
        # o - f = g (p - f) with one gate g in [0, 1] per joint and frame
        d, e = np.linalg.norm(o - f, axis=2), np.linalg.norm(p - f, axis=2)
        assert np.all(d <= e + 1e-9)
        cos = np.einsum("tjk,tjk->tj", o - f, p - f) / np.maximum(d * e, 1e-300)
        assert np.all((cos > 1 - 1e-6) | (d < 1e-9))
    gate_ood = np.linalg.norm(out - floor, axis=2).sum() / np.linalg.norm(paper - floor, axis=2).sum()
    gate_normal = np.linalg.norm(out_n - floor_n, axis=2).sum() / np.linalg.norm(paper_n - floor_n, axis=2).sum()
    assert gate_ood < gate_normal - 0.05


def test_rust_and_reference_agree_with_ard_shrink_and_lost_joints(ard_model) -> None:
    pair = synthetic_pair("test", 21, frames=80)
    st = pair.kinect.states.copy()
    st[10:30, [7, 6]] = 0              # a lost forearm and hand
    st[40:45, 0] = 0                   # and the root
    for options in ({}, {"solver": "gauss-newton", "coupled_inputs": True}):
        want = Reference(ard_model, **options).run(pair.kinect.positions, st, pair.kinect.time)
        got = Reconstructor(ard_model, **options).run(pair.kinect.positions, st, pair.kinect.time)
        np.testing.assert_allclose(got, want, atol=1e-9, rtol=0)


def test_lost_joints_follow_their_parent_and_are_trained_on() -> None:
    pairs = _pairs(2)
    for p in pairs:
        p.kinect.states[20:40, 7] = 0
        p.kinect.positions[20:40, 7] = 0.0        # what a sensor reports for a lost joint
    ts = build_training_set(pairs, SMALL)
    # every frame with ground truth is a row, the lost ones included
    assert len(ts.targets[7]) == sum(p.kinect.n_frames for p in pairs)
    assert np.all(np.isfinite(ts.inputs[7]))
    # the imputed hand moves with the wrist: its training offset stays small, not the 2.5 m to the origin
    assert np.max(np.linalg.norm(ts.targets[7], axis=1)) < 0.3


# ------------------------------------------------------------------------------------------------
# Selection


def test_groups_and_folds() -> None:
    pairs = _pairs(6, frames=30)
    assert group_keys(pairs, None) == [p.name for p in pairs]
    keys = group_keys(pairs, r"_(a|b)$")
    assert keys == ["a", "b", "a", "b", "a", "b"]
    split = grouped_folds(pairs, keys, 3, seed=0)
    assert len(split) == 2                              # two groups: leave one group out
    for train, held in split:
        assert len({k for p, k in zip(pairs, keys) if any(p is h for h in held)}) == 1
        assert len(train) + len(held) == 6
    assert [len(h) for _, h in grouped_folds(pairs, group_keys(pairs, None), 3, 0)] == [2, 2, 2]
    with pytest.raises(KinectReconError, match="does not match pair"):
        group_keys(pairs, r"_c$")
    with pytest.raises(KinectReconError, match="not a regular expression"):
        group_keys(pairs, "(")
    with pytest.raises(KinectReconError, match="motion"):
        group_keys(pairs, "motion", {})


def test_simplest_candidate_order() -> None:
    floor = Candidate("neighbours", "iso", np.inf, "closed")
    assert candidate_order(floor) < candidate_order(Candidate("neighbours", "iso", 8.0, "closed"))
    assert floor.as_dict()["shrink"] == "inf"
    a = Candidate("neighbours", "iso", 8.0, "closed")
    b = Candidate("neighbours", "ard", 1.0, "closed")
    c = Candidate("neighbours", "iso", 1.0, "gauss-newton")
    assert sorted([c, b, a], key=candidate_order) == [a, b, c]


def test_selection_scores_every_candidate_and_is_deterministic() -> None:
    pairs = _pairs(4, frames=60)
    kwargs = dict(trained=(("neighbours", "iso"), ("neighbours", "ard")), shrinks=(1.0, 4.0),
                  solvers=("closed",), progress=False)
    a = select_predictor(pairs, SMALL, **kwargs)
    b = select_predictor(pairs, SMALL, **kwargs)
    # 2 trained candidates and their ensemble, x 2 exponents
    assert len([r for r in a.table if r["reach"] == 1.0]) == 6
    assert {r["inputs"] for r in a.table} == {"neighbours", "ensemble"}
    assert [r["mean_cm"] for r in a.table] == [r["mean_cm"] for r in b.table]
    assert a.floor_joints == b.floor_joints
    best = min(r["mean_cm"] for r in a.table)
    chosen = next(r for r in a.table if r["label"] == a.chosen.label)
    assert chosen["mean_cm"] <= best * 1.005
    assert set(a.floors) == {"raw", "mean-offset"} and len(a.folds) == 3
    assert all(len(f["folds_cm"]) == 3 and np.isfinite(f["mean_cm"]) for f in a.floors.values())
    text = a.format()
    assert "chosen:" in text and "floor: mean-offset" in text
    with pytest.raises(KinectReconError, match="at least 2 groups"):
        select_predictor(pairs[:1], SMALL, **kwargs)


def test_train_cli_selects_by_default_and_none_keeps_the_paper(tmp_path, capsys) -> None:
    d = tmp_path / "pairs"
    for i, p in enumerate(_pairs(3, frames=50)):
        write_pair(d, p.name, p.kinect, p.mocap, comments=["SIMULATED synthetic", f"motion: m{i % 2}"])
    sensor = tmp_path / "sensor"
    sensor.mkdir()
    for i in range(2):      # recordings without ground truth, for the energy's do-no-harm rule
        write_sequence(synthetic_pair(f"s{i}", 20 + i, frames=60).kinect, sensor / f"s{i}.csv")
    out = tmp_path / "m.npz"
    common = ["--inducing", "12", "--fit-frames", "100", "--max-iter", "5", "-o", str(out)]
    assert main(["train", str(d), *common, "--group-by", "motion", "--sensor-recordings", str(sensor)]) == 0
    text = capsys.readouterr().out
    assert "predictor selection: 2-fold cross-validation over 2 groups (motion)" in text and "chosen:" in text
    assert "of the 2 sensor recordings" in text
    model = load_model(out)
    sel = model.summary["selection"]
    assert sel["energy"]["sensor_recordings"] == ["s0", "s1"]
    assert all(0.0 <= row["sensor_not_worse"] <= 1.0 for row in sel["energy"]["table"])
    assert sel["group_by"] == "motion"
    plain = [r for r in sel["table"] if (r["reach"], r["knee"]) == (1.0, 1.0)]
    # every trained candidate and their ensemble with the closed form; Gauss-Newton refines the
    # best single one, at its fallback exponent and the exponents beside it
    closed = [r for r in plain if r["solver"] == "closed"]
    assert len(closed) == (len(TRAINED) + 1) * len(SHRINKS)
    gn = [r for r in plain if r["solver"] == "gauss-newton"]
    assert 2 <= len(gn) <= 3 and len({(r["inputs"], r["kernel"]) for r in gn}) == 1
    assert gn[0]["inputs"] != "ensemble"
    lead = min((r for r in closed if r["inputs"] == gn[0]["inputs"] and r["kernel"] == gn[0]["kernel"]),
               key=lambda r: r["mean_cm"])
    at = SHRINKS.index(float(lead["shrink"]))
    assert sorted(SHRINKS.index(float(r["shrink"])) for r in gn) == list(range(max(0, at - 1), min(len(SHRINKS), at + 2)))
    # two motions are too few to calibrate the fallback on (it says so): no shorter reaches scored
    assert "needs 4" in sel["fallback"]["skipped"]
    assert not [r for r in sel["table"] if (r["reach"], r["knee"]) != (1.0, 1.0)]
    chosen = float(sel["chosen"]["shrink"])
    assert len(model.ensemble) == (len(TRAINED) if sel["chosen"]["inputs"] == "ensemble" else 1)
    for name, gp in ((n, gp) for m in model.ensemble for n, gp in zip(model.skeleton.joints, m.gps)):
        if gp is not None:       # the per-joint calibration, else the chosen candidate's fallback
            gate = sel["joint_gates"].get(name, {"shrink": chosen, "reach": sel["chosen"]["reach"],
                                                 "knee": sel["chosen"]["knee"]})
            if (float(gate["shrink"]), gate["reach"], gate["knee"]) == PASS_THROUGH:
                assert name in model.passthrough and math.isinf(gp.shrink)
            else:
                assert (gp.shrink, gp.reach, gp.knee) == (float(gate["shrink"]), gate["reach"], gate["knee"])
    last = sel["fallback"].get("passed_through_last", [])
    assert all(name in model.passthrough for name in last)
    assert model.energy.solver == sel["chosen"]["solver"]
    energy = sel["energy"]["chosen"]
    assert set(energy) - {"fit_blend"} == {"w_temporal", "w_reliability", "w_continuity", "skeleton_fit"}
    assert ("fit_blend" in energy) == energy["skeleton_fit"]
    assert (model.energy.w_temporal, model.energy.w_reliability, model.energy.w_continuity) == (
        energy["w_temporal"], energy["w_reliability"], energy["w_continuity"])
    assert "energy weights, on the same folds" in text
    # The output stage: the free output and the fits with 0, 1/4, 1/2, 3/4 of the free mixed
    # back in, all scored on the folds, the rule applied, the choice in the model.
    rows = sel["output"]["table"]
    assert [(r["skeleton_fit"], r["fit_blend"]) for r in rows] == [(False, 1.0), (True, 0.0), (True, 0.25),
                                                                   (True, 0.5), (True, 0.75)]
    bone_sd = [r["bone_sd_cm"] for r in rows]
    assert bone_sd[1] < min(bone_sd[2:]) and bone_sd[2] <= bone_sd[3] <= bone_sd[4]     # more free, less constant
    # do no harm first (bone-length sd and jitter, to the held-out recordings' sensor side and to
    # the sensor recordings without ground truth), then accuracy, then the most constant bones
    harm = [min(r["bone_sd_not_worse"], r["jitter_not_worse"], r["sensor_bone_sd_not_worse"],
                r["sensor_jitter_not_worse"]) for r in rows]
    assert all(0.0 <= h <= 1.0 for h in harm)
    ok = [i for i, h in enumerate(harm) if h >= 0.95] or [i for i, h in enumerate(harm) if h == max(harm)]
    low = min(rows[i]["heldout_error_cm"] for i in ok)
    constancy = [5, 1, 2, 3, 4]                          # the fit first, the free output last
    expected = min((i for i in ok if rows[i]["heldout_error_cm"] <= low * (1 + TOLERANCE)), key=constancy.__getitem__)
    assert model.energy.skeleton_fit == energy["skeleton_fit"] == rows[expected]["skeleton_fit"]
    if model.energy.skeleton_fit:
        assert model.energy.fit_blend == energy["fit_blend"] == rows[expected]["fit_blend"]
    # constant bones never vary more than the sensor's
    assert rows[1]["sensor_bone_sd_not_worse"] == rows[1]["bone_sd_not_worse"] == 1.0
    assert "output, on the same folds:" in text and "of the sensor recordings no worse" in text
    assert main(["info", str(out)]) == 0
    assert "selected by 2-fold cross-validation" in capsys.readouterr().out
    assert main(["info", str(out), "--selection"]) == 0
    info = capsys.readouterr().out
    assert "and 2 sensor recordings without ground truth" in info and "sensor ok" in info
    assert info.count("%") >= 2 * len(sel["energy"]["table"])     # each setting's two shares
    assert main(["train", str(d), *common, "--select", "none"]) == 0
    paper = load_model(out)
    assert "selection" not in paper.summary and paper.inputs == "neighbours"
    assert all(gp.shrink == 0.0 and np.all(gp.input_scale == 1.0) for gp in paper.gps if gp is not None)
    assert main(["train", str(d), *common, "--kernel", "ard"]) == 2
    assert "--select none" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------
# The floor, per-state errors, the model's summary


def test_mean_offset_is_a_method_and_beats_raw_on_a_constant_bias(ard_model, tmp_path) -> None:
    assert ard_model.extras["mean-offset/offset"].shape == (20, 3)
    test = [synthetic_pair("t", 31, frames=60)]
    methods = {n: make_method(n, ard_model) for n in ("raw", "mean-offset", "gp")}
    overall, _ = evaluate_methods(test, methods)
    assert overall["mean-offset"].mean_cm < overall["raw"].mean_cm
    save_model(ard_model, tmp_path / "m.npz")
    again = load_model(tmp_path / "m.npz")
    np.testing.assert_array_equal(again.extras["mean-offset/offset"], ard_model.extras["mean-offset/offset"])
    assert again.gps[7].shrink == 2.0 and np.array_equal(again.gps[7].input_scale, ard_model.gps[7].input_scale)


def test_errors_by_sensor_state() -> None:
    stats = ErrorStats(("a", "b"))
    stats.add(np.array([[0.01, 0.03], [0.02, np.nan]]), np.array([[2, 0], [1, 2]], dtype=np.uint8))
    assert stats.per_state_cm() == pytest.approx({"not_tracked": 3.0, "inferred": 2.0, "tracked": 1.0})
    assert stats.state_shares() == pytest.approx({"not_tracked": 1 / 3, "inferred": 1 / 3, "tracked": 1 / 3})
    assert stats.to_json()["per_state_cm"]["tracked"] == pytest.approx(1.0)


def test_model_repr_is_a_short_summary(ard_model) -> None:
    text = repr(ard_model)
    assert text.startswith("<kinect_recon.Model kinect_v1, GPs on ") and "kernel ard" in text
    assert len(text) < 300 and "\n" not in text
    assert "trained on 4 pairs" in ard_model.describe()


def test_old_model_files_without_the_new_fields_load_as_the_paper() -> None:
    X, Y = _data()
    gp = fit_sparse_gp(X, Y, M=10, max_iter=5)
    arrays = gp.to_arrays()
    del arrays["input_scale"], arrays["shrink"]
    from kinect_recon.reference.sparse_gp import SparseGPModel
    old = SparseGPModel.from_arrays(arrays)
    assert old.shrink == 0.0 and np.all(old.input_scale == 1.0)
    assert isinstance(_gp(old), _gpcore.SparseGP)


def test_per_joint_floor_is_what_the_cross_validation_preferred() -> None:
    """With the floor among the candidates, a joint falls back to it only where its pooled
    held-out error is lower than the chosen predictor's, and the trained model does so."""
    pairs = _pairs(4, frames=60)
    sel = select_predictor(pairs, SMALL, trained=(("neighbours", "iso"),), shrinks=(1.0, np.inf),
                           solvers=("closed",), progress=False)
    assert set(sel.joint_gates) <= set(sel.fallback_calibration["joints"])   # calibrated per joint
    from kinect_recon.selection.select import selected_config
    cfg, _ = selected_config(SMALL, sel)
    model = train_model(pairs, cfg, progress=False)
    for name, gp in zip(model.skeleton.joints, model.gps):
        if gp is not None:
            gate = sel.joint_gates.get(name, sel.chosen.gate)
            assert (gp.shrink, gp.reach, gp.knee) == ((np.inf, 1.0, 1.0) if gate == PASS_THROUGH else gate)
            assert (gp.shrink == np.inf) == (name in sel.fallback or name in sel.passed_through
                                             or np.isinf(sel.chosen.shrink))
            assert np.any(gp.prior != 0) == (name not in sel.passed_through)
    assert set(model.passthrough) == set(sel.passed_through)
    # a floor GP predicts its prior exactly, in both engines
    gp = next(g for g in with_shrink(model, np.inf).gps if g is not None)
    x = np.random.default_rng(0).normal(size=(3, gp.input_dim))
    np.testing.assert_array_equal(gp.predict(x)[0], np.broadcast_to(gp.prior, (3, 3)))
    np.testing.assert_array_equal(_gp(gp).predict(x)[0], np.broadcast_to(gp.prior, (3, 3)))


def test_train_refuses_sensor_recordings_it_cannot_use(tmp_path, capsys) -> None:
    d = tmp_path / "pairs"
    for i, p in enumerate(_pairs(3, frames=50)):
        write_pair(d, p.name, p.kinect, p.mocap)
    sensor = tmp_path / "sensor"
    sensor.mkdir()
    write_sequence(synthetic_pair("s", 30, frames=40).kinect, sensor / "s.csv")
    common = ["-o", str(tmp_path / "m.npz"), "--sensor-recordings", str(sensor)]
    assert main(["train", str(d), *common, "--select", "none"]) == 2
    assert "--sensor-recordings is used by --select auto" in capsys.readouterr().err
    with pytest.raises(KinectReconError, match="joint set"):
        from kinect_recon.sequence import Sequence
        from kinect_recon.skeletons import NITE2
        T, J = 5, NITE2.n_joints
        wrong = Sequence(np.arange(T) / 30.0, np.zeros((T, J, 3)), np.full((T, J), 2, np.uint8), NITE2)
        select_predictor(_pairs(3, frames=50), SMALL, sensor_recordings=[("w", wrong)])


def test_sensor_sample_caps_the_frames_and_keeps_the_order() -> None:
    from kinect_recon.selection.tune import sensor_sample
    recs = [(f"r{i}", synthetic_pair(f"r{i}", 40 + i, frames=n).kinect) for i, n in enumerate((50, 2, 120, 80, 60))]
    everything = sensor_sample(recs, 0)
    assert [n for n, _ in everything] == ["r0", "r2", "r3", "r4"]        # r1 has no acceleration
    assert all(s is dict(recs)[n] for n, s in everything)               # uncut ones are not copied
    capped = sensor_sample(recs, 3, max_frames=150, clip_frames=70)
    names = [n for n, _ in capped]
    assert sum(s.n_frames for _, s in capped) == 150 and max(s.n_frames for _, s in capped) <= 70
    assert names == sorted(names, key=lambda n: int(n[1:]))              # the given order
    assert [n for n, _ in sensor_sample(recs, 3, max_frames=150, clip_frames=70)] == names   # seeded
    for n, s in capped:
        np.testing.assert_array_equal(s.positions, dict(recs)[n].positions[:s.n_frames])


def test_a_joint_whose_constant_offset_does_not_carry_to_the_next_person_is_passed_through() -> None:
    """Four people, four motions. KneeLeft's true position is off the sensor's by a constant that
    flips sign from one person to the next (what neither the sensor nor other people show), so on held-out people even
    the constant offset is worse than the sensor: the calibration must pass it through
    uncorrected. ElbowLeft's constant error is the same for everyone: it must stay corrected."""
    from kinect_recon.io import Pair
    from kinect_recon.skeletons import KINECT_V1

    knee, elbow = KINECT_V1.index("KneeLeft"), KINECT_V1.index("ElbowLeft")
    pairs = []
    for i in range(8):
        person, motion = i % 4, i // 2
        p = synthetic_pair(f"take{i}", i, frames=60)
        p.mocap.positions[:, knee, 0] += 0.08 if person % 2 else -0.08
        p.mocap.positions[:, elbow, 1] += 0.06
        pairs.append(Pair(p.name, p.kinect, p.mocap, {"subject": f"p{person}", "motion": f"m{motion}"}))
    sel = select_predictor(pairs, SMALL, trained=(("neighbours", "iso"),), shrinks=(1.0, np.inf),
                           solvers=("closed",), tune_energy=False, choose_output=False, progress=False)
    assert sel.group_by == "subject" and sel.fallback_calibration["group_by"] == "motion"
    assert "KneeLeft" in sel.passed_through and "ElbowLeft" not in sel.passed_through
    assert sel.fallback_calibration["joints"]["KneeLeft"]["pass_through"] is True
    assert "KneeLeft pass-through" in sel.format()
    # the trained model leaves the knee where the sensor put it, and still corrects the elbow
    from kinect_recon.selection.select import selected_config
    cfg, _ = selected_config(SMALL, sel)
    model = train_model(pairs, cfg, progress=False)
    assert "left uncorrected" in model.describe() and "KneeLeft" in model.describe().split("left uncorrected")[1]
    assert load_model_roundtrip(model).passthrough == model.passthrough
    out = Reconstructor(model).run(pairs[0].kinect.positions, pairs[0].kinect.states, pairs[0].kinect.time)
    tracked = pairs[0].kinect.states[:, knee] != 0
    assert tracked.sum() > 30
    np.testing.assert_array_equal(out[tracked, knee], pairs[0].kinect.positions[tracked, knee])
    assert model.passthrough == ("KneeLeft",) or "KneeLeft" in model.passthrough
    # the NumPy reference passes it through the same way
    ref = Reference(model).run(pairs[0].kinect.positions, pairs[0].kinect.states, pairs[0].kinect.time)
    np.testing.assert_array_equal(ref[tracked, knee], pairs[0].kinect.positions[tracked, knee])
    np.testing.assert_allclose(ref, out, atol=1e-6)
    # ... and with the constant-bone skeleton fit as the output stage, offline and streaming
    from kinect_recon.method.engine import reconstruct_recording
    fitted = reconstruct_recording(model, pairs[0].kinect, skeleton_fit=True)
    np.testing.assert_array_equal(fitted[tracked, knee], pairs[0].kinect.positions[tracked, knee])
    assert not np.allclose(fitted[:, elbow], out[:, elbow])          # the others are fitted
    live = Reconstructor(model, skeleton_fit=True)
    streamed = np.array([live.step(p, s, t) for p, s, t in zip(pairs[0].kinect.positions, pairs[0].kinect.states,
                                                                 pairs[0].kinect.time)])
    np.testing.assert_array_equal(streamed[tracked, knee], pairs[0].kinect.positions[tracked, knee])
    whole = Reconstructor(model, skeleton_fit=True).run(pairs[0].kinect.positions, pairs[0].kinect.states,
                                                        pairs[0].kinect.time)
    np.testing.assert_array_equal(whole[tracked, knee], pairs[0].kinect.positions[tracked, knee])
    raw_elbow = np.linalg.norm(pairs[0].kinect.positions[:, elbow] - pairs[0].mocap.positions[:, elbow], axis=1)
    out_elbow = np.linalg.norm(out[:, elbow] - pairs[0].mocap.positions[:, elbow], axis=1)
    assert out_elbow.mean() < 0.5 * raw_elbow.mean()


def load_model_roundtrip(model):
    """``model`` saved and loaded again."""
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        save_model(model, Path(d) / "m.npz")
        return load_model(Path(d) / "m.npz")


def test_the_last_do_no_harm_pass_names_the_joints_the_final_settings_leave_worse_than_raw() -> None:
    from kinect_recon.selection.select import _worse_than_raw

    joints = ("a", "b", "c")
    chosen, raw1, raw2 = ErrorStats(joints), ErrorStats(joints), ErrorStats(joints)
    chosen.add(np.array([[0.040, 0.020, 0.5], [0.042, 0.020, 0.5]]))
    raw1.add(np.array([[0.041, 0.030, 0.1]]))      # pooled over the folds: a 0.04, b 0.03, c 0.1
    raw2.add(np.array([[0.039, 0.030, 0.1]]))
    # a: 4.1 cm against the sensor's 4.0 (worse); b better; c worse but without a GP (nothing to pass through)
    assert _worse_than_raw(chosen, [raw1, raw2], {"a", "b"}) == ["a"]
    assert _worse_than_raw(chosen, [raw1, raw2], {"b"}) == []


def test_gp_scales_are_chosen_first_by_the_rule_and_carry_to_every_model() -> None:
    """The GP scales stage: one row per scale, the lowest within the tolerance nearest the fit;
    the candidate's fold models at the chosen scale are those a training with the scaled config
    gives; the final config carries the scale; one scale leaves the fit as it is."""
    from kinect_recon.selection.select import FOLD_FIT_FRAMES, SCALE_RULE, selected_config

    pairs = _pairs(4, frames=60)
    scales = ((1.0, 1.0), (0.25, 4.0), (2.0 ** -9, 4.0))
    kw = dict(trained=(("neighbours", "iso"),), shrinks=(1.0,), solvers=("closed",), progress=False,
              tune_energy=False, choose_output=False, fallback="none")
    sel = select_predictor(pairs, SMALL, scales=scales, **kw)
    rows = sel.scale_table
    assert [(r["t1_scale"], r["noise_scale"]) for r in rows] == list(scales)
    errs = [r["heldout_error_cm"] for r in rows]
    assert len(set(errs)) == len(errs) and all(np.isfinite(errs))       # each scale changes the GPs
    near = [s for s, e in zip(scales, errs) if e <= min(errs) * (1 + TOLERANCE)]
    assert sel.gp_scales == min(near, key=lambda s: abs(math.log(s[0])) + abs(math.log(s[1])))
    assert sel.summary()["gp_scales"]["rule"] == SCALE_RULE and "GP scales" in sel.format()
    config, _ = selected_config(SMALL, sel)
    assert (config.t1_scale, config.noise_scale) == sel.gp_scales
    # The fold model of the first fold, retrained with the scale in its config (no fallback).
    cfg = dataclasses.replace(SMALL, t1_scale=sel.gp_scales[0], noise_scale=sel.gp_scales[1], shrink=0.0,
                              fit_frames=min(SMALL.fit_frames, FOLD_FIT_FRAMES))
    again = train_model(sel.split[0][0], cfg, progress=False)
    for gp, ref in zip(sel.fold_models[0].gps, again.gps):
        np.testing.assert_allclose(gp.t1, ref.t1, rtol=1e-12)
        np.testing.assert_allclose(gp.alpha, ref.alpha, rtol=1e-8, atol=1e-12)
    plain = select_predictor(pairs, SMALL, scales=((1.0, 1.0),), **kw)
    assert plain.gp_scales == (1.0, 1.0) and plain.scale_table == []


def test_the_output_rule_does_no_harm_first_then_the_lowest_error_then_the_most_constant_bones() -> None:
    from kinect_recon.selection.select import pick_output

    def row(fit: bool, share: float, err: float, bones: float, jitter: float = 1.0) -> dict:
        return {"skeleton_fit": fit, "fit_blend": share, "heldout_error_cm": err,
                "bone_sd_not_worse": bones, "jitter_not_worse": jitter}

    # REAL UI-PRMD's people folds (the fold without m04, m09): the half fit is the lowest of those
    # doing no harm, and the quarter within the tolerance of it, with more constant bones.
    rows = [row(False, 1.0, 4.364, 0.05), row(True, 0.0, 4.393, 1.0), row(True, 0.25, 4.351, 1.0),
            row(True, 0.5, 4.332, 0.99), row(True, 0.75, 4.336, 0.60)]
    assert pick_output(rows) == 2
    rows[2]["heldout_error_cm"] = 4.332 * (1 + TOLERANCE) + 1e-9
    assert pick_output(rows) == 3
    rows[3]["bone_sd_not_worse"] = 0.9                      # the half harms: out, however accurate
    assert pick_output(rows) == 2
    # The two outputs of before: fit unless more than the tolerance less accurate; a harmful one out.
    two = [row(False, 1.0, 4.00, 1.0), row(True, 0.0, 4.00 * (1 + TOLERANCE), 1.0)]
    assert pick_output(two) == 1
    two[1]["heldout_error_cm"] = 4.00 * (1 + 2 * TOLERANCE)
    assert pick_output(two) == 0
    two[0]["bone_sd_not_worse"] = 0.5
    assert pick_output(two) == 1
    # None does no harm: the closest, however accurate the others (REAL KERAAL: the fit's jitter).
    keraal = [row(False, 1.0, 3.14, 0.0), row(True, 0.0, 3.37, 1.0, jitter=0.5), row(True, 0.5, 3.20, 1.0, jitter=0.33)]
    assert pick_output(keraal) == 1
    # The sensor recordings count as much as the held-out ones.
    rows = [row(False, 1.0, 4.0, 1.0), row(True, 0.0, 4.3, 1.0)]
    rows[0]["sensor_bone_sd_not_worse"] = 0.1
    assert pick_output(rows) == 1


def test_the_model_says_how_much_of_the_free_output_its_fit_keeps(iso_model) -> None:
    fitted = dataclasses.replace(iso_model, energy=iso_model.energy.replace(skeleton_fit=True))
    assert "output skeleton fit (constant bones" in fitted.describe()
    half = dataclasses.replace(iso_model, energy=iso_model.energy.replace(skeleton_fit=True, fit_blend=0.5))
    assert "output skeleton fit with 0.5 of the free positions mixed back in" in half.describe()
    assert "output free positions" in iso_model.describe()
