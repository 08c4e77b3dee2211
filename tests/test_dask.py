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

from kinect_recon.apps._dask import run_dask  # noqa: E402
from kinect_recon.apps.batch import BatchSettings, FileResult, chunked, plan_batch, run_batch  # noqa: E402
from kinect_recon.cli import main  # noqa: E402
from kinect_recon.method.model import save_model  # noqa: E402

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
    assert (summary.written, summary.failed, summary.complete) == (N_FILES, 0, True), summary.failures[:2]
    assert sorted(seen) == sorted(set(seen)) and len(seen) == N_FILES   # each file reported once
    assert tree_bytes(out) == expected   # no missing, no half, no leftover temporary file
    doc = json.loads((out / "_summary.json").read_text())
    assert doc["written"] == N_FILES and doc["failures"] == []


@pytest.mark.parametrize("moment", ["while the model is placed", "the model's only holder"])
def test_a_worker_killed_in_the_first_seconds_is_survived(dataset, client, tmp_path: Path, moment: str) -> None:
    """Issue 17: the model used to be scattered with broadcast=True, and a worker lost during
    the scheduler's replicate ended the run with ``KeyError: 'tcp://...'``. Now it is a task
    result with a recipe: killed at once after the model task is submitted (it may be running,
    or travelling), or killed as the only worker holding it before any chunk is submitted, the
    run completes with the single process's bytes."""
    model, _, inputs, expected = dataset
    subset = inputs / "subject02"
    want = {k.split("/", 1)[1]: v for k, v in expected.items() if k.startswith("subject02/")}
    pids = client.run(os.getpid)
    killed: list[str] = []

    def kill(c, model_future) -> None:
        if moment == "the model's only holder":
            distributed.wait(model_future)
            holders = c.who_has(model_future)[model_future.key]
            assert len(holders) == 1
            victim = holders[0]
        else:
            victim = sorted(pids)[0]
        os.kill(pids[victim], signal.SIGKILL)
        killed.append(victim)

    out = tmp_path / "out"
    plan = plan_batch([str(subset)], out)
    results: list[FileResult] = []
    run_dask(chunked(plan.todo, CHUNK), model, BatchSettings(), client=client, on_results=results.extend,
             _before_chunks=kill)
    assert killed
    with pytest.raises(ProcessLookupError):
        os.kill(pids[killed[0]], 0)
    assert sorted(r.input for r in results) == sorted(j.input for j in plan.todo)
    assert all(r.error is None for r in results), [r.error for r in results if r.error][:1]
    assert tree_bytes(out) == want


def test_a_cluster_that_fails_is_one_error_line_not_a_traceback(dataset, tmp_path: Path, capsys) -> None:
    """A scheduler that goes away mid-run (here: closed under the client) ends the command
    with ``error: ...`` and status 2."""
    _, model_path, inputs, _ = dataset
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                       dashboard_address=None)
    address = cluster.scheduler_address
    cluster.close()
    code = main(["reconstruct", str(inputs / "subject03"), "-o", str(tmp_path / "o"), "--model",
                 str(model_path), "--dask", address, "-q"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and "Traceback" not in err
    assert address in err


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
    from kinect_recon.apps import _dask
    assert _dask._IN_PROCESS_MODELS == {}   # the run's model is not kept after it
