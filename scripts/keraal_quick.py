"""Real pairs: KERAAL group 3 (REAL Kinect v2 + Vicon) through the importer
(`kinect-recon import-keraal`: lag by cross-correlation, 9 ART targets as joints, Kabsch on the
torso). Trains on repetitions C-0 and C-1 of the three exercises and evaluates on C-2.

    python scripts/keraal_quick.py
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from keraal_pairs import keraal_pairs  # noqa: E402

from kinect_recon.evaluate import evaluate_methods  # noqa: E402
from kinect_recon.methods import make_method  # noqa: E402
from kinect_recon.train import train_model  # noqa: E402


def main() -> int:
    pairs = keraal_pairs(ROOT.parent / "shared" / "data")
    train = [p for p in pairs if not p.name.endswith("C-2")]
    test = [p for p in pairs if p.name.endswith("C-2")]
    model = train_model(train, progress=False)
    methods = {"raw": make_method("raw", model), "gp": make_method("gp", model, engine="reference")}
    overall, _ = evaluate_methods(test, methods)
    print(f"REAL KERAAL pairs, train {len(train)} repetitions, test {len(test)} (C-2):")
    for name, st in overall.items():
        joints = ", ".join(f"{j} {v:.1f}" for j, v in st.per_joint_cm().items())
        print(f"  {name:4s} mean {st.mean_cm:.2f} cm  ({joints})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
