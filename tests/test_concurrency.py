"""Threads: separate Reconstructors running at once give, bit for bit, the results of running them
one after the other; one Rust Reconstructor used from two threads at once refuses the second
caller with a RuntimeError (the binding's borrow check) instead of racing on its state.

Data: SIMULATED pairs (tests/synthetic.py) with injected faults.
"""

from __future__ import annotations

import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

import kinect_recon as kr  # noqa: E402
from kinect_recon import reference  # noqa: E402
from kinect_recon.method.engine import run_many  # noqa: E402
from kinect_recon.method.model import Model  # noqa: E402
from kinect_recon.sequence import Sequence  # noqa: E402
from kinect_recon.method.train import TrainConfig, train_model  # noqa: E402

USERS = 6


@pytest.fixture(scope="module")
def model() -> Model:
    pairs = [synthetic_pair(f"t{i}", i, frames=120) for i in range(3)]
    return train_model(pairs, TrainConfig(inducing=16, fit_frames=200, max_iter=10), progress=False)


@pytest.fixture(scope="module")
def users() -> list[Sequence]:
    """Six users' recordings, each with a different fault: NaN joints, lost frames, a gap, a
    teleport."""
    out = []
    for u in range(USERS):
        seq = synthetic_pair(f"u{u}", 100 + u, frames=300).kinect
        pos, states, time = seq.positions.copy(), seq.states.copy(), seq.time.copy()
        rng = np.random.default_rng(u)
        pos[rng.integers(300, size=20), rng.integers(20, size=20)] = np.nan
        states[np.isnan(pos).any(axis=2)] = 0
        states[100 + u:105 + u] = 0
        time[200:] += 0.1 * u
        pos[250 + u:] += [1.5, 0.0, 0.5]
        out.append(Sequence(time, pos, states, seq.skeleton))
    return out


def _step_through(rec: kr.Reconstructor | reference.Reconstructor, seq: Sequence) -> tuple[np.ndarray, list[str]]:
    out = np.empty_like(seq.positions)
    status = []
    for t in range(seq.n_frames):
        out[t] = rec.step(seq.positions[t], seq.states[t], seq.time[t])
        status.append(rec.last_status)
    return out, status


@pytest.mark.parametrize("solver", ["closed", "gauss-newton"])
def test_reconstructors_in_threads_equal_the_sequential_results(model: Model, users: list[Sequence],
                                                                 solver: str) -> None:
    sequential = [_step_through(kr.Reconstructor(model, solver=solver), s) for s in users]
    barrier = threading.Barrier(USERS)

    def user(seq: Sequence) -> tuple[np.ndarray, list[str]]:
        rec = kr.Reconstructor(model, solver=solver)
        barrier.wait()              # all threads step at the same time
        return _step_through(rec, seq)

    with ThreadPoolExecutor(USERS) as pool:
        threaded = list(pool.map(user, users))
    for (want, want_status), (got, got_status) in zip(sequential, threaded):
        np.testing.assert_array_equal(got, want)
        assert got_status == want_status
    assert any("held" in s for _, s in sequential) and any("reset" in s for _, s in sequential)


def test_whole_runs_in_threads_and_run_many_equal_the_sequential_results(model: Model,
                                                                         users: list[Sequence]) -> None:
    sequential = [kr.Reconstructor(model).run(s.positions, s.states, s.time) for s in users]
    with ThreadPoolExecutor(USERS) as pool:
        threaded = list(pool.map(lambda s: kr.Reconstructor(model).run(s.positions, s.states, s.time), users))
    batched = run_many(model, users, threads=3)
    for want, got, many in zip(sequential, threaded, batched):
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(many, want)


def test_reference_reconstructors_in_threads_equal_the_sequential_results(model: Model,
                                                                          users: list[Sequence]) -> None:
    short = [s.slice(0, 60) for s in users[:3]]
    sequential = [_step_through(reference.Reconstructor(model), s) for s in short]
    with ThreadPoolExecutor(3) as pool:
        threaded = list(pool.map(lambda s: _step_through(reference.Reconstructor(model), s), short))
    for (want, ws), (got, gs) in zip(sequential, threaded):
        np.testing.assert_array_equal(got, want)
        assert gs == ws


def test_one_reconstructor_from_two_threads_refuses_the_second_caller(model: Model, users: list[Sequence]) -> None:
    seq = users[0]
    long = Sequence(np.arange(30000) / 30.0, np.tile(seq.positions, (100, 1, 1)),
                    np.tile(seq.states, (100, 1)), seq.skeleton)
    rec = kr.Reconstructor(model)
    started, done = threading.Event(), threading.Event()
    result: dict[str, object] = {}

    def busy() -> None:
        started.set()
        try:
            result["out"] = rec.run(long.positions, long.states, long.time)
        except BaseException as exc:  # noqa: BLE001 - reported by the main thread
            result["error"] = exc
        done.set()

    worker = threading.Thread(target=busy)
    worker.start()
    started.wait()
    refused, attempts = [], 0
    while not done.is_set():
        attempts += 1
        try:
            rec.step(seq.positions[0], seq.states[0], 1e6 + attempts)
        except RuntimeError as exc:
            refused.append(str(exc))
        try:
            _ = rec.last_status
        except RuntimeError as exc:
            refused.append(str(exc))
    worker.join()
    assert "error" not in result, result.get("error")
    assert refused, f"the second thread was never refused in {attempts} attempts"
    assert all("in use by another thread" in m for m in refused)
    out = result["out"]
    assert isinstance(out, np.ndarray) and np.all(np.isfinite(out))
    # The object still works afterwards and, reset, gives what a fresh one gives.
    rec.reset()
    np.testing.assert_array_equal(rec.run(seq.positions, seq.states, seq.time),
                                  kr.Reconstructor(model).run(seq.positions, seq.states, seq.time))
