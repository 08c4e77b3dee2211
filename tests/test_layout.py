"""The package's layout (issue 26, docs/layout.md): the old module paths still import as the same
modules, and the README's and docs' Python examples run (those that need hardware, a rerun
recording or a dataset that is absent skip with the reason)."""

from __future__ import annotations

import importlib
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import kinect_recon as kr
from kinect_recon._aliases import OLD_PATHS
from kinect_recon.io import write_sequence
from kinect_recon.method.default import default_model_path, sample_paths

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


@pytest.mark.parametrize("old", sorted(OLD_PATHS))
def test_an_old_module_path_is_the_new_module(old: str) -> None:
    before = importlib.import_module(f"kinect_recon.{old}")
    after = importlib.import_module(f"kinect_recon.{OLD_PATHS[old]}")
    assert before is after
    assert getattr(kr, old.split(".")[0]) is after       # the package attribute too


def test_a_submodule_of_a_moved_package_is_loaded_once() -> None:
    import kinect_recon.baselines.filters as old
    from kinect_recon.evaluation.baselines import filters as new
    assert old is new and old.KalmanFilter is new.KalmanFilter


def test_the_names_the_readme_and_scripts_use_keep_their_old_paths() -> None:
    from kinect_recon.baselines.learned import fit_baselines, learned_training_set, normalise_sequence  # noqa: F401
    from kinect_recon.batch import BatchSettings, FileResult, chunked, plan_batch, run_batch  # noqa: F401
    from kinect_recon.engine import Reconstructor, reconstruct_recording, run_many  # noqa: F401
    from kinect_recon.io import Pair, comment_lines, load_pairs, npz_member, write_pair  # noqa: F401
    from kinect_recon.report import collect, data_source, load_clips, write_report  # noqa: F401
    from kinect_recon.simulator.simulate import SimulatorConfig, simulate  # noqa: F401
    from kinect_recon.reference import Reconstructor as Reference  # noqa: F401
    assert kr.engine.Reconstructor is kr.Reconstructor


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", path.read_text(), flags=re.S | re.M)


def _examples() -> list:
    out = []
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        name = str(doc.relative_to(ROOT))
        for i, code in enumerate(_python_blocks(doc)):
            out.append(pytest.param(name, i, code, id=f"{name}[{i}]"))
    return out


#: Examples that cannot run here, with the reason.
SKIP = {
    ("docs/live.md", 0): "needs a depth sensor (OpenNI2 + NiTE2)",
    ("docs/viewer.md", 0): "reads a rerun recording written by `kinect-recon view --save`",
}


@pytest.mark.parametrize("doc,index,code", _examples())
def test_a_documented_example_runs(doc: str, index: int, code: str, tmp_path: Path, monkeypatch) -> None:
    if (doc, index) in SKIP:
        pytest.skip(SKIP[(doc, index)])
    if "131_01.bvh" in code:
        cmu, bandai = SHARED / "cmu" / "131_01.bvh", sorted((SHARED / "bandai").rglob("*.bvh"))
        if not cmu.exists() or not bandai:
            pytest.skip("needs the CMU and Bandai BVH clips of ../shared/data")
        shutil.copy(cmu, tmp_path / "131_01.bvh")
        shutil.copy(bandai[0], tmp_path / "clip.bvh")
    # The files the examples name: 60 frames of the bundled SIMULATED sample, the bundled model.
    kinect, _ = sample_paths("kinect_v1")
    seq = kr.read_sequence(kinect).slice(0, 60)
    for name in ("take.kinect.csv", "take.csv"):
        write_sequence(seq, tmp_path / name)
    shutil.copy(default_model_path("kinect_v1"), tmp_path / "model.npz")
    model = kr.load_model(tmp_path / "model.npz")
    monkeypatch.chdir(tmp_path)
    # Names an example takes from its surrounding text.
    namespace = {"kr": kr, "model": model, "fixed_frame": seq.positions[0],
                 "frames": list(zip(seq.positions[:10], seq.states[:10], seq.time[:10]))}
    exec(compile(code, f"{doc}[{index}]", "exec"), namespace)
