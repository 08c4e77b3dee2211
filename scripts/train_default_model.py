"""Train the bundled default model and write the bundled SIMULATED sample (issue 6).

    python scripts/train_default_model.py            # 8-40 s on 2 cores (idle - busy)

What it does, so that the files under ``python/kinect_recon/data/`` can be rebuilt (same clips, seed
and settings; only the timings in the model's training summary differ from run to run):

1. Simulates SIMULATED Kinect v1 pairs (``kinect_recon.simulator.simulate_paths``, seed 0, the
   default sensor and camera) from the real Bandai-Namco mocap in ``../shared/data/bandai``:
   the in-place motions bow, bye, byebye and guide in the styles of ``TRAIN_STYLES`` (every
   style but ``HELD_OUT_STYLE``), plus the single-style motions call, kick, punch, respond and
   slash (style ``normal``).
2. Trains ``kinect_recon.train.train_model`` on them: FITC, M = 64 inducing inputs per joint
   (``TRAIN_CONFIG``), the default energy; the model is written to ``data/default_model.npz``.
3. Simulates the held-out clip ``SAMPLE_CLIP`` (style ``tired``, in no training pair) with the
   same seed and writes it as ``data/simulated_sample.kinect.npz`` (the SIMULATED sensor) and
   ``data/simulated_sample.mocap.npz`` (its mocap ground truth): the demo's error table is
   therefore measured on held-out data.

Everything derived from the Bandai-Namco data carries its licence, CC BY-NC 4.0 (see
``python/kinect_recon/data/ATTRIBUTION.md``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BANDAI = ROOT.parent / "shared" / "data" / "bandai" / "dataset-1"
DATA = ROOT / "python" / "kinect_recon" / "data"

SEED = 0
HELD_OUT_STYLE = "tired"
SAMPLE_CLIP = "dataset-1_byebye_tired_001"
STYLED_MOTIONS = ("bow", "bye", "byebye", "guide")
SINGLE_STYLE_MOTIONS = ("call", "kick", "punch", "respond", "slash")
TRAIN_STYLES = ("active", "angry", "childish", "chimpira", "feminine", "giant", "happy",
                "masculinity", "musical", "normal", "not-confident", "old", "proud", "sad")
TRAIN_CONFIG = dict(inducing=64, method="fitc", fit_frames=2000, max_iter=100, seed=SEED)


def training_clips() -> list[Path]:
    """The BVH clips the default model is trained on (none of style HELD_OUT_STYLE)."""
    clips = [BANDAI / f"dataset-1_{m}_{s}_001.bvh" for m in STYLED_MOTIONS for s in TRAIN_STYLES]
    clips += sorted(p for m in SINGLE_STYLE_MOTIONS for p in BANDAI.glob(f"dataset-1_{m}_normal_*.bvh"))
    missing = [p for p in clips if not p.is_file()]
    if missing:
        raise SystemExit(f"error: {missing[0]}: missing (the shared Bandai data is needed)")
    assert not any(HELD_OUT_STYLE in p.name for p in clips)
    return clips


def main(argv: list[str] | None = None) -> int:
    from kinect_recon.io import load_pairs
    from kinect_recon.model import save_model
    from kinect_recon.simulator import simulate_paths
    from kinect_recon.train import TrainConfig, train_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", type=Path, default=DATA, help="folder to write (python/kinect_recon/data)")
    ap.add_argument("--inducing", type=int, default=TRAIN_CONFIG["inducing"],
                    help="inducing inputs per joint (the bundled model: 64)")
    args = ap.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)
    clips = training_clips()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        pairs_dir, sample_dir = Path(tmp) / "train", Path(tmp) / "sample"
        simulate_paths(clips, pairs_dir, seed=SEED, ext=".npz", progress=False)
        pairs = load_pairs(pairs_dir)
        print(f"simulated {len(pairs)} training pairs ({sum(p.kinect.n_frames for p in pairs)} frames) "
              f"in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        model = train_model(pairs, TrainConfig(**{**TRAIN_CONFIG, "inducing": args.inducing}), progress=False)
        model.summary["default_model"] = {
            "script": "scripts/train_default_model.py", "seed": SEED,
            "held_out_style": HELD_OUT_STYLE, "sample_clip": SAMPLE_CLIP,
            "data": "SIMULATED Kinect v1 from Bandai-Namco-Research-Motiondataset dataset-1 (CC BY-NC 4.0)"}
        save_model(model, args.output / "default_model.npz")
        simulate_paths([BANDAI / f"{SAMPLE_CLIP}.bvh"], sample_dir, seed=SEED, ext=".npz", progress=False)
        for role in ("kinect", "mocap"):
            shutil.copyfile(sample_dir / f"{SAMPLE_CLIP}.{role}.npz",
                            args.output / f"simulated_sample.{role}.npz")
    size = (args.output / "default_model.npz").stat().st_size
    print(f"trained on {len(pairs)} pairs in {time.perf_counter() - t0:.1f} s -> "
          f"{args.output / 'default_model.npz'} ({size / 1e6:.2f} MB); sample {SAMPLE_CLIP} (held out)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
