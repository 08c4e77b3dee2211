"""Batch reconstruction of whole datasets: folders and glob patterns in, a mirrored tree out.

``kinect-recon reconstruct INPUT_DIR -o OUTPUT_DIR`` (or a pattern such as ``'data/**/*.csv'``)
reconstructs every ``.csv``/``.npz`` sequence found and writes it under OUTPUT_DIR at the same
relative path. The batch is resumable and never stops on one bad file:

- each output is written under a hidden temporary name (unique per writer) and renamed when
  whole, so a file at its final name is complete; a re-run skips those (``overwrite=False``);
- a file that cannot be read or reconstructed becomes a failure in the summary, with its error;
- the summary (files, frames, skipped, failures, throughput) is written as JSON, by default
  ``OUTPUT_DIR/_summary.json``; it also records the model and method, so a re-run with another
  model refuses to mix its outputs with the old ones unless told to overwrite.

Backends, all giving byte-identical outputs: one process (``jobs=1``), threads (``threads``:
N threads of this process, each reading, reconstructing and writing whole files; the Rust
reader, core and writer release the GIL), local processes (``processes``: a
:class:`~concurrent.futures.ProcessPoolExecutor`, the model sent once per worker), and a Dask
cluster (:mod:`kinect_recon._dask`). ``docs/batch.md`` has the measurements behind
:data:`DEFAULT_BACKEND`.
"""

from __future__ import annotations

import glob
import hashlib
import json
import math
import os
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence as Seq

import numpy as np

from ..errors import FormatError, KinectReconError
from ..io.csv_npz import SUFFIXES, read_sequence
from ..method.model import Model
from .batch_jobs import (BatchSettings, FileJob, FileResult, ResultsCallback, Runner,  # noqa: F401
                         describe_error, failed_chunk, output_comment, reconstruct_file, run_chunk)

__all__ = ["BACKENDS", "DEFAULT_BACKEND", "BatchPlan", "BatchSettings", "BatchSummary", "FileJob",
           "FileResult", "is_batch_input", "plan_batch", "run_batch", "run_chunk", "write_summary"]

BACKENDS = ("threads", "processes")
#: The older name of ``threads`` (a reader thread feeding ``run_many``'s rayon threads), kept
#: so that ``--backend rayon`` still works; it now runs the threads backend.
BACKEND_ALIASES = {"rayon": "threads"}
#: The faster local backend on the measurements of ``benches/bench_batch.py`` (docs/batch.md):
#: reading, reconstructing and writing all run in Rust with the GIL released, so threads that
#: each take whole files scale like processes without spawning interpreters or copying the model.
DEFAULT_BACKEND = "threads"
SUMMARY_NAME = "_summary.json"
#: Ground-truth halves of paired folders (FORMATS.md) are not sensor recordings: left out.
GROUND_TRUTH_TAILS = tuple(f".mocap{ext}" for ext in SUFFIXES)



# ---------------------------------------------------------------- planning

@dataclass
class BatchPlan:
    """What a batch will do: the files to reconstruct, those already complete, those left out."""

    output_dir: Path
    todo: list[FileJob]
    skipped: list[FileJob]
    ignored: list[str] = field(default_factory=list)

    @property
    def n_files(self) -> int:
        return len(self.todo) + len(self.skipped)


def is_glob(spec: str) -> bool:
    """Whether ``spec`` is a glob pattern (``*``, ``?`` or ``[``) rather than a plain path."""
    return any(c in spec for c in "*?[")


def is_batch_input(inputs: Seq[str]) -> bool:
    """Whether ``reconstruct`` runs as a batch: several inputs, a folder or a pattern. One plain
    path (existing or not) keeps the single-file command of FORMATS.md."""
    if len(inputs) != 1:
        return True
    spec = inputs[0]
    return Path(spec).is_dir() or (is_glob(spec) and not Path(spec).exists())


def _is_hidden(name: str) -> bool:
    return name.startswith(".")


def _walk(folder: Path, exclude: Path) -> list[Path]:
    """Sequence files under ``folder``, sorted; hidden entries and ``exclude`` are passed over."""
    found: list[Path] = []
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(d for d in dirnames if not _is_hidden(d)
                             and Path(os.path.abspath(os.path.join(dirpath, d))) != exclude)
        found.extend(Path(dirpath, f) for f in sorted(filenames)
                     if not _is_hidden(f) and Path(f).suffix.lower() in SUFFIXES)
    return found


def _glob_base(pattern: str) -> Path:
    """The folder a pattern's matches are mirrored from: its leading parts without wildcards."""
    parts = []
    for part in Path(pattern).parts:
        if is_glob(part):
            break
        parts.append(part)
    return Path(*parts) if parts else Path(".")


def _expand(spec: str, exclude: Path) -> tuple[Path, list[Path]]:
    """``(base, files)`` of one INPUT: a file, a folder (walked) or a glob pattern."""
    path = Path(spec)
    if path.is_file():
        return path.parent, [path]
    if path.is_dir():
        return path, _walk(path, exclude)
    if not is_glob(spec):
        raise FormatError(f"{spec}: no such file or folder")
    files: list[Path] = []
    for match in sorted(glob.glob(spec, recursive=True)):
        m = Path(match)
        if m.is_dir():
            files.extend(_walk(m, exclude))
        elif m.suffix.lower() in SUFFIXES:
            files.append(m)
    return _glob_base(spec), files


def plan_batch(inputs: Seq[str], output_dir: str | os.PathLike[str],
               overwrite: bool = False) -> BatchPlan:
    """Find the sequences of ``inputs`` (files, folders, glob patterns) and their outputs.

    Outputs mirror the inputs' tree below the inputs' common folder. Files named
    ``*.mocap.csv``/``*.mocap.npz`` (ground truth) are left out; an existing output counts as
    complete (outputs are only ever renamed into place whole) unless ``overwrite``.
    """
    out_dir = Path(os.path.abspath(output_dir))
    if out_dir.exists() and not out_dir.is_dir():
        raise FormatError(f"{output_dir}: not a folder (a batch writes a folder of outputs)")
    expanded = [_expand(spec, out_dir) for spec in inputs]
    root = Path(os.path.commonpath([os.path.abspath(base) for base, _ in expanded]))
    todo: list[FileJob] = []
    skipped: list[FileJob] = []
    ignored: list[str] = []
    seen: set[str] = set()
    for _, files in expanded:
        for f in files:
            src = Path(os.path.abspath(f))
            real = os.path.realpath(src)
            if real in seen:
                continue
            seen.add(real)
            if src.name.lower().endswith(GROUND_TRUTH_TAILS):
                ignored.append(str(src))
                continue
            dst = out_dir / src.relative_to(root)
            # An output that is its input exists (through a link, say): only then resolve it.
            exists = dst.exists()
            if exists and os.path.realpath(dst) == real:
                raise FormatError(f"{dst}: the output would overwrite its input; choose another "
                                  "OUTPUT folder")
            job = FileJob(str(src), str(dst))
            (skipped if exists and dst.is_file() and not overwrite else todo).append(job)
    if not todo and not skipped:
        what = "ground-truth (.mocap) files only" if ignored else "no .csv or .npz sequences"
        raise FormatError(f"{', '.join(inputs)}: {what} found")
    return BatchPlan(out_dir, todo, skipped, ignored)


def first_skeleton(plan: BatchPlan, tries: int = 8) -> str:
    """The joint set of the batch's first readable input (the model is loaded for it); the
    default joint set where none of the first ``tries`` files reads (each then fails alone)."""
    from ..skeletons import DEFAULT_SKELETON
    for job in (plan.todo or plan.skipped)[:tries]:
        try:
            return read_sequence(job.input).skeleton.name
        except KinectReconError:
            continue
    return DEFAULT_SKELETON


def chunked(jobs: Seq[FileJob], size: int) -> list[list[FileJob]]:
    """``jobs`` in consecutive chunks of ``size`` (the unit of work sent to a worker)."""
    return [list(jobs[i:i + size]) for i in range(0, len(jobs), max(1, size))]


def default_chunk_size(n_files: int, workers: int, per_worker: int = 8) -> int:
    """About ``per_worker`` chunks per worker (eight: balance and cheap retries), 1 to 64 files
    each."""
    return max(1, min(64, math.ceil(n_files / max(1, per_worker * workers))))


#: Chunks per worker of ``--dask local``: its workers live in this process and cannot be lost
#: alone, so no retry is to be kept cheap, and each task costs Dask's own work (docs/batch.md).
LOCAL_DASK_CHUNKS_PER_WORKER = 4


# ---------------------------------------------------------------- local backends

def _run_serial(jobs: Seq[FileJob], model: Model, settings: BatchSettings,
                on_results: ResultsCallback) -> None:
    runner = Runner(model, settings)
    for job in jobs:
        on_results([reconstruct_file(runner, job, settings)])


_worker: dict[str, Any] = {}


def _init_process(model: Model, settings: BatchSettings) -> None:
    """Worker-process start: keep the model (sent once) and use one BLAS thread per process."""
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)
    _worker.update(model=model, settings=settings)


def _process_chunk(jobs: list[FileJob]) -> list[FileResult]:
    return run_chunk(_worker["model"], _worker["settings"], jobs)


def _run_processes(chunks: Seq[list[FileJob]], model: Model, settings: BatchSettings, workers: int,
                   on_results: ResultsCallback) -> None:
    """Chunks of files over ``workers`` spawned processes (spawn: safe beside threads)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_process,
                             initargs=(model, settings)) as pool:
        _drain({pool.submit(_process_chunk, chunk): chunk for chunk in chunks}, on_results)


def _run_threads(chunks: Seq[list[FileJob]], model: Model, settings: BatchSettings, threads: int,
                 on_results: ResultsCallback) -> None:
    """Chunks of files over ``threads`` threads of this process, each with its own Rust core
    (:func:`run_chunk`): the Rust reader, reconstruction and writer release the GIL, so the
    threads run in parallel but for a little Python per file."""
    with ThreadPoolExecutor(max_workers=threads) as pool:
        _drain({pool.submit(run_chunk, model, settings, chunk): chunk for chunk in chunks}, on_results)


def _drain(futures: dict[Future, list[FileJob]], on_results: ResultsCallback) -> None:
    """Each chunk's results as its future finishes; a chunk whose future raised (a dead worker
    process; in threads, a bug: run_chunk keeps errors per file) fails every file of it."""
    from concurrent.futures import as_completed

    for fut in as_completed(futures):
        try:
            results = fut.result()
        except Exception as exc:  # noqa: BLE001 - one lost chunk fails its files, not the batch
            results = failed_chunk(futures[fut], exc)
        on_results(results)


# ---------------------------------------------------------------- summary and the whole batch

def model_fingerprint(model: Model) -> str:
    """SHA-256 of everything in ``model`` that changes a reconstruction."""
    h = hashlib.sha256()

    def add(a: Any) -> None:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())

    for i, m in enumerate(model.ensemble):       # an ensemble's members after the model itself
        if i:
            h.update(f"member {i} {m.inputs}".encode())
        for a in (m.ref_lengths, m.ref_pose, m.var_temporal, m.var_offset):
            add(a)
        for gp in m.gps:
            h.update(b"gp" if gp is not None else b"none")
            for k, v in sorted((gp.to_arrays() if gp is not None else {}).items()):
                h.update(k.encode())
                add(v)
    for k, v in sorted(model.extras.items()):
        h.update(k.encode())
        add(v)
    h.update(json.dumps([model.skeleton.name, model.energy.to_dict(), model.up, model.inputs,
                         model.extras_meta], sort_keys=True, default=str).encode())
    return h.hexdigest()


@dataclass
class BatchSummary:
    """The outcome of a batch; :meth:`to_json` is the summary file's content."""

    output_dir: str
    backend: str
    workers: int
    method: str
    engine: str
    model_sha256: str
    files: int
    skipped: int
    ignored: int
    written: int = 0
    failed: int = 0
    frames: int = 0
    seconds: float = 0.0
    complete: bool = False
    failures: list[dict[str, str]] = field(default_factory=list)

    def add(self, results: Iterable[FileResult]) -> None:
        for r in results:
            if r.error is None:
                self.written += 1
                self.frames += r.frames
            else:
                self.failed += 1
                self.failures.append({"input": r.input, "error": r.error})

    def to_json(self) -> dict[str, Any]:
        doc = dict(self.__dict__)
        doc["failures"] = sorted(self.failures, key=lambda f: f["input"])
        s = self.seconds
        doc["files_per_s"] = self.written / s if s > 0 else None
        doc["frames_per_s"] = self.frames / s if s > 0 else None
        return doc


def write_summary(summary: BatchSummary, path: str | os.PathLike[str]) -> None:
    """Write the summary JSON through a temporary name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(summary.to_json(), indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def check_previous(summary_path: Path, summary: BatchSummary) -> None:
    """Refuse to resume into outputs another model or method made (skipped files would mix)."""
    try:
        prev = json.loads(summary_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    for key in ("model_sha256", "method", "engine"):
        if isinstance(prev, dict) and prev.get(key) not in (None, getattr(summary, key)):
            raise KinectReconError(
                f"{summary_path}: the outputs in {summary.output_dir} were made with another "
                f"{key.replace('_sha256', '')} ({prev[key]!r}); pass --overwrite to redo them")


class _Progress:
    """A tqdm bar over files with the frames/s so far."""

    def __init__(self, total: int, enabled: bool) -> None:
        from tqdm import tqdm
        self.bar = tqdm(total=total, desc="reconstruct", unit="file", disable=not enabled,
                        file=sys.stderr)
        self.t0 = time.perf_counter()
        self.frames = 0

    def update(self, results: list[FileResult]) -> None:
        self.frames += sum(r.frames for r in results)
        dt = time.perf_counter() - self.t0
        self.bar.set_postfix_str(f"{self.frames / dt:,.0f} frames/s" if dt > 0 else "", refresh=False)
        self.bar.update(len(results))

    def close(self) -> None:
        self.bar.close()


def _cleanup(output_dir: Path, token: str) -> None:
    """Remove what killed writers of this run left: hidden temporary files with its token."""
    for leftover in output_dir.rglob(f".*{token}-*"):
        try:
            leftover.unlink()
        except OSError:
            pass


def run_batch(plan: BatchPlan, model: Model, settings: BatchSettings | None = None, *,
              jobs: int = 1, backend: str = DEFAULT_BACKEND, dask: str | None = None,
              client: Any = None, chunk_size: int | None = None, progress: bool = False,
              summary_path: str | os.PathLike[str] | None = None,
              on_results: ResultsCallback | None = None) -> BatchSummary:
    """Reconstruct every file of ``plan`` and write the summary; returns it.

    ``jobs``: local workers (0: one per core); with ``dask`` (a scheduler address, or ``"local"``
    for a LocalCluster of ``jobs`` workers) or an existing dask ``client`` the files go to the
    cluster instead. ``backend`` picks the local parallel path (:data:`BACKENDS`; ``"rayon"`` is
    the older name of ``"threads"``); ``threads`` applies to the ``gp`` method on the Rust engine,
    other methods (NumPy, holding the GIL) use processes.
    ``on_results`` is called with each finished chunk's results (after the progress bar).
    """
    settings = settings or BatchSettings()
    backend = BACKEND_ALIASES.get(backend, backend)
    if backend not in BACKENDS:
        raise KinectReconError(f"unknown backend {backend!r} (available: {', '.join(BACKENDS)})")
    workers = jobs if jobs > 0 else (os.cpu_count() or 1)
    distributed = dask is not None or client is not None
    if distributed:
        name = "dask"
    elif workers == 1:
        name = "serial"
    elif backend == "threads" and settings.method == "gp" and settings.engine == "rust":
        name = "threads"
    else:
        name = "processes"
    summary = BatchSummary(output_dir=str(plan.output_dir), backend=name, workers=workers,
                           method=settings.method, engine=settings.engine,
                           model_sha256=model_fingerprint(model), files=plan.n_files,
                           skipped=len(plan.skipped), ignored=len(plan.ignored))
    path = Path(summary_path) if summary_path is not None else plan.output_dir / SUMMARY_NAME
    if plan.skipped:
        check_previous(path, summary)
    write_summary(summary, path)   # "complete": false until the end: a record for a resumed run
    bar = _Progress(len(plan.todo), progress)

    def collect(results: list[FileResult]) -> None:
        summary.add(results)
        bar.update(results)
        if on_results is not None:
            on_results(results)

    t0 = time.perf_counter()
    try:
        if plan.todo:
            per_worker = LOCAL_DASK_CHUNKS_PER_WORKER if dask == "local" and client is None else 8
            size = chunk_size or default_chunk_size(len(plan.todo), workers, per_worker)
            if distributed:
                from ._dask import run_dask
                summary.workers = run_dask(chunked(plan.todo, size), model, settings, address=dask,
                                           client=client, n_workers=workers, on_results=collect)
            elif name == "serial":
                _run_serial(plan.todo, model, settings, collect)
            elif name == "threads":
                _run_threads(chunked(plan.todo, size), model, settings, workers, collect)
            else:
                _run_processes(chunked(plan.todo, size), model, settings, workers, collect)
    finally:
        bar.close()
        summary.seconds = time.perf_counter() - t0
        _cleanup(plan.output_dir, settings.token)
        summary.complete = summary.written + summary.failed == len(plan.todo)
        write_summary(summary, path)
    return summary
