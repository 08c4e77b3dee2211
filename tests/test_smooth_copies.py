"""The smooth copies of an ensemble (``TrainConfig.smooth_copies``, ``train --smooth-copies``,
opt-in): every model copied with its GP hyper-parameters scaled, the posteriors rebuilt on the
same training data, each gating on its own variance, the copies among the members; the selection
scores the ensemble with them."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon.cli import main  # noqa: E402
from kinect_recon.errors import KinectReconError  # noqa: E402
from kinect_recon.evaluation.evaluate import ErrorStats, joint_errors  # noqa: E402
from kinect_recon.io import write_pair  # noqa: E402
from kinect_recon.method.engine import run_many  # noqa: E402
from kinect_recon.method.model import load_model, save_model  # noqa: E402
from kinect_recon.method.train import TrainConfig, rescaled_models, train_model  # noqa: E402
from kinect_recon.options import EnergyConfig  # noqa: E402
from kinect_recon.selection.select import (ENSEMBLE, SMOOTH_COPIES, Candidate, _fold_scores,  # noqa: E402
                                           grouped_folds, selected_config, select_predictor)

SMALL = TrainConfig(inducing=16, fit_frames=200, max_iter=15)
MEMBERS = (("neighbours", "iso"), ("posture", "ard"))
SCALE = (2.0 ** -4, 4.0)


def _pairs(n: int = 4, frames: int = 80):
    return [synthetic_pair(f"take{i}_{'ab'[i % 2]}", i, frames=frames) for i in range(n)]


def _gps(model):
    return [gp for gp in model.gps if gp is not None]


def test_the_copies_are_the_rescaled_models_among_the_members(tmp_path) -> None:
    pairs = _pairs()
    plain = train_model(pairs, dataclasses.replace(SMALL, ensemble=MEMBERS), progress=False)
    cfg = dataclasses.replace(SMALL, ensemble=MEMBERS, smooth_copies=(SCALE,))
    model = train_model(pairs, cfg, progress=False)
    assert len(model.ensemble) == 2 * len(MEMBERS) and not any(m.members for m in model.members)
    expected = rescaled_models(plain, pairs, dataclasses.replace(SMALL, ensemble=MEMBERS), [SCALE])[0]
    for got, fitted, want in zip(model.ensemble[len(MEMBERS):], model.ensemble[:len(MEMBERS)], expected.ensemble):
        for g, f, w in zip(_gps(got), _gps(fitted), _gps(want)):
            assert g.t1 == pytest.approx(f.t1 * SCALE[0]) and 1 / g.beta == pytest.approx(4.0 / f.beta)
            np.testing.assert_array_equal(g.Z, f.Z)                    # the same inducing inputs, no new fit
            np.testing.assert_allclose(g.prior, w.prior)
            x = np.zeros((1, g.Z.shape[1]))
            np.testing.assert_allclose(g.predict(x)[0], w.predict(x)[0], rtol=1e-10, atol=1e-12)
    # the fitted models are those of training without copies
    for a, b in zip(model.ensemble[:len(MEMBERS)], plain.ensemble):
        for g, h in zip(_gps(a), _gps(b)):
            assert (g.t0, g.t1, g.beta) == (h.t0, h.t1, h.beta)
    # the ensemble's reconstruction is the mean of its four models', and survives the model file
    seq = pairs[0].kinect
    out = run_many(model, [seq])[0]
    each = [run_many(dataclasses.replace(m, members=(), energy=model.energy), [seq])[0] for m in model.ensemble]
    np.testing.assert_allclose(out, np.mean(each, axis=0), atol=1e-9)
    save_model(model, tmp_path / "m.npz")
    back = load_model(tmp_path / "m.npz")
    assert len(back.ensemble) == 4
    np.testing.assert_array_equal(run_many(back, [seq])[0], out)


def test_a_single_model_with_copies_is_an_ensemble_of_two() -> None:
    pairs = _pairs(3)
    model = train_model(pairs, dataclasses.replace(SMALL, smooth_copies=(SCALE,)), progress=False)
    assert len(model.ensemble) == 2
    assert _gps(model.members[0])[0].t1 == pytest.approx(_gps(model)[0].t1 * SCALE[0])


@pytest.mark.parametrize("bad", [(0.0, 1.0), (1.0, -2.0), (math.inf, 1.0), (1.0, math.nan)])
def test_bad_scales_are_refused(bad) -> None:
    with pytest.raises(KinectReconError, match="smooth_copies"):
        TrainConfig(smooth_copies=(bad,))


def test_the_selection_scores_the_ensemble_with_its_copies() -> None:
    """On the folds the ensemble candidate is its members plus their copies, scored by running it
    (its runs are no longer the mean of the members' scored runs)."""
    pairs = _pairs(4, frames=70)
    split = grouped_folds(pairs, [p.name for p in pairs], 2, 0)
    joints = pairs[0].kinect.skeleton.joints
    cfg = dataclasses.replace(SMALL, smooth_copies=(SCALE,))
    gates = [(0.5, 1.0, 1.0)]
    out = _fold_scores(split, {id(p): p.name for p in pairs}, cfg, EnergyConfig(), (*MEMBERS, ENSEMBLE), gates,
                       ("closed",), 200, joints, None)
    for f, (_, held) in enumerate(split):
        ens = out.models[ENSEMBLE][f]
        assert len(ens.ensemble) == 2 * len(MEMBERS)
        stats = ErrorStats(joints)
        from kinect_recon.selection.select import with_shrink
        for pair, rec in zip(held, run_many(with_shrink(ens, *gates[0]), [p.kinect for p in held])):
            stats.add(joint_errors(rec, pair.mocap), pair.kinect.states)
        assert out.scores[Candidate("ensemble", "mean", 0.5, "closed")][f] == pytest.approx(stats.mean_cm, rel=1e-12)
    # the copies go with the ensemble only: a single predictor chosen trains none
    sel = select_predictor(pairs, cfg, trained=MEMBERS, shrinks=(1.0,), solvers=("closed",), progress=False,
                           tune_energy=False, choose_output=False)
    single = dataclasses.replace(sel, chosen=Candidate("posture", "ard", 1.0, "closed"), members=())
    assert selected_config(cfg, single)[0].smooth_copies == ()
    ens = dataclasses.replace(sel, chosen=Candidate(*ENSEMBLE, 1.0, "closed"), members=MEMBERS)
    assert selected_config(cfg, ens)[0].smooth_copies == (SCALE,)


def test_train_smooth_copies_on_the_command_line(tmp_path, capsys) -> None:
    for p in _pairs(3, frames=60):
        write_pair(tmp_path / "pairs", p.name, p.kinect, p.mocap)
    assert main(["train", str(tmp_path / "pairs"), "-o", str(tmp_path / "m.npz"), "--select", "none",
                 "--inducing", "16", "--fit-frames", "200", "--max-iter", "15", "--smooth-copies", "-q"]) == 0
    model = load_model(tmp_path / "m.npz")
    assert len(model.ensemble) == 2
    assert model.summary["train"]["smooth_copies"] == [list(c) for c in SMOOTH_COPIES]
    assert any(g is not None and g.gate_scale < 1 for g in model.members[0].gps)


def test_info_says_which_members_are_copies(tmp_path, capsys) -> None:
    pairs = _pairs(3, frames=60)
    model = train_model(pairs, dataclasses.replace(SMALL, ensemble=MEMBERS, smooth_copies=(SCALE,)), progress=False)
    save_model(model, tmp_path / "m.npz")
    assert main(["info", str(tmp_path / "m.npz")]) == 0
    out = capsys.readouterr().out
    assert "ensemble of 4 (mean of neighbours/iso + posture/ard + neighbours/iso + posture/ard), the last 2 smooth " \
           "copies of the first 2 (t1 x 0.0625, noise x 4)" in out


def test_a_copy_gates_on_its_own_variance_read_on_the_fitted_scale(tmp_path) -> None:
    """Each copy's GP gets the gate_scale that makes its median relative variance over the
    training inputs the fitted GP's (a copy already less sure than the fitted GP keeps its own,
    scale 1); the gate then falls where the copy's variance rises, and the scale survives the
    model file (and reaches the Rust core, whose gate it changes)."""
    from kinect_recon.method.engine import _gp
    from kinect_recon.method.train import GATE_MATCH_ROWS, build_training_set, matched_gate_scale

    pairs = _pairs(3, frames=60)
    model = train_model(pairs, dataclasses.replace(SMALL, smooth_copies=(SCALE,)), progress=False)
    ts = build_training_set(pairs, SMALL)
    checked = 0
    for j, (fitted, copy) in enumerate(zip(model.gps, model.members[0].gps)):
        if fitted is None:
            continue
        assert fitted.gate_scale == 1.0 and 0 < copy.gate_scale <= 1
        assert copy.gate_scale == matched_gate_scale(copy, fitted, ts.inputs[j])
        X = ts.inputs[j]
        rows = X[np.linspace(0, len(X) - 1, min(len(X), GATE_MATCH_ROWS)).astype(int)]
        r_copy = np.median(copy.relative_variance(copy.predict(rows)[1]))
        r_fit = np.median(fitted.relative_variance(fitted.predict(rows)[1]))
        if copy.gate_scale < 1:
            assert r_copy / copy.gate_scale == pytest.approx(r_fit, rel=1e-9)
            checked += 1
        else:
            assert r_copy >= r_fit
    assert checked
    # with a fallback, the copy's gate reads r / gate_scale, in the reference and in Rust
    j = next(j for j, g in enumerate(model.members[0].gps) if g is not None and g.gate_scale < 1)
    gp = dataclasses.replace(model.members[0].gps[j], shrink=2.0)
    x = ts.inputs[j][len(ts.inputs[j]) // 2][None] + 0.01      # near the data
    latent = gp.predict(x)[1]
    assert gp.gate(latent)[0] == pytest.approx(max(0.0, 1 - gp.relative_variance(latent)[0] / gp.gate_scale) ** 2)
    assert gp.gate(latent)[0] < dataclasses.replace(gp, gate_scale=1.0).gate(latent)[0]
    np.testing.assert_allclose(_gp(gp).predict(x)[0], gp.predict(x)[0], atol=1e-10)
    save_model(model, tmp_path / "m.npz")
    back = load_model(tmp_path / "m.npz")
    assert [g.gate_scale for g in back.members[0].gps if g is not None] == \
           [g.gate_scale for g in model.members[0].gps if g is not None]


@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5, math.nan])
def test_a_bad_gate_scale_is_refused(bad) -> None:
    from kinect_recon.errors import ModelError

    pairs = _pairs(2, frames=60)
    gp = next(g for g in train_model(pairs, SMALL, progress=False).gps if g is not None)
    with pytest.raises(ModelError, match="gate_scale"):
        dataclasses.replace(gp, gate_scale=bad)
