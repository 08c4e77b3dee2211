"""One file of a batch: its job, the settings every file shares, its result, and the worker's
run of a chunk of files (:func:`run_chunk`). Below both :mod:`.batch` (the local backends and the
whole batch) and :mod:`._dask` (the Dask backend), which send these to their workers."""

from __future__ import annotations

import contextlib
import os
import threading
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence as Seq

import numpy as np

from ..errors import KinectReconError, SkeletonError
from ..io.csv_npz import read_sequence, write_sequence_to
from ..method.model import Model
from ..sequence import Sequence

ResultsCallback = Callable[[list["FileResult"]], None]


@dataclass(frozen=True)
class FileJob:
    """One file to reconstruct: absolute input and output paths."""

    input: str
    output: str


# ---------------------------------------------------------------- one file

@dataclass(frozen=True)
class BatchSettings:
    """How every file of a batch is reconstructed; ``token`` names this run's temporary files."""

    method: str = "gp"
    engine: str = "rust"
    token: str = field(default_factory=lambda: uuid.uuid4().hex[:12])


@dataclass
class FileResult:
    """The outcome of one file: frames written, or the error that stopped it."""

    input: str
    output: str
    frames: int = 0
    error: str | None = None


def output_comment(method: str, input_path: str | os.PathLike[str]) -> str:
    """The comment line every reconstructed CSV carries (the same in single-file and batch runs)."""
    return f"reconstructed by kinect-recon {method} from {Path(input_path).name}"


class Runner:
    """Reconstructs one sequence at a time with one method; built once per worker (and thread:
    a Rust Reconstructor belongs to one thread), reset before each file."""

    def __init__(self, model: Model, settings: BatchSettings) -> None:
        self.model = model
        if settings.method == "gp" and settings.engine == "rust":
            from ..method.engine import Reconstructor, reconstruct_recording
            # One Rust core for every file (building it copies the model's arrays).
            rec = Reconstructor(model, skeleton_fit=False)

            def run(seq: Sequence) -> np.ndarray:
                return reconstruct_recording(model, seq, reconstructor=rec)
            self._run: Callable[[Sequence], np.ndarray] = run
        else:
            from ..evaluation.methods import make_method
            self._run = make_method(settings.method, model, engine=settings.engine)

    def __call__(self, seq: Sequence) -> np.ndarray:
        return self._run(seq)


def read_input(job: FileJob, model: Model) -> Sequence:
    """The input sequence of ``job``, checked against the model's joint set."""
    seq = read_sequence(job.input)
    if seq.skeleton.name != model.skeleton.name:
        raise SkeletonError(f"{job.input}: skeleton {seq.skeleton.name!r}, but the model is for "
                            f"{model.skeleton.name!r}")
    return seq


def write_output(seq: Sequence, positions: np.ndarray, job: FileJob, settings: BatchSettings) -> None:
    """Write the reconstruction of ``job`` atomically: a hidden name unique to this writer, then a
    rename. Two writers of one file (a task Dask re-ran) never share a temporary file, and a
    killed writer leaves only a hidden ``.part`` file, never a half output."""
    out = job.output
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    # The reconstruction's shape and finiteness (it fills every joint), checked once here
    # rather than through every check of a new Sequence.
    if positions.shape != seq.positions.shape or not np.isfinite(positions).all():
        raise KinectReconError(f"{job.input}: the reconstruction has shape {positions.shape} or "
                               "non-finite values; nothing written")
    folder, name = os.path.split(out)
    part = os.path.join(folder, f".{name}.{settings.token}-{uuid.uuid4().hex[:8]}.part"
                                f"{os.path.splitext(name)[1]}")
    result = Sequence.checked(seq.time, positions, seq.states, seq.skeleton)
    comments = [output_comment(settings.method, job.input)]
    try:
        try:
            write_sequence_to(result, part, comments=comments)
        except FileNotFoundError:   # the first file of its folder: make the folder (once)
            os.makedirs(folder, exist_ok=True)
            write_sequence_to(result, part, comments=comments)
        os.replace(part, out)
    except BaseException:
        with contextlib.suppress(OSError):   # never half an output: the temporary file goes
            os.unlink(part)
        raise


def describe_error(exc: BaseException, path: str) -> str:
    """One line for the summary, naming the file."""
    msg = str(exc) or type(exc).__name__
    if not isinstance(exc, KinectReconError):
        msg = f"{type(exc).__name__}: {msg}"
    return msg if path in msg else f"{path}: {msg}"


def reconstruct_file(runner: Runner, job: FileJob, settings: BatchSettings) -> FileResult:
    """Read, reconstruct and write one file; any error becomes the result's ``error``."""
    try:
        seq = read_input(job, runner.model)
        write_output(seq, runner(seq), job, settings)
        return FileResult(job.input, job.output, seq.n_frames)
    except Exception as exc:  # noqa: BLE001 - one bad file never stops the batch
        return FileResult(job.input, job.output, 0, describe_error(exc, job.input))


_local = threading.local()


def _runner_for(model: Model, settings: BatchSettings) -> Runner:
    """This thread's Runner for ``model`` (a Dask worker passes the same model object, the
    result of its model task, to every task, so the Rust core is built once per worker thread,
    not once per task)."""
    cache: dict[tuple[int, str, str], Runner] = _local.__dict__.setdefault("runners", {})
    key = (id(model), settings.method, settings.engine)
    runner = cache.get(key)
    if runner is None or runner.model is not model:
        if len(cache) >= 4:
            cache.clear()
        runner = cache[key] = Runner(model, settings)
    return runner


def run_chunk(model: Model, settings: BatchSettings, jobs: Seq[FileJob]) -> list[FileResult]:
    """Reconstruct a chunk of files (the task of a worker process or of Dask): one result each.

    Safe to run twice (a retried task): each output is rewritten identically and atomically.
    """
    runner = _runner_for(model, settings)
    return [reconstruct_file(runner, job, settings) for job in jobs]


def failed_chunk(jobs: Seq[FileJob], exc: BaseException, note: str = "") -> list[FileResult]:
    """A result for every file of a chunk that failed as a whole, with why (and ``note``)."""
    return [FileResult(j.input, j.output, 0, describe_error(exc, j.input) + note) for j in jobs]
