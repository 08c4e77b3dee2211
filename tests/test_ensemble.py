"""The ensemble (``Model.members``, the selection's ``ensemble`` candidate): a model whose
reconstruction is the mean of its models' reconstructions, in both engines, through the model
file, the gates and the selection."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon.errors import FormatError, ModelError  # noqa: E402
from kinect_recon.method.engine import (Reconstructor, reconstruct_recording, run_many, run_many_settings,  # noqa: E402
                                        run_many_variants)
from kinect_recon.method.model import load_model, save_model  # noqa: E402
from kinect_recon.method.train import PASS_THROUGH, TrainConfig, train_model  # noqa: E402
from kinect_recon.options import EnergyConfig  # noqa: E402
from kinect_recon.selection.select import (ENSEMBLE, Candidate, candidate_order, select_predictor,  # noqa: E402
                                           selected_config, with_gates, with_shrink)

SMALL = TrainConfig(inducing=16, fit_frames=200, max_iter=15)
MEMBERS = (("neighbours", "iso"), ("posture", "ard"))


def _pairs(n: int = 4, frames: int = 90):
    return [synthetic_pair(f"take{i}_{'ab'[i % 2]}", i, frames=frames) for i in range(n)]


@pytest.fixture(scope="module")
def ensemble():
    pairs = _pairs()
    model = train_model(pairs, dataclasses.replace(SMALL, ensemble=MEMBERS, shrink=2.0), progress=False)
    return model, pairs


def _single(model, member):
    """One model of the ensemble on its own, with the ensemble's energy settings."""
    return dataclasses.replace(member, members=(), energy=model.energy)


def test_an_ensemble_is_the_mean_of_its_models_in_both_engines(ensemble) -> None:
    model, pairs = ensemble
    assert len(model.ensemble) == 2 and model.inputs == "neighbours" and model.members[0].inputs == "posture"
    assert "ensemble of 2" in model.describe()
    seq = pairs[1].kinect
    rust = reconstruct_recording(model, seq)
    parts = [reconstruct_recording(_single(model, m), seq) for m in model.ensemble]
    assert np.max(np.abs(parts[0] - parts[1])) > 1e-3          # the models differ: the mean is not either
    np.testing.assert_allclose(rust, np.mean(parts, axis=0), atol=1e-12)
    np.testing.assert_allclose(reconstruct_recording(model, seq, engine="reference"), rust, atol=1e-8)
    np.testing.assert_allclose(run_many(model, [seq])[0], rust, atol=1e-12)
    rec = Reconstructor(model)
    stepped = np.array([rec.step(seq.positions[t], seq.states[t], seq.time[t]) for t in range(seq.n_frames)])
    np.testing.assert_allclose(stepped, rust, atol=1e-12)
    rec.reset()                                                 # every model of the ensemble forgets the user
    np.testing.assert_allclose(rec.run(seq.positions, seq.states, seq.time), rust, atol=1e-12)


def test_run_many_settings_equals_run_many_of_each_setting(ensemble) -> None:
    """The energy search's shortcut: the body frames and GP predictions made once for many
    settings give every setting's run_many bit for bit, an ensemble's mean included; settings
    it cannot share (the skeleton fit, another max_gap) run on their own, in their place."""
    model, pairs = ensemble
    seqs = [p.kinect for p in pairs[:3]]
    settings = [{}, {"w_temporal": 5.0, "w_continuity": 3.0, "w_reliability": 0.0},
                {"skeleton_fit": True}, {"w_temporal": 0.0}, {"max_gap": 0.01},
                {"solver": "gauss-newton", "w_bone": 1.0, "gn_iterations": 2}]
    got = run_many_settings(model, seqs, settings)
    assert len(got) == len(settings)
    for opts, outs in zip(settings, got):
        want = run_many(model, seqs, **opts)
        assert len(outs) == len(seqs)
        for a, b in zip(outs, want):
            np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(got[0][0] - got[1][0])) > 1e-4        # the settings do differ
    assert run_many_settings(model, seqs, []) == []


def test_run_many_variants_equals_run_many_of_each_gated_model(ensemble) -> None:
    """The gate scoring's shortcut: models that differ only in their fallbacks (and the joints
    they leave uncorrected) share the raw GP predictions; each still gives run_many's bits."""
    model, pairs = ensemble
    seqs = [p.kinect for p in pairs[:2]]
    gates = [(0.0, 1.0, 1.0), (2.0, 1.0, 1.0), (0.5, 0.25, 2.0), PASS_THROUGH, (2.0, 1.0, 1.0)]
    models = [with_shrink(model, *g) for g in gates]
    settings = [{}, {}, {"w_temporal": 5.0}, {}, {"solver": "gauss-newton", "coupled_inputs": True}]
    got = run_many_variants(models, seqs, settings)
    for m, opts, outs in zip(models, settings, got):
        for a, b in zip(outs, run_many(m, seqs, **opts)):
            np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(got[0][0] - got[1][0])) > 1e-6        # the gates do differ
    other = train_model(_pairs(3), dataclasses.replace(SMALL, ensemble=MEMBERS, seed=5), progress=False)
    with pytest.raises(FormatError, match="one model"):
        run_many_variants([model, other], seqs, [{}, {}])
    with pytest.raises(ValueError, match="one option dict per model"):
        run_many_variants([model], seqs, [{}, {}])


def test_iter_many_variants_in_groups_the_memory_bound_sets_gives_run_many_of_each(ensemble, monkeypatch) -> None:
    """Variants are reconstructed in groups as large as VARIANT_BYTES holds (at least
    VARIANTS_AT_ONCE): whatever the groups, every variant is run_many's, in order."""
    from kinect_recon.method import engine

    model, pairs = ensemble
    seqs = [p.kinect for p in pairs[:2]]
    gates = [(s, 1.0, 1.0) for s in (0.25, 0.5, 1.0, 2.0, 4.0)] + [PASS_THROUGH, (1.0, 0.5, 2.0)]
    models = [with_shrink(model, *g) for g in gates]
    settings = [{"w_temporal": w} for w in (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 0.2)]
    per_variant = 8 * sum(s.positions.size for s in seqs) * 2          # an ensemble: sum and member
    monkeypatch.setattr(engine, "VARIANT_BYTES", 3 * per_variant)
    assert engine.variants_at_once(seqs, len(model.ensemble)) == max(engine.VARIANTS_AT_ONCE, 3)
    monkeypatch.setattr(engine, "VARIANTS_AT_ONCE", 2)
    assert engine.variants_at_once(seqs, len(model.ensemble)) == 3
    assert engine.variants_at_once(seqs, 1) == 6                         # one model: no running sum
    got = list(engine.iter_many_variants(models, seqs, settings))         # groups of 3, 3, 1
    assert len(got) == len(models)
    for m, opts, outs in zip(models, settings, got):
        for a, b in zip(outs, run_many(m, seqs, **opts)):
            np.testing.assert_array_equal(a, b)


def test_an_ensemble_survives_the_model_file(ensemble, tmp_path) -> None:
    model, pairs = ensemble
    save_model(model, tmp_path / "e.npz")
    back = load_model(tmp_path / "e.npz")
    assert [m.inputs for m in back.ensemble] == ["neighbours", "posture"]
    seq = pairs[0].kinect
    np.testing.assert_array_equal(reconstruct_recording(back, seq), reconstruct_recording(model, seq))


def test_gates_reach_every_model_of_an_ensemble(ensemble) -> None:
    model, _ = ensemble
    name = model.skeleton.joints[4]
    gated = with_gates(model, {name: PASS_THROUGH})
    assert all(name in m.passthrough for m in gated.ensemble)
    assert all(math.isinf(gp.shrink) for m in with_shrink(model, math.inf).ensemble for gp in m.gps if gp is not None)


def test_members_must_match_the_ensemble(ensemble) -> None:
    model, _ = ensemble
    with pytest.raises(ModelError, match="members of its own"):
        dataclasses.replace(model, members=(model,))
    with pytest.raises(ModelError, match="passes other joints through"):
        dataclasses.replace(model, members=(dataclasses.replace(model.members[0],
                                                                passthrough=(model.skeleton.joints[3],)),))


def test_the_selection_scores_the_ensemble_and_trains_what_it_chose() -> None:
    pairs = _pairs(4, frames=60)
    sel = select_predictor(pairs, SMALL, trained=MEMBERS, shrinks=(1.0,), solvers=("closed",), progress=False,
                           tune_energy=False, choose_output=False)
    rows = {r["label"]: r for r in sel.table}
    assert "ensemble/shrink 1/closed" in rows and len(rows["ensemble/shrink 1/closed"]["folds_cm"]) == 3
    # the ensemble is the most complex candidate: it wins ties with none
    ens = Candidate(*ENSEMBLE, 1.0, "closed")
    assert max([ens, Candidate("posture", "ard", 1.0, "closed")], key=candidate_order) == ens
    chosen = dataclasses.replace(sel, chosen=ens, members=MEMBERS)
    cfg, _ = selected_config(SMALL, chosen)
    assert cfg.ensemble == MEMBERS and (cfg.inputs, cfg.kernel) == MEMBERS[0]
    assert "ensemble" in chosen.format() and chosen.summary()["ensemble"] == [list(m) for m in MEMBERS]
    single = select_predictor(pairs, SMALL, trained=MEMBERS, shrinks=(1.0,), solvers=("closed",), progress=False,
                              tune_energy=False, choose_output=False, ensemble=False)
    assert not any(r["inputs"] == "ensemble" for r in single.table)


def test_the_retargeted_recordings_kept_per_pair_give_the_training_set_a_fresh_pair_gives() -> None:
    """Models trained on the same pairs (the candidates of a fold) reuse each pair's retargeted
    recording; a pair whose data changed, or another reference, computes it anew."""
    from kinect_recon.method.train import build_training_set

    cfg = dataclasses.replace(SMALL, inputs="posture")
    pairs = _pairs(3, frames=60)
    first = build_training_set(pairs, cfg)
    assert all(len(p.cache["retargeted"]) == 1 for p in pairs)
    again = build_training_set(pairs, dataclasses.replace(cfg, inputs="neighbours"))
    fresh = build_training_set(_pairs(3, frames=60), dataclasses.replace(cfg, inputs="neighbours"))
    assert all(len(p.cache["retargeted"]) == 1 for p in pairs)          # a hit, not a new entry
    for a, b in zip(again.inputs + again.targets, fresh.inputs + fresh.targets):
        np.testing.assert_array_equal(a, b)
    assert first.inputs[0].shape[1] > again.inputs[0].shape[1]
    # other data in a pair: recomputed (its old entry left behind), as for a fresh pair
    pairs[1].kinect.positions[5:9] += 0.03
    changed = build_training_set(pairs, cfg)
    moved = [dataclasses.replace(p, cache={}) for p in pairs]
    for a, b in zip(changed.inputs + changed.targets, build_training_set(moved, cfg).inputs
                    + build_training_set(moved, cfg).targets):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(changed.inputs[0], first.inputs[0])
    # another reference (the training set of other pairs): a second entry, and the same arrays
    # as a pair that never saw the first reference
    ref = (fresh.ref_lengths * 1.1, fresh.ref_pose * 1.1)
    other = build_training_set(pairs, cfg, reference=ref)
    assert len(pairs[0].cache["retargeted"]) == 2
    for a, b in zip(other.inputs, build_training_set([dataclasses.replace(p, cache={}) for p in pairs], cfg,
                                                     reference=ref).inputs):
        np.testing.assert_array_equal(a, b)


def test_the_ensemble_scored_from_its_members_runs_is_the_ensemble_run() -> None:
    """On the primary folds the ensemble's reconstructions are the mean of its members' (scored
    just before it on the same gates), not a run of its own: the scores are those of running it."""
    from kinect_recon.evaluation.evaluate import ErrorStats, joint_errors
    from kinect_recon.selection.select import _fold_scores, grouped_folds

    pairs = _pairs(4, frames=70)
    split = grouped_folds(pairs, [p.name for p in pairs], 2, 0)
    joints = pairs[0].kinect.skeleton.joints
    gates = [(0.5, 1.0, 1.0), (2.0, 0.5, 2.0), PASS_THROUGH]
    out = _fold_scores(split, {id(p): p.name for p in pairs}, SMALL, EnergyConfig(), (*MEMBERS, ENSEMBLE), gates,
                       ("closed",), 200, joints, None)
    for f, (_, held) in enumerate(split):
        ens = out.models[ENSEMBLE][f]
        assert len(ens.ensemble) == len(MEMBERS)
        for g in gates:
            stats = ErrorStats(joints)
            for pair, rec in zip(held, run_many(with_shrink(ens, *g), [p.kinect for p in held])):
                stats.add(joint_errors(rec, pair.mocap), pair.kinect.states)
            assert out.scores[Candidate("ensemble", "mean", *g[:1], "closed", *g[1:])][f] == stats.mean_cm
