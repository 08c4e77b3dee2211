"""`kinect-recon demo`, the bundled default models (trained on REAL UI-PRMD pairs) and the SIMULATED sample."""

from __future__ import annotations

import json

import numpy as np
import pytest

import kinect_recon as kr
from kinect_recon.method import default
from kinect_recon.cli import main
from kinect_recon.apps.demo import DEMO_METHODS
from kinect_recon.evaluation.evaluate import evaluate_methods
from kinect_recon.io import read_pair
from kinect_recon.evaluation.methods import make_method


def test_demo_runs_with_no_arguments(tmp_path, monkeypatch, capsys):
    from PIL import Image

    monkeypatch.chdir(tmp_path)
    assert main(["demo"]) == 0
    out = tmp_path / "kinect_recon_demo"
    printed = capsys.readouterr().out
    assert "SIMULATED" in printed and all(f"\n{m} " in printed for m in DEMO_METHODS)
    for name in ("errors.txt", "errors.json", "joint_error.png", "skeletons.gif"):
        assert (out / name).stat().st_size > 0, name
    with Image.open(out / "skeletons.gif") as gif:
        assert gif.n_frames == 100                    # 299 frames, every third
    doc = json.loads((out / "errors.json").read_text())
    assert set(doc["methods"]) == set(DEMO_METHODS) and "SIMULATED" in doc["data"]
    # The same figures as `evaluate` on the bundled pair.
    pairs = [read_pair("simulated_sample", *default.sample_paths())]
    model = kr.load_default_model()
    overall, _ = evaluate_methods(pairs, {m: make_method(m, model) for m in DEMO_METHODS})
    for m in DEMO_METHODS:
        assert doc["methods"][m]["mean_error_cm"] == pytest.approx(overall[m].mean_cm, rel=1e-12)
    # The kinect_v1 model learned from REAL pairs (UI-PRMD mapped onto its joints): on the
    # SIMULATED sample it shows the pipeline, not the accuracy, and the demo says so; it does no
    # harm there either.
    assert model.summary["default_model"]["source"] == "uiprmd"
    assert "note: this model learned from REAL Kinect v2 pairs" in printed and "mapped onto" in printed
    assert overall["gp"].mean_cm <= 1.05 * overall["raw"].mean_cm


def test_demo_options_and_errors(tmp_path, capsys):
    assert main(["demo", "-o", str(tmp_path / "d"), "--no-gif", "--joint", "KneeLeft", "-q"]) == 0
    assert capsys.readouterr().out == ""
    assert not (tmp_path / "d" / "skeletons.gif").exists() and (tmp_path / "d" / "joint_error.png").exists()
    assert main(["demo", "-o", str(tmp_path / "e"), "--joint", "Tail", "--no-gif"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Tail" in err and err.count("\n") == 1


@pytest.mark.parametrize("skeleton", ["kinect_v1", "kinect_v2", "nite2"])
def test_bundled_files_are_small_attributed_and_held_out(skeleton):
    """The files, their attribution, what they were trained on; the REAL-trained ones passed their
    check on REAL people held out of it."""
    model_path = kr.default_model_path(skeleton)
    # each bundled model is an ensemble of five models at M = 64 (3.6-3.8 MB): the limit
    # keeps the wheel small, not one model per file
    assert model_path.stat().st_size < 5_000_000
    model = kr.load_model(model_path)
    assert model.skeleton.name == skeleton and model.summary["train"]["inducing"] == 64
    meta = model.summary["default_model"]
    trained_on = model.summary["pairs"]
    assert meta["sample_clip"] not in trained_on
    assert not [p for p in trained_on if meta["held_out_style"] in p]
    text = (default.data_dir() / "ATTRIBUTION.md").read_text()
    for needle in ("CC BY-NC 4.0", "Bandai Namco Research Inc.", "Kobayashi et al., 2023", "SIMULATED",
                   meta["sample_clip"], "held out"):
        assert needle in text, needle
    kinect, mocap = (kr.read_sequence(p) for p in default.sample_paths(skeleton))
    assert kinect.skeleton.name == mocap.skeleton.name == skeleton
    assert kinect.n_frames == mocap.n_frames and 9.0 < kinect.time[-1] - kinect.time[0] < 11.0
    np.testing.assert_array_equal(kinect.time, mocap.time)
    # Trained on REAL UI-PRMD pairs, after a check on REAL people held out of that check's training
    # (scripts/train_default_model.py refuses to write a model worse than raw on any joint there).
    assert meta["source"] == "uiprmd" and "REAL UI-PRMD" in meta["data"]
    assert meta["correction"] == "full" and len(model.ensemble) == 5
    check = meta["held_out_check"]
    assert check["worse_than_raw"] == [] and check["pairs"] > 100
    assert check["gp_cm"] <= 0.75 * check["raw_cm"]
    per = check["per_joint_cm"]
    assert all(per["gp"][j] <= per["raw"][j] for j in per["raw"])
    hands = {"LeftHand", "RightHand"} if skeleton == "nite2" else {"HandLeft", "HandRight"}
    assert hands <= set(model.absent)        # UI-PRMD's Kinect gives no hands: passed through


@pytest.mark.parametrize("skeleton, joint", [("kinect_v2", "HandTipRight"), ("nite2", "RightHand")])
def test_demo_for_other_joint_sets(tmp_path, capsys, skeleton, joint):
    assert main(["demo", "--skeleton", skeleton, "-o", str(tmp_path / "d"), "--no-gif"]) == 0
    printed = capsys.readouterr().out
    assert "SIMULATED" in printed and skeleton in printed
    doc = json.loads((tmp_path / "d" / "errors.json").read_text())
    assert doc["model"] == default.MODEL_FILES[skeleton]
    assert "note: this model learned from REAL Kinect v2 pairs" in printed
    assert (skeleton == "kinect_v2") == ("mapped onto" not in printed)
    assert main(["demo", "--skeleton", skeleton, "-o", str(tmp_path / "e"), "--no-gif", "-q",
                 "--joint", joint]) == 0


def test_missing_bundled_model_is_a_model_error(tmp_path, monkeypatch, capsys):
    seq = tmp_path / "x.csv"
    kr.write_sequence(kr.read_sequence(default.sample_paths()[0]), seq)
    monkeypatch.setattr(default, "data_dir", lambda: tmp_path)
    with pytest.raises(kr.ModelError, match="bundled default model is missing"):
        default.default_model_path()
    assert main(["reconstruct", str(seq), "-o", str(tmp_path / "y.csv")]) == 2
    assert "bundled default model is missing" in capsys.readouterr().err
