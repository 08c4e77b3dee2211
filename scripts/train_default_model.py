"""Train the bundled default models (kinect_v1, kinect_v2, nite2), each after a held-out check on REAL people.

    python scripts/train_default_model.py                          # all three joint sets
    python scripts/train_default_model.py --skeleton kinect_v2     # one
    python scripts/train_default_model.py --skeleton kinect_v1 --source uiprmd --check-only

One command, seeded (seed 0 for the simulator and the trainer), so the files under
``python/kinect_recon/data/`` can be rebuilt; only the timings in each model's training summary
differ from run to run. What each joint set's model learns from is :data:`SOURCE` (``--source``
overrides it):

- ``uiprmd``, REAL: UI-PRMD's seven people (Kinect v2 + Vicon Plug-in Gait joint centres, through
  ``kinect_recon.uiprmd``, as ``kinect-recon import-uiprmd`` writes them), mapped onto the joint
  set where it is not kinect_v2 (:func:`v2_pair_as`). The sensor gives no hands, hand tips or
  thumbs there: the model passes those joints through (``Model.absent``).
- ``sim``, SIMULATED: the calibrated sensor of that joint set (``SimulatorConfig.for_sensor``) on
  every shared mocap clip but the held-out style ``HELD_OUT_STYLE`` (Bandai-Namco datasets 1-2,
  CMU 131; locomotion with the camera following the subject).

Per joint set:

1. **The held-out check.** A model is trained exactly as the bundled one will be, but without
   the REAL people :data:`CHECK_PEOPLE` (``uiprmd``; a SIMULATED model never sees a real pair,
   so it is checked on all seven), and run as ``kinect-recon reconstruct`` runs it, no options,
   on those people. The script prints raw, the floor ``mean-offset`` and gp per joint, and
   **refuses** (writes nothing, exit status 1) where gp is worse than raw on any joint.
2. **The bundled model**: the same training on all of its pairs. Training is
   ``kinect-recon train``'s: the predictor selected by cross-validation (``kinect_recon.select``;
   REAL pairs: folds of whole people, the fallback calibrated on folds of whole movements;
   SIMULATED: folds of whole motions, ``GROUP_BY``) over the candidates ``CANDIDATES`` (every
   trained predictor, so that their ensemble can be chosen), FITC with M = 64 inducing inputs
   per joint (``TRAIN_CONFIG``, keeping the files small). For kinect_v1 the energy's do-no-harm rule is
   also asked of REAL recordings of that sensor without ground truth (``train
   --sensor-recordings``): MSR Action3D's odd subjects (``MSR_SENSOR_SUBJECTS``); the even
   subjects are never seen, and ``scripts/do_no_harm.py`` reports them apart. The check's
   figures go into the model's summary (``summary["default_model"]["held_out_check"]``).
3. The SIMULATED sample of the joint set: the held-out clip ``SAMPLE_CLIP`` (style ``tired``, in
   no training pair) with the calibrated sensor and seed 0 (``default.SAMPLE_FILES``), what
   ``kinect-recon demo`` shows.

Why these sources (``docs/results.md``, "Bundled models"): the models trained on SIMULATED pairs
made REAL recordings worse, for every joint set (UI-PRMD's seven people mapped onto each: kinect_v2
6.14 -> 8.22 cm, kinect_v1 6.26 -> 8.51, nite2 5.92 -> 7.63, worse than raw on 10-14 joints; REAL
KERAAL's definition-free error 1.1-1.2 x raw). No real pairs of a Kinect v1 or a NiTE2 sensor
exist here, so for those the choice between the simulator and UI-PRMD mapped onto their joints
was measured with this script's check (``--check-only``), on REAL KERAAL (``kinect-recon
evaluate``'s definition-free error) and on REAL MSR Action3D (``scripts/do_no_harm.py``):

- kinect_v2: UI-PRMD, the full correction; the selection chose the ensemble of the five
  predictors and, by the output stage's do-no-harm rule on the held-out recordings, the skeleton
  fit (the check: raw 6.01 -> gp 3.90 cm, 35% below raw, ``mean-offset`` 4.43, no joint worse;
  before the ensemble 4.33).
- nite2: UI-PRMD, the full correction (:data:`CORRECTION`), the ensemble. Before the ensemble the
  full correction was worse than raw on RightHip (4.50 against 4.46 cm) and the constant one
  (5.82 -> 4.12) was bundled; the ensemble passes (see ``docs/results.md``, "Bundled models").
- kinect_v1: UI-PRMD mapped onto its joints, the full correction, the ensemble and the skeleton
  fit (the check: raw 6.13 -> gp 4.11 cm, 33% below raw, no joint worse), its energy and output
  also asked of MSR Action3D's odd subjects; on the even ones, never seen (``scripts/do_no_harm.py``),
  bone-length variation not worse on 100% of the recordings and jitter on 99%. Before the
  ensemble it was refused both ways (the skeleton fit moved HipCenter to 4.05 cm against raw
  4.00) and the previous round's SIMULATED model, worse than raw on 14 joints, stayed bundled.

Licences: what is derived from the Bandai-Namco data carries CC BY-NC 4.0, the CMU data its
terms, UI-PRMD is public domain (ODC-PDDL 1.0); see ``python/kinect_recon/data/ATTRIBUTION.md``.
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
#: Every trained predictor of the selection, so that it can choose their ensemble (docs/method.md).
CANDIDATES = (("neighbours", "iso"), ("neighbours", "ard"), ("extended", "ard"), ("posture", "iso"), ("posture", "ard"))
#: What each joint set's bundled model is trained on (decided by measurement: the module docstring).
SOURCE = {"kinect_v1": "uiprmd", "kinect_v2": "uiprmd", "nite2": "uiprmd"}
DATA_LABEL = {"uiprmd": ("REAL UI-PRMD (Kinect v2 + Vicon Plug-in Gait joint centres, subjects s01-s07, "
                         "ODC-PDDL 1.0) through kinect_recon.uiprmd, as {skeleton}"),
              "sim": ("SIMULATED {skeleton} (SimulatorConfig.for_sensor) from Bandai-Namco-Research-"
                      "Motiondataset datasets 1-2 (CC BY-NC 4.0) and CMU subject 131")}
#: What each joint set's bundled model corrects (decided by measurement: the module docstring):
#: ``full``, the selected GP correction; ``constant``, only its pose-independent part, every
#: joint's gate the floor (the mean training offset under the energy; the joints the selection
#: left uncorrected stay so), the GPs kept for the novelty score.
CORRECTION = {"kinect_v1": "full", "kinect_v2": "full", "nite2": "full"}
CORRECTIONS = ("full", "constant")
#: The REAL UI-PRMD people the held-out check keeps out of the checked model's training.
CHECK_PEOPLE = ("s06", "s07")
#: kinect_v1 joints taken from the kinect_v2 joint of another name (the others keep their names).
V1_FROM_V2 = {"HipCenter": "SpineBase", "Spine": "SpineMid", "ShoulderCenter": "SpineShoulder"}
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


def uiprmd_pairs(skeleton: str, shared: Path, tmp: Path) -> list:
    """REAL UI-PRMD pairs (s01-s07, through ``kinect_recon.uiprmd``) as joint set ``skeleton``."""
    from kinect_recon.io import load_pairs
    from kinect_recon.uiprmd import import_uiprmd

    folder = tmp / "uiprmd"
    if not folder.is_dir():
        src = shared / "ui_prmd"
        if not src.is_dir():
            raise SystemExit(f"error: {src}: no UI-PRMD recordings (the shared data is needed)")
        import_uiprmd(src, folder, progress=False)
    return [v2_pair_as(skeleton, p) for p in load_pairs(folder)]


def v2_pair_as(skeleton: str, pair):
    """A kinect_v2 pair as joint set ``skeleton``: kinect_v1's joints are kinect_v2's of the same
    name, with HipCenter = SpineBase, Spine = SpineMid and ShoulderCenter = SpineShoulder (the
    simulator's rule, ``kinect_recon.simulator.joint_sets``, read backwards); NiTE2's are
    kinect_v1's as ``capture.openni`` maps them (Neck = ShoulderCenter, Torso = Spine, the foot at
    the ankle, the hand at the hand). Sensor and ground truth by the same rule, so a pair stays a pair."""
    from dataclasses import replace as _replace

    from kinect_recon.sequence import Sequence
    from kinect_recon.simulator.joint_sets import v1_as
    from kinect_recon.skeletons import KINECT_V1, KINECT_V2

    if skeleton == "kinect_v2":
        return pair
    src = [KINECT_V2.index(V1_FROM_V2.get(j, j)) for j in KINECT_V1.joints]

    def as_v1(seq: Sequence) -> Sequence:
        return Sequence(seq.time.copy(), seq.positions[:, src].copy(), seq.states[:, src].copy(), KINECT_V1)
    return _replace(pair, kinect=v1_as(skeleton, as_v1(pair.kinect)), mocap=v1_as(skeleton, as_v1(pair.mocap)),
                    cache={})


def simulated_pairs(skeleton: str, shared: Path, tmp: Path) -> list:
    """SIMULATED pairs of ``skeleton``'s calibrated sensor from every shared mocap clip but the held-out style."""
    from kinect_recon.io import load_pairs
    from kinect_recon.simulator import SimulatorConfig, simulate_paths

    folder = tmp / f"sim_{skeleton}"
    config = SimulatorConfig.for_sensor(skeleton)
    follow = replace(config, camera=replace(config.camera, follow=True))
    still, moving = training_clips(shared)
    simulate_paths(still, folder, seed=SEED, config=config, ext=".npz", progress=False)
    simulate_paths(moving, folder, seed=SEED, config=follow, ext=".npz", progress=False)
    return load_pairs(folder)


def as_constant(model):
    """``model`` with every joint's GP gated to the floor (the mean training offset), but the
    joints it leaves uncorrected; the selection's summary says so (``correction``)."""
    import math

    from kinect_recon.select import with_gates

    gates = {n: (math.inf, 1.0, 1.0) for n, gp in zip(model.skeleton.joints, model.gps)
             if gp is not None and n not in model.passthrough}
    out = with_gates(model, gates)
    out.summary = {**model.summary, "correction": "constant: every joint's GP gate the floor (mean offset)"}
    return out


def train_default(pairs: list, skeleton: str, inducing: int, shared: Path, real: bool, correction: str = "full"):
    """``kinect-recon train``'s selection and final model with the bundled models' settings;
    ``correction`` ``constant``: then :func:`as_constant`."""
    from kinect_recon.options import EnergyConfig
    from kinect_recon.select import select_predictor, selected_config
    from kinect_recon.train import TrainConfig, train_model

    base = TrainConfig(**{**TRAIN_CONFIG, "inducing": inducing})
    sensor = sensor_recordings(skeleton, shared)
    # REAL pairs: folds of whole people (the files name them), the fallback calibrated on whole
    # movements; SIMULATED: folds of whole motions (GROUP_BY).
    sel = select_predictor(pairs, base, group_by=None if real else GROUP_BY, trained=CANDIDATES,
                           progress=False, sensor_recordings=sensor)
    cfg, options = selected_config(base, sel)
    model = train_model(pairs, cfg, energy=EnergyConfig().replace(**options), progress=False)
    model.summary["selection"] = sel.summary()
    return (as_constant(model) if correction == "constant" else model), sel


def held_out_check(model, held: list, label: str) -> tuple[list[str], dict]:
    """Per joint, the model (as ``reconstruct`` runs it, no options) against raw and the floor
    ``mean-offset`` on the held-out REAL pairs; prints the table and returns the joints where
    the model is worse than raw, and the figures."""
    from kinect_recon.evaluate import evaluate_methods
    from kinect_recon.methods import make_method

    methods = {m: make_method(m, model) for m in ("raw", "mean-offset", "gp")}
    overall, _ = evaluate_methods(held, methods)
    per = {m: overall[m].per_joint_cm() for m in methods}
    raw = overall["raw"].mean_cm
    print(f"held-out check ({label}; {len(held)} REAL pairs never trained on), mean joint error, cm:", file=sys.stderr)
    print(f"  {'joint':<15}{'raw':>8}{'mean-offset':>13}{'gp':>8}", file=sys.stderr)
    worse = []
    for j in per["raw"]:
        flag = "  WORSE than raw" if per["gp"][j] > per["raw"][j] else ""
        if flag:
            worse.append(j)
        print(f"  {j:<15}{per['raw'][j]:>8.2f}{per['mean-offset'][j]:>13.2f}{per['gp'][j]:>8.2f}{flag}",
              file=sys.stderr)
    print(f"  {'(all)':<15}{raw:>8.2f}{overall['mean-offset'].mean_cm:>13.2f}{overall['gp'].mean_cm:>8.2f}"
          f"   gp {100 * (1 - overall['gp'].mean_cm / raw):.0f}% below raw, mean-offset "
          f"{100 * (1 - overall['mean-offset'].mean_cm / raw):.0f}%", file=sys.stderr)
    figures = {"held_out": label, "pairs": len(held),
               **{f"{m}_cm": round(overall[m].mean_cm, 3) for m in methods},
               "per_joint_cm": {m: {j: round(v, 3) for j, v in per[m].items()} for m in methods},
               "worse_than_raw": worse}
    return worse, figures


def train_one(skeleton: str, output: Path, inducing: int, shared: Path, source: str, check_only: bool,
              correction: str = "full") -> bool:
    """Train joint set ``skeleton``'s bundled model on ``source`` (``uiprmd``: REAL; ``sim``:
    SIMULATED; ``correction``: :data:`CORRECTION`) after the held-out check; False (nothing
    written) where the check fails."""
    from kinect_recon.default import MODEL_FILES, SAMPLE_FILES
    from kinect_recon.model import save_model
    from kinect_recon.simulator import SimulatorConfig, simulate_paths

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        real = uiprmd_pairs(skeleton, shared, tmp)
        check = [p for p in real if p.tags.get("subject") in CHECK_PEOPLE]
        if source == "uiprmd":
            pairs = real
            fit_on = [p for p in real if p.tags.get("subject") not in CHECK_PEOPLE]
            label = f"REAL UI-PRMD people {', '.join(CHECK_PEOPLE)} held out; trained on the other {len(fit_on)} pairs"
        else:
            pairs = simulated_pairs(skeleton, shared, tmp)
            fit_on, check = pairs, real      # the SIMULATED model never sees a real pair: all are held out
            label = f"REAL UI-PRMD, all {len(real)} pairs (s01-s07 as {skeleton}); trained on SIMULATED pairs only"
        frames = sum(p.kinect.n_frames for p in pairs)
        print(f"{skeleton}: {len(pairs)} {'REAL UI-PRMD' if source == 'uiprmd' else 'SIMULATED'} training pairs "
              f"({frames} frames) ready in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        checked, sel = train_default(fit_on, skeleton, inducing, shared, real=source == "uiprmd",
                                     correction=correction)
        worse, figures = held_out_check(checked, check, label)
        figures["trained_on_pairs"] = len(fit_on)
        if worse:
            print(f"{skeleton}: REFUSED: the model is worse than raw on {', '.join(worse)} of held-out REAL "
                  f"people; nothing written", file=sys.stderr)
            return False
        print(f"{skeleton}: held-out check passed (no joint worse than raw)", file=sys.stderr)
        if check_only:
            return True
        model = checked
        if fit_on is not pairs:      # the bundled model: the same training on every REAL pair
            model, sel = train_default(pairs, skeleton, inducing, shared, real=True, correction=correction)
        print(sel.format(top=6), file=sys.stderr)
        model.summary["default_model"] = {
            "script": "scripts/train_default_model.py", "seed": SEED, "skeleton": skeleton, "source": source,
            "correction": correction,
            "held_out_style": HELD_OUT_STYLE, "sample_clip": SAMPLE_CLIP, "pairs": len(pairs),
            "frames": frames, "held_out_check": figures,
            "sensor_recordings": (f"REAL MSR Action3D subjects {', '.join(map(str, MSR_SENSOR_SUBJECTS))}, "
                                  "no ground truth") if skeleton == "kinect_v1" else None,
            "data": DATA_LABEL[source].format(skeleton=skeleton)}
        out = output / MODEL_FILES[skeleton]
        save_model(model, out)
        sample_dir = tmp / "sample"
        config = SimulatorConfig.for_sensor(skeleton)
        simulate_paths([shared / "bandai" / "dataset-1" / f"{SAMPLE_CLIP}.bvh"], sample_dir, seed=SEED,
                       config=config, ext=".npz", progress=False)
        for role, name in zip(("kinect", "mocap"), SAMPLE_FILES[skeleton]):
            (output / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(sample_dir / f"{SAMPLE_CLIP}.{role}.npz", output / name)
    print(f"{skeleton}: trained M={inducing} on {len(pairs)} pairs in {time.perf_counter() - t0:.0f} s "
          f"-> {out} ({out.stat().st_size / 1e6:.2f} MB); sample {SAMPLE_CLIP} (SIMULATED, held out)",
          file=sys.stderr)
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skeleton", choices=SKELETONS + ("all",), default="all")
    ap.add_argument("--source", choices=("default", *DATA_LABEL), default="default",
                    help="what to train on: uiprmd (REAL), sim (SIMULATED), default: SOURCE's choice per joint set")
    ap.add_argument("--correction", choices=("default", *CORRECTIONS), default="default",
                    help="full (the selected GP correction) or constant (its pose-independent part only); "
                         "default: CORRECTION's choice per joint set")
    ap.add_argument("--check-only", action="store_true", help="run the held-out check only; write nothing")
    ap.add_argument("--output", type=Path, default=DATA, help="folder to write (python/kinect_recon/data)")
    ap.add_argument("--shared", type=Path, default=SHARED, help="the shared data folder (../shared/data)")
    ap.add_argument("--inducing", type=int, default=TRAIN_CONFIG["inducing"],
                    help="inducing inputs per joint (the bundled models: 64)")
    args = ap.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ok = True
    for skeleton in SKELETONS if args.skeleton == "all" else (args.skeleton,):
        source = SOURCE[skeleton] if args.source == "default" else args.source
        correction = CORRECTION[skeleton] if args.correction == "default" else args.correction
        ok &= train_one(skeleton, args.output, args.inducing, args.shared, source, args.check_only, correction)
    print(f"done in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
