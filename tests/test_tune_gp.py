"""``train --tune`` stage 1: GP length-scale / noise scales (and input mode) by cross-validation."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon.errors import KinectReconError  # noqa: E402
from kinect_recon.method.train import (TrainConfig, build_training_set, rescaled_model,  # noqa: E402
                                      rescaled_models, train_model)
from kinect_recon.selection.tune import cross_validate, cross_validate_training, tune_and_train  # noqa: E402

CONFIG = TrainConfig(inducing=12, fit_frames=150, max_iter=5)


def _pairs(n: int = 4) -> list:
    return [synthetic_pair(f"p{i}", i, frames=100) for i in range(n)]


def test_scales_multiply_the_fitted_hyper_parameters_and_rescaling_matches_training() -> None:
    pairs = _pairs(2)
    plain = train_model(pairs, CONFIG, progress=False)
    scaled_cfg = dataclasses.replace(CONFIG, t1_scale=2.0, noise_scale=4.0)
    scaled = train_model(pairs, scaled_cfg, progress=False)
    rebuilt = rescaled_model(plain, build_training_set(pairs, CONFIG), CONFIG, 2.0, 4.0)
    for a, b, c in zip(plain.gps, scaled.gps, rebuilt.gps):
        if a is None:
            assert b is None and c is None
            continue
        assert b.t1 == pytest.approx(2.0 * a.t1) and 1 / b.beta == pytest.approx(4.0 / a.beta)
        # The same fit. Two fits of the same data can differ in the last bits: run alone (not
        # in the suite) t0 came out 1.314785251449977e-4 against ...50206e-4, and the
        # posterior's solve turned that into 1e-9 of alpha. The tolerances allow that much.
        assert b.t0 == pytest.approx(a.t0, rel=1e-13) and b.t2 == pytest.approx(a.t2, rel=1e-13)
        # The cheap rebuild the cross-validation scores is the model training would give.
        np.testing.assert_allclose(c.alpha, b.alpha, rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(c.W, b.W, rtol=1e-7, atol=1e-8 * np.abs(b.W).max())
    # Unit scales change nothing at all.
    same = rescaled_model(plain, build_training_set(pairs, CONFIG), CONFIG, 1.0, 1.0)
    for a, c in zip(plain.gps, same.gps):
        if a is not None:
            np.testing.assert_array_equal(a.alpha, c.alpha)
    assert scaled.summary["train"]["t1_scale"] == 2.0


def test_rescaled_models_rescale_every_member_of_an_ensemble_and_keep_the_fit_at_unit_scales() -> None:
    pairs = _pairs(2)
    cfg = dataclasses.replace(CONFIG, ensemble=(("neighbours", "iso"), ("extended", "iso")))
    model = train_model(pairs, cfg, progress=False)
    same, scaled = rescaled_models(model, pairs, cfg, [(1.0, 1.0), (2.0, 4.0)])
    assert same is model and len(scaled.ensemble) == 2
    for member, got, (inputs, kernel) in zip(model.ensemble, scaled.ensemble, cfg.ensemble):
        part = dataclasses.replace(cfg, inputs=inputs, kernel=kernel, ensemble=())
        want = rescaled_model(member, build_training_set(pairs, part), part, 2.0, 4.0)
        for a, b in zip(got.gps, want.gps):
            assert (a is None) == (b is None)
            if a is not None:
                np.testing.assert_array_equal(a.alpha, b.alpha)
                assert a.t1 == b.t1 and a.beta == b.beta
    # A config that does not describe the model is refused, not silently mixed up.
    with pytest.raises(KinectReconError, match="members"):
        rescaled_models(model, pairs, CONFIG, [(2.0, 1.0)])


def test_a_training_set_on_another_reference_keeps_the_offsets_and_records_the_scales() -> None:
    pairs = _pairs(3)
    train = build_training_set(pairs[:2], CONFIG)
    for j in range(train.skeleton.n_joints):
        if len(train.targets[j]):                                  # rows in pair order, both pairs
            assert set(np.unique(train.recordings[j])) == {0, 1}
            assert np.all(np.diff(train.recordings[j]) >= 0)
    own = build_training_set(pairs[2:], CONFIG)
    held = build_training_set(pairs[2:], CONFIG, reference=(train.ref_lengths, train.ref_pose))
    np.testing.assert_array_equal(held.ref_lengths, train.ref_lengths)
    assert not np.allclose(own.ref_lengths, train.ref_lengths)
    same = build_training_set(pairs[2:], CONFIG, reference=(own.ref_lengths, own.ref_pose))
    for j in range(own.skeleton.n_joints):
        assert own.scales[j].shape == own.recordings[j].shape == (len(own.targets[j]),)
        assert set(np.unique(own.recordings[j])) <= {0}            # one pair: every row is pair 0
        np.testing.assert_array_equal(same.inputs[j], own.inputs[j])
        np.testing.assert_array_equal(same.targets[j], own.targets[j])
        # The offsets in metres are the recording's whatever the reference; only s and the inputs move.
        np.testing.assert_allclose(held.targets[j] * held.scales[j][:, None],
                                   own.targets[j] * own.scales[j][:, None], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf"), float("nan")])
def test_scales_must_be_positive(bad: float) -> None:
    with pytest.raises(KinectReconError, match="t1_scale"):
        TrainConfig(t1_scale=bad)


def test_stage_one_chooses_the_lowest_cross_validated_error_and_keeps_its_fold_models() -> None:
    pairs = _pairs()
    grid = {"t1_scale": (1.0, 4.0, 64.0), "noise_scale": (1.0, 16.0)}
    chosen, table, models = cross_validate_training(pairs, CONFIG, grid, modes=("neighbours", "extended"),
                                                    folds=2, progress=False)
    assert [(r["inputs"], r["t1_scale"], r["noise_scale"]) for r in table] == [
        (m, a, b) for m in ("neighbours", "extended") for b in (1.0, 16.0) for a in (1.0, 4.0, 64.0)]
    errors = [r["heldout_error_cm"] for r in table]
    assert len(set(errors)) > 1                    # the scales do change the held-out error
    row = table[int(np.argmin(errors))]
    assert errors.count(row["heldout_error_cm"]) == 1
    assert (chosen.inputs, chosen.t1_scale, chosen.noise_scale) == (row["inputs"], row["t1_scale"],
                                                                     row["noise_scale"])
    # Stage 2 on the returned fold models scores exactly what stage 1 measured for the choice.
    _, energy_table = cross_validate(pairs, chosen, grid={"w_temporal": (0.2,), "w_reliability": (0.2,)},
                                     folds=2, progress=False, models=models)
    assert energy_table[0]["heldout_error_cm"] == pytest.approx(row["heldout_error_cm"], rel=1e-12)


def test_tuned_model_records_both_stages_and_trains_with_the_choice() -> None:
    pairs = _pairs(3)
    model = tune_and_train(pairs, CONFIG, progress=False, hyper_grid={"t1_scale": (1.0, 4.0), "noise_scale": (1.0,)})
    gp = model.summary["tuning"]["gp"]
    assert len(gp["table"]) == 2 and gp["grid"]["inputs"] == ["neighbours"]
    assert model.summary["train"]["t1_scale"] == gp["chosen"]["t1_scale"]
    assert model.summary["train"]["inputs"] == model.inputs == gp["chosen"]["inputs"]
    assert "chosen" in model.summary["tuning"] and "table" in model.summary["tuning"]


def test_ties_go_to_the_scales_nearest_the_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    import kinect_recon.selection.tune as tune

    # Every candidate scores the same: the choice must be the unscaled fit, wherever it is in the grid.
    monkeypatch.setattr(tune, "score_candidates", lambda models, held, cands: [(_Stats(5.0), _Stats(1.0), 1.0) for _ in cands])
    chosen, table, _ = cross_validate_training(_pairs(2), CONFIG, {"t1_scale": (0.5, 4.0, 1.0), "noise_scale": (16.0, 1.0)},
                                               folds=2, progress=False)
    assert len({r["heldout_error_cm"] for r in table}) == 1
    assert (chosen.t1_scale, chosen.noise_scale) == (1.0, 1.0)


class _Stats:
    def __init__(self, value: float) -> None:
        self.mean_cm = self.jitter = value


def test_cli_tune_gp_records_the_scales_in_the_model_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    import kinect_recon.selection.tune as tune
    from kinect_recon.cli import main
    from kinect_recon.io import write_pair
    from kinect_recon.method.model import load_model

    for pair in _pairs(3):
        write_pair(tmp_path / "pairs", pair.name, pair.kinect, pair.mocap)
    small = {"t1_scale": (1.0, 4.0), "noise_scale": (1.0,)}
    monkeypatch.setattr(tune, "HYPER_GRID", small)
    monkeypatch.setattr(tune, "GRID", {"w_temporal": (0.2,), "w_reliability": (0.2,)})
    args = ["train", str(tmp_path / "pairs"), "-o", str(tmp_path / "m.npz"), "--inducing", "12",
            "--fit-frames", "150", "--max-iter", "5", "--select", "none"]
    assert main([*args, "--tune-gp"]) == 0
    assert "tuned GP scales:" in capsys.readouterr().out
    gp = load_model(tmp_path / "m.npz").summary["tuning"]["gp"]
    assert gp["grid"]["t1_scale"] == [1.0, 4.0] and len(gp["table"]) == 2
    # Plain --tune keeps the marginal-likelihood fit: one stage-1 row, unit scales.
    assert main([*args, "--tune", "-q"]) == 0
    model = load_model(tmp_path / "m.npz")
    assert len(model.summary["tuning"]["gp"]["table"]) == 1
    assert model.summary["train"]["t1_scale"] == model.summary["train"]["noise_scale"] == 1.0


def test_cli_tune_gp_with_the_selection_chooses_the_scales_on_its_folds(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """``train --tune-gp`` (``--select auto``): the selection scores the GP scales first, on its
    own folds; the model file records the table and trains with the chosen scale; without the
    flag, one unit scale and no table."""
    import kinect_recon.selection.select as select
    from kinect_recon.cli import main
    from kinect_recon.io import write_pair
    from kinect_recon.method.model import load_model

    for pair in _pairs(3):
        write_pair(tmp_path / "pairs", pair.name, pair.kinect, pair.mocap)
    monkeypatch.setattr(select, "GP_SCALES", ((1.0, 1.0), (2.0 ** -9, 4.0)))
    args = ["train", str(tmp_path / "pairs"), "-o", str(tmp_path / "m.npz"), "--inducing", "12",
            "--fit-frames", "150", "--max-iter", "5"]
    assert main([*args, "--tune-gp"]) == 0
    out = capsys.readouterr().out
    assert "GP scales (t1 x, noise x" in out and "tuned GP scales:" in out
    model = load_model(tmp_path / "m.npz")
    scales = model.summary["selection"]["gp_scales"]
    assert [(r["t1_scale"], r["noise_scale"]) for r in scales["table"]] == [(1.0, 1.0), (2.0 ** -9, 4.0)]
    chosen = scales["chosen"]
    assert (model.summary["train"]["t1_scale"], model.summary["train"]["noise_scale"]) == \
        (chosen["t1_scale"], chosen["noise_scale"])
    assert "tuning" not in model.summary          # the selection's folds, not tune_and_train's
    assert main([*args, "-q"]) == 0
    plain = load_model(tmp_path / "m.npz")
    assert plain.summary["selection"]["gp_scales"]["table"] == []
    assert plain.summary["train"]["t1_scale"] == plain.summary["train"]["noise_scale"] == 1.0
