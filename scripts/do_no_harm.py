"""Do the bundled default models harm REAL recordings? Bone-length variation and jitter per recording.

    python scripts/do_no_harm.py [--data DIR] [--models DIR] [--method gp] [--option KEY=VALUE ...] [--json FILE]

Reconstructs every REAL MSR Action3D recording (387, kinect_v1, 15 fps; read as
``kinect-recon import-msr`` reads them) with the bundled kinect_v1 model and every REAL KERAAL
Kinect v2 stream (9, read as ``kinect-recon import-keraal`` does) with the bundled kinect_v2 model,
no ``--model``, and measures per recording, input and output on the same frames (joints present
in the input, as ``kinect-recon evaluate --no-truth`` does):

- bone-length variation: the mean over bones of each bone's length sd over the recording (cm);
- jitter: the mean acceleration magnitude over present joint-frames (m/s^2);

and prints the distribution over recordings of the ratio output / input (5th, 50th, 95th
percentile, the fraction of recordings at most 1, i.e. not made worse) and the means. The target
of issue 15: ratio <= 1 on at least 95% of recordings and on average. Where the kinect_v1 model's
energy choice saw some MSR recordings (``train --sensor-recordings``: the odd subjects, no ground
truth, see ``scripts/train_default_model.py``), the subjects it never saw are reported first,
then the seen ones, then all. ``--models DIR``: the model files of a folder that
``scripts/train_default_model.py --output DIR`` wrote, instead of the bundled ones (to check
candidates before they are bundled). About 1-2 min on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from kinect_recon.default import MODEL_FILES, default_model_path
from kinect_recon.keraal import convert_recordings, find_keraal_pairs
from kinect_recon.methods import make_method
from kinect_recon.model import Model, load_model
from kinect_recon.metrics import SmoothnessStats
from kinect_recon.msr import find_msr_files, read_msr_action3d
from kinect_recon.sequence import NOT_TRACKED, Sequence

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def model_path(skeleton: str, models: Path | None = None) -> Path:
    """The model file of ``skeleton``: the bundled one, or the one of that name in ``models``."""
    return default_model_path(skeleton) if models is None else models / MODEL_FILES[skeleton]


def model_of(skeleton: str, models: Path | None = None) -> Model:
    return load_model(model_path(skeleton, models), skeleton=skeleton)


def smoothness(positions: np.ndarray, seq: Sequence) -> tuple[float, float]:
    s = SmoothnessStats(seq.skeleton)
    s.add(positions, seq.time, seq.states > NOT_TRACKED)
    return s.bone_sd_cm, s.jitter


def per_recording(seqs: list[tuple[str, Sequence]], method: str, skeleton: str,
                  options: dict | None = None, models: Path | None = None) -> list[dict]:
    """Each recording through the ``skeleton`` model (:func:`model_of`): bone-length sd and jitter, input and output."""
    run = make_method(method, model_of(skeleton, models), **(options or {}))
    rows = []
    for name, seq in seqs:
        b_in, j_in = smoothness(seq.positions, seq)
        b_out, j_out = smoothness(run(seq), seq)
        rows.append({"name": name, "bone_sd_in": b_in, "bone_sd_out": b_out, "jitter_in": j_in, "jitter_out": j_out})
    return rows


def summarise(rows: list[dict], method: str, skeleton: str, options: dict | None = None,
              subset: set[str] | None = None, models: Path | None = None) -> dict:
    """The distribution over recordings (``subset`` of names, if given) of the ratios output / input."""
    rows = [r for r in rows if subset is None or r["name"] in subset]
    b_in, b_out, j_in, j_out = (np.array([r[k] for r in rows])
                                for k in ("bone_sd_in", "bone_sd_out", "jitter_in", "jitter_out"))
    ok = np.isfinite(b_in) & np.isfinite(b_out) & (b_in > 0) & np.isfinite(j_in) & (j_in > 0)
    rb, rj = b_out[ok] / b_in[ok], j_out[ok] / j_in[ok]

    def dist(r: np.ndarray) -> dict:
        return {"p5": float(np.percentile(r, 5)), "median": float(np.median(r)),
                "p95": float(np.percentile(r, 95)), "mean": float(r.mean()),
                "fraction_at_most_1": float(np.mean(r <= 1.0))}

    return {"model": model_path(skeleton, models).name, "method": method, "options": options or {},
            "recordings": int(ok.sum()),
            "bone_sd_cm": {"input_mean": float(b_in[ok].mean()), "output_mean": float(b_out[ok].mean()),
                           "ratio": dist(rb)},
            "jitter_m_s2": {"input_mean": float(j_in[ok].mean()), "output_mean": float(j_out[ok].mean()),
                            "ratio": dist(rj)},
            "per_recording": rows}


def seen_by_model(skeleton: str, models: Path | None = None) -> set[str]:
    """The recordings the model's energy choice saw (``train --sensor-recordings``, no ground
    truth): they are reported apart from the unseen ones."""
    sel = model_of(skeleton, models).summary.get("selection") or {}
    return set((sel.get("energy") or {}).get("sensor_recordings") or [])


def table(name: str, res: dict) -> str:
    opts = "".join(f", {k}={v}" for k, v in res["options"].items())
    lines = [f"### REAL {name}: {res['recordings']} recordings, bundled {res['model']}, method {res['method']}{opts}\n",
             "| statistic | input mean | output mean | ratio p5 | ratio median | ratio p95 | ratio mean "
             "| recordings not worse |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for key, label in (("bone_sd_cm", "bone-length sd, cm"), ("jitter_m_s2", "jitter, m/s^2")):
        r = res[key]
        d = r["ratio"]
        lines.append(f"| {label} | {r['input_mean']:.2f} | {r['output_mean']:.2f} | {d['p5']:.2f} "
                     f"| {d['median']:.2f} | {d['p95']:.2f} | {d['mean']:.2f} | {100 * d['fraction_at_most_1']:.0f}% |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=SHARED, help="the shared data folder (../shared/data)")
    ap.add_argument("--models", type=Path, help="a folder of model files (train_default_model.py --output); "
                    "default: the bundled models")
    ap.add_argument("--method", default="gp")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="override a reconstruction option (JSON value), e.g. skeleton_fit=true")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    options = {}
    for item in args.option:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--option {item!r}: expected KEY=VALUE")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    for d in (args.data / "msr_action3d", args.data / "keraal"):
        if not d.is_dir():
            print(f"error: {d}: no such folder (the shared data is needed)", file=sys.stderr)
            return 2
    t0 = time.perf_counter()
    msr = [(p.name, read_msr_action3d(p)) for p in find_msr_files(args.data / "msr_action3d")]
    keraal = [(r.name, k) for k, _, r in convert_recordings(find_keraal_pairs(args.data / "keraal"))]
    m = args.models
    seen = seen_by_model("kinect_v1", m)
    msr_rows = per_recording(msr, args.method, "kinect_v1", options, m)
    result = {"msr_action3d": summarise(msr_rows, args.method, "kinect_v1", options, models=m),
              "keraal": summarise(per_recording(keraal, args.method, "kinect_v2", options, m),
                                  args.method, "kinect_v2", options, models=m)}
    print("## Do no harm: REAL recordings through the bundled default models\n")
    if seen:
        unseen = {name for name, _ in msr} - seen
        result["msr_action3d_unseen"] = summarise(msr_rows, args.method, "kinect_v1", options, subset=unseen, models=m)
        result["msr_action3d_seen"] = summarise(msr_rows, args.method, "kinect_v1", options, subset=seen, models=m)
        print(table("MSR Action3D (Kinect v1, 15 fps), subjects the model never saw",
                    result["msr_action3d_unseen"]) + "\n")
        print(table("MSR Action3D, the subjects whose recordings (no ground truth) the model's energy "
                    "choice saw", result["msr_action3d_seen"]) + "\n")
    print(table("MSR Action3D (Kinect v1, 15 fps), all", result["msr_action3d"]) + "\n")
    print(table("KERAAL Kinect v2 streams (30 fps)", result["keraal"]) + "\n")
    print(f"ratio = output / input per recording, on the input's present joints. "
          f"{time.perf_counter() - t0:.0f} s.")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
