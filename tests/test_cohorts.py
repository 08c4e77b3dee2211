"""Training on cohorts: joints the sensor never gives (UI-PRMD's Kinect has no hands), folds that
hold out whole people, the fallback calibrated on folds of whole motions.

The data are the small SIMULATED stick figures of ``tests/synthetic.py``.
"""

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
from kinect_recon.method.engine import Reconstructor  # noqa: E402
from kinect_recon.evaluation.evaluate import ErrorStats  # noqa: E402
from kinect_recon.io import Pair, load_pairs, write_pair  # noqa: E402
from kinect_recon.method.model import load_model, save_model  # noqa: E402
from kinect_recon.reference.reconstructor import Reconstructor as Reference  # noqa: E402
from kinect_recon.selection.select import (Candidate, _calibrate_joints, _FoldScores, auto_group,  # noqa: E402
                                 fallback_keys, group_keys, grouped_folds, posture_clusters,
                                 select_predictor)
from kinect_recon.method.train import PASS_THROUGH, TrainConfig, absent_joints, train_model  # noqa: E402

SMALL = TrainConfig(inducing=16, fit_frames=200, max_iter=15)
HANDS = (7, 11)       # kinect_v1 HandLeft, HandRight


def _handless(n: int = 4, frames: int = 90, tags: bool = False) -> list[Pair]:
    """Pairs whose sensor never gives the hands (state 0, position 0), as UI-PRMD's Kinect."""
    out = []
    for i in range(n):
        p = synthetic_pair(f"m{i % 2}_s{i // 2}", i, frames=frames)
        for j in HANDS:
            p.kinect.states[:, j] = 0
            p.kinect.positions[:, j] = 0.0
        out.append(Pair(p.name, p.kinect, p.mocap, {"subject": f"s{i // 2}", "motion": f"m{i % 4}"} if tags else {}))
    return out


@pytest.fixture(scope="module")
def handless_model():
    return train_model(_handless(), dataclasses.replace(SMALL, inputs="extended"), progress=False)


def test_joints_the_sensor_never_gives_are_absent_and_in_no_input(handless_model) -> None:
    m = handless_model
    assert absent_joints(_handless()) == ("HandLeft", "HandRight")
    assert m.absent == ("HandLeft", "HandRight")
    assert m.gps[7] is None and m.gps[11] is None
    assert m.summary["per_joint"]["HandLeft"]["absent"] is True
    for j in range(m.skeleton.n_joints):
        assert j in m.input_joints(j)
        assert not set(m.input_joints(j)) - {j} & set(HANDS)
    assert m.gps[6] is not None                         # the wrist, whose neighbour is the hand, has its GP
    assert np.all(np.isfinite(m.ref_pose)) and np.all(np.isfinite(m.ref_lengths))
    assert "passed through" in m.describe() and "HandLeft" in m.describe()


def test_absent_joints_survive_the_model_file(handless_model, tmp_path) -> None:
    save_model(handless_model, tmp_path / "m.npz")
    back = load_model(tmp_path / "m.npz")
    assert back.absent == handless_model.absent
    assert [back.input_joints(j) for j in range(20)] == [handless_model.input_joints(j) for j in range(20)]


@pytest.mark.parametrize("engine", [Reconstructor, Reference])
def test_a_sensor_that_does_give_the_absent_joints_moves_no_other_joint(handless_model, engine) -> None:
    """A model trained without hands, on a sensor with hands: whatever the hands do, the other
    joints' correction is the same as with the hands lost."""
    test = synthetic_pair("t", 50, frames=60).kinect
    lost = test.states.copy()
    lost[:, HANDS] = 0
    with_hands = engine(handless_model).run(test.positions, test.states, test.time)
    wild = test.positions.copy()
    wild[:, HANDS] += np.random.default_rng(0).normal(scale=0.3, size=(60, 2, 3))
    with_wild = engine(handless_model).run(wild, test.states, test.time)
    without = engine(handless_model).run(test.positions, lost, test.time)
    others = [j for j in range(20) if j not in HANDS]
    np.testing.assert_allclose(with_hands[:, others], with_wild[:, others], atol=1e-9)
    np.testing.assert_allclose(with_hands[:, others], without[:, others], atol=1e-9)


def test_both_engines_give_the_same_output_for_absent_joints_the_sensor_does_not_track(handless_model) -> None:
    """UI-PRMD's Kinect writes its missing hands as state 0 at the origin: both engines then
    output the hands where a lost joint goes (imputed from its parent), never the origin, and
    agree; where the sensor does track them, both pass them through, moved by the wrist's
    carried correction (the hand is the wrist's only neighbour)."""
    test = _handless(1, frames=60)[0].kinect
    rust = Reconstructor(handless_model).run(test.positions, test.states, test.time)
    ref = Reference(handless_model).run(test.positions, test.states, test.time)
    np.testing.assert_allclose(rust, ref, atol=1e-8)
    wrist = 6                                              # the parent of HandLeft (7)
    assert np.all(np.linalg.norm(rust[:, 7] - rust[:, wrist], axis=1) < 0.3)
    tracked = synthetic_pair("t", 50, frames=60).kinect
    out = Reconstructor(handless_model).run(tracked.positions, tracked.states, tracked.time)
    wrists = [h - 1 for h in HANDS]
    carried = out[:, wrists] - tracked.positions[:, wrists]
    np.testing.assert_allclose(out[:, HANDS], tracked.positions[:, HANDS] + carried, atol=1e-9)
    assert np.abs(carried).max() > 1e-3


def test_train_cli_on_a_sensor_without_hands(tmp_path, capsys) -> None:
    d = tmp_path / "pairs"
    for p in _handless(3, frames=50):
        write_pair(d, p.name, p.kinect, p.mocap, comments=["SIMULATED synthetic"])
    out = tmp_path / "m.npz"
    assert main(["train", str(d), "--select", "none", "--inducing", "12", "--fit-frames", "100",
                 "--max-iter", "5", "-q", "-o", str(out)]) == 0
    capsys.readouterr()
    assert main(["train", str(d), "--select", "none", "--inducing", "12", "--fit-frames", "100",
                 "--max-iter", "5", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "HandLeft" in text and "never gives it: passed through" in text
    assert load_model(out).absent == ("HandLeft", "HandRight")


# ------------------------------------------------------------------------------------------------
# Folds


def test_pairs_read_their_subject_and_motion(tmp_path) -> None:
    p = synthetic_pair("a", 1, frames=20)
    write_pair(tmp_path, "a", p.kinect, p.mocap, comments=["REAL test", "subject: s03", "motion: m07", "note: x"])
    (pair,) = load_pairs(tmp_path)
    assert pair.tags == {"subject": "s03", "motion": "m07"}


def test_auto_groups_by_person_and_falls_back_to_recordings() -> None:
    pairs = _handless(6, frames=30, tags=True)
    assert auto_group(pairs) == "subject"
    keys = group_keys(pairs, "auto")
    assert keys == ["s0", "s0", "s1", "s1", "s2", "s2"]
    for train, held in grouped_folds(pairs, keys, 3, 0):
        held_people = {p.tags["subject"] for p in held}
        assert len(held_people) == 1 and not held_people & {p.tags["subject"] for p in train}
    one = [Pair(p.name, p.kinect, p.mocap, {"subject": "s0", "motion": p.tags["motion"]}) for p in pairs]
    assert auto_group(one) == "recording"               # one person: the next recording
    assert fallback_keys(pairs, "subject", 3, 0) == ("motion", [p.tags["motion"] for p in pairs])
    untagged = _handless(6, frames=30)
    assert auto_group(untagged) == "recording"
    how, keys = fallback_keys(untagged, "recording", 3, 0)
    assert how == "posture clusters" and len(keys) == 6 and 2 <= len(set(keys)) <= 4


def test_posture_clusters_separate_different_postures() -> None:
    pairs = []
    for i in range(6):
        p = synthetic_pair(f"r{i}", i, frames=40)
        if i % 2:      # arms raised overhead in every frame of the odd recordings
            for seq in (p.kinect, p.mocap):
                seq.positions[:, [5, 6, 7, 9, 10, 11], 1] += 0.6
        pairs.append(p)
    keys = posture_clusters(pairs, 2, seed=0)
    assert len(set(keys[0::2])) == 1 and len(set(keys[1::2])) == 1 and keys[0] != keys[1]


def _stats(cm: list[float], frames: int = 10) -> ErrorStats:
    st = ErrorStats(("a", "b"))
    st.add(np.tile(np.asarray(cm, dtype=float) / 100, (frames, 1)))
    return st


def test_fallback_rule_keeps_every_joint_at_or_below_the_floor_on_every_unseen_motion() -> None:
    """Per joint: the gate with the lowest primary error is refused where it leaves the joint
    worse than the floor on one held-out motion; among those that keep it at the floor in every
    motion, the best primary; where none does, the one whose worst motion is nearest the floor."""
    cands = {s: Candidate("posture", "ard", s, "closed") for s in (0.25, 1.0, math.inf)}
    # per shrink: (joint a, joint b) in motions m1 and m2; the floor is (4, 4) and (5, 5)
    per_motion = {0.25: ([3.0, 3.0], [6.0, 4.0]), 1.0: ([3.2, 3.5], [4.9, 4.5]), math.inf: ([4.0, 4.0], [5.0, 5.0])}
    primary_cm = {0.25: [2.0, 2.0], 1.0: [2.5, 2.9], math.inf: [4.0, 4.0]}
    # one primary fold; the sensor (raw) is worse than the constant offset everywhere, at first
    primary = _FoldScores(scores={}, pooled={}, groups={}, floors={}, floor_groups={}, floor_pooled=_stats([4, 4]),
                          models={}, floor_folds={"raw": [_stats([9.0, 9.0])], "mean-offset": [_stats([4.0, 4.0])]})
    fb = _FoldScores(scores={}, pooled={}, groups={}, floors={},
                     floor_groups={"m1": _stats([4.0, 4.0]), "m2": _stats([5.0, 5.0])},
                     floor_pooled=_stats([4.5, 4.5]), models={},
                     raw_groups={"m1": _stats([9.0, 9.0]), "m2": _stats([9.0, 9.0])})
    for s, (m1, m2) in per_motion.items():
        fb.groups[cands[s]] = {"m1": _stats(m1), "m2": _stats(m2)}
        fb.pooled[cands[s]] = _stats(list((np.array(m1) + m2) / 2))
        primary.pooled[cands[s]] = _stats(primary_cm[s])
        primary.folds[cands[s]] = [_stats(primary_cm[s])]
    gates, info = _calibrate_joints(cands[0.25], primary, fb, "motion", ("a", "b"), {"a", "b"})
    assert gates == {"a": (1.0, 1.0, 1.0), "b": (0.25, 1.0, 1.0)}
    assert info["joints"]["a"]["worst_over_floor"] == pytest.approx(4.9 / 5.0)
    assert info["joints"]["b"]["feasible"] is True
    assert info["primary_cm"] == pytest.approx((2.5 + 2.0) / 2)
    assert info["per_group_cm"] == {"m1": pytest.approx((3.2 + 3.0) / 2), "m2": pytest.approx((4.9 + 4.0) / 2)}
    # Where no gate keeps joint a at the floor in m2: the one whose worst motion is nearest it.
    fb.groups[cands[1.0]]["m2"] = _stats([5.8, 4.5])
    fb.groups[cands[math.inf]]["m2"] = _stats([5.3, 5.0])
    gates, info = _calibrate_joints(cands[0.25], primary, fb, "motion", ("a", "b"), {"a", "b"})
    assert gates["a"] == (math.inf, 1.0, 1.0) and info["joints"]["a"]["feasible"] is False
    # Where the sensor beats the constant offset on joint b (in a motion, and in the primary
    # fold: the next person's offset unlike the trained people's), the floor is the sensor, and
    # only the pass-through keeps b at it.
    fb.raw_groups = {"m1": _stats([9.0, 3.5]), "m2": _stats([9.0, 3.9])}
    primary.floor_folds["raw"] = [_stats([9.0, 1.9])]
    passed = Candidate("posture", "ard", math.inf, "closed", *PASS_THROUGH[1:])
    fb.groups[passed] = {"m1": _stats([9.0, 3.5]), "m2": _stats([9.0, 3.9])}
    primary.pooled[passed] = _stats([9.0, 1.9])
    primary.folds[passed] = [_stats([9.0, 1.9])]
    gates, info = _calibrate_joints(cands[0.25], primary, fb, "motion", ("a", "b"), {"a", "b"})
    assert gates["b"] == PASS_THROUGH and info["joints"]["b"]["pass_through"] is True
    assert info["joints"]["b"]["feasible"] is True and gates["a"] == (math.inf, 1.0, 1.0)
    # ... and where the primary fold says the sensor is no better than the gate, it is not needed
    primary.floor_folds["raw"] = primary.folds[passed] = [_stats([9.0, 9.0])]
    primary.pooled[passed] = _stats([9.0, 9.0])
    fb.raw_groups = fb.groups[passed] = {"m1": _stats([9.0, 9.0]), "m2": _stats([9.0, 9.0])}
    gates, _ = _calibrate_joints(cands[0.25], primary, fb, "motion", ("a", "b"), {"a", "b"})
    assert gates["b"] != PASS_THROUGH


def test_fallback_none_chooses_on_the_primary_folds_only(tmp_path, capsys) -> None:
    pairs = _handless(6, frames=60, tags=True)
    sel = select_predictor(pairs, SMALL, trained=(("neighbours", "iso"),), shrinks=(1.0, math.inf),
                           solvers=("closed",), tune_energy=False, choose_output=False, progress=False,
                           fallback="none")
    assert sel.fallback_calibration == {} and all(r["reach"] == 1.0 for r in sel.table)
    assert all(math.isinf(g[0]) for g in sel.joint_gates.values())     # only floors, from the primary folds
    with pytest.raises(Exception, match="--fallback"):
        select_predictor(pairs, SMALL, progress=False, fallback="sometimes")
    write_pair(tmp_path, pairs[0].name, pairs[0].kinect, pairs[0].mocap)
    assert main(["train", str(tmp_path), "--select", "none", "--fallback", "none", "-o", str(tmp_path / "m.npz")]) == 2
    assert "--fallback is calibrated by --select auto" in capsys.readouterr().err


def test_selection_on_people_calibrates_the_fallback_on_motions() -> None:
    pairs = _handless(6, frames=60, tags=True)
    sel = select_predictor(pairs, SMALL, trained=(("neighbours", "iso"),), shrinks=(1.0, math.inf),
                           solvers=("closed",), tune_energy=False, choose_output=False, progress=False)
    assert sel.group_by == "subject" and sel.groups == 3
    assert sorted(sum(sel.folds, [])) == ["s0", "s1", "s2"]
    fb = sel.summary()["fallback"]
    assert fb["group_by"] == "motion" and set(fb["floor_per_group_cm"]) == {"m0", "m1", "m2", "m3"}
    assert set(fb["joints"]) == {j for j, gp in zip(pairs[0].kinect.skeleton.joints, sel.fold_models[0].gps)
                                 if gp is not None}
    assert all(r["shrink"] in (1.0, "inf") for r in fb["joints"].values())
    assert "fallback calibrated per joint on 4 held-out motion groups" in sel.format()
    # with fewer motions than MIN_FALLBACK_GROUPS, no calibration (said so)
    few = [Pair(p.name, p.kinect, p.mocap, {**p.tags, "motion": p.tags["motion"][:1] + str(int(p.tags["motion"][1:]) % 2)})
           for p in pairs]
    sel2 = select_predictor(few, SMALL, trained=(("neighbours", "iso"),), shrinks=(1.0, math.inf),
                            solvers=("closed",), tune_energy=False, choose_output=False, progress=False)
    assert "skipped" in sel2.fallback_calibration and "fallback not calibrated" in sel2.format()
    for j, gate in sel.joint_gates.items():      # the fold models carry the calibration
        gp = sel.fold_models[0].gps[pairs[0].kinect.skeleton.index(j)]
        passed = gate == PASS_THROUGH
        assert (gp.shrink, gp.reach, gp.knee) == ((math.inf, 1.0, 1.0) if passed else gate)
        assert (j in sel.fold_models[0].passthrough) == passed


# ------------------------------------------------------------------------------------------------
# End to end on REAL UI-PRMD: import, train with the defaults, evaluate (a small subset)

UIPRMD = Path(__file__).resolve().parents[2] / "shared" / "data" / "ui_prmd"


@pytest.mark.skipif(not UIPRMD.is_dir(), reason=f"UI-PRMD is not at {UIPRMD} (the shared data)")
def test_uiprmd_trains_by_person_without_hands_through_the_cli(tmp_path, capsys) -> None:
    import shutil

    assert main(["import-uiprmd", str(UIPRMD), "-o", str(tmp_path / "all"), "--subjects", "s02,s04,s07", "-q"]) == 0
    small = tmp_path / "pairs"
    small.mkdir()
    for subject in ("s02", "s04", "s07"):          # two movements, two repetitions each
        for motion in ("m01", "m05", "m07", "m10"):
            for f in sorted((tmp_path / "all").glob(f"{motion}_{subject}_e02.*.csv")):
                shutil.copy(f, small / f.name)
    assert len(list(small.glob("*.kinect.csv"))) == 12
    out = tmp_path / "m.npz"
    assert main(["train", str(small), "-o", str(out), "--inducing", "8", "--fit-frames", "60",
                 "--max-iter", "3"]) == 0
    text = capsys.readouterr().out
    assert "over 3 groups (subject)" in text
    assert "fallback calibrated per joint on 4 held-out motion groups" in text
    assert "HandLeft" in text and "passed through" in text
    model = load_model(out)
    assert set(model.absent) == {"HandLeft", "HandRight", "HandTipLeft", "HandTipRight", "ThumbLeft", "ThumbRight"}
    assert model.summary["selection"]["group_by"] == "subject"
    assert main(["evaluate", str(small), "--model", str(out), "--methods", "raw,mean-offset,gp",
                 "--json", str(tmp_path / "e.json")]) == 0
    import json
    doc = json.loads((tmp_path / "e.json").read_text())["methods"]
    assert "HandLeft" not in doc["gp"]["per_joint_cm"] or not np.isfinite(doc["gp"]["per_joint_cm"]["HandLeft"])
    assert doc["gp"]["mean_error_cm"] < doc["raw"]["mean_error_cm"]      # on its training pairs
