"""The corpus of broken files (tests/data/bad, made by its make_corpus.py): every file through its
reader (the exception class and a message naming the file and what is wrong) and through the
command line (exit 2, one ``error:`` line naming the file, no traceback)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

import kinect_recon.errors as errors  # noqa: E402
from kinect_recon import cli  # noqa: E402
from kinect_recon.io.bvh import read_bvh  # noqa: E402
from kinect_recon.io import read_sequence, write_sequence  # noqa: E402
from kinect_recon.io.keraal import read_keraal_txt  # noqa: E402
from kinect_recon.io.mocap import load_mocap  # noqa: E402
from kinect_recon.method.model import load_model, save_model  # noqa: E402
from kinect_recon.sequence import Sequence  # noqa: E402
from kinect_recon.skeletons import KINECT_V1  # noqa: E402
from kinect_recon.method.train import TrainConfig, train_model  # noqa: E402

CORPUS = Path(__file__).parent / "data" / "bad"
EXPECTED: dict[str, dict[str, Any]] = json.loads((CORPUS / "EXPECTED.json").read_text())
PICKLE_MARKER = "KINECT_RECON_PICKLE_RAN"

READERS: dict[str, Callable[..., Any]] = {
    "read_sequence": read_sequence, "read_bvh": read_bvh, "load_mocap": load_mocap,
    "load_model": load_model, "read_keraal_txt": read_keraal_txt,
}


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A valid kinect_v1 recording and a tiny valid model (SIMULATED data), so that the command
    line fails only on the broken file."""
    root = tmp_path_factory.mktemp("good")
    pairs = [synthetic_pair("a", 0, frames=60), synthetic_pair("b", 1, frames=60)]
    model = root / "model.npz"
    save_model(train_model(pairs, TrainConfig(inducing=4, fit_frames=60, max_iter=3), progress=False), model)
    seq = root / "take.kinect.csv"
    write_sequence(pairs[0].kinect, seq)
    return seq, model


def test_the_manifest_lists_every_file_of_the_corpus() -> None:
    files = {p.name for p in CORPUS.iterdir() if p.is_file()} - {"make_corpus.py", "EXPECTED.json"}
    assert files == set(EXPECTED)
    assert len(EXPECTED) >= 100
    kinds = {e["reader"] for e in EXPECTED.values()}
    assert kinds == set(READERS)
    for name, e in EXPECTED.items():
        assert issubclass(getattr(errors, e["error"]), errors.KinectReconError), name
        assert len(e["message"]) >= 8, f"{name}: the expected message says too little"


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_reader_refuses_the_file_saying_what_is_wrong(name: str) -> None:
    e = EXPECTED[name]
    os.environ.pop(PICKLE_MARKER, None)
    with pytest.raises(errors.KinectReconError) as info:
        READERS[e["reader"]](CORPUS / name, **e.get("args", {}))
    assert type(info.value) is getattr(errors, e["error"]), f"{type(info.value).__name__}: {info.value}"
    message = str(info.value)
    assert str(CORPUS / name) in message
    assert e["message"] in message
    assert "\n" not in message
    assert PICKLE_MARKER not in os.environ, "a pickle in the file was executed"


def _cli_args(name: str, good: tuple[Path, Path], tmp: Path) -> tuple[list[str], Path]:
    """The command that reads corpus file ``name``, and the path the error must name."""
    e, src = EXPECTED[name], CORPUS / name
    seq, model = good
    if e["reader"] == "read_sequence":
        return ["reconstruct", str(src), "-o", str(tmp / "out.csv"), "--model", str(model)], src
    if e["reader"] == "load_model":
        return ["reconstruct", str(seq), "-o", str(tmp / "out.csv"), "--model", str(src)], src
    if e["reader"] in ("read_bvh", "load_mocap"):
        return ["simulate", str(src), "-o", str(tmp / "pairs"), "-q"], src
    # KERAAL: the importer takes a dataset folder; the broken file is the Kinect one of a pair.
    group = tmp / "keraal" / "group3"
    (group / "kinect").mkdir(parents=True)
    (group / "vicon").mkdir()
    kinect = group / "kinect" / "G3-Kinect-CTK-C-0.txt"
    shutil.copyfile(src, kinect)
    row = " ".join(["100 200 1000 0 0 0 1"] * 17)
    (group / "vicon" / "G3-Vicon-CTK-C-0.txt").write_text(f"{row}\n{row}\n{row}\n")
    return ["import-keraal", str(tmp / "keraal"), "-o", str(tmp / "pairs"), "-q"], kinect


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_command_line_prints_one_error_line_and_exits_2(name: str, good: tuple[Path, Path], tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    # In-process (one interpreter start per file would cost a minute); any exception escaping
    # main() fails the test, as a traceback would. test_command_line_in_a_real_process runs
    # one file of each kind through a real process.
    args, named = _cli_args(name, good, tmp_path)
    os.environ.pop(PICKLE_MARKER, None)
    assert cli.main(args) == 2
    out, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert str(named) in lines[0] and EXPECTED[name]["message"] in lines[0]
    assert not (tmp_path / "out.csv").exists() and not (tmp_path / "pairs").exists()
    assert PICKLE_MARKER not in os.environ


@pytest.mark.parametrize("name", ["csv_binary.csv", "npz_pickle_file.npz", "model_tampered.npz",
                                  "bvh_truncated_motion.bvh", "keraal_wrong_count.txt"])
def test_command_line_in_a_real_process(name: str, good: tuple[Path, Path], tmp_path: Path) -> None:
    args, named = _cli_args(name, good, tmp_path)
    res = subprocess.run([sys.executable, "-m", "kinect_recon", *args], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(named) in lines[0], res.stderr


@pytest.mark.parametrize("args, message", [
    (["train", "{pairs}", "-o", "{tmp}/m.npz", "--inducing", "0"], "argument --inducing: must be >= 1, got 0"),
    (["train", "{pairs}", "-o", "{tmp}/m.npz", "--fit-frames", "-5"], "argument --fit-frames: must be >= 1"),
    (["train", "{pairs}", "-o", "{tmp}/m.npz", "--max-iter", "many"], "argument --max-iter: 'many' is not a whole"),
    (["train", "{pairs}", "-o", "{tmp}/m.npz", "--seed", "1.5"], "argument --seed"),
    (["train", "{tmp}/missing", "-o", "{tmp}/m.npz"], "missing: not a directory"),
    (["reconstruct", "{seq}", "-o", "{tmp}/out.txt", "--model", "{model}"], "out.txt: unknown sequence format '.txt'"),
    (["reconstruct", "{seq}", "-o", "{tmp}/out.csv", "--model", "{model}", "--method", "magic"], "unknown method 'magic'"),
    (["reconstruct", "{seq}", "-o", "{tmp}/out.csv", "--model", "{tmp}/none.npz"], "none.npz: no such model file"),
    (["reconstruct", "{seq}", "-o", "{tmp}/out.csv", "--model", "{model}", "--engine", "gpu"], "argument --engine"),
    (["simulate", "{tmp}/none.bvh", "-o", "{tmp}/sim"], "none.bvh: no such file or directory"),
    (["simulate", "{seq}", "-o", "{tmp}/sim"], "not a .bvh file"),
    (["import-keraal", "{tmp}/none", "-o", "{tmp}/k"], "none: not a directory"),
    (["nosuchcommand"], "invalid choice: 'nosuchcommand'"),
])
def test_bad_arguments_are_one_error_line(args: list[str], message: str, good: tuple[Path, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    seq, model = good
    fill = {"pairs": str(tmp_path), "tmp": str(tmp_path), "seq": str(seq), "model": str(model)}
    assert _status([a.format(**fill) for a in args]) == 2
    err = capsys.readouterr().err
    errors_ = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors_) == 1 and message in errors_[0], err
    assert "Traceback" not in err


def _status(argv: list[str]) -> int:
    """main()'s exit status, whether it returns it or argparse exits with it."""
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def test_a_huge_csv_is_read_with_bounded_memory(tmp_path: Path) -> None:
    """The reader keeps one float64 buffer, not Python objects per cell: reading 20,000 frames
    (25 MB of CSV) grows the peak memory by less than 6x the arrays it returns (it was 10x when
    every cell was a Python float)."""
    rng = np.random.default_rng(0)
    T = 20000
    seq = Sequence(np.arange(T) / 30.0, rng.normal(size=(T, 20, 3)), np.full((T, 20), 2, np.uint8), KINECT_V1)
    path = tmp_path / "big.csv"
    write_sequence(seq, path)
    del seq
    code = ("import resource, sys; from kinect_recon.io import read_sequence; "
            "r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; s = read_sequence(sys.argv[1]); "
            "r1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; "
            "print((r1 - r0) * 1024, s.positions.nbytes + s.time.nbytes + s.states.nbytes)")
    res = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    growth, arrays = map(int, res.stdout.split())
    assert growth < 6 * arrays, f"reading grew memory by {growth / 1e6:.0f} MB for {arrays / 1e6:.0f} MB of arrays"
