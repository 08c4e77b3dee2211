"""Wall time of ``kinect-recon reconstruct FILE -o OUT`` on one short file, from the shell: the
start-up a user pays per command (interpreter, imports, model load, read, reconstruct, novelty
check, write), as the median of several runs.

    .venv/bin/python benches/bench_startup.py [--frames 300] [--runs 11] [--model MODEL]
                                              [--source DIR ...] [--json FILE]

The input is SIMULATED (``tests/batch_data.py``: a stick figure turned into a Kinect-like
recording). Each ``--source DIR`` is another checkout's ``python/`` folder (with its extension
built in place), timed in the same run, interleaved with this one, so that before and after
are measured side by side; without it only the installed package is timed. Bytecode caching
is on, as for an installed package (``PYTHONDONTWRITEBYTECODE`` is removed from the
environment), and one unmeasured run per source warms the caches first.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from batch_data import write_dataset  # noqa: E402


def command(src: str | None, inp: Path, out: Path, model: str | None) -> tuple[list[str], dict[str, str]]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    if src is not None:
        env["PYTHONPATH"] = src
    cmd = [sys.executable, "-m", "kinect_recon", "reconstruct", str(inp), "-o", str(out)]
    if model:
        cmd += ["--model", model]
    return cmd, env


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--runs", type=int, default=11)
    ap.add_argument("--model", help="a model file (default: the bundled default model)")
    ap.add_argument("--source", action="append", default=[], metavar="DIR",
                    help="another checkout's python/ folder to time beside the installed package")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        inp = write_dataset(Path(tmp) / "in", 1, frames=(args.frames, args.frames), seed=3)[0]
        sources: list[str | None] = [None, *args.source]
        times: dict[str, list[float]] = {str(s or "installed"): [] for s in sources}
        outputs: dict[str, bytes] = {}
        for k in range(args.runs + 1):
            for s in sources:
                out = Path(tmp) / f"out{len(outputs)}.csv"
                cmd, env = command(s, inp, out, args.model)
                t0 = time.perf_counter()
                done = subprocess.run(cmd, env=env, capture_output=True, text=True)
                wall = time.perf_counter() - t0
                if done.returncode != 0:
                    raise SystemExit(f"{s or 'installed'}: exit {done.returncode}: {done.stderr.strip()[-500:]}")
                if k:   # the first round warms the caches
                    times[str(s or "installed")].append(wall)
                outputs[str(s or "installed")] = out.read_bytes()
                out.unlink()
    base = statistics.median(times["installed"])
    print(f"kinect-recon reconstruct of one {args.frames}-frame file (SIMULATED), {args.runs} runs each, "
          f"median wall s (min-max), {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    rows = []
    for name, ts in times.items():
        med = statistics.median(ts)
        same = outputs[name] == outputs["installed"]
        rows.append({"source": name, "median_s": med, "min_s": min(ts), "max_s": max(ts), "runs": ts,
                     "same_output_as_installed": same})
        print(f"  {name:40s} {med:6.3f} ({min(ts):.3f}-{max(ts):.3f})  {med / base:5.2f}x installed"
              f"{'' if same else '  (output differs)'}")
    if args.json:
        Path(args.json).write_text(json.dumps({"frames": args.frames, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
