"""Throughput of batch reconstruction (files/s, frames/s): one process, ``--jobs N`` with each
local backend (threads, processes), and a local Dask cluster, on the same generated dataset, with
the ratios to the single process.

    .venv/bin/python benches/bench_batch.py [--files 300] [--frames 60,120] [--jobs 2]
                                            [--ext .csv] [--model MODEL] [--repeat 3] [--json FILE]

The dataset is SIMULATED (the stick figures of ``tests/synthetic.py``, cut into short files by
``tests/batch_data.py``), written to a temporary folder. Without ``--model`` a kinect_v1 model
with M = 128 inducing inputs per joint (the default size) is trained on synthetic pairs first.
Each run writes a fresh output tree (nothing skipped) and its wall time includes starting the
workers (the process pool, the in-process LocalCluster); both starts are also timed alone.
Every run's outputs are checked byte-identical to the single process's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from batch_data import small_model, tree_bytes, write_dataset  # noqa: E402

from kinect_recon.batch import BatchSettings, plan_batch, run_batch  # noqa: E402
from kinect_recon.model import load_model  # noqa: E402


def timed_run(name: str, inputs: Path, out: Path, model, **kwargs) -> dict:
    t0 = time.perf_counter()
    summary = run_batch(plan_batch([str(inputs)], out), model, BatchSettings(), **kwargs)
    wall = time.perf_counter() - t0
    if summary.failed:
        raise SystemExit(f"{name}: {summary.failed} files failed: {summary.failures[:1]}")
    return {"run": name, "backend": summary.backend, "workers": summary.workers,
            "files": summary.written, "frames": summary.frames, "seconds": wall,
            "files_per_s": summary.written / wall, "frames_per_s": summary.frames / wall}


def component_costs(model, folder: Path, ext: str, repeat: int = 5) -> dict[str, float]:
    """One thread, best of ``repeat``: microseconds per frame to read, reconstruct and write
    60 files of ``ext`` (what bounds each backend: only processes run the I/O in parallel)."""
    from kinect_recon.engine import Reconstructor
    from kinect_recon.io import read_sequence, write_sequence

    files = write_dataset(folder, 60, frames=(60, 120), ext=ext, seed=1)
    rec = Reconstructor(model)
    best = {"read": float("inf"), "reconstruct": float("inf"), "write": float("inf")}
    frames = 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        seqs = [read_sequence(f) for f in files]
        t1 = time.perf_counter()
        outs = []
        for seq in seqs:
            rec.reset()
            outs.append(rec.run(seq.positions, seq.states, seq.time))
        t2 = time.perf_counter()
        for f, seq, out in zip(files, seqs, outs):   # fresh names, as a batch writes
            write_sequence(seq.with_positions(out), f.with_name(f"out{_}_" + f.name))
        t3 = time.perf_counter()
        frames = sum(seq.n_frames for seq in seqs)
        for key, dt in (("read", t1 - t0), ("reconstruct", t2 - t1), ("write", t3 - t2)):
            best[key] = min(best[key], dt)
    return {f"{key}_us_per_frame": dt / frames * 1e6 for key, dt in best.items()}


def pool_start_seconds(workers: int, model) -> float:
    """Starting the process pool of the ``processes`` backend, up to every worker's first result."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from kinect_recon import batch
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=batch._init_process, initargs=(model, BatchSettings())) as pool:
        list(pool.map(batch._process_chunk, [[] for _ in range(workers)]))
        return time.perf_counter() - t0


def cluster_start_seconds(workers: int) -> float:
    import logging

    import distributed
    logging.getLogger("distributed").setLevel(logging.WARNING)   # as --dask local does
    t0 = time.perf_counter()
    with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as c:
        c.wait_for_workers(workers)
        return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=300)
    ap.add_argument("--frames", default="60,120", help="min,max frames per file")
    ap.add_argument("--jobs", type=int, default=2, help="workers of the parallel runs")
    ap.add_argument("--ext", choices=[".csv", ".npz"], default=".csv")
    ap.add_argument("--model", help="a model file (default: train M = 128 on synthetic pairs)")
    ap.add_argument("--inducing", type=int, default=128)
    ap.add_argument("--repeat", type=int, default=3, help="rounds of all runs; the fastest of each is kept")
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    lo, hi = (int(x) for x in args.frames.split(","))
    model = load_model(args.model) if args.model else small_model(inducing=args.inducing)

    runs = [("1 process", {"jobs": 1}),
            (f"--jobs {args.jobs} processes", {"jobs": args.jobs, "backend": "processes"}),
            (f"--jobs {args.jobs} threads", {"jobs": args.jobs, "backend": "threads"})]
    if not args.no_dask:
        runs.append((f"--dask local ({args.jobs} workers)", {"jobs": args.jobs, "dask": "local"}))
    best: dict[str, dict] = {}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        inputs = Path(tmp) / "in"
        write_dataset(inputs, args.files, frames=(lo, hi), ext=args.ext)
        expected = None
        for k in range(args.repeat):   # rounds over every run, so a busy spell hits all alike
            for i, (name, kwargs) in enumerate(runs):
                out = Path(tmp) / f"out_{i}_{k}"
                row = timed_run(name, inputs, out, model, **kwargs)
                got = tree_bytes(out)
                expected = expected if expected is not None else got
                if got != expected:
                    raise SystemExit(f"{name}: outputs differ from the single process's")
                if name not in best or row["seconds"] < best[name]["seconds"]:
                    best[name] = row
        start = None if args.no_dask else min(cluster_start_seconds(args.jobs) for _ in range(args.repeat))
        pool_start = min(pool_start_seconds(args.jobs, model) for _ in range(args.repeat))
        costs = component_costs(model, Path(tmp) / "costs", args.ext)
    rows = [best[name] for name, _ in runs]
    load = (load_before[0], os.getloadavg()[0])

    base = rows[0]["seconds"]
    print(f"{args.files} files, {rows[0]['frames']} frames ({args.ext}, {lo}-{hi} frames each, SIMULATED), "
          f"M = {model.gps[0].Z.shape[0] if model.gps[0] is not None else '?'}; "
          f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}, load average "
          f"{load[0]:.1f} before, {load[1]:.1f} after; best of {args.repeat}")
    print(f"{'run':<30}{'seconds':>9}{'files/s':>10}{'frames/s':>11}{'vs 1 process':>14}")
    for r in rows:
        r["ratio"] = base / r["seconds"]
        print(f"{r['run']:<30}{r['seconds']:>9.2f}{r['files_per_s']:>10.1f}{r['frames_per_s']:>11.0f}"
              f"{r['ratio']:>13.2f}x")
    io = costs["read_us_per_frame"] + costs["write_us_per_frame"]
    print(f"one thread, us/frame: read {costs['read_us_per_frame']:.1f}, reconstruct "
          f"{costs['reconstruct_us_per_frame']:.1f}, write {costs['write_us_per_frame']:.1f} "
          f"(read + write {io:.1f})")
    print(f"(included above: starting the process pool {pool_start:.2f} s"
          + (f", the LocalCluster {start:.2f} s)" if start is not None else ")"))
    if args.json:
        Path(args.json).write_text(json.dumps({"files": args.files, "frames": [lo, hi], "ext": args.ext,
                                               "cores": os.cpu_count(), "cluster_start_s": start,
                                               "pool_start_s": pool_start, "one_thread_costs": costs,
                                               "load_average": load, "repeat": args.repeat,
                                               "runs": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
