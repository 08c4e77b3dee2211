"""The selection's scoring cost: many energy settings, and many fallback gates, of one model on
the same recordings, one ``run_many`` per setting or gated model against ``run_many_settings`` /
``run_many_variants`` (each recording's body frames and raw GP predictions made once for all),
with the ratios, on the same machine in the same run.

    .venv/bin/python benches/bench_settings.py [--model MODEL] [--settings 16] [--recordings 60]
                                               [--repeat 3]

The recordings are REAL UI-PRMD Kinect v2 takes (``../shared/data/ui_prmd``, through
``kinect_recon.uiprmd``; their mocap is not used) and the model is the bundled kinect_v2 one
(an ensemble of five) unless ``--model`` names another kinect_v2 model. The settings are the
first ``--settings`` of ``train``'s energy grid (``tune.GRID``), with the free output as the
selection scores them (a model's skeleton fit is a later stage); the gates, every fallback the
selection's calibration scores (``select.calibration_gates``: the exponents x reaches x knees,
the floor and the pass-through). Every output is checked equal, bit for bit, to ``run_many``'s. Best of
``--repeat`` for each.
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
from kinect_recon.method.engine import run_many, run_many_settings, run_many_variants
from kinect_recon.method.model import load_model
from kinect_recon.selection.select import calibration_gates, with_shrink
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
    # The free output, as the selection's gate and energy stages run (its output stage comes
    # after): a setting with the skeleton fit runs on its own and shares nothing.
    settings = [{**c, "skeleton_fit": False} for c in candidates(GRID)[:args.settings]]
    gates = calibration_gates()
    free = {"skeleton_fit": False}
    gated = [with_shrink(model, *g) for g in gates]
    frames = sum(s.n_frames for s in seqs)
    print(f"{len(seqs)} REAL UI-PRMD recordings ({frames} frames), model of {len(model.ensemble)} "
          f"(ensemble); best of {args.repeat}")
    ok = True
    for what, n, each_fn, shared_fn in (
            (f"{len(settings)} energy settings", len(settings),
             lambda: [run_many(model, seqs, **c) for c in settings], lambda: run_many_settings(model, seqs, settings)),
            (f"{len(gates)} fallback gates", len(gates),
             lambda: [run_many(m, seqs, **free) for m in gated], lambda: run_many_variants(gated, seqs, [free] * len(gated)))):
        t_each, each = best_of(args.repeat, each_fn)
        t_shared, shared = best_of(args.repeat, shared_fn)
        same = all(np.array_equal(a, b) for u, v in zip(each, shared) for a, b in zip(u, v))
        ok &= same
        print(f"{what}: one run_many each {t_each:6.2f} s, shared {t_shared:6.2f} s, "
              f"ratio {t_each / t_shared:5.2f}x ({frames * n / t_shared / 1e3:.1f}k frame-settings/s); "
              f"outputs bit for bit equal: {same}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
