"""The cohort benchmark: REAL UI-PRMD (Kinect v2 + Vicon, 7 people), every method, people and
movements the model never saw.

    python scripts/benchmark_uiprmd.py [--pairs DIR] [--protocol people|movements|both]
                                       [--people-folds K] [--movement-folds K] [--folds-only N | --folds LIST]
                                       [--no-baselines] [--smooth-copies] [--json FILE] [--md FILE]

Pairs come through the project's importer (``kinect-recon import-uiprmd``; ``--pairs`` reads a
folder it wrote, otherwise the shared data set is imported into a temporary folder first).
Two protocols, each training on some pairs and testing on the others; the test pairs never
enter training, the predictor selection or the baselines' fits:

- **people** (leave people out): the 7 people dealt into ``--people-folds`` folds (default 7:
  each person alone), every person held out once; the model of a fold is trained on the others.
- **movements** (leave movements out): the 10 movements dealt into ``--movement-folds`` folds
  (default 10: each movement alone), every movement held out once.

Each fold's model is trained as ``kinect-recon train --baselines`` trains by default, with no
flags: the predictor selected by cross-validation over the training pairs (folds of whole
people, the fallback calibrated on folds of whole movements: :mod:`kinect_recon.select`), then
shen-rf, shum-knn and the filters' settings fitted on the same training pairs. All 8 methods run
on the held-out pairs: per joint, per movement, per person, the usual error and the
definition-free one (each recording's constant offset per joint removed), and the training
time of each fold. ``mean-offset`` is the floor (a constant per-joint offset); ``raw`` the
sensor. Joints the UI-PRMD Kinect does not give (hands, hand tips, thumbs) have no ground truth
and count nowhere. ``--folds-only N`` runs the first N folds, ``--folds 5,6,7`` the folds named
(the rest of a long run on another day: every per-group row of the JSON carries its per-joint
counts, so the runs pool exactly).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "ui_prmd"

from kinect_recon.evaluate import ErrorStats, definition_free_errors, joint_errors  # noqa: E402
from kinect_recon.io import Pair, load_pairs  # noqa: E402
from kinect_recon.methods import make_method  # noqa: E402
from kinect_recon.options import EnergyConfig  # noqa: E402
from kinect_recon.train import TrainConfig, train_model  # noqa: E402

METHODS = ("raw", "mean-offset", "gp", "shen-rf", "shum-knn", "holt", "one-euro", "kalman")
CORE = ("raw", "mean-offset", "gp")


def deal(values: list[str], k: int) -> list[list[str]]:
    """``values`` (sorted) dealt round-robin into ``k`` folds."""
    values = sorted(values)
    k = max(1, min(k, len(values)))
    return [values[i::k] for i in range(k)]


def train_default(train: list[Pair], baselines: bool,
                  smooth_copies: bool = False) -> tuple[Any, dict[str, float]]:
    """The model ``kinect-recon train [--baselines]`` makes of ``train`` (with ``smooth_copies``,
    its ensemble given :data:`~kinect_recon.select.SMOOTH_COPIES`), and the seconds of each stage."""
    from kinect_recon.select import SMOOTH_COPIES, select_predictor, selected_config

    t0 = time.perf_counter()
    config = TrainConfig(smooth_copies=SMOOTH_COPIES if smooth_copies else ())
    sel = select_predictor(train, config, progress=False)
    config, options = selected_config(config, sel)
    t1 = time.perf_counter()
    model = train_model(train, config, energy=EnergyConfig().replace(**options), progress=False)
    model.summary["selection"] = sel.summary()
    t2 = time.perf_counter()
    if baselines:
        from kinect_recon.baselines.learned import fit_baselines
        fit_baselines(model, train, progress=False)
    t3 = time.perf_counter()
    print(sel.format(top=4), flush=True)
    return model, {"selection_s": t1 - t0, "final_model_s": t2 - t1, "baselines_s": t3 - t2, "total_s": t3 - t0}


class Tally:
    """Error stats per method, overall and by movement, person and fold."""

    def __init__(self, joints: tuple[str, ...], names: tuple[str, ...]) -> None:
        self.joints, self.names = joints, names
        self.overall = {n: ErrorStats(joints) for n in names}
        self.by: dict[str, dict[str, dict[str, ErrorStats]]] = {"movement": {}, "person": {}, "fold": {}}

    def add(self, pair: Pair, fold: str, outputs: dict[str, Any]) -> None:
        keys = {"movement": pair.tags.get("motion", "?"), "person": pair.tags.get("subject", "?"), "fold": fold}
        for name, out in outputs.items():
            err, free = joint_errors(out, pair.mocap), definition_free_errors(out, pair.mocap)
            self.overall[name].add(err, pair.kinect.states, definition_free=free)
            for kind, key in keys.items():
                self.by[kind].setdefault(key, {}).setdefault(name, ErrorStats(self.joints)).add(
                    err, pair.kinect.states, definition_free=free)

    def summary(self) -> dict[str, Any]:
        def row(st: ErrorStats) -> dict[str, Any]:
            return {"mean_cm": st.mean_cm, "definition_free_cm": st.definition_free_cm, "frames": st.frames,
                    "per_joint_cm": st.per_joint_cm(),
                    "per_joint_n": {j: int(c) for j, c in zip(st.joints, st.counts) if c}}
        return {"overall": {n: row(s) for n, s in self.overall.items()},
                **{kind: {k: {n: row(s) for n, s in d.items()} for k, d in sorted(groups.items())}
                   for kind, groups in self.by.items()}}


def run_protocol(pairs: list[Pair], key: str, folds: list[list[str]], baselines: bool,
                 only: set[int] | None, after_fold: Any = None, smooth_copies: bool = False) -> dict[str, Any]:
    """Train and test every fold (with ``only``, the folds of those numbers, from 1);
    ``after_fold(partial result)`` after each (to save it)."""
    names = METHODS if baselines else CORE
    tally = Tally(pairs[0].kinect.skeleton.joints, names)
    seconds, choices = {}, {}
    for f, held_keys in enumerate(folds):
        if only is not None and f + 1 not in only:
            continue
        label = "+".join(held_keys)
        train = [p for p in pairs if p.tags[key] not in held_keys]
        test = [p for p in pairs if p.tags[key] in held_keys]
        print(f"\n== fold {f + 1}/{len(folds)}: hold out {key} {label} ({len(test)} pairs; "
              f"train on {len(train)})", flush=True)
        model, secs = train_default(train, baselines, smooth_copies)
        seconds[label] = secs
        sel = model.summary["selection"]
        choices[label] = {"chosen": sel["chosen"], "fallback": {k: sel["fallback"].get(k) for k in
                                                                ("chosen_shrink", "chosen_reach", "group_by")},
                          "floor_joints": sorted(sel["floor_joints"]), "energy": sel["energy"]["chosen"]}
        methods = {n: make_method(n, model) for n in names}
        for pair in test:
            tally.add(pair, label, {n: m(pair.kinect) for n, m in methods.items()})
        fold_row = {n: tally.by["fold"][label][n].mean_cm for n in names}
        print(f"fold {label}: " + ", ".join(f"{n} {v:.2f}" for n, v in fold_row.items())
              + f" cm; trained in {secs['total_s']:.0f} s", flush=True)
        if after_fold is not None:
            after_fold({"folds": folds, "folds_run": len(seconds), "seconds": seconds, "choices": choices, **tally.summary()})
    return {"folds": folds, "folds_run": len(seconds), "seconds": seconds, "choices": choices, **tally.summary()}


def markdown(title: str, res: dict[str, Any], names: tuple[str, ...]) -> str:
    out = [f"### {title}", ""]
    ov = res["overall"]
    raw = ov["raw"]["mean_cm"]
    out += ["| | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|",
            "| mean joint error, cm | " + " | ".join(f"{ov[n]['mean_cm']:.2f}" for n in names) + " |",
            "| below raw | " + " | ".join(f"{1 - ov[n]['mean_cm'] / raw:.0%}" for n in names) + " |",
            "| definition-free, cm | " + " | ".join(f"{ov[n]['definition_free_cm']:.2f}" for n in names) + " |", ""]
    for kind in ("person", "movement"):
        groups = res[kind]
        if len(groups) < 2:
            continue
        out += [f"| {kind} | " + " | ".join(names) + " | gp vs floor |", "|---" * (len(names) + 2) + "|"]
        for g, row in groups.items():
            out.append(f"| {g} | " + " | ".join(f"{row[n]['mean_cm']:.2f}" for n in names)
                       + f" | {row['gp']['mean_cm'] - row['mean-offset']['mean_cm']:+.2f} |")
        out.append("")
    joints = [j for j, v in ov["raw"]["per_joint_cm"].items() if v == v]
    out += ["| joint | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for j in joints:
        out.append(f"| {j} | " + " | ".join(f"{ov[n]['per_joint_cm'].get(j, float('nan')):.2f}" for n in names) + " |")
    secs = res["seconds"]
    out += ["", "training time per fold (s): " + ", ".join(f"{k}: {v['total_s']:.0f} (selection {v['selection_s']:.0f})"
                                                      for k, v in secs.items()), ""]
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=Path, help="a folder written by `kinect-recon import-uiprmd` (default: "
                                                "import the shared data set into a temporary folder)")
    ap.add_argument("--protocol", choices=["people", "movements", "both"], default="both")
    ap.add_argument("--people-folds", type=int, default=7, help="folds of people (default 7: one person each)")
    ap.add_argument("--movement-folds", type=int, default=10, help="folds of movements (default 10: one each)")
    ap.add_argument("--folds-only", type=int, default=None, metavar="N", help="run only the first N folds")
    ap.add_argument("--folds", default=None, metavar="LIST",
                    help="run only these folds, numbered from 1 (e.g. 5,6,7); their JSON per-group rows carry "
                         "per-joint counts, so runs of different folds pool exactly")
    ap.add_argument("--no-baselines", action="store_true", help="only raw, mean-offset and gp")
    ap.add_argument("--smooth-copies", action="store_true",
                    help="a study: give the ensemble smooth copies (select.SMOOTH_COPIES; docs/results.md)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--md", type=Path)
    args = ap.parse_args()
    only = None
    if args.folds is not None and args.folds_only is not None:
        ap.error("give --folds-only or --folds, not both")
    if args.folds_only is not None:
        only = set(range(1, args.folds_only + 1))
    elif args.folds is not None:
        try:
            only = {int(v) for v in args.folds.split(",")}
        except ValueError:
            ap.error(f"--folds needs fold numbers separated by commas, got {args.folds!r}")
        if min(only) < 1:
            ap.error("--folds are numbered from 1")
    tmp = None
    if args.pairs is None:
        if not SHARED.is_dir():
            sys.exit(f"error: no UI-PRMD data under {SHARED}")
        from kinect_recon.uiprmd import import_uiprmd
        tmp = tempfile.TemporaryDirectory(prefix="uiprmd_pairs_")
        args.pairs = Path(tmp.name)
        import_uiprmd(SHARED, args.pairs, progress=False)
    pairs = load_pairs(args.pairs)
    missing = [p.name for p in pairs if "subject" not in p.tags or "motion" not in p.tags]
    if missing:
        sys.exit(f"error: {missing[0]} has no '# subject:' / '# motion:' comment (import with kinect-recon import-uiprmd)")
    names = CORE if args.no_baselines else METHODS
    results: dict[str, Any] = {"data": "REAL UI-PRMD (Kinect v2 + Vicon joint centres), through kinect-recon import-uiprmd",
                               "pairs": len(pairs)}
    md = []
    protocols = [("people", "subject", args.people_folds), ("movements", "motion", args.movement_folds)]
    for proto, key, k in protocols:
        if args.protocol not in (proto, "both"):
            continue
        folds = deal(sorted({p.tags[key] for p in pairs}), k)
        if only is not None and max(only) > len(folds):
            sys.exit(f"error: --folds {max(only)}: the {proto} protocol has {len(folds)} folds")

        def save(res: dict[str, Any], proto: str = proto, folds: list[list[str]] = folds) -> None:
            results[proto] = res
            title = (f"REAL UI-PRMD, {'people held out' if proto == 'people' else 'movements held out'} "
                     f"({res['folds_run']} of {len(folds)} folds: {', '.join(res['seconds'])})")
            text = markdown(title, res, names)
            if args.json:
                args.json.write_text(json.dumps(results, indent=1, default=float))
            if args.md:
                args.md.write_text("\n\n".join([*md, text]) + "\n")
            save.text = text  # type: ignore[attr-defined]

        save(run_protocol(pairs, key, folds, not args.no_baselines, only, after_fold=save,
                          smooth_copies=args.smooth_copies))
        md.append(save.text)  # type: ignore[attr-defined]
        print("\n" + md[-1], flush=True)
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
