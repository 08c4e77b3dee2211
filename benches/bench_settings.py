"""The energy search's cost: many energy settings of one model on the same recordings, one
``run_many`` per setting against ``run_many_settings`` (each recording's body frames and GP
predictions made once for all settings), with the ratio, on the same machine in the same run.

    .venv/bin/python benches/bench_settings.py [--model MODEL] [--settings 16] [--recordings 60]
                                               [--repeat 3]

The recordings are REAL UI-PRMD Kinect v2 takes (``../shared/data/ui_prmd``, through
``kinect_recon.uiprmd``; their mocap is not used) and the model is the bundled kinect_v2 one
(an ensemble of five) unless ``--model`` names another kinect_v2 model. The settings are the
first ``--settings`` of ``train``'s energy grid (``tune.GRID``). Every output is checked equal,
bit for bit, to ``run_many``'s. Best of ``--repeat`` for each.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from kinect_recon.default import default_model_path
from kinect_recon.evaluation.baselines.tuning import candidates
from kinect_recon.method.engine import run_many, run_many_settings
from kinect_recon.method.model import load_model
from kinect_recon.selection.tune import GRID

ROOT = Path(__file__).resolve().parents[1]
UIPRMD = ROOT.parent / "shared" / "data" / "ui_prmd"


def best_of(repeat: int, fn) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, help="a kinect_v2 model (default: the bundled one)")
    ap.add_argument("--settings", type=int, default=16)
    ap.add_argument("--recordings", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    if not UIPRMD.is_dir():
        print(f"error: {UIPRMD} not found (the shared UI-PRMD data)", file=sys.stderr)
        return 2
    from kinect_recon.io import load_pairs
    from kinect_recon.uiprmd import import_uiprmd

    model = load_model(args.model or default_model_path("kinect_v2"))
    with tempfile.TemporaryDirectory() as tmp:
        import_uiprmd(UIPRMD, Path(tmp), progress=False)
        seqs = [p.kinect for p in load_pairs(tmp)[:args.recordings]]
    settings = candidates(GRID)[:args.settings]
    frames = sum(s.n_frames for s in seqs)
    t_each, each = best_of(args.repeat, lambda: [run_many(model, seqs, **c) for c in settings])
    t_shared, shared = best_of(args.repeat, lambda: run_many_settings(model, seqs, settings))
    same = all(np.array_equal(a, b) for u, v in zip(each, shared) for a, b in zip(u, v))
    print(f"{len(seqs)} REAL UI-PRMD recordings ({frames} frames), {len(settings)} energy settings, "
          f"model of {len(model.ensemble)} (ensemble); best of {args.repeat}")
    print(f"  run_many per setting   {t_each:7.2f} s  ({frames * len(settings) / t_each / 1e3:6.1f}k frame-settings/s)")
    print(f"  run_many_settings      {t_shared:7.2f} s  ({frames * len(settings) / t_shared / 1e3:6.1f}k frame-settings/s)")
    print(f"  ratio                  {t_each / t_shared:7.2f}x   outputs bit for bit equal: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
