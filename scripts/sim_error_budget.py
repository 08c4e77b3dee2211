"""Error budget of the SIMULATED benchmark: how much of the sensor's error any method could remove.

    python scripts/sim_error_budget.py [--seed 0] [--in-sample] [--json FILE]

The held-out clips of ``benchmark_sim.py`` (the styles in ``TEST_STYLES``, SIMULATED Kinect v1
from the in-place Bandai clips, the same seed and files as ``out/bench/pairs``) are simulated
three times with the same random draws:

- as is (what the benchmark evaluates);
- with every *random* error source off: the per-recording bias draws (``bias_subject_sd``,
  ``bias_joint_sd``, ``bias_bone_sd``), the jitter, the random share of the classifier's pose
  error (``1 - pose_error_systematic``), the inferred joints' noise and the lost joints' drift,
  the twitches. What is left is the error the sensor makes as a function of the posture and the
  scene (joint definitions, depth push, the upright pull, occlusion behaviour, the systematic
  pose field); the states, occlusions, swaps, feet lost in the floor and dropped frames are
  the same draws (counted as known, so the oracle is if anything optimistic);
- with only the jitter off.

Rows (mean joint error over all joints and frames, cm, and how far below raw):

- ``raw``; ``mean-offset``: the floor (the mean training offset per joint, 48 training clips);
- ``oracle: posture-dependent error known``: the sensor's posture minus its deterministic error,
  i.e. a predictor that knows every posture-dependent effect exactly, trained on infinite data;
  what remains is the random part;
- the same with the jitter also removed (what perfect smoothing could add on top);
- ``oracle: each recording's own constant``: the test recording's own mean offset per joint in
  the body frame (knows the recording's bias, nothing of the posture);
- ``--in-sample``: the paper's GP trained on the training *and the test* clips, the spatial
  term alone: the predictor family's reach when it has seen the test recordings (an upper
  bound, not a result).

For comparison the REAL KERAAL held-out repetition (train C-0, C-1; test C-2) gets the same two
floors (raw, mean-offset, each recording's own constant), when ``../shared/data/keraal`` exists
(scored on every test frame; ``keraal_offset_study.py``'s "own mean" scores only the rows its
training set keeps, so its figure differs):
one person in one session, so its recordings share their bias.

None of these oracles is a method: each sees the test data's ground truth or the simulator's
internals. They bound what a method that sees only the sensor can reach. About 30 seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
from pathlib import Path
from typing import Iterator

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT / "tests"))

from benchmark_sim import BANDAI, IN_PLACE, TEST_STYLES, simulate_all, style_of  # noqa: E402

from kinect_recon.baselines.learned import normalise_sequence  # noqa: E402
from kinect_recon.evaluate import ErrorStats, evaluate_methods, joint_errors  # noqa: E402
from kinect_recon.io import Pair, load_pairs  # noqa: E402
from kinect_recon.methods import make_method  # noqa: E402
from kinect_recon.mocap import load_mocap  # noqa: E402
from kinect_recon.model import Model  # noqa: E402
from kinect_recon.simulator import SimulatorConfig  # noqa: E402
from kinect_recon.simulator import noise  # noqa: E402
from kinect_recon.simulator.simulate import file_seed, simulate  # noqa: E402
from kinect_recon.train import TrainConfig, train_model  # noqa: E402


def deterministic(config: SimulatorConfig) -> SimulatorConfig:
    """``config`` with its random error sources off (the rest of the draws unchanged)."""
    return dataclasses.replace(config, bias_subject_sd=0.0, bias_joint_sd=0.0, bias_bone_sd=0.0,
                               jitter_depth_coef=0.0, jitter_floor=0.0, inferred_noise_sd=0.0,
                               not_tracked_drift=0.0, twitch_rate=0.0)


@contextlib.contextmanager
def no_smooth_noise() -> Iterator[None]:
    """The simulator's smooth random paths (the random share of the pose error, the slow jitter)
    drawn as usual, so every later draw is the same, but returned as zeros."""
    original = noise.smooth_unit

    def zeros(rng: np.random.Generator, shape: tuple[int, ...], tau_frames: float) -> np.ndarray:
        original(rng, shape, tau_frames)
        return np.zeros(shape)

    noise.smooth_unit = zeros
    try:
        yield
    finally:
        noise.smooth_unit = original


def oracle_errors(seed: int) -> dict[str, np.ndarray]:
    """Per joint-frame errors (m) of raw and of the two oracles of the deterministic part, over
    the held-out clips."""
    config = SimulatorConfig()
    no_jitter = dataclasses.replace(config, jitter_depth_coef=0.0, jitter_floor=0.0)
    clips = sorted(p for m in IN_PLACE for p in BANDAI.glob(f"dataset-1_{m}_*.bvh")
                   if style_of(p.stem) in TEST_STYLES)
    out: dict[str, list[np.ndarray]] = {"raw": [], "known": [], "known, no jitter": []}
    for path in clips:
        gt = load_mocap(path, fps=config.fps)
        fseed = file_seed(seed, path.name)
        kinect, mocap, _ = simulate(gt, config, seed=fseed, name=path.stem)
        smooth, _, _ = simulate(gt, no_jitter, seed=fseed, name=path.stem)
        with no_smooth_noise():
            det, _, _ = simulate(gt, deterministic(config), seed=fseed, name=path.stem)
        if not (np.array_equal(det.states, kinect.states) and np.array_equal(det.time, kinect.time)):
            raise SystemExit(f"{path.name}: the deterministic run's draws differ (states or frames)")
        out["raw"].append(np.linalg.norm(kinect.positions - mocap.positions, axis=2).ravel())
        out["known"].append(np.linalg.norm(kinect.positions - det.positions, axis=2).ravel())
        out["known, no jitter"].append(np.linalg.norm(smooth.positions - det.positions, axis=2).ravel())
    return {k: np.concatenate(v) for k, v in out.items()}


def own_constant_cm(pairs: list[Pair], model: Model) -> float:
    """Mean error (cm) when each recording gets its own mean body-frame offset per joint (scaled
    by the user's size, as the model's offsets are)."""
    stats = ErrorStats(model.skeleton.joints)
    for pair in pairs:
        n = normalise_sequence(pair.kinect, model)
        truth = np.einsum("tjk,tlk->tjl", pair.mocap.positions - n.origin[:, None, :], n.rotation)
        offset = (truth - n.local) / n.scale[:, None, None]
        own = np.nanmean(offset[n.valid], axis=0)
        local = n.local + n.scale[:, None, None] * np.nan_to_num(own)[None]
        stats.add(joint_errors(n.to_camera(local, pair.kinect.positions), pair.mocap), pair.kinect.states)
    return stats.mean_cm


def floors_cm(test: list[Pair], model: Model) -> dict[str, float]:
    """raw, mean-offset and each recording's own constant on ``test``."""
    overall, _ = evaluate_methods(test, {"raw": make_method("raw", model),
                                         "mean-offset": make_method("mean-offset", model)})
    return {"raw": overall["raw"].mean_cm, "mean-offset": overall["mean-offset"].mean_cm,
            "oracle: each recording's own constant": own_constant_cm(test, model)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench", help="benchmark_sim.py's folder")
    ap.add_argument("--in-sample", action="store_true", help="also the GP trained on the test clips too")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    pairs = load_pairs(simulate_all(args.out, args.seed))
    train = [p for p in pairs if style_of(p.name) not in TEST_STYLES]
    test = [p for p in pairs if style_of(p.name) in TEST_STYLES]
    model = train_model(train, TrainConfig(), progress=False)
    rows = floors_cm(test, model)
    errs = oracle_errors(args.seed)
    if not np.isclose(100.0 * errs["raw"].mean(), rows["raw"], atol=0.01):
        raise SystemExit(f"the re-simulated clips are not out/bench/pairs ({100 * errs['raw'].mean():.2f} "
                         f"against {rows['raw']:.2f} cm): delete {args.out / 'pairs'} and rerun")
    rows["oracle: posture-dependent error known"] = 100.0 * errs["known"].mean()
    rows["oracle: posture-dependent error known, jitter removed"] = 100.0 * errs["known, no jitter"].mean()
    if args.in_sample:
        full = train_model(train + test, TrainConfig(), progress=False)
        overall, _ = evaluate_methods(test, {"gp": make_method("gp", full, engine="rust", w_temporal=0.0,
                                                               w_reliability=0.0)})
        rows["in-sample: the paper's GP trained on the test clips too (E_S)"] = overall["gp"].mean_cm
    results = {f"SIMULATED held-out styles ({len(test)} clips)": rows}

    keraal = ROOT.parent / "shared" / "data" / "keraal"
    if keraal.is_dir():
        from keraal_pairs import keraal_pairs

        kp = keraal_pairs(keraal.parent)
        ktrain = [p for p in kp if not p.name.endswith("C-2")]
        ktest = [p for p in kp if p.name.endswith("C-2")]
        kmodel = train_model(ktrain, TrainConfig(), progress=False)
        results[f"REAL KERAAL held-out repetition ({len(ktest)} recordings)"] = floors_cm(ktest, kmodel)

    for split, row in results.items():
        raw = row["raw"]
        print(f"\n{split}, mean joint error:")
        print("| | cm | below raw |\n|---|---:|---:|")
        for name, cm in row.items():
            print(f"| {name} | {cm:.2f} | {100 * (1 - cm / raw):.0f}% |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
