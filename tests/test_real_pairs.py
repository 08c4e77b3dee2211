"""The whole method on real pairs (KERAAL, Kinect v2 + Vicon): the kinect_v2 joint set, ground
truth missing for most joints, no tracking states."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from keraal_pairs import TARGETS, keraal_pairs  # noqa: E402

from kinect_recon.evaluation.evaluate import evaluate_methods  # noqa: E402
from kinect_recon.io import load_pairs, write_pair  # noqa: E402
from kinect_recon.evaluation.methods import make_method  # noqa: E402
from kinect_recon.reference.reconstructor import Reconstructor, carried_corrections  # noqa: E402
from kinect_recon.skeletons import KINECT_V2  # noqa: E402
from kinect_recon.method.train import TrainConfig, train_model  # noqa: E402


@pytest.fixture(scope="module")
def real(request):
    shared = Path(__file__).resolve().parents[2] / "shared" / "data"
    if not (shared / "keraal").is_dir():
        pytest.skip(f"KERAAL data not found under {shared}")
    pairs = keraal_pairs(shared)
    train = [p for p in pairs if not p.name.endswith("C-2")]
    test = [p for p in pairs if p.name.endswith("C-2")]
    model = train_model(train, TrainConfig(inducing=32, fit_frames=500, max_iter=40), progress=False)
    return train, test, model


def test_real_pairs_round_trip_through_the_folder_format(real, tmp_path: Path) -> None:
    train, _, _ = real
    write_pair(tmp_path, train[0].name, train[0].kinect, train[0].mocap)
    (back,) = load_pairs(tmp_path)
    assert back.kinect.skeleton is KINECT_V2
    np.testing.assert_array_equal(back.mocap.states, train[0].mocap.states)


def test_only_joints_with_ground_truth_get_a_gp(real) -> None:
    _, _, model = real
    with_gp = {KINECT_V2.joints[j] for j, gp in enumerate(model.gps) if gp is not None}
    assert with_gp == set(TARGETS.values())


def test_held_out_repetitions_are_corrected_and_finite(real) -> None:
    _, test, model = real
    methods = {"raw": make_method("raw", model), "gp": make_method("gp", model, engine="reference")}
    overall, _ = evaluate_methods(test, methods)
    assert set(overall["gp"].per_joint_cm()) == set(TARGETS.values())   # errors only where truth is
    assert overall["gp"].mean_cm < 0.8 * overall["raw"].mean_cm
    for pair in test:
        out = Reconstructor(model, solver="gauss-newton", w_bone=0.1).run(
            pair.kinect.positions, pair.kinect.states, pair.kinect.time)
        assert np.all(np.isfinite(out))
        # joints without ground truth move by their neighbours' carried corrections, and the
        # energy (with the bone term) moves them little beyond that
        no_truth, truth, A = carried_corrections(KINECT_V2, [gp is not None for gp in model.gps])
        assert sorted(no_truth) == [j for j in range(25) if KINECT_V2.joints[j] not in TARGETS.values()]
        X = pair.kinect.positions
        carried = np.einsum("ng,tgd->tnd", A, out[:, truth] - X[:, truth])
        assert np.median(np.linalg.norm(carried, axis=2)) > 0.02          # they were moved
        assert np.median(np.linalg.norm(out[:, no_truth] - X[:, no_truth] - carried, axis=2)) < 0.05
