"""Why the Gauss-Newton solve's GP inputs are not coupled by default: measured on the SIMULATED
benchmark's held-out styles.

    python scripts/gauss_newton_coupling.py [--bench out/bench] [--clips 20]

Needs the output folder of ``python scripts/benchmark_sim.py --out DIR`` (its ``model.npz``,
trained on the training styles only, and its ``pairs/``). Prints

1. with the spatial term alone (E_S), on the tracked joints of the first ``--clips`` held-out
   clips: how long the coupled solve's correction is against the closed form's (the coupling
   settles at ``Y = mu(X + Y)``, which shrinks a GP that regresses to the mean), and both errors;
2. the whole energy of the model, mean joint error on every held-out clip: closed form, coupled
   and uncoupled Gauss-Newton, each with and without the bone term (w_bone 0.1), and the floor.

SIMULATED data (the project's sensor simulator on real Bandai-Namco mocap). A few minutes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from benchmark_sim import TEST_STYLES, style_of  # noqa: E402

from kinect_recon.engine import Reconstructor  # noqa: E402
from kinect_recon.evaluate import evaluate_methods  # noqa: E402
from kinect_recon.io import load_pairs  # noqa: E402
from kinect_recon.methods import make_method  # noqa: E402
from kinect_recon.model import load_model  # noqa: E402

COUPLED = {"solver": "gauss-newton", "coupled_inputs": True}
UNCOUPLED = {"solver": "gauss-newton", "coupled_inputs": False}


def shrinkage(model, pairs) -> dict[str, float]:
    base = dict(w_temporal=0.0, w_reliability=0.0, w_continuity=0.0, skeleton_fit=False)
    lengths = [0.0, 0.0]
    err = [0.0, 0.0]
    n = 0
    proj = []
    for p in pairs:
        k = p.kinect
        a = Reconstructor(model, **base).run(k.positions, k.states, k.time)
        b = Reconstructor(model, **base, **COUPLED).run(k.positions, k.states, k.time)
        ya, yb = a - k.positions, b - k.positions
        ea = np.linalg.norm(a - p.mocap.positions, axis=-1)
        eb = np.linalg.norm(b - p.mocap.positions, axis=-1)
        ok = (k.states == 2) & np.isfinite(ya).all(-1) & np.isfinite(yb).all(-1) & np.isfinite(ea) & np.isfinite(eb)
        lengths[0] += np.linalg.norm(ya[ok], axis=-1).sum()
        lengths[1] += np.linalg.norm(yb[ok], axis=-1).sum()
        proj.append(np.sum(yb[ok] * ya[ok], -1) / np.maximum(np.sum(ya[ok] ** 2, -1), 1e-12))
        err[0] += ea[ok].sum()
        err[1] += eb[ok].sum()
        n += int(ok.sum())
    return {"length_ratio": lengths[1] / lengths[0], "median_projection": float(np.median(np.concatenate(proj))),
            "closed_cm": 100 * err[0] / n, "coupled_cm": 100 * err[1] / n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, default=ROOT / "out" / "bench")
    ap.add_argument("--clips", type=int, default=20)
    args = ap.parse_args()
    if not (args.bench / "model.npz").is_file() or not (args.bench / "pairs").is_dir():
        print(f"error: {args.bench}: no model.npz and pairs/ (run scripts/benchmark_sim.py --out {args.bench})",
              file=sys.stderr)
        return 2
    model = load_model(args.bench / "model.npz")
    test = [p for p in load_pairs(args.bench / "pairs") if style_of(p.name) in TEST_STYLES]
    s = shrinkage(model, test[:args.clips])
    print(f"SIMULATED held-out styles, E_S only, tracked joints of {min(args.clips, len(test))} clips: "
          f"|Y| coupled / closed {s['length_ratio']:.3f}, median projection {s['median_projection']:.3f}; "
          f"error closed {s['closed_cm']:.2f} cm, coupled {s['coupled_cm']:.2f} cm")
    variants = {"closed form": {}, "gauss-newton, coupled": COUPLED, "gauss-newton, uncoupled": UNCOUPLED,
                "gauss-newton, coupled, +E_B": {**COUPLED, "w_bone": 0.1},
                "gauss-newton, uncoupled, +E_B": {**UNCOUPLED, "w_bone": 0.1}}
    methods = {k: make_method("gp", model, engine="rust", **v) for k, v in variants.items()}
    methods["mean-offset (floor)"] = make_method("mean-offset", model)
    overall, _ = evaluate_methods(test, methods, progress=False)
    print(f"\nSIMULATED held-out styles, {len(test)} clips, the model's energy; mean joint error, cm")
    print("| solve | error |\n|---|---:|")
    for name, stats in overall.items():
        print(f"| {name} | {stats.mean_cm:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
