"""Train the bundled default models (kinect_v1, kinect_v2, nite2) and write the SIMULATED samples.

    python scripts/train_default_model.py                     # all three joint sets
    python scripts/train_default_model.py --skeleton kinect_v2

One command, seeded (seed 0 for the simulator and the trainer), so the files under
``python/kinect_recon/data/`` can be rebuilt; only the timings in each model's training summary
differ from run to run. It prints, per joint set, what it simulated and trained and how long it
took (about 2-3 min per joint set on 2 busy cores; most of it the simulation of ~290 clips).

Per joint set (``kinect_recon.default.MODEL_FILES``):

1. Simulates SIMULATED pairs with the calibrated sensor of that joint set
   (``SimulatorConfig.for_sensor``, ``scripts/sim_realism.py`` checks it against REAL MSR Action3D
   and KERAAL) from every shared mocap clip but the held-out style: Bandai-Namco dataset 1 (all
   contents, locomotion with the camera following the subject, ``follow=1``) and dataset 2, every
   style but ``HELD_OUT_STYLE``, and the three CMU clips (also followed).
2. Trains on them as ``kinect-recon train`` does, with the predictor selected by cross-validation
   (``kinect_recon.select``) holding out whole *motions* (``GROUP_BY``: a default model meets
   motions it was not trained on), over the candidates ``CANDIDATES`` (the paper's neighbour
   inputs, isotropic or ARD: the whole-posture inputs would make the bundled files several times
   larger), with the trainer's defaults except ``TRAIN_CONFIG`` (FITC, M = 64 inducing inputs per
   joint, keeping the bundled files small).
   For kinect_v1 the energy's do-no-harm rule is also asked of REAL recordings of that sensor
   without ground truth (``train --sensor-recordings``): MSR Action3D's odd subjects
   (``MSR_SENSOR_SUBJECTS``, the training half of its cross-subject protocol); the even subjects
   are never seen, and ``scripts/do_no_harm.py`` reports them apart. The simulated folds alone
   do not show what a real Kinect v1 at 15 fps needs: on them every setting left the jitter of
   100% of held-out clips at most the input's, while the chosen one left 8% of MSR's recordings
   more jittery.
3. Simulates the held-out clip ``SAMPLE_CLIP`` (style ``tired``, in no training pair) with the same
   sensor and seed and writes it as the joint set's bundled sample (``default.SAMPLE_FILES``): the
   demo's error table is measured on held-out data.

Real pairs are not mixed in: the only ones shared, KERAAL's, have Vicon/ART targets that sit 4-25
cm beside the joint centres (``kinect_recon.keraal``), which would teach the model those offsets.

Everything derived from the Bandai-Namco data carries its licence, CC BY-NC 4.0, and the CMU data
its terms (see ``python/kinect_recon/data/ATTRIBUTION.md``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
DATA = ROOT / "python" / "kinect_recon" / "data"

SEED = 0
HELD_OUT_STYLE = "tired"
SAMPLE_CLIP = "dataset-1_byebye_tired_001"
IN_PLACE = ("bow", "bye", "byebye", "call", "guide", "kick", "punch", "respond", "slash")
TRAIN_CONFIG = dict(inducing=64, method="fitc", fit_frames=2000, max_iter=100, seed=SEED)
SKELETONS = ("kinect_v1", "kinect_v2", "nite2")
#: The motion of a clip: Bandai ``dataset-1_bow_...`` -> ``bow``; CMU ``131_01`` -> ``131``.
GROUP_BY = r"^dataset-\d_([a-z-]+)_|^(\d+)_"
CANDIDATES = (("neighbours", "iso"), ("neighbours", "ard"))
#: REAL MSR Action3D subjects whose recordings (no ground truth) the kinect_v1 energy choice must
#: not make more jittery: the odd ones, the training half of the cross-subject protocol.
MSR_SENSOR_SUBJECTS = (1, 3, 5, 7, 9)


def sensor_recordings(skeleton: str, shared: Path = SHARED) -> list:
    """``(name, sequence)`` of the REAL recordings without ground truth given to the energy
    choice of ``skeleton``'s model: MSR Action3D's ``MSR_SENSOR_SUBJECTS`` for kinect_v1."""
    if skeleton != "kinect_v1":
        return []
    from kinect_recon.msr import find_msr_files, parse_msr_name, read_msr_action3d

    folder = shared / "msr_action3d"
    if not folder.is_dir():
        raise SystemExit(f"error: {folder}: no MSR Action3D recordings (the shared data is needed)")
    files = [p for p in find_msr_files(folder)
             if (n := parse_msr_name(p)) is not None and n.subject in MSR_SENSOR_SUBJECTS]
    return [(p.name, read_msr_action3d(p)) for p in files]


def training_clips(shared: Path = SHARED) -> tuple[list[Path], list[Path]]:
    """``(in-place clips, clips that travel)``: every shared mocap clip but the held-out style."""
    bandai = shared / "bandai"
    clips = sorted((bandai / "dataset-1").glob("dataset-1_*.bvh")) + sorted((bandai / "dataset-2").glob("*.bvh"))
    clips = [p for p in clips if f"_{HELD_OUT_STYLE}_" not in p.name]
    if not clips:
        raise SystemExit(f"error: {bandai}: no Bandai clips (the shared data is needed)")
    still = [p for p in clips if p.name.startswith("dataset-2_") or p.name.split("_")[1] in IN_PLACE]
    moving = [p for p in clips if p not in still] + sorted((shared / "cmu").glob("*.bvh"))
    return still, moving


def train_one(skeleton: str, output: Path, inducing: int, shared: Path) -> None:
    from kinect_recon.default import MODEL_FILES, SAMPLE_FILES
    from kinect_recon.io import load_pairs
    from kinect_recon.model import save_model
    from kinect_recon.simulator import SimulatorConfig, simulate_paths
    from kinect_recon.train import TrainConfig, train_model

    t0 = time.perf_counter()
    config = SimulatorConfig.for_sensor(skeleton)
    follow = replace(config, camera=replace(config.camera, follow=True))
    still, moving = training_clips(shared)
    with tempfile.TemporaryDirectory() as tmp:
        pairs_dir, sample_dir = Path(tmp) / "train", Path(tmp) / "sample"
        simulate_paths(still, pairs_dir, seed=SEED, config=config, ext=".npz", progress=False)
        simulate_paths(moving, pairs_dir, seed=SEED, config=follow, ext=".npz", progress=False)
        pairs = load_pairs(pairs_dir)
        frames = sum(p.kinect.n_frames for p in pairs)
        t_sim = time.perf_counter() - t0
        print(f"{skeleton}: simulated {len(pairs)} SIMULATED training pairs ({frames} frames; "
              f"{len(still)} in-place clips, {len(moving)} followed) in {t_sim:.0f} s", file=sys.stderr)
        from kinect_recon.options import EnergyConfig
        from kinect_recon.select import select_predictor, selected_config
        base = TrainConfig(**{**TRAIN_CONFIG, "inducing": inducing})
        sensor = sensor_recordings(skeleton, shared)
        sel = select_predictor(pairs, base, group_by=GROUP_BY, trained=CANDIDATES, progress=False,
                               sensor_recordings=sensor)
        print(sel.format(top=6), file=sys.stderr)
        cfg, options = selected_config(base, sel)
        model = train_model(pairs, cfg, energy=EnergyConfig().replace(**options), progress=False)
        model.summary["selection"] = sel.summary()
        model.summary["default_model"] = {
            "script": "scripts/train_default_model.py", "seed": SEED, "skeleton": skeleton,
            "held_out_style": HELD_OUT_STYLE, "sample_clip": SAMPLE_CLIP, "pairs": len(pairs),
            "frames": frames, "sensor_recordings": ("REAL MSR Action3D subjects "
                                                    f"{', '.join(map(str, MSR_SENSOR_SUBJECTS))}, "
                                                    f"{len(sensor)} recordings, no ground truth")
            if sensor else None,
            "data": (f"SIMULATED {skeleton} (SimulatorConfig.for_sensor) from Bandai-Namco-Research-"
                     "Motiondataset datasets 1-2 (CC BY-NC 4.0) and CMU subject 131")}
        out = output / MODEL_FILES[skeleton]
        save_model(model, out)
        simulate_paths([shared / "bandai" / "dataset-1" / f"{SAMPLE_CLIP}.bvh"], sample_dir, seed=SEED,
                       config=config, ext=".npz", progress=False)
        for role, name in zip(("kinect", "mocap"), SAMPLE_FILES[skeleton]):
            (output / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(sample_dir / f"{SAMPLE_CLIP}.{role}.npz", output / name)
    print(f"{skeleton}: trained M={inducing} on {len(pairs)} pairs in {time.perf_counter() - t0:.0f} s "
          f"(simulation {t_sim:.0f} s) -> {out} ({out.stat().st_size / 1e6:.2f} MB); "
          f"sample {SAMPLE_CLIP} (held out)", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skeleton", choices=SKELETONS + ("all",), default="all")
    ap.add_argument("--output", type=Path, default=DATA, help="folder to write (python/kinect_recon/data)")
    ap.add_argument("--shared", type=Path, default=SHARED, help="the shared data folder (../shared/data)")
    ap.add_argument("--inducing", type=int, default=TRAIN_CONFIG["inducing"],
                    help="inducing inputs per joint (the bundled models: 64)")
    args = ap.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for skeleton in SKELETONS if args.skeleton == "all" else (args.skeleton,):
        train_one(skeleton, args.output, args.inducing, args.shared)
    print(f"done in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
