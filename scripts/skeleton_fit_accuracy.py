"""What the constant-bone skeleton fit costs in accuracy: error against mocap with and without it.

    python scripts/skeleton_fit_accuracy.py [--keraal] [--sim OUT] [--json FILE]

- ``--keraal`` (REAL, Kinect v2 + Vicon): the held-out-repetition split of
  ``scripts/benchmark_keraal.py`` (train the gp model on repetitions C-0 and C-1, default
  ``TrainConfig``; test on C-2), error over the 9 joints with ground truth;
- ``--sim OUT`` (SIMULATED sensor on real Bandai mocap): the held-out styles of
  ``scripts/benchmark_sim.py`` (its simulated pairs are cached in OUT/pairs; the model is trained
  on the other styles with ``--inducing`` / ``--fit-frames``).

For raw and gp, with and without the fit (``fit_sequence``; ``+fit``: the rest skeleton from the
whole recording, the offline default; ``+fit1s``: from its first second, as the online fit;
``+fitnk``: as ``+fit`` without the knee limit), the
mean joint error (cm) and the mean over bones of each bone length's standard deviation over time
(cm). gp's fit weighs the joints the model reconstructs (``model_weights``: 1 with a GP, 0
without); raw's weighs every joint the same.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "scripts"))

from kinect_recon.evaluate import evaluate_methods  # noqa: E402
from kinect_recon.io import Pair  # noqa: E402
from kinect_recon.methods import make_method  # noqa: E402
from kinect_recon.metrics import bone_length_sd  # noqa: E402
from kinect_recon.skeleton_fit import DEFAULT_KNEE_LIMIT, fit_sequence, model_weights  # noqa: E402
from kinect_recon.train import TrainConfig, train_model  # noqa: E402


def with_fit(fn, weights, calib_seconds, knee_limit=DEFAULT_KNEE_LIMIT):
    def run(seq):
        return fit_sequence(seq.with_positions(fn(seq)), weights=weights, calib_seconds=calib_seconds,
                            knee_limit=knee_limit).positions
    return run


def study(train: list[Pair], test: list[Pair], config: TrainConfig) -> dict[str, dict[str, float]]:
    t0 = time.perf_counter()
    model = train_model(train, config, progress=False)
    print(f"  trained on {len(train)} recordings in {time.perf_counter() - t0:.0f} s", flush=True)
    base = {"raw": make_method("raw", model), "gp": make_method("gp", model)}
    cache: dict[tuple[str, str], np.ndarray] = {}

    def memo(name, fn):
        def run(seq):
            key = (name, str(id(seq)))
            if key not in cache:
                cache[key] = fn(seq)
            return cache[key]
        return run

    methods = {}
    weights = model_weights(model)
    for name, fn in base.items():
        methods[name] = memo(name, fn)
        w = weights if name == "gp" else None
        methods[f"{name}+fit"] = memo(f"{name}+fit", with_fit(methods[name], w, None))
        methods[f"{name}+fit1s"] = memo(f"{name}+fit1s", with_fit(methods[name], w, 1.0))
        methods[f"{name}+fitnk"] = memo(f"{name}+fitnk", with_fit(methods[name], w, None, None))
    overall, _ = evaluate_methods(test, methods)
    out: dict[str, dict[str, float]] = {}
    for name in methods:
        sds = []
        for pair in test:
            pos = cache[(name, str(id(pair.kinect)))]
            sd, _ = bone_length_sd(pos, pair.kinect.skeleton)
            sds.append(sd)
        out[name] = {"mean_error_cm": overall[name].mean_cm,
                     "bone_length_sd_cm": float(100 * np.nanmean(np.concatenate(sds)))}
        print(f"  {name:9s} error {out[name]['mean_error_cm']:.3f} cm, bone-length sd "
              f"{out[name]['bone_length_sd_cm']:.3f} cm", flush=True)
    for name in base:
        for v in ("fit", "fit1s", "fitnk"):
            out[name][f"{v}_delta_cm"] = out[f"{name}+{v}"]["mean_error_cm"] - out[name]["mean_error_cm"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keraal", action="store_true", help="REAL: KERAAL held-out repetitions")
    ap.add_argument("--sim", type=Path, metavar="OUT", help="SIMULATED: Bandai held-out styles (pairs cached in OUT)")
    ap.add_argument("--inducing", type=int, default=128, help="--sim: M (128)")
    ap.add_argument("--fit-frames", type=int, default=2000, help="--sim: frames per joint for the GP fit")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if not (args.keraal or args.sim):
        ap.error("give --keraal and/or --sim OUT")
    shared = ROOT.parent / "shared" / "data"
    results = {}
    if args.keraal:
        from keraal_pairs import keraal_pairs
        if not (shared / "keraal").is_dir():
            sys.exit(f"error: no KERAAL data under {shared / 'keraal'}")
        pairs = keraal_pairs(shared)
        train = [p for p in pairs if not p.name.endswith("C-2")]
        test = [p for p in pairs if p.name.endswith("C-2")]
        print(f"REAL KERAAL held-out repetition: {len(train)} training, {len(test)} test recordings", flush=True)
        results["REAL KERAAL held-out repetition (train C-0, C-1; test C-2)"] = study(train, test, TrainConfig())
    if args.sim:
        from benchmark_sim import TEST_STYLES, simulate_all, style_of

        from kinect_recon.io import load_pairs
        pairs = load_pairs(simulate_all(args.sim, 0))
        train = [p for p in pairs if style_of(p.name) not in TEST_STYLES]
        test = [p for p in pairs if style_of(p.name) in TEST_STYLES]
        print(f"SIMULATED Bandai held-out styles: {len(train)} training, {len(test)} test clips", flush=True)
        cfg = TrainConfig(inducing=args.inducing, fit_frames=args.fit_frames)
        results["SIMULATED Bandai held-out styles"] = study(train, test, cfg)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
