"""Joints without a GP (16 of KERAAL's 25 Kinect joints have no ground truth; UI-PRMD's Kinect
has no hands): the carried corrections of their neighbours with one, in the output
(``reference.reconstructor.carried_corrections``, ``gpcore::Model::carried_corrections``).

The data are the small SIMULATED stick figures of ``tests/synthetic.py``.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon.io import Pair  # noqa: E402
from kinect_recon.method.engine import Reconstructor  # noqa: E402
from kinect_recon.method.skeleton_fit import bone_lengths  # noqa: E402
from kinect_recon.method.train import TrainConfig, train_model  # noqa: E402
from kinect_recon.reference.reconstructor import Reconstructor as Reference, carried_corrections  # noqa: E402

SMALL = TrainConfig(inducing=16, fit_frames=200, max_iter=15)
UNTARGETED = (5, 6, 15)        # kinect_v1 ElbowLeft, WristLeft, FootLeft: no ground truth
SHOULDER, HAND, ANKLE = 4, 7, 14


def _untargeted(n: int = 4, frames: int = 90) -> list[Pair]:
    """Pairs whose ground truth never gives the joints UNTARGETED (as KERAAL's ART targets)."""
    out = []
    for i in range(n):
        p = synthetic_pair(f"r{i}", i, frames=frames)
        p.mocap.states[:, UNTARGETED] = 0
        p.mocap.positions[:, UNTARGETED] = np.nan
        out.append(p)
    return out


@pytest.fixture(scope="module")
def model():
    return train_model(_untargeted(), SMALL, progress=False)


def test_carried_weights_interpolate_along_the_bones(model) -> None:
    assert [j for j, gp in enumerate(model.gps) if gp is None] == list(UNTARGETED)
    assert model.absent == ()
    has = [gp is not None for gp in model.gps]
    carried, carriers, A = carried_corrections(model.skeleton, has)
    assert carried.tolist() == list(UNTARGETED)
    w = {int(j): dict(zip(carriers.tolist(), row)) for j, row in zip(carried, A)}
    # ShoulderLeft - ElbowLeft - WristLeft - HandLeft: a mix by how many bones away each is.
    assert w[5][SHOULDER] == pytest.approx(2 / 3) and w[5][HAND] == pytest.approx(1 / 3)
    assert w[6][SHOULDER] == pytest.approx(1 / 3) and w[6][HAND] == pytest.approx(2 / 3)
    # An end joint: its neighbour's correction, nothing else.
    assert w[15][ANKLE] == pytest.approx(1.0)
    np.testing.assert_allclose(A.sum(axis=1), 1.0, atol=1e-8)   # a common shift is carried whole
    # A GP for every joint: nothing carried.
    assert carried_corrections(model.skeleton, [True] * 20)[0].size == 0


def test_both_engines_carry_alike(model) -> None:
    test = synthetic_pair("t", 40, frames=60).kinect
    states = test.states.copy()
    states[np.random.default_rng(1).random(states.shape) < 0.05] = 0     # lost joints too
    states[30] = 0                              # a frame with nothing tracked: the last output held
    rust = Reconstructor(model).run(test.positions, states, test.time)
    ref = Reference(model).run(test.positions, states, test.time)
    np.testing.assert_allclose(rust, ref, atol=1e-8)
    np.testing.assert_array_equal(rust[30], rust[29])        # carried joints included


def test_the_carry_moves_only_the_untargeted_joints_by_their_neighbours_corrections(model) -> None:
    """Against the same reconstructor with nothing carried: the corrected joints are the same
    in every frame, and each untargeted joint moved by exactly its weights times the corrected
    joints' final corrections (so nothing carried reached the history)."""
    test = synthetic_pair("t", 41, frames=60).kinect
    carried = Reference(model).run(test.positions, test.states, test.time)
    plain = Reference(model)
    plain._carried = np.zeros(0, dtype=np.int64)
    free = plain.run(test.positions, test.states, test.time)
    rec = Reference(model)
    N, G, A = rec._carried, rec._carriers, rec._carry
    np.testing.assert_allclose(carried[:, G], free[:, G], atol=1e-12)
    want = free[:, N] + np.einsum("ng,tgd->tnd", A, free[:, G] - test.positions[:, G])
    np.testing.assert_allclose(carried[:, N], want, atol=1e-9)
    assert np.abs(carried[:, N] - free[:, N]).max() > 0.005      # it did move them


def test_the_carry_keeps_the_bones_to_the_corrected_joints_from_stretching(model) -> None:
    """The wrist-hand and ankle-foot bones of the output vary less with the carried corrections
    than with the untargeted joints left where the sensor put them."""
    test = synthetic_pair("t", 42, frames=90).kinect
    carried = Reconstructor(model).run(test.positions, test.states, test.time)
    plain = Reference(model)
    plain._carried = np.zeros(0, dtype=np.int64)
    free = plain.run(test.positions, test.states, test.time)
    bones = model.skeleton.bones
    for child in (HAND, 15):                      # WristLeft -> HandLeft, AnkleLeft -> FootLeft
        b = [k for k, (p, c) in enumerate(bones) if c == child][0]
        sd_carried = bone_lengths(model.skeleton, carried)[:, b].std()
        sd_free = bone_lengths(model.skeleton, free)[:, b].std()
        assert sd_carried < sd_free, (child, sd_carried, sd_free)


def test_an_ensemble_carries_in_every_member(model) -> None:
    """An ensemble's output is the mean of its members', each carried: the carry of the mean."""
    ens = train_model(_untargeted(), dataclasses.replace(SMALL, ensemble=(("neighbours", "iso"), ("neighbours", "ard"))), progress=False)
    assert ens.members
    test = synthetic_pair("t", 43, frames=40).kinect
    rust = Reconstructor(ens).run(test.positions, test.states, test.time)
    ref = Reference(ens).run(test.positions, test.states, test.time)
    np.testing.assert_allclose(rust, ref, atol=1e-8)


def test_the_model_says_which_joints_carry(model) -> None:
    text = model.describe()
    assert "carried along the bones): ElbowLeft, WristLeft, FootLeft" in text



def test_train_and_info_cli_say_which_joints_move_with_their_neighbours(tmp_path, capsys) -> None:
    """End to end: pairs whose ground truth lacks joints train through the command line, which
    says per joint that they have no GP and move with their corrected neighbours."""
    from kinect_recon.cli import main
    from kinect_recon.io import write_pair

    d = tmp_path / "pairs"
    for p in _untargeted(3, frames=50):
        write_pair(d, p.name, p.kinect, p.mocap, comments=["SIMULATED synthetic"])
    out = tmp_path / "m.npz"
    assert main(["train", str(d), "--select", "none", "--inducing", "12", "--fit-frames", "100",
                 "--max-iter", "5", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    rows = [line for line in text.splitlines() if "no ground truth: no GP; moved with its corrected neighbours" in line]
    assert [r.split()[0] for r in rows] == ["ElbowLeft", "WristLeft", "FootLeft"]
    assert main(["info", str(out)]) == 0
    assert "carried along the bones): ElbowLeft, WristLeft, FootLeft" in capsys.readouterr().out
