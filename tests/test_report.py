"""The evaluation report: ``kinect-recon evaluate ... --report DIR`` and ``--no-truth``.

Runs on a tiny SIMULATED paired folder (tests/synthetic.py's stick figure, labelled SIMULATED in
its files) with a small model, so the whole module takes seconds.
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

from kinect_recon.evaluation import methods as registry  # noqa: E402
from kinect_recon.cli import main  # noqa: E402
from kinect_recon.io import write_pair, write_sequence  # noqa: E402
from kinect_recon.method.model import save_model  # noqa: E402
from kinect_recon.options import ABLATION  # noqa: E402
from kinect_recon.evaluation.collect import collect, data_source, load_clips, resolve_methods  # noqa: E402
from kinect_recon.method.train import TrainConfig, train_model  # noqa: E402

SIM = ["SIMULATED data: synthetic stick figure of tests/synthetic.py, not a sensor recording"]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("report")
    train = [synthetic_pair(f"dataset-1_wave_s{i}_001", i) for i in range(3)]
    model = train_model(train, TrainConfig(inducing=16, fit_frames=200, max_iter=20), progress=False)
    save_model(model, root / "model.npz")
    test = root / "test"
    for name, seed in (("dataset-1_wave_t0_001", 50), ("dataset-1_wave_t1_001", 51), ("dataset-1_kick_t2_001", 52)):
        p = synthetic_pair(name, seed, frames=60)
        write_pair(test, p.name, p.kinect, p.mocap, comments=SIM)
    seqs = root / "seqs"                                   # sensor sequences only, no ground truth
    seqs.mkdir()
    for name, seed in (("take_a", 60), ("take_b", 61)):
        p = synthetic_pair(name, seed, frames=45)
        write_sequence(p.kinect, seqs / f"{name}.csv", comments=SIM)
    return {"root": root, "model": root / "model.npz", "test": test, "seqs": seqs}


def run(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_report_writes_tables_figures_and_json(setup, capsys, tmp_path: Path) -> None:
    model, test = str(setup["model"]), str(setup["test"])
    rc, plain, err = run(capsys, "evaluate", test, "--model", model, "--methods", "raw,gp,holt",
                         "--json", str(tmp_path / "plain.json"), "-q")
    assert rc == 0, err
    out = tmp_path / "rep"
    rc, stdout, err = run(capsys, "evaluate", test, "--model", model, "--methods", "raw,gp,holt",
                          "--json", str(tmp_path / "e.json"), "--report", str(out), "-q")
    assert rc == 0, err
    # The stdout table and the --json of FORMATS.md are the same with or without --report.
    assert stdout == plain
    assert json.loads((tmp_path / "e.json").read_text()) == json.loads((tmp_path / "plain.json").read_text())

    md = (out / "report.md").read_text()
    assert md.startswith("# SIMULATED data")
    assert "| motion | clips | raw | gp | holt | best other | gp margin cm | gp margin % |" in md
    assert "| kick | 1 |" in md and "| wave | 2 |" in md
    assert "| motion | raw | " + " | ".join(ABLATION) + " |" in md
    for name in ("joint_error.png", "per_motion.png", "error_vs_jitter.png", "skeleton.gif"):
        data = (out / name).read_bytes()
        assert len(data) > 1000 and f"]({name})" in md
        assert data.startswith(PNG) if name.endswith(".png") else data[:6] == b"GIF89a"
    from PIL import Image
    with Image.open(out / "skeleton.gif") as gif:
        assert gif.n_frames > 5

    doc = json.loads((out / "report.json").read_text())
    assert doc["data_source"] == "SIMULATED" and doc["ground_truth"] is True
    assert doc["figure_clip"] == "dataset-1_kick_t2_001" and doc["figure_joint"] == "HandRight"
    plain_doc = json.loads((tmp_path / "plain.json").read_text())
    for m in ("raw", "gp", "holt"):
        entry = doc["methods"][m]
        assert entry["mean_error_cm"] == pytest.approx(plain_doc["methods"][m]["mean_error_cm"], rel=1e-12)
        assert entry["frames"] == 180 and len(entry["per_joint_cm"]) == 20
        assert entry["bone_length_sd_cm"] > 0 and entry["jitter_m_s2"] > 0 and entry["latency_us_per_frame"] > 0
        assert len(entry["per_bone_sd_cm"]) == 19
    # The raw sensor's noise makes it jittery against the smooth stick figure; Holt smooths it.
    assert doc["methods"]["holt"]["jitter_m_s2"] < doc["methods"]["raw"]["jitter_m_s2"]
    assert doc["ground_truth_smoothness"]["bone_length_sd_cm"] < doc["methods"]["raw"]["bone_length_sd_cm"]
    # The margin: best other method minus gp, per motion, from the per-motion figures.
    for motion, row in doc["margins"].items():
        stats = doc["methods"] if motion == "all" else doc["motions"][motion]
        best = min(("raw", "holt"), key=lambda m: stats[m]["mean_error_cm"])
        assert row["best_other"] == best
        assert row["margin_cm"] == pytest.approx(stats[best]["mean_error_cm"] - stats["gp"]["mean_error_cm"])
    assert set(doc["ablation"]["methods"]) == {"raw", *ABLATION}
    assert doc["ablation"]["methods"]["all"]["mean_error_cm"] == pytest.approx(doc["methods"]["gp"]["mean_error_cm"])
    assert doc["ablation"]["methods"]["raw"]["mean_error_cm"] == pytest.approx(doc["methods"]["raw"]["mean_error_cm"])
    per_clip = doc["per_clip"]["dataset-1_wave_t0_001"]["gp"]
    assert per_clip["frames"] == 60 and len(per_clip["per_joint_cm"]) == 20


def test_joint_clip_and_no_gif(setup, capsys, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    rc, _, err = run(capsys, "evaluate", str(setup["test"]), "--model", str(setup["model"]), "--report", str(out),
                     "--joint", "KneeLeft", "--clip", "dataset-1_wave_t1_001", "--no-gif", "-q")
    assert rc == 0, err
    doc = json.loads((out / "report.json").read_text())
    assert doc["figure_joint"] == "KneeLeft" and doc["figure_clip"] == "dataset-1_wave_t1_001"
    assert not (out / "skeleton.gif").exists() and (out / "joint_error.png").stat().st_size > 1000
    assert "Error of KneeLeft over the frames of dataset-1_wave_t1_001" in (out / "report.md").read_text()


@pytest.mark.parametrize("extra, message", [
    (["--joint", "Tail"], "has no joint 'Tail'"),
    (["--clip", "nope"], "--clip 'nope': no such clip"),
    (["--methods", "raw,magic"], "unknown method 'magic'"),
])
def test_bad_options_give_one_error_line(setup, capsys, tmp_path: Path, extra, message) -> None:
    rc, _, err = run(capsys, "evaluate", str(setup["test"]), "--model", str(setup["model"]),
                     "--report", str(tmp_path / "r"), "-q", *extra)
    assert rc == 2 and err.strip().startswith("error: ") and len(err.strip().splitlines()) == 1
    assert message in err


def test_no_truth_mode_reports_smoothness_only(setup, capsys, tmp_path: Path) -> None:
    model, seqs = str(setup["model"]), str(setup["seqs"])
    rc, _, err = run(capsys, "evaluate", seqs, "--model", model, "-q")
    assert rc == 2 and "add --no-truth" in err
    out = tmp_path / "nt"
    rc, stdout, err = run(capsys, "evaluate", seqs, "--model", model, "--no-truth", "--methods", "raw,gp,one-euro",
                          "--report", str(out), "--json", str(tmp_path / "nt.json"), "-q")
    assert rc == 0, err
    assert "no ground truth" in stdout and "one-euro" in stdout
    doc = json.loads((tmp_path / "nt.json").read_text())
    assert doc["ground_truth"] is False
    for m in ("raw", "gp", "one-euro"):
        assert doc["methods"][m]["mean_error_cm"] is None and doc["methods"][m]["per_joint_cm"] == {}
        assert doc["methods"][m]["frames"] == 90 and doc["methods"][m]["jitter_m_s2"] > 0
    assert doc["methods"]["one-euro"]["jitter_m_s2"] < doc["methods"]["raw"]["jitter_m_s2"]
    md = (out / "report.md").read_text()
    assert md.startswith("# SIMULATED data: smoothness (no ground truth)")
    assert "mean error" not in md.lower() and "ablation" not in md.lower()
    for name in ("smoothness.png", "skeleton.gif"):
        assert (out / name).stat().st_size > 1000 and f"]({name})" in md
    assert not (out / "joint_error.png").exists()
    rep = json.loads((out / "report.json").read_text())
    assert rep["ground_truth"] is False and "margins" not in rep


def test_a_pairs_folder_can_be_read_without_truth(setup) -> None:
    clips = load_clips(setup["test"], truth=False)
    assert [c.name for c in clips] == ["dataset-1_kick_t2_001", "dataset-1_wave_t0_001", "dataset-1_wave_t1_001"]
    assert all(c.truth is None and c.path.name.endswith(".kinect.csv") for c in clips)


def test_methods_all_runs_every_registered_method_the_model_supports(setup) -> None:
    from kinect_recon.method.model import load_model
    model = load_model(setup["model"])
    built, skipped = resolve_methods("all", model)
    assert set(built) | set(skipped) == set(registry.METHODS)
    assert {"raw", "gp"} <= set(built) and all(skipped.values())
    clips = load_clips(setup["test"])
    col = collect(clips, {m: built[m] for m in ("raw", "gp")}, clip="dataset-1_wave_t0_001")
    # Per-frame errors of the figure clip agree with the pooled per-clip figures.
    shown = col.shown_errors["gp"]
    assert shown.shape == (60, 20)
    assert 100 * np.nanmean(shown) == pytest.approx(col.per_clip["dataset-1_wave_t0_001"]["gp"].mean_cm)


def test_data_source_comes_from_the_files(tmp_path: Path) -> None:
    p = synthetic_pair("x", 1, frames=5)
    write_sequence(p.kinect, tmp_path / "sim.csv", comments=SIM)
    write_sequence(p.kinect, tmp_path / "real.csv", comments=["REAL data: a recording"])
    write_sequence(p.kinect, tmp_path / "plain.csv")
    write_sequence(p.kinect, tmp_path / "plain.npz")
    assert data_source([tmp_path / "real.csv", tmp_path / "sim.csv"]).label == "SIMULATED"
    real = data_source([tmp_path / "real.csv", tmp_path / "plain.csv"])
    assert real.label == "REAL" and real.files == 1 and real.note.startswith("REAL data")
    assert data_source([tmp_path / "plain.csv", tmp_path / "plain.npz"]).label == "UNLABELLED"


def test_cli_report_has_no_traceback_on_a_bad_folder(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "kinect_recon", "evaluate", str(tmp_path / "none"), "--model",
                          "m.npz", "--no-truth", "--report", str(tmp_path / "r")], capture_output=True, text=True)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines()[-1] == f"error: {tmp_path / 'none'}: not a directory"
