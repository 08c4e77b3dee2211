"""End to end: ``reconstruct -o X.bvh``, ``--skeleton-fit``, ``live --record X.bvh`` (issue 16)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import kinect_recon as kr
from kinect_recon.io.bvh import frame_slots
from kinect_recon.cli import main
from kinect_recon.method.skeleton_fit import bone_lengths

SAMPLE = Path(kr.__file__).parent / "data" / "simulated_sample.kinect.npz"


def test_reconstruct_to_bvh_and_fitted_csv(tmp_path: Path, capsys) -> None:
    src = tmp_path / "take.csv"
    kr.write_sequence(kr.read_sequence(SAMPLE).slice(0, 90), src)
    assert main(["reconstruct", str(src), "-o", str(tmp_path / "take.bvh")]) == 0
    assert main(["reconstruct", str(src), "-o", str(tmp_path / "fit.csv"), "--skeleton-fit"]) == 0
    # The bundled model without its output stage: the free positions.
    from dataclasses import replace

    from kinect_recon.method.default import load_default_model
    from kinect_recon.method.model import save_model
    bundled = load_default_model("kinect_v1")
    save_model(replace(bundled, energy=bundled.energy.replace(skeleton_fit=False)), tmp_path / "free.npz")
    assert main(["reconstruct", str(src), "-o", str(tmp_path / "gp.csv"), "--model", str(tmp_path / "free.npz")]) == 0
    fit, gp = kr.read_sequence(tmp_path / "fit.csv"), kr.read_sequence(tmp_path / "gp.csv")
    sk = fit.skeleton
    assert bone_lengths(sk, fit.positions).std(axis=0).max() < 1e-5       # CSV rounding only
    assert bone_lengths(sk, gp.positions).std(axis=0).max() > 1e-3
    # A model whose output stage is the fit gives constant bones from plain `reconstruct`.
    save_model(replace(bundled, energy=bundled.energy.replace(skeleton_fit=True)), tmp_path / "fitted.npz")
    assert main(["reconstruct", str(src), "-o", str(tmp_path / "own.csv"), "--model", str(tmp_path / "fitted.npz")]) == 0
    own = kr.read_sequence(tmp_path / "own.csv")
    assert bone_lengths(sk, own.positions).std(axis=0).max() < 1e-5
    np.testing.assert_allclose(own.positions, fit.positions, atol=2e-5)   # the same offline fit
    assert np.linalg.norm(fit.positions - gp.positions, axis=-1).mean() < 0.03
    bvh = kr.read_bvh(tmp_path / "take.bvh")
    # The SIMULATED sample drops frames: those BVH frames hold the previous one.
    _, slots = frame_slots(fit.time)
    assert bvh.units == "cm" and bvh.n_frames == slots[-1] + 1 > 90
    pos = bvh.world_positions()[:, [bvh.index(n) for n in sk.joints]]
    np.testing.assert_allclose(pos[slots], fit.positions, atol=2e-5)      # CSV keeps 1e-5 m
    # nothing else on stderr but the novelty warning (the REAL-trained bundled model on the
    # SIMULATED sample, one line per command)
    err = capsys.readouterr().err.splitlines()
    assert all(ln.startswith("warning: ") and "lies mostly outside the training data" in ln for ln in err)


def test_skeleton_fit_refuses_a_batch(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    kr.write_sequence(kr.read_sequence(SAMPLE).slice(0, 10), folder / "a.csv")
    assert main(["reconstruct", str(folder), "-o", str(tmp_path / "out"), "--skeleton-fit"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--skeleton-fit" in err


def test_live_records_bvh(tmp_path: Path, capsys) -> None:
    out = tmp_path / "live.bvh"
    assert main(["live", "--source", f"replay:{SAMPLE}", "--fast", "--record", str(out), "--frames", "40",
                 "-q"]) == 0
    bvh = kr.read_bvh(out)
    assert bvh.n_frames >= 40 and bvh.joint_names[0] == "HipCenter"
    assert not list(tmp_path.glob("*.csv"))
    assert main(["live", "--source", f"replay:{SAMPLE}", "--record", str(tmp_path / "no" / "x.bvh")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_evaluate_report_has_the_fit_section(tmp_path: Path) -> None:
    import json
    import sys
    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic import synthetic_pair

    from kinect_recon.io import write_pair
    pairs = tmp_path / "pairs"
    p = synthetic_pair("dataset-1_wave_t0_001", 3, frames=60)
    write_pair(pairs, p.name, p.kinect, p.mocap)
    out = tmp_path / "report"
    assert main(["evaluate", str(pairs), "--methods", "raw,gp", "--report", str(out), "-q"]) == 0
    md = (out / "report.md").read_text()
    assert "## Skeleton fit: constant bones (cm)" in md
    fit = json.loads((out / "report.json").read_text())["skeleton_fit"]
    assert set(fit) == {"raw", "gp"}
    for m in ("raw", "gp"):
        assert fit[m]["fit_bone_length_sd_cm"] < 1e-6 < fit[m]["bone_length_sd_cm"]
        assert abs(fit[m]["fit_change_cm"] - (fit[m]["fit_mean_error_cm"] - fit[m]["mean_error_cm"])) < 1e-9
