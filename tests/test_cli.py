"""End to end through the command line: train -> reconstruct -> evaluate, and bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon.io import read_sequence, write_pair  # noqa: E402


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kinect_recon", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("cli")
    train_dir, test_dir = root / "train", root / "test"
    for i in range(4):
        p = synthetic_pair(f"dataset-1_wave_s{i}_001", i)
        write_pair(train_dir, p.name, p.kinect, p.mocap)
    for i in range(2):
        p = synthetic_pair(f"dataset-1_wave_t{i}_001", 50 + i)
        write_pair(test_dir, p.name, p.kinect, p.mocap, ext=".npz")
    model = root / "model.npz"
    res = cli("train", str(train_dir), "-o", str(model), "--inducing", "16", "--fit-frames", "200",
              "--max-iter", "20", "--select", "none", "-q")   # the selection's own CLI test: test_select.py
    assert res.returncode == 0, res.stderr
    return train_dir, test_dir, model


def test_help_lists_the_commands() -> None:
    res = cli("--help")
    assert res.returncode == 0
    for command in ("simulate", "train", "reconstruct", "evaluate"):
        assert command in res.stdout


def test_reconstruct_keeps_rows_times_and_states(trained, tmp_path: Path) -> None:
    train_dir, _, model = trained
    src = train_dir / "dataset-1_wave_s0_001.kinect.csv"
    for ext in (".csv", ".npz"):
        out = tmp_path / f"out{ext}"
        res = cli("reconstruct", str(src), "-o", str(out), "--model", str(model))
        assert res.returncode == 0, res.stderr
        a, b = read_sequence(src), read_sequence(out)
        np.testing.assert_array_equal(a.time, b.time)
        np.testing.assert_array_equal(a.states, b.states)
        assert b.positions.shape == a.positions.shape and np.all(np.isfinite(b.positions))
        assert not np.allclose(a.positions, b.positions)
    res = cli("reconstruct", str(src), "-o", str(tmp_path / "raw.csv"), "--model", str(model), "--method", "raw")
    assert res.returncode == 0
    np.testing.assert_array_equal(read_sequence(tmp_path / "raw.csv").positions, read_sequence(src).positions)


def test_evaluate_writes_the_json_of_formats(trained, tmp_path: Path) -> None:
    _, test_dir, model = trained
    js = tmp_path / "e.json"
    res = cli("evaluate", str(test_dir), "--model", str(model), "--methods", "raw,gp", "--json", str(js), "-q")
    assert res.returncode == 0, res.stderr
    doc = json.loads(js.read_text())
    for name in ("raw", "gp"):
        m = doc["methods"][name]
        assert m["frames"] == 300 and set(m["per_joint_cm"]) == set(read_sequence(
            test_dir / "dataset-1_wave_t0_001.kinect.npz").joints)
        assert 0 < m["mean_error_cm"] < 50
    assert doc["methods"]["gp"]["mean_error_cm"] < doc["methods"]["raw"]["mean_error_cm"]
    assert "wave" in res.stdout


@pytest.mark.parametrize("args, message", [
    (["reconstruct", "missing.csv", "-o", "x.csv", "--model", "m.npz"], "missing.csv: no such file"),
    (["evaluate", "nowhere", "--model", "m.npz"], "nowhere: not a directory"),
    (["train", "nowhere", "-o", "m.npz"], "nowhere: not a directory"),
    (["reconstruct"], "the following arguments are required"),
])
def test_bad_input_gives_one_error_line_and_no_traceback(tmp_path: Path, args, message) -> None:
    res = subprocess.run([sys.executable, "-m", "kinect_recon", *args], capture_output=True, text=True,
                         cwd=tmp_path)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith("error: ")
    assert message in res.stderr


@pytest.mark.parametrize("skeleton", ["kinect_v2", "nite2"])
def test_without_model_the_default_of_the_inputs_joint_set_is_used(tmp_path: Path, skeleton: str) -> None:
    from kinect_recon.method.default import sample_paths
    from kinect_recon.io import read_sequence, write_sequence
    write_sequence(read_sequence(sample_paths(skeleton)[0]).slice(0, 20), tmp_path / "in.csv")
    res = cli("reconstruct", str(tmp_path / "in.csv"), "-o", str(tmp_path / "o.csv"))
    assert res.returncode == 0, res.stderr
    out = read_sequence(tmp_path / "o.csv")
    assert out.skeleton.name == skeleton and out.n_frames == 20


def test_bad_model_and_method(trained, tmp_path: Path) -> None:
    train_dir, _, model = trained
    src = str(train_dir / "dataset-1_wave_s0_001.kinect.csv")
    (tmp_path / "bad.npz").write_bytes(b"junk")
    res = cli("reconstruct", src, "-o", str(tmp_path / "o.csv"), "--model", str(tmp_path / "bad.npz"))
    assert res.returncode == 2 and "not a readable model file" in res.stderr
    res = cli("reconstruct", src, "-o", str(tmp_path / "o.csv"), "--model", str(model), "--method", "magic")
    assert res.returncode == 2 and "unknown method 'magic'" in res.stderr
    assert not (tmp_path / "o.csv").exists()


def test_simulate_writes_labelled_pairs(shared_data: Path, tmp_path: Path) -> None:
    clip = shared_data / "bandai" / "dataset-1" / "dataset-1_bow_active_001.bvh"
    out = tmp_path / "pairs"
    res = cli("simulate", str(clip), "-o", str(out), "--seed", "3", "--camera", "distance=3,yaw=20", "-q")
    assert res.returncode == 0, res.stderr
    kin = out / "dataset-1_bow_active_001.kinect.csv"
    text = kin.read_text()
    assert "SIMULATED" in text and "CC BY-NC 4.0" in text
    from kinect_recon.io import load_pairs
    (pair,) = load_pairs(out)
    assert 2.3 < np.nanmedian(pair.kinect.positions[:, 0, 2]) < 3.7     # hip centre ~3 m away
    res = cli("simulate", str(clip), "-o", str(out), "--camera", "distance=banana")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith("error: ") and "distance" in res.stderr


def test_import_keraal_writes_real_pairs(shared_data: Path, tmp_path: Path) -> None:
    res = cli("import-keraal", str(shared_data / "keraal"), "-o", str(tmp_path / "k"), "-q")
    assert res.returncode == 0, res.stderr
    from kinect_recon.io import load_pairs
    pairs = load_pairs(tmp_path / "k")
    assert len(pairs) == 9 and pairs[0].kinect.skeleton.name == "kinect_v2"
    assert "registration" in res.stdout.lower() or "rms" in res.stdout.lower()

    def registered_on(stdout: str) -> set[str]:
        rows = [line.split("|") for line in stdout.splitlines() if line.startswith("| ") and "-C-" in line]
        return {cells[6].strip() for cells in rows}

    assert registered_on(res.stdout) == {"9"}                       # one session transform by default
    res = cli("import-keraal", str(shared_data / "keraal"), "-o", str(tmp_path / "k1"), "-q",
              "--registration", "recording")
    assert res.returncode == 0, res.stderr
    assert registered_on(res.stdout) == {"1"}
    res = cli("import-keraal", str(tmp_path / "nothing"), "-o", str(tmp_path / "x"))
    assert res.returncode == 2 and "not a directory" in res.stderr
