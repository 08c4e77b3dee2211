"""The Dask backend on a real LocalCluster (2 worker processes, 1 thread each) over a generated
dataset of 240 short files (SIMULATED stick figures): outputs byte-identical to one process, also
when a worker is killed mid-run."""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

import pytest

distributed = pytest.importorskip(
    "distributed", reason="dask.distributed is not installed (pip install 'kinect_recon[dask]', "
                          "part of the test extra)")

sys.path.insert(0, str(Path(__file__).parent))
from batch_data import small_model, tree_bytes, write_dataset  # noqa: E402

from kinect_recon.batch import FileResult, plan_batch, run_batch  # noqa: E402
from kinect_recon.cli import main  # noqa: E402
from kinect_recon.model import save_model  # noqa: E402

N_FILES = 240
CHUNK = 6


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """(model, model path, input root, the single-process output tree as bytes)."""
    root = tmp_path_factory.mktemp("dask")
    model = small_model()
    model_path = root / "model.npz"
    save_model(model, model_path)
    inputs = root / "in"
    write_dataset(inputs, N_FILES)
    ref = root / "ref"
    summary = run_batch(plan_batch([str(inputs)], ref), model)
    assert summary.written == N_FILES and summary.backend == "serial"
    return model, model_path, inputs, tree_bytes(ref)


@pytest.fixture
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as c:
        c.wait_for_workers(2)
        yield c


def test_local_cluster_output_is_byte_identical_to_one_process(dataset, client, tmp_path: Path) -> None:
    model, _, inputs, expected = dataset
    out = tmp_path / "out"
    with distributed.get_task_stream(client) as stream:
        summary = run_batch(plan_batch([str(inputs)], out), model, client=client, chunk_size=CHUNK)
    assert (summary.backend, summary.workers, summary.written, summary.failed) == ("dask", 2, N_FILES, 0)
    assert tree_bytes(out) == expected
    chunks = [t for t in stream.data if t["key"].startswith("kinect-recon-")]
    assert len(chunks) == N_FILES // CHUNK and len({t["worker"] for t in chunks}) == 2


def test_a_worker_killed_mid_run_still_gives_the_complete_tree(dataset, client, tmp_path: Path) -> None:
    model, _, inputs, expected = dataset
    pids = client.run(os.getpid)
    killed: list[tuple[str, tuple[str, ...]]] = []   # (worker, the tasks it held)
    seen: list[str] = []

    def kill_a_busy_worker(results: list[FileResult]) -> None:
        seen.extend(r.input for r in results)
        if killed or len(seen) < 3 * CHUNK:
            return
        # A worker holding two tasks: one running, one waiting behind it that cannot finish
        # before the kill lands, so at least one task surely has to run again elsewhere.
        busy = [(w, keys) for w, keys in client.processing().items() if len(keys) >= 2]
        if busy:
            killed.append(busy[0])
            os.kill(pids[busy[0][0]], signal.SIGKILL)   # no clean-up: as a lost machine

    out = tmp_path / "out"
    with distributed.get_task_stream(client) as stream:
        summary = run_batch(plan_batch([str(inputs)], out), model, client=client, chunk_size=CHUNK,
                            on_results=kill_a_busy_worker)
    assert killed, "no worker was busy to kill"
    worker, lost = killed[0]
    with pytest.raises(ProcessLookupError):
        os.kill(pids[worker], 0)
    # The tasks the dead worker held all completed, at least one on the other worker.
    done_on = {t["key"]: t["worker"] for t in stream.data}
    assert all(key in done_on for key in lost) and any(done_on[key] != worker for key in lost)
    assert (summary.written, summary.failed, summary.complete) == (N_FILES, 0, True)
    assert sorted(seen) == sorted(set(seen)) and len(seen) == N_FILES   # each file reported once
    assert tree_bytes(out) == expected   # no missing, no half, no leftover temporary file
    doc = json.loads((out / "_summary.json").read_text())
    assert doc["written"] == N_FILES and doc["failures"] == []


def test_cli_dask_local(dataset, tmp_path: Path) -> None:
    _, model_path, inputs, expected = dataset
    out = tmp_path / "out"
    subset = inputs / "subject03"
    assert main(["reconstruct", str(subset), "-o", str(out), "--model", str(model_path), "--dask", "local",
                 "--jobs", "2", "-q"]) == 0
    want = {k.split("/", 1)[1]: v for k, v in expected.items() if k.startswith("subject03/")}
    assert tree_bytes(out) == want
    doc = json.loads((out / "_summary.json").read_text())
    assert doc["backend"] == "dask" and doc["workers"] == 2 and doc["written"] == len(want)
