"""The learned baselines (shen-rf, shum-knn) and the filter tuning of ``train --baselines``.

Data: tests/synthetic.py's SIMULATED pairs (a stick figure with a pose-dependent sensor bias),
trained on some recordings and tested on others.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon.method.normalise import normalise_sequence  # noqa: E402
from kinect_recon.evaluation.baselines.shen_rf import ForestPredictor, ShenRFConfig, export_forest, grow_forest  # noqa: E402
from kinect_recon.evaluation.baselines.shum_knn import local_pca_fit  # noqa: E402
from kinect_recon.evaluation.baselines.tuning import GRIDS, candidates  # noqa: E402
from kinect_recon.errors import KinectReconError, ModelError  # noqa: E402
from kinect_recon.evaluation.evaluate import ErrorStats, joint_errors  # noqa: E402
from kinect_recon.io import Pair, write_pair  # noqa: E402
from kinect_recon.evaluation.methods import METHODS, filter_settings, make_method  # noqa: E402
from kinect_recon.method.model import load_model, save_model  # noqa: E402
from kinect_recon.reference.reconstructor import Reconstructor  # noqa: E402
from kinect_recon.sequence import Sequence  # noqa: E402

ALL = "gp,raw,holt,one-euro,kalman,shen-rf,shum-knn"


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kinect_recon", *args], capture_output=True, text=True)


def with_occlusion(pair: Pair, seed: int) -> Pair:
    """A few not-tracked stretches on the arms, so imputation and reliability are exercised."""
    rng = np.random.default_rng(seed)
    states = pair.kinect.states.copy()
    pos = pair.kinect.positions.copy()
    for j in (6, 7, 10, 11):
        a = int(rng.integers(0, pair.kinect.n_frames - 20))
        states[a:a + 15, j] = 0
        pos[a:a + 15, j] = 0.0                       # the SDK reports zeros for lost joints
    return Pair(pair.name, Sequence(pair.kinect.time, pos, states, pair.kinect.skeleton), pair.mocap)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("learned")
    train_dir, test_dir = root / "train", root / "test"
    for i in range(6):
        p = with_occlusion(synthetic_pair(f"dataset-1_wave_s{i}_001", i), i)
        write_pair(train_dir, p.name, p.kinect, p.mocap)
    for i in range(2):
        p = with_occlusion(synthetic_pair(f"dataset-1_wave_t{i}_001", 50 + i), 50 + i)
        write_pair(test_dir, p.name, p.kinect, p.mocap, ext=".npz")
    model = root / "model.npz"
    res = cli("train", str(train_dir), "-o", str(model), "--inducing", "16", "--fit-frames", "200",
              "--max-iter", "20", "--select", "none", "--baselines")
    assert res.returncode == 0, res.stderr
    plain = root / "plain.npz"
    res_plain = cli("train", str(train_dir), "-o", str(plain), "--inducing", "16", "--fit-frames", "200",
                    "--max-iter", "20", "--select", "none", "-q")
    assert res_plain.returncode == 0, res_plain.stderr
    from kinect_recon.io import load_pairs
    return {"root": root, "train": train_dir, "test": test_dir, "model": model, "plain": plain,
            "stdout": res.stdout, "test_pairs": load_pairs(test_dir)}


# ------------------------------------------------------------------------------------ the forest


def test_numpy_forest_equals_sklearn_predict() -> None:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(600, 12))
    Y = np.column_stack([np.sin(X[:, 0]) + X[:, 1] * X[:, 2], np.tanh(X[:, 3]), X[:, 4] ** 2])
    Y = (Y + 0.05 * rng.normal(size=Y.shape)).astype(np.float32).astype(np.float64)
    forest = grow_forest(X, Y, ShenRFConfig(n_trees=7, max_depth=9, min_samples_leaf=3, seed=4), jobs=1)
    ours = ForestPredictor(export_forest(forest, X, Y))
    Xt = np.vstack([rng.normal(size=(500, 12)), X[:50]])
    Xt[:5, 0] = forest.estimators_[0].tree_.threshold[0]      # exactly on a split threshold
    np.testing.assert_array_equal(ours.apply(Xt), forest.apply(Xt) + ours.roots[None, :])
    np.testing.assert_allclose(ours.predict(Xt), forest.predict(Xt), rtol=0, atol=1e-12)
    assert np.abs(ours.predict(Xt) - forest.predict(Xt)).max() <= 1e-12


def test_export_refuses_targets_not_rounded_to_float32() -> None:
    rng = np.random.default_rng(1)
    X, Y = rng.normal(size=(100, 3)), rng.normal(size=(100, 2))
    forest = grow_forest(X, Y, ShenRFConfig(n_trees=2, max_depth=3))
    with pytest.raises(KinectReconError, match="float32"):
        export_forest(forest, X, Y)


# ------------------------------------------------------------------------- shared normalisation


class _CapturingReconstructor(Reconstructor):
    """The reference Reconstructor, recording the retargeted GP input posture and scale per frame."""

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.seen: list[tuple[np.ndarray, float]] = []

    def _predict(self, F: np.ndarray, scale: float):
        self.seen.append((F.copy(), scale))
        return super()._predict(F, scale)


def test_normalisation_is_the_gp_methods(trained) -> None:
    model = load_model(trained["model"])
    seq = trained["test_pairs"][0].kinect
    rec = _CapturingReconstructor(model)
    rec.run(seq.positions, seq.states, seq.time)
    n = normalise_sequence(seq, model)
    assert n.valid.all() and len(rec.seen) == seq.n_frames
    np.testing.assert_allclose(n.features, np.array([f for f, _ in rec.seen]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(n.scale, [s for _, s in rec.seen], rtol=0, atol=1e-12)


def test_local_fit_reduces_to_the_mean_and_follows_reliable_observations() -> None:
    rng = np.random.default_rng(2)
    nb = rng.normal(size=(4, 6, 9))
    w = np.full((4, 6), 1 / 6)
    obs = nb.mean(1) + nb[:, 0] - nb.mean(1)          # inside the neighbours' span
    mean = local_pca_fit(nb, w, obs, np.ones((4, 9)), float("inf"))
    np.testing.assert_allclose(mean, nb.mean(1), atol=1e-12)
    tight = local_pca_fit(nb, w, obs, np.ones((4, 9)), 1e-4)
    np.testing.assert_allclose(tight, obs, atol=1e-5)
    ignored = local_pca_fit(nb, w, obs, np.zeros((4, 9)), 1e-4)   # nothing reliable: the mean
    np.testing.assert_allclose(ignored, nb.mean(1), atol=1e-12)


# ------------------------------------------------------------------------------ trained models


def _error_cm(fn, pairs, sensed_only: bool = False) -> float:
    """Mean joint error (cm); ``sensed_only``: only where the sensor reports the joint (raw
    passes the zeros of lost joints through, which would make beating it trivial)."""
    stats = ErrorStats(pairs[0].kinect.skeleton.joints)
    for p in pairs:
        out = fn(p.kinect)
        assert out.shape == p.kinect.positions.shape and np.all(np.isfinite(out))
        err = joint_errors(out, p.mocap)
        stats.add(np.where(p.kinect.states > 0, err, np.nan) if sensed_only else err)
    return stats.mean_cm


def test_learned_baselines_beat_raw_on_held_out_pairs(trained) -> None:
    model = load_model(trained["model"])
    test = trained["test_pairs"]
    for sensed_only in (False, True):
        raw = _error_cm(make_method("raw", model), test, sensed_only)
        rf = _error_cm(make_method("shen-rf", model), test, sensed_only)
        knn = _error_cm(make_method("shum-knn", model), test, sensed_only)
        assert rf < raw and knn < raw, (sensed_only, raw, rf, knn)
    assert _error_cm(make_method("shen-rf", model), test) < 0.8 * _error_cm(make_method("raw", model), test)


def test_round_trip_through_the_model_file(trained, tmp_path: Path) -> None:
    model = load_model(trained["model"])
    again = tmp_path / "again.npz"
    save_model(model, again)
    reloaded = load_model(again)
    seq = trained["test_pairs"][1].kinect
    for name in ("shen-rf", "shum-knn"):
        np.testing.assert_array_equal(make_method(name, model)(seq), make_method(name, reloaded)(seq))
    assert reloaded.extras_meta["shum-knn"]["k"] == model.extras_meta["shum-knn"]["k"]
    assert not any(v.dtype == object for v in reloaded.extras.values())


def test_filters_are_tuned_on_the_training_pairs(trained) -> None:
    model = load_model(trained["model"])
    tuning = model.extras_meta["filter_tuning"]
    assert set(model.extras_meta["filters"]) == {"holt", "one-euro", "kalman"}
    for name, row in tuning["filters"].items():
        chosen = model.extras_meta["filters"][name]
        assert chosen == row["chosen"] and filter_settings(name, model) == chosen
        assert chosen == {} or chosen in candidates(GRIDS[name])
        assert row["error_cm"] == min(r["error_cm"] for r in row["table"])
        assert row["error_cm"] <= row["default_error_cm"]
        assert len(row["table"]) == len(candidates(GRIDS[name])) + 1
    # the printed summary names every tuned filter and the learned baselines
    for word in ("shen-rf", "shum-knn", "holt", "one-euro", "kalman"):
        assert word in trained["stdout"]


def test_a_model_without_baselines_says_how_to_get_them(trained) -> None:
    plain = load_model(trained["plain"])
    for name in ("shen-rf", "shum-knn"):
        with pytest.raises(ModelError, match=f"model has no {name} baseline; train with --baselines"):
            make_method(name, plain)
    res = cli("evaluate", str(trained["test"]), "--model", str(trained["plain"]), "--methods", "raw,shen-rf", "-q")
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1] == "error: model has no shen-rf baseline; train with --baselines"
    assert "Traceback" not in res.stderr


def test_cli_evaluates_every_method_and_reconstructs_with_a_learned_one(trained, tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    res = cli("evaluate", str(trained["test"]), "--model", str(trained["model"]), "--methods", ALL,
              "--json", str(out), "-q")
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    assert set(ALL.split(",")) <= set(doc["methods"]) and set(ALL.split(",")) <= set(METHODS)
    for name in ALL.split(","):
        assert np.isfinite(doc["methods"][name]["mean_error_cm"]) and doc["methods"][name]["frames"] == 300
    assert doc["methods"]["shen-rf"]["mean_error_cm"] < doc["methods"]["raw"]["mean_error_cm"]
    fixed = tmp_path / "fixed.csv"
    src = sorted(trained["test"].glob("*.kinect.npz"))[0]
    res = cli("reconstruct", str(src), "-o", str(fixed), "--model", str(trained["model"]), "--method", "shum-knn")
    assert res.returncode == 0, res.stderr
    from kinect_recon.io import read_sequence
    a, b = read_sequence(src), read_sequence(fixed)
    assert b.n_frames == a.n_frames and np.array_equal(a.states, b.states)


def test_normalisation_refuses_another_joint_set_and_takes_an_equal_copy(trained) -> None:
    """A recording of another joint set is a clear ModelError; a model whose skeleton is an
    equal copy (a model unpickled, say) normalises as the original does."""
    import copy

    from kinect_recon.skeletons import KINECT_V2, NITE2

    model = load_model(trained["model"])
    seq = trained["test_pairs"][0].kinect
    other = NITE2 if model.skeleton.name != NITE2.name else KINECT_V2
    T, J = seq.n_frames, other.n_joints
    alien = Sequence(seq.time, np.zeros((T, J, 3)), np.full((T, J), 2, dtype=np.uint8), other)
    with pytest.raises(ModelError, match=f"the model is for {model.skeleton.name}"):
        normalise_sequence(alien, model)
    twin = copy.deepcopy(model)
    assert twin.skeleton is not model.skeleton
    np.testing.assert_array_equal(normalise_sequence(seq, twin).features, normalise_sequence(seq, model).features)
