"""Batch reconstruction (``reconstruct DIR|GLOB -o DIR``): mirroring, resume, failures, summary,
and byte-identical outputs from every local backend. Data: SIMULATED stick figures."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from batch_data import small_model, tree_bytes, write_dataset  # noqa: E402

from kinect_recon.apps import batch, batch_jobs  # noqa: E402
from kinect_recon.cli import main  # noqa: E402
from kinect_recon.io import read_sequence, write_sequence  # noqa: E402
from kinect_recon.method.model import save_model  # noqa: E402
from kinect_recon.sequence import Sequence  # noqa: E402
from kinect_recon.skeletons import KINECT_V2  # noqa: E402

N_FILES = 24


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> tuple[Path, Path, list[Path]]:
    """(model path, input root, input files): 24 CSV files in 5 subject folders."""
    root = tmp_path_factory.mktemp("batch")
    model = root / "model.npz"
    save_model(small_model(), model)
    inputs = root / "in"
    return model, inputs, write_dataset(inputs, N_FILES)


def reconstruct(*args: str | Path) -> int:
    return main(["reconstruct", *map(str, args)])


def summary_of(out: Path) -> dict:
    return json.loads((out / "_summary.json").read_text())


def test_folder_is_mirrored_and_each_output_equals_the_single_file_command(data, tmp_path: Path) -> None:
    model, inputs, files = data
    out = tmp_path / "out"
    assert reconstruct(inputs, "-o", out, "--model", model, "-q") == 0
    got = tree_bytes(out)
    assert sorted(got) == sorted(f.relative_to(inputs).as_posix() for f in files)
    for f in files[:3]:   # the batch writes exactly what `reconstruct FILE -o FILE` writes
        single = tmp_path / f"single_{f.name}"
        assert reconstruct(f, "-o", single, "--model", model) == 0
        assert got[f.relative_to(inputs).as_posix()] == single.read_bytes()
    a, b = read_sequence(files[0]), read_sequence(out / files[0].relative_to(inputs))
    np.testing.assert_array_equal(a.time, b.time)
    np.testing.assert_array_equal(a.states, b.states)
    assert not np.allclose(a.positions, b.positions)
    doc = summary_of(out)
    frames = sum(read_sequence(f).n_frames for f in files)
    assert (doc["files"], doc["written"], doc["skipped"], doc["failed"]) == (N_FILES, N_FILES, 0, 0)
    assert doc["frames"] == frames and doc["complete"] and doc["backend"] == "serial"
    assert doc["frames_per_s"] > 0 and doc["failures"] == []


def test_glob_patterns_select_files_and_mirror_below_the_pattern_base(data, tmp_path: Path) -> None:
    model, inputs, files = data
    out = tmp_path / "out"
    assert reconstruct(str(inputs / "subject0[12]" / "*.csv"), "-o", out, "--model", model, "-q") == 0
    want = sorted(f.relative_to(inputs).as_posix() for f in files if f.parent.name in ("subject01", "subject02"))
    assert sorted(tree_bytes(out)) == want and want
    out2 = tmp_path / "out2"
    assert reconstruct(str(inputs / "**" / "take000*.csv"), "-o", out2, "--model", model, "-q") == 0
    assert sorted(tree_bytes(out2)) == sorted(f.relative_to(inputs).as_posix() for f in files
                                              if f.name.startswith("take000"))
    # Several inputs (a shell-expanded glob): mirrored below their common folder.
    out3 = tmp_path / "out3"
    assert reconstruct(files[0], files[1], "-o", out3, "--model", model, "-q") == 0
    assert sorted(tree_bytes(out3)) == sorted(f.relative_to(inputs).as_posix() for f in files[:2])


def test_a_rerun_skips_complete_outputs_and_redoes_missing_ones(data, tmp_path: Path) -> None:
    model, inputs, files = data
    out = tmp_path / "out"
    assert reconstruct(inputs, "-o", out, "--model", model, "-q") == 0
    before = tree_bytes(out)
    kept = out / files[1].relative_to(inputs)
    kept_mtime = kept.stat().st_mtime_ns
    (out / files[0].relative_to(inputs)).unlink()
    assert reconstruct(inputs, "-o", out, "--model", model, "-q") == 0
    doc = summary_of(out)
    assert (doc["written"], doc["skipped"], doc["failed"]) == (1, N_FILES - 1, 0)
    assert tree_bytes(out) == before and kept.stat().st_mtime_ns == kept_mtime
    assert reconstruct(inputs, "-o", out, "--model", model, "-q", "--overwrite") == 0
    assert summary_of(out)["written"] == N_FILES and tree_bytes(out) == before


def test_resuming_with_another_method_is_refused(data, tmp_path: Path, capsys) -> None:
    model, inputs, _ = data
    out = tmp_path / "out"
    assert reconstruct(inputs, "-o", out, "--model", model, "-q") == 0
    assert reconstruct(inputs, "-o", out, "--model", model, "-q", "--method", "raw") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "--overwrite" in err[0]
    assert "_summary.json" in err[0]


def test_bad_files_are_listed_and_the_rest_is_written(data, tmp_path: Path, capsys) -> None:
    model, inputs, files = data
    src = tmp_path / "in"
    for f in files[:6]:
        (src / f.relative_to(inputs)).parent.mkdir(parents=True, exist_ok=True)
        (src / f.relative_to(inputs)).write_bytes(f.read_bytes())
    bad = src / "subject00" / "broken.csv"
    lines = files[0].read_text().splitlines()
    cells = lines[3].split(",")
    lines[3] = ",".join([cells[0], "oops", *cells[2:]])
    bad.write_text("\n".join(lines) + "\n")
    rng = np.random.default_rng(1)
    other = src / "subject01" / "v2.npz"   # a kinect_v2 recording: not for this kinect_v1 model
    write_sequence(Sequence(np.arange(5) / 30, rng.normal(size=(5, 25, 3)), np.full((5, 25), 2), KINECT_V2), other)
    out = tmp_path / "out"
    assert reconstruct(src, "-o", out, "--model", model) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert err[-1].startswith("error: 2 of 8 files failed") and str(bad) in err[-1]
    assert "reconstructed 6 file(s)" in captured.out and "failed: " in captured.out
    doc = summary_of(out)
    assert (doc["files"], doc["written"], doc["failed"], doc["complete"]) == (8, 6, 2, True)
    errors = {Path(f["input"]).name: f["error"] for f in doc["failures"]}
    assert set(errors) == {"broken.csv", "v2.npz"}
    assert str(bad) in errors["broken.csv"] and "not a number" in errors["broken.csv"]
    assert "kinect_v2" in errors["v2.npz"]
    assert sorted(tree_bytes(out)) == sorted(f.relative_to(inputs).as_posix() for f in files[:6])
    for backend in ("processes", "threads"):   # the parallel paths report the same failures
        out2 = tmp_path / backend
        assert reconstruct(src, "-o", out2, "--model", model, "-q", "-j", "2", "--backend", backend) == 2
        assert summary_of(out2)["failures"] == doc["failures"] and tree_bytes(out2) == tree_bytes(out)


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_jobs_2_is_byte_identical_to_one_process_with_either_backend(data, tmp_path: Path, ext: str) -> None:
    model, inputs, files = data
    src = inputs
    if ext == ".npz":
        src = tmp_path / "npz"
        write_dataset(src, 12, ext=".npz", seed=3)
    ref = tmp_path / "one"
    assert reconstruct(src, "-o", ref, "--model", model, "-q") == 0
    expected = tree_bytes(ref)
    # "rayon" is the older name of "threads".
    for backend, ran in (("processes", "processes"), ("threads", "threads"), ("rayon", "threads")):
        out = tmp_path / backend
        assert reconstruct(src, "-o", out, "--model", model, "-q", "--jobs", "2", "--backend", backend,
                           "--chunk-size", "5") == 0
        assert tree_bytes(out) == expected, backend
        doc = summary_of(out)
        assert doc["backend"] == ran and doc["workers"] == 2 and doc["failed"] == 0


def test_paired_folders_leave_ground_truth_out_and_inputs_are_never_overwritten(data, tmp_path: Path) -> None:
    model, inputs, files = data
    pairs = tmp_path / "pairs"
    pairs.mkdir()
    seq = read_sequence(files[0])
    write_sequence(seq, pairs / "a.kinect.csv")
    write_sequence(seq, pairs / "a.mocap.csv")
    out = tmp_path / "out"
    assert reconstruct(pairs, "-o", out, "--model", model, "-q") == 0
    assert sorted(tree_bytes(out)) == ["a.kinect.csv"] and summary_of(out)["ignored"] == 1
    with pytest.raises(batch.FormatError, match="overwrite its input"):
        batch.plan_batch([str(pairs)], pairs)
    with pytest.raises(batch.FormatError, match="no .csv or .npz sequences found"):
        batch.plan_batch([str(tmp_path / "nothing*.csv")], out)
    # An output folder inside the input folder is not walked as input.
    nested = pairs / "fixed"
    assert reconstruct(pairs, "-o", nested, "--model", model, "-q") == 0
    assert reconstruct(pairs, "-o", nested, "--model", model, "-q") == 0
    assert summary_of(nested)["files"] == 1


def test_a_write_that_dies_leaves_no_output_and_no_temporary_file(data, tmp_path: Path, monkeypatch) -> None:
    model, inputs, files = data
    job = batch.FileJob(str(files[0]), str(tmp_path / "o" / "take.csv"))

    def half_write(seq, path, comments=None) -> None:
        Path(path).write_text("time,HipCenter.x\n0.0,")
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(batch_jobs, "write_sequence_to", half_write)   # one file's write (apps/batch_jobs.py)
    from kinect_recon.method.model import load_model
    result = batch.reconstruct_file(batch.Runner(load_model(model), batch.BatchSettings()), job,
                                    batch.BatchSettings())
    assert result.error is not None and "No space left" in result.error and result.frames == 0
    assert list((tmp_path / "o").iterdir()) == []
