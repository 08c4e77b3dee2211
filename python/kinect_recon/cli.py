"""The ``kinect-recon`` command line (file formats: docs/formats.md): one sub-command per job.

Every command exits 0 on success; on bad input or usage it prints one line ``error: ...`` on
stderr, naming the file and what is wrong, and exits 2 (no traceback).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Callable, Sequence as Seq

from .errors import KinectReconError

Command = Callable[[argparse.Namespace], int]


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one ``error:`` line (plus the usage) and exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def _count(minimum: int) -> Callable[[str], int]:
    """An argparse ``type``: a whole number >= ``minimum`` (a usage error otherwise)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value
    return parse


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .io.mocap import list_bvh
    from .simulator import CameraConfig, SimulatorConfig, simulate_paths

    inputs = list_bvh(args.inputs)
    config = SimulatorConfig.for_sensor(
        args.sensor, camera=CameraConfig.parse(args.camera) if args.camera else CameraConfig())
    reports = simulate_paths(inputs, Path(args.output), seed=args.seed, config=config,
                             ext=args.format, progress=not args.quiet)
    if not args.quiet:
        frames = sum(r.frames for r in reports)
        print(f"wrote {len(reports)} simulated pairs ({frames} frames) to {args.output}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    import time

    from .io.csv_npz import load_pairs
    from .method.model import save_model
    from .method.train import TrainConfig, train_model

    pairs = load_pairs(*args.pairs_dirs)
    config = TrainConfig(inducing=args.inducing, method=args.gp, fit_frames=args.fit_frames,
                         max_iter=args.max_iter, prior_mean=not args.no_prior_mean, up=args.up,
                         inputs=args.inputs or "neighbours", kernel=args.kernel or "iso",
                         shrink=args.shrink if args.shrink is not None else 0.0, seed=args.seed)
    if args.smooth_copies:
        from .selection.select import SMOOTH_COPIES
        config = dataclasses.replace(config, smooth_copies=SMOOTH_COPIES)
    t0 = time.perf_counter()
    selection = None
    energy_options: dict = {}
    sensor: list = []
    if args.select == "auto":
        fixed = [f"--{n}" for n in ("inputs", "kernel", "shrink") if getattr(args, n) is not None]
        if fixed:
            raise KinectReconError(f"{', '.join(fixed)} fix what --select auto chooses; add --select none "
                                   f"to train exactly that configuration")
        from .io.csv_npz import find_pairs
        from .selection.select import select_predictor, selected_config
        paths = {name: kp for d in args.pairs_dirs for name, kp, _ in find_pairs(d)}
        if args.sensor_recordings:
            from .evaluation.collect import load_clips
            sensor = [(c.name, c.kinect) for d in args.sensor_recordings for c in load_clips(d, truth=False)]
        from .selection.select import GP_SCALES
        selection = select_predictor(pairs, config, group_by=args.group_by, paths=paths, fallback=args.fallback,
                                     progress=not args.quiet, sensor_recordings=sensor,
                                     scales=GP_SCALES if args.tune_gp else ((1.0, 1.0),))
        config, energy_options = selected_config(config, selection)
        if not args.quiet:
            print(selection.format())
    elif args.group_by is not None:
        raise KinectReconError("--group-by groups the folds of --select auto; it has no effect with --select none")
    elif args.fallback != "auto":
        raise KinectReconError("--fallback is calibrated by --select auto; it has no effect with --select none")
    elif args.sensor_recordings:
        raise KinectReconError("--sensor-recordings is used by --select auto's energy choice; it has no effect "
                               "with --select none")
    # --select auto already chooses the energy weights on its folds (--tune is implied), and with
    # --tune-gp the GP scales first, on the same folds; with --select none, --tune-gp adds the GP
    # scales (folds of recordings), --tune alone is the old stage 2.
    if selection is None and (args.tune_gp or args.tune):
        from .selection.tune import HYPER_GRID, tune_and_train
        model = tune_and_train(pairs, config, progress=not args.quiet,
                               hyper_grid=HYPER_GRID if args.tune_gp else None, sensor_recordings=sensor)
        solver = {k: energy_options[k] for k in ("solver", "coupled_inputs") if k in energy_options}
        if solver:
            model.energy = model.energy.replace(**solver)
    else:
        from .options import EnergyConfig
        model = train_model(pairs, config, energy=EnergyConfig().replace(**energy_options),
                            progress=not args.quiet)
    if selection is not None:
        model.summary["selection"] = selection.summary()
    baselines = None
    if args.baselines:
        from .evaluation.baselines.learned import fit_baselines
        baselines = fit_baselines(model, pairs, seed=args.seed, progress=not args.quiet)
    save_model(model, args.output)
    if not args.quiet:
        print(f"trained on {len(pairs)} pairs, {model.summary['frames']} frames in "
              f"{time.perf_counter() - t0:.1f} s -> {args.output}")
        print(f"{'joint':<16}{'frames':>8}{'noise cm':>10}{'|mean| cm':>11}")
        for joint, row in model.summary["per_joint"].items():
            if row.get("absent"):
                print(f"{joint:<16}{row['frames']:>8}  (the training sensor never gives it: passed through, "
                      f"moved with its corrected neighbours)")
            elif row.get("gp") is None and "noise_sd_cm" not in row:
                print(f"{joint:<16}{row['frames']:>8}  (no ground truth: no GP; moved with its corrected neighbours)")
            else:
                print(f"{joint:<16}{row['frames']:>8}{row['noise_sd_cm']:>10.2f}{row['mean_offset_cm']:>11.2f}")
        if "tuning" in model.summary:
            print("tuned energy:", model.summary["tuning"]["chosen"])
            if args.tune_gp:
                print("tuned GP scales:", model.summary["tuning"]["gp"]["chosen"])
        elif selection is not None and args.tune_gp:
            print("tuned GP scales:", model.summary["selection"]["gp_scales"]["chosen"])
        if baselines is not None:
            from .evaluation.baselines.learned import format_baselines
            print(format_baselines(baselines))
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from .method.model import load_model

    model = load_model(args.model)
    print(model.describe())
    sel = model.summary.get("selection")
    if args.selection and isinstance(sel, dict):
        rows = sorted(sel.get("table", []), key=lambda r: r["mean_cm"])
        for name, row in sel.get("floors", {}).items():
            print(f"  floor {name:<40}{row['mean_cm']:>8.2f} cm")
        for row in rows:
            print(f"  {row['label']:<46}{row['mean_cm']:>8.2f} cm")
        energy = sel.get("energy") or {}
        table = energy.get("table") or []
        if table:
            keys = [k for k in table[0] if k.startswith("w_")]
            sensor = energy.get("sensor_recordings") or []
            chosen = ", ".join(f"{k} {(energy.get('chosen') or {}).get(k, 0):g}" for k in keys)
            print(f"  energy weights, {len(table)} settings on the same folds"
                  + (f" and {len(sensor)} sensor recordings without ground truth" if sensor else "")
                  + f"; chosen {chosen}; rule: {energy.get('rule', '?')}")
            head = "".join(f"{k:>15}" for k in keys) + f"{'error cm':>10}{'jitter':>8}{'not worse':>10}" \
                + (f"{'sensor ok':>10}" if sensor else "")
            print("  " + head)
            for row in sorted(table, key=lambda r: r["heldout_error_cm"]):
                print("  " + "".join(f"{row[k]:>15g}" for k in keys) + f"{row['heldout_error_cm']:>10.2f}"
                      f"{row['heldout_jitter']:>8.1f}{row.get('jitter_not_worse', float('nan')):>10.0%}"
                      + (f"{row.get('sensor_not_worse', float('nan')):>10.0%}" if sensor else ""))
    return 0


def _load_model(arg: str | None, skeleton: str | None):
    """The model named on the command line (``--model``), checked against the data's joint set;
    without ``--model`` the bundled default model of that joint set (``kinect_recon.default``;
    kinect_v1 where the joint set is not known beforehand, as in ``live``)."""
    from .method.model import load_model
    if arg is not None:
        return load_model(arg, skeleton=skeleton)
    from .method.default import load_default_model
    return load_default_model(skeleton)


def _reconstruct_fn(model, method: str, engine: str, **options):
    from .evaluation.methods import make_method
    return make_method(method, model, engine=engine, **options)


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from .apps.batch import is_batch_input, output_comment
    from .io.csv_npz import read_sequence, write_sequence

    if is_batch_input(args.inputs) or Path(args.output).is_dir():
        return _reconstruct_batch(args)
    seq = read_sequence(args.inputs[0])
    model = _load_model(args.model, seq.skeleton.name)
    if Path(args.output).suffix.lower() == ".bvh" or args.skeleton_fit:
        # The offline fit (rest skeleton from the whole recording) of the unconstrained output,
        # also where the model's own output stage would fit online.
        free = {"skeleton_fit": False} if args.method == "gp" else {}
        out = _reconstruct_fn(model, args.method, args.engine, **free)(seq)
        return _write_fitted(seq.with_positions(out), model, args)
    out = _reconstruct_fn(model, args.method, args.engine)(seq)
    write_sequence(seq.with_positions(out), args.output, comments=[output_comment(args.method, args.inputs[0])])
    if args.method == "gp":
        _warn_novel(model, [seq], args.inputs[0], args.model)
    return 0


def _warn_novel(model, seqs: list, what: str, model_arg: str | None) -> None:
    """One line on stderr when the input lies mostly outside the model's training data."""
    import numpy as np

    from .method.novelty import WARN_FRAMES, novelty, warning
    per = max(5, WARN_FRAMES // max(len(seqs), 1))
    values = np.concatenate([novelty(model, s, max_frames=per) for s in seqs]) if seqs else np.zeros(0)
    line = warning(model, values, what, model_arg or "the bundled default model")
    if line:
        sys.stderr.write(line + "\n")


def _write_fitted(seq, model, args: argparse.Namespace) -> int:
    """``reconstruct -o X.bvh`` / ``--skeleton-fit``: the constant-bone fit, as BVH or as CSV/NPZ
    positions (docs/animation.md)."""
    from .apps.batch import output_comment
    from .method.bvh_export import write_bvh
    from .io.csv_npz import write_sequence
    from .method.skeleton_fit import fit_sequence, model_weights

    fitted = fit_sequence(seq, weights=model_weights(model) if args.method != "raw" else None)
    if Path(args.output).suffix.lower() == ".bvh":
        write_bvh(args.output, fitted)
    else:
        write_sequence(seq.with_positions(fitted.positions), args.output,
                       comments=[output_comment(args.method, args.inputs[0]), "skeleton fit: constant bones"])
    return 0


def _reconstruct_batch(args: argparse.Namespace) -> int:
    """``reconstruct`` over folders and patterns: a mirrored tree, a summary, exit 2 on failures."""
    from .apps.batch import DEFAULT_BACKEND, BatchSettings, first_skeleton, plan_batch, run_batch

    if args.skeleton_fit:
        raise KinectReconError("--skeleton-fit and .bvh output take one input file, not a batch")
    plan = plan_batch(args.inputs, args.output, overwrite=args.overwrite)
    model = _load_model(args.model, first_skeleton(plan))
    _reconstruct_fn(model, args.method, args.engine)   # an unknown method or engine fails here, once
    jobs = args.jobs if args.jobs is not None else (0 if args.dask == "local" else 1)
    summary = run_batch(plan, model, BatchSettings(method=args.method, engine=args.engine), jobs=jobs,
                        backend=args.backend or DEFAULT_BACKEND, dask=args.dask, chunk_size=args.chunk_size,
                        progress=not args.quiet, summary_path=args.summary)
    where = args.summary or Path(args.output) / "_summary.json"
    if not args.quiet:
        rate = (f": {summary.written / summary.seconds:.1f} files/s, {summary.frames / summary.seconds:.0f} "
                f"frames/s" if summary.written and summary.seconds > 0 else "")
        print(f"reconstructed {summary.written} file(s) ({summary.frames} frames) in {summary.seconds:.1f} s"
              f"{rate} [{summary.backend}, {summary.workers} worker(s)]; {summary.skipped} already complete, "
              f"{summary.failed} failed" + (f", {summary.ignored} ground-truth files left out"
                                             if summary.ignored else "") + f"; summary: {where}")
        for failure in sorted(summary.failures, key=lambda f: f["input"]):
            print(f"failed: {failure['error']}")
    if summary.failed:
        first = min(summary.failures, key=lambda f: f["input"])["error"]
        sys.stderr.write(f"error: {summary.failed} of {summary.files} files failed (first: {first}); "
                         f"all are listed in {where}\n")
        return 2
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    import json

    from .evaluation.evaluate import DEFINITION_FREE_LABEL, evaluate_methods, motion_of
    from .evaluation.collect import load_clips, resolve_methods

    clips = load_clips(args.pairs_dir, truth=not args.no_truth)
    model = _load_model(args.model, clips[0].kinect.skeleton.name)
    methods, skipped = resolve_methods(args.methods, model, args.engine)
    names = list(methods)
    if args.rrd:
        if not args.report:
            raise KinectReconError("--rrd writes its recording into the --report folder; add --report DIR")
        from .viz.viewer import import_rerun
        import_rerun()                                             # a missing extra fails before the run
    if args.report or args.no_truth:
        from .apps.report import (ablation_methods, choose_joint, collect, data_source, no_truth_json,
                                  smoothness_text, write_report)
        choose_joint(clips[0].kinect.skeleton, args.joint)         # a bad --joint fails before the run
        col = collect(clips, methods, ablation_methods(model, args.engine) if args.report else None,
                      clip=args.clip, progress=not args.quiet)
        col.skipped = skipped
        if args.report:
            from .evaluation.collect import add_skeleton_fit
            add_skeleton_fit(col, methods, model)                  # with and without the skeleton fit
            meta = {"folder": args.pairs_dir, "model": args.model or "the bundled default model",
                    "engine": args.engine, "command": _evaluate_command(args)}
            write_report(col, args.report, data_source([c.path for c in clips]), joint=args.joint,
                         gif=not args.no_gif, meta=meta)
            if args.rrd:
                from .viz.viewer import save_worst
                rrd, why = save_worst(col, methods, model, args.report, data_source([c.path for c in clips]).label,
                                      model_name=meta["model"])
                if not args.quiet:
                    print(f"wrote {rrd} ({why}; kinect-recon view, docs/viewer.md)")
        if args.no_truth:
            print(smoothness_text(col))
            if args.json:
                Path(args.json).write_text(json.dumps(no_truth_json(col), indent=2))
            return 0
        overall, grouped = col.overall, col.grouped
    else:
        overall, grouped = evaluate_methods([c.pair() for c in clips], methods, progress=not args.quiet,
                                            group=motion_of)
    width = max(10, *(len(n) + 2 for n in names))
    print(f"{'motion':<16}" + "".join(f"{n:>{width}}" for n in names) + "   (mean joint error, cm)")
    for motion in sorted(grouped):
        print(f"{motion:<16}" + "".join(f"{grouped[motion][n].mean_cm:>{width}.2f}" for n in names))
    print(f"{'all':<16}" + "".join(f"{overall[n].mean_cm:>{width}.2f}" for n in names))
    print(f"{'motion':<16}" + "".join(f"{n:>{width}}" for n in names) + f"   ({DEFINITION_FREE_LABEL}, cm)")
    for motion in sorted(grouped):
        print(f"{motion:<16}" + "".join(f"{grouped[motion][n].definition_free_cm:>{width}.2f}" for n in names))
    print(f"{'all':<16}" + "".join(f"{overall[n].definition_free_cm:>{width}.2f}" for n in names))
    shares = overall[names[0]].state_shares()
    if shares:
        print("by the sensor's state of the joint (share of the scored joint-frames):")
        for state, share in shares.items():
            per = {n: overall[n].per_state_cm().get(state, float("nan")) for n in names}
            label = f"{state.replace('_', ' ')} {share:.0%}"
            print(f"{label:<16}" + "".join(f"{per[n]:>{width}.2f}" for n in names))
    if "gp" in methods:
        _warn_novel(model, [c.kinect for c in clips], args.pairs_dir, args.model)
    if args.json:
        doc = {"methods": {n: overall[n].to_json() for n in names},
               "motions": {g: {n: grouped[g][n].to_json() for n in names} for g in sorted(grouped)}}
        Path(args.json).write_text(json.dumps(doc, indent=2))
    return 0


def _evaluate_command(args: argparse.Namespace) -> str:
    """The evaluate command line that reproduces this run (quoted in the report)."""
    import shlex
    parts = ["kinect-recon", "evaluate", args.pairs_dir] + (["--model", args.model] if args.model else [])
    parts += ["--methods", args.methods]
    parts += ["--engine", args.engine] if args.engine != "rust" else []
    parts += ["--no-truth"] if args.no_truth else []
    parts += ["--report", args.report] if args.report else []
    parts += [f"--{k}={getattr(args, k)}" for k in ("joint", "clip") if getattr(args, k)]
    parts += ["--no-gif"] if args.no_gif else []
    parts += ["--rrd"] if getattr(args, "rrd", False) else []
    return shlex.join(parts)


def _cmd_import_keraal(args: argparse.Namespace) -> int:
    from .io.keraal import format_reports, import_keraal

    reports = import_keraal(Path(args.source), Path(args.output), progress=not args.quiet,
                            registration=args.registration)
    print(format_reports(reports))
    return 0


def _cmd_import_uiprmd(args: argparse.Namespace) -> int:
    import time

    from .io.uiprmd import format_summary, import_uiprmd

    start = time.perf_counter()
    subjects = tuple(s.strip() for s in args.subjects.split(",")) if args.subjects else None
    result = import_uiprmd(Path(args.source), Path(args.output), progress=not args.quiet, subjects=subjects)
    if not args.quiet:
        print(format_summary(result), end="")
        print(f"uiprmd: {time.perf_counter() - start:.1f} s")
    return 0


def _cmd_import_msr(args: argparse.Namespace) -> int:
    from .io.msr import format_summary, import_msr

    reports = import_msr(Path(args.source), Path(args.output), ext=args.format, progress=not args.quiet)
    if not args.quiet:
        print(format_summary(reports), end="")
    return 0


def _cmd_live(args: argparse.Namespace) -> int:
    from .capture import open_source
    from .apps.live import LiveLoop

    if args.frames is not None and args.frames < 1:
        raise KinectReconError(f"--frames must be >= 1, got {args.frames}")
    from .capture import CaptureError

    skeleton = None
    if args.model is None and args.source.startswith("replay:"):
        # Without --model, a replayed recording picks the bundled model of its own joint set.
        from .io.csv_npz import read_sequence
        first = next((a for a in args.source.partition(":")[2].split(",") if a), None)
        skeleton = read_sequence(first).skeleton.name if first else None
    model = _load_model(args.model, skeleton)
    try:
        source = open_source(args.source, model.skeleton, fast=args.fast, seed=args.seed)
    except CaptureError as exc:
        hint = " (without a sensor: --source replay:FILE or --source sim:BVH)" if args.source == "openni" else ""
        raise CaptureError(f"{exc}{hint}") from None
    import tempfile

    bvh = args.record is not None and Path(args.record).suffix.lower() == ".bvh"
    if bvh and not Path(args.record).parent.is_dir():
        source.close()
        raise KinectReconError(f"{args.record}: folder {Path(args.record).parent} does not exist")
    with tempfile.TemporaryDirectory(prefix="kinect_recon_live_") as tmp:
        record = str(Path(tmp) / (Path(args.record).stem + ".csv")) if bvh else args.record
        try:
            view = _live_view(args.view, model, args.source) if args.view else None
            loop = LiveLoop(model, source, record=record, record_raw=args.record_raw,
                            status=None if args.quiet else sys.stderr, show=args.show, view=view)
        except BaseException:
            source.close()
            raise
        loop.run(duration=args.duration, max_frames=args.frames)
        if bvh and loop.recorder is not None:
            _record_bvh(loop.recorder.paths, args.record, model)
    return 0


def _live_view(target: str, model, source: str):
    """``live --view``: the Rerun stream, labelled by what the source is (docs/viewer.md)."""
    from .viz.viewer import LiveView

    if source.startswith("sim:"):
        label = "SIMULATED"
    elif source.startswith("replay:"):
        from .evaluation.collect import data_source
        label = data_source([Path(f) for f in source.partition(":")[2].split(",") if f]).label
    else:
        label = "REAL"
    return LiveView(target, model.skeleton, label=label, source=source)


def _record_bvh(csv_paths: dict[int, Path], target: str, model) -> None:
    """``live --record X.bvh``: each user's recorded CSV, fitted and written as BVH under the
    CSV recorder's naming (``X.bvh``, or ``X.user<ID>.bvh`` for several users)."""
    from .method.bvh_export import write_bvh
    from .io.csv_npz import read_sequence
    from .apps.live import user_path
    from .method.skeleton_fit import model_weights

    for uid, csv in csv_paths.items():
        out = Path(target) if len(csv_paths) == 1 else user_path(target, uid)
        write_bvh(out, read_sequence(csv), weights=model_weights(model))


def _cmd_view(args: argparse.Namespace) -> int:
    from .evaluation.collect import resolve_methods
    from .viz.viewer import import_rerun, load_view_clips, view_clips

    import_rerun()                                   # a missing extra fails before any work
    clips = load_view_clips(args.inputs, args.truth)
    model = _load_model(args.model, clips[0].kinect.skeleton.name)
    spec = args.methods or ("all" if any(Path(a).is_dir() for a in args.inputs) else "gp")
    methods, _ = resolve_methods(spec, model, args.engine)
    out = view_clips(clips, methods, model, save=args.save, model_name=args.model or "the bundled default model")
    if not args.quiet:
        what = f"{len(clips)} recording(s), methods raw," + ",".join(m for m in methods if m != "raw")
        print(f"wrote {out} ({what}; open it with: rerun {out})" if out else f"sent {what} to the viewer")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .apps.demo import run_demo

    run_demo(args.output, joint=args.joint, gif=not args.no_gif, engine=args.engine,
             stream=None if args.quiet else sys.stdout, skeleton=args.skeleton)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="kinect-recon", description=__doc__.splitlines()[0])
    from . import __version__
    parser.add_argument("--version", action="version", version=f"kinect-recon {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("simulate", help="simulate Kinect recordings from BVH mocap (SIMULATED pairs)",
                       description="Turn BVH motion capture into paired folders: a SIMULATED Kinect "
                                   "recording beside its mocap ground truth, in camera space.")
    p.add_argument("inputs", nargs="+", metavar="BVH_OR_DIR", help="BVH files or folders of them")
    p.add_argument("-o", "--output", required=True, metavar="PAIRS_DIR", help="output folder")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--camera", metavar="SPEC", help="e.g. distance=2.5,height=0.8,yaw=30")
    p.add_argument("--sensor", choices=["kinect_v1", "kinect_v2", "nite2"], default="kinect_v1",
                   help="the sensor simulated, and its joint set (kinect_v1)")
    p.add_argument("--format", choices=[".csv", ".npz"], default=".csv", help="output file type")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("import-keraal", help="import the KERAAL dataset (REAL Kinect v2 + Vicon) as pairs",
                       description="Convert KERAAL group-3 recordings (Kinect v2 + Vicon/ART) into paired "
                                   "folders: resampled, lag-corrected, mapped to kinect_v2, registered.")
    p.add_argument("source", metavar="KERAAL_DIR", help="the dataset root or its group3 folder")
    p.add_argument("-o", "--output", required=True, metavar="PAIRS_DIR")
    p.add_argument("--registration", choices=["session", "recording"], default="session",
                   help="one Vicon->Kinect transform per group folder (session; default) or per recording")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_import_keraal)

    p = sub.add_parser("import-uiprmd", help="import UI-PRMD (REAL Kinect v2 + Vicon) as pairs",
                       description="Convert UI-PRMD segmented repetitions (Kinect v2 skeleton + Vicon markers) "
                                   "into kinect_v2 paired folders: forward kinematics, Plug-in Gait joint "
                                   "centres, synchronised, registered per sensor set-up, unusable takes dropped "
                                   "(docs/uiprmd.md).")
    p.add_argument("source", metavar="UIPRMD_DIR", help="the 'Segmented Movements' folder or its parent (files "
                                                      "*.txt as distributed, or *.txt.gz)")
    p.add_argument("-o", "--output", required=True, metavar="PAIRS_DIR")
    p.add_argument("--subjects", metavar="S01,S02", help="only these subjects (e.g. s01,s02)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=_cmd_import_uiprmd)

    p = sub.add_parser("import-msr", help="import MSR Action3D skeletons (REAL, no ground truth) as sequences",
                       description="Convert MSR Action3D *_skeleton3D.txt files into kinect_v1 skeleton "
                                   "sequences (joint order and state rule: docs/msr_action3d.md).")
    p.add_argument("source", metavar="MSR_DIR", help="folder of aXX_sYY_eZZ_skeleton3D.txt files")
    p.add_argument("-o", "--output", required=True, metavar="OUT_DIR")
    p.add_argument("--format", choices=[".csv", ".npz"], default=".csv", help="output file type")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or summary")
    p.set_defaults(func=_cmd_import_msr)

    p = sub.add_parser("train", help="learn a model from paired data",
                       description="Learn a per-joint sparse-GP reconstruction model from paired folders.")
    p.add_argument("pairs_dirs", nargs="+", metavar="PAIRS_DIR")
    p.add_argument("-o", "--output", required=True, metavar="MODEL", help="model file to write")
    p.add_argument("--inducing", type=_count(1), default=128, metavar="M", help="inducing inputs per joint (128)")
    p.add_argument("--gp", choices=["fitc", "vfe"], default="fitc", help="sparse approximation (fitc)")
    p.add_argument("--fit-frames", type=_count(1), default=2000, help="frames per joint for hyper-parameters")
    p.add_argument("--max-iter", type=_count(0), default=100, help="L-BFGS-B iterations per joint")
    p.add_argument("--no-prior-mean", action="store_true", help="zero prior mean instead of the mean offset")
    p.add_argument("--up", choices=["camera", "auto"], default="camera",
                   help="vertical axis: camera y (level sensor) or estimated (tilted sensor)")
    p.add_argument("--select", choices=["auto", "none"], default="auto",
                   help="auto (default): choose the GP inputs, kernel, fallback to the mean offset and "
                        "solver by grouped cross-validation over the training recordings (prints the "
                        "table; docs/method.md); none: the paper's configuration, or what --inputs, "
                        "--kernel, --shrink give")
    p.add_argument("--group-by", default=None, metavar="auto|subject|motion|recording|REGEX",
                   help="with --select auto: what the folds hold out whole. auto (default): people "
                        "where every sensor file names one ('# subject: NAME'), else motions ('# motion: "
                        "NAME'), else recordings; 'subject'/'motion' read those comments, 'recording' one "
                        "recording a group, anything else is a regular expression whose first group (or "
                        "match) in the pair name is the group. The fallback to the floor is calibrated on "
                        "folds of whole motions (or posture clusters where no motion is named)")
    p.add_argument("--fallback", choices=["auto", "none"], default="auto",
                   help="with --select auto: auto (default): calibrate the fallback to the floor per joint on "
                        "folds that hold out whole motions (or posture clusters), so that joints stay at the "
                        "floor on motions never trained on; none: choose it on the primary folds only (best "
                        "for the motions trained on, no guard for others)")
    p.add_argument("--sensor-recordings", action="append", default=None, metavar="DIR",
                   help="with --select auto: a folder of recordings from the sensor the model is for, "
                        "without ground truth (repeatable); the energy weights must also leave 95%% of "
                        "them no more jittery than the sensor gave them (docs/method.md)")
    p.add_argument("--inputs", choices=["neighbours", "extended", "posture"], default=None,
                   help="with --select none: GP input joints: the joint and its neighbours (paper, "
                        "default), two bones away, or the whole posture")
    p.add_argument("--kernel", choices=["iso", "ard"], default=None,
                   help="with --select none: one length scale (paper, default) or one per input dimension")
    p.add_argument("--shrink", type=float, default=None, metavar="P",
                   help="with --select none: fallback exponent of the GP mean to the mean offset, "
                        "(1 - r)^P with r the GP's relative variance (default 0: none)")
    p.add_argument("--tune", action="store_true",
                   help="choose the energy weights by cross-validation on the training pairs: the "
                        "least jitter within 1%% of the lowest error (implied by --select auto, which "
                        "does it on its own folds)")
    p.add_argument("--tune-gp", action="store_true",
                   help="first choose the GP length-scale and noise multipliers by cross-validation: with "
                        "--select auto on its folds (whole people where the files name them), before "
                        "everything else; with --select none, with --tune on folds of recordings "
                        "(lowest held-out error; see docs/evaluation.md)")
    p.add_argument("--smooth-copies", action="store_true",
                   help="opt-in: give the ensemble a smooth copy of each of its models (t1 x 2^-11, noise x 4; "
                        "posteriors rebuilt, no new fit; each gated on its own variance), scored as such by "
                        "--select auto: twice the ensemble's per-frame work, longer training (REAL UI-PRMD, "
                        "new people: 4.17 -> 4.11 cm; docs/results.md)")
    p.add_argument("--baselines", action="store_true",
                   help="also fit the learned baselines shen-rf and shum-knn and tune the filters "
                        "holt, one-euro, kalman on the training pairs (needs scikit-learn)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("info", help="describe a model file",
                       description="Print what a model is: joint set, joints with a GP, inputs, kernel, "
                                   "fallback, solver, energy, and what it was trained and selected on.")
    p.add_argument("model", metavar="MODEL")
    p.add_argument("--selection", action="store_true", help="also list every cross-validated candidate")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("reconstruct", help="reconstruct a skeleton sequence, or a whole dataset",
                       description="Reconstruct INPUT (.csv/.npz) into OUTPUT with the same joints, "
                                   "times, rows and states. INPUT may also be folders or glob patterns "
                                   "('data/**/*.csv'): then OUTPUT is a folder mirroring their tree, "
                                   "outputs already there are skipped, and a summary is written.")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="a sequence file; or folders / glob patterns of them (a batch)")
    p.add_argument("-o", "--output", required=True, metavar="OUTPUT",
                   help="the output file; for a batch, the output folder")
    p.add_argument("--model", default=None, metavar="MODEL",
                   help="model file (default: the bundled default model, kinect_v1)")
    p.add_argument("--method", default="gp",
                   help="gp (default), raw, a filter baseline: holt, one-euro, kalman, or a learned "
                        "baseline (model trained with --baselines): shen-rf, shum-knn")
    p.add_argument("--engine", choices=["rust", "reference"], default="rust",
                   help="implementation of the gp method: rust (default) or the NumPy reference")
    p.add_argument("--jobs", "-j", type=_count(0), metavar="N",
                   help="batch: parallel workers (default 1; 0: one per core; with --dask local: "
                        "the cluster's workers, default one per core)")
    p.add_argument("--backend", choices=["threads", "processes", "rayon"],
                   help="batch --jobs path: threads of this process (the default: faster on this "
                        "project's measurements, docs/batch.md) or local processes; rayon is the "
                        "older name of threads")
    p.add_argument("--dask", metavar="ADDRESS",
                   help="batch: run on a Dask cluster (scheduler address, or 'local' for a LocalCluster "
                        "of --jobs workers in this process)")
    p.add_argument("--chunk-size", type=_count(1), metavar="FILES", help="batch: files per task (automatic)")
    p.add_argument("--overwrite", action="store_true", help="batch: redo outputs that already exist")
    p.add_argument("--summary", metavar="FILE", help="batch: summary JSON (default OUTPUT/_summary.json)")
    p.add_argument("--skeleton-fit", action="store_true",
                   help="fit a constant-bone skeleton and write its positions (automatic for a .bvh "
                        "OUTPUT: rotations and bone offsets for Blender; docs/animation.md)")
    p.add_argument("-q", "--quiet", action="store_true", help="batch: no progress bar or summary line")
    p.set_defaults(func=_cmd_reconstruct)

    p = sub.add_parser("evaluate", help="compare methods against ground truth",
                       description="Run methods on every pair of PAIRS_DIR and report the mean joint "
                                   "error (cm) per motion and overall. --report DIR also writes a "
                                   "Markdown report with figures (docs/evaluation.md); --no-truth "
                                   "evaluates a folder of sequences without ground truth (bone-length "
                                   "variation, jitter, latency). --methods all runs every registered method "
                                   "the model supports.")
    p.add_argument("pairs_dir", metavar="PAIRS_DIR")
    p.add_argument("--model", default=None, metavar="MODEL",
                   help="model file (default: the bundled default model, kinect_v1)")
    p.add_argument("--methods", default="raw,gp",
                   help="comma-separated method names (raw,gp); also holt, one-euro, kalman, and "
                        "shen-rf, shum-knn with a model trained with --baselines")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON (docs/formats.md)")
    p.add_argument("--report", metavar="DIR",
                   help="write DIR/report.md, report.json and figures (tables 2/3, per joint, "
                        "bone-length variation, jitter, latency; plots and a GIF)")
    p.add_argument("--joint", metavar="NAME", help="joint of the error-over-frames plot (default a hand)")
    p.add_argument("--clip", metavar="NAME", help="clip of the per-frame plot and the GIF (default the first)")
    p.add_argument("--no-gif", action="store_true", help="skip the skeleton animation")
    p.add_argument("--rrd", action="store_true",
                   help="with --report: also write DIR/worst_recording.rrd, the clip where gp errs most, "
                        "every method, for the Rerun viewer (pip install 'kinect_recon[viewer]'; docs/viewer.md)")
    p.add_argument("--no-truth", action="store_true",
                   help="PAIRS_DIR holds sequences without ground truth (e.g. MSR Action3D): report "
                        "bone-length variation, jitter and latency only, before and after each method")
    p.add_argument("--engine", choices=["rust", "reference"], default="rust")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("live", help="the real-time loop: capture -> reconstruct -> record / show",
                       description="Reconstruct skeletons as they come, one Reconstructor per tracked "
                                   "user, with a status line (fps, latency, users) on stderr "
                                   "(docs/live.md).")
    p.add_argument("--model", default=None, metavar="MODEL",
                   help="model file (default: the bundled default model, kinect_v1)")
    p.add_argument("--source", default="openni", metavar="SPEC",
                   help="openni (default: the first OpenNI2 device, through NiTE2), openni:FILE.oni, "
                        "replay:FILE[,FILE...] (CSV/NPZ, one user per file), sim:BVH (SIMULATED)")
    p.add_argument("--record", metavar="OUT.csv",
                   help="write the reconstructed frames as they come (OUT.user<ID>.csv per user "
                        "when there are several); OUT.bvh: a constant-bone skeleton fitted to "
                        "them, written at the end (docs/animation.md)")
    p.add_argument("--record-raw", metavar="OUT2.csv", help="write the source's frames the same way")
    p.add_argument("--show", nargs="?", const="kinect_recon_live", metavar="DIR",
                   help="write one PNG per frame (raw vs reconstructed) into DIR (kinect_recon_live)")
    p.add_argument("--view", nargs="?", const="spawn", metavar="URL|OUT.rrd",
                   help="stream raw and reconstructed skeletons to the Rerun viewer as they come: a viewer "
                        "opened here, a running one (rerun+http://HOST:9876/proxy) or a .rrd file "
                        "(pip install 'kinect_recon[viewer]'; docs/viewer.md)")
    p.add_argument("--fast", action="store_true", help="replay/sim: as fast as possible, not at the recorded rate")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--frames", type=int, metavar="N", help="stop after N frames")
    p.add_argument("--seed", type=int, default=0, help="sim: the simulator's seed (0)")
    p.add_argument("-q", "--quiet", action="store_true", help="no status line")
    p.set_defaults(func=_cmd_live)

    p = sub.add_parser("view", help="interactive 3D viewer of raw, corrected and ground-truth skeletons (Rerun)",
                       description="Show each recording's raw skeleton (with the sensor's joint states), "
                                   "each method's output and the ground truth in 3D on a timeline in seconds, "
                                   "with the per-frame error and gp's novelty beside it, in the Rerun viewer "
                                   "(pip install 'kinect_recon[viewer]'; docs/viewer.md).")
    p.add_argument("inputs", nargs="+", metavar="FILE",
                   help="sequence files (a NAME.kinect file takes NAME.mocap beside it as its truth), "
                        "paired folders (evaluate's input) or folders of sequences")
    p.add_argument("--truth", metavar="MOCAP", help="the ground truth of the one FILE")
    p.add_argument("--methods", default=None,
                   help="comma-separated methods besides raw (default gp; 'all' for a folder: every "
                        "method the model supports)")
    p.add_argument("--model", default=None, metavar="MODEL",
                   help="model file (default: the bundled default model of the input's joint set)")
    p.add_argument("--save", metavar="OUT.rrd",
                   help="write the recording to OUT.rrd and open nothing (for machines without a display)")
    p.add_argument("--engine", choices=["rust", "reference"], default="rust")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("demo", help="reconstruct the bundled SIMULATED sample: error table, plot, GIF",
                       description="Reconstruct the bundled SIMULATED sample with the bundled default "
                                   "model and the filter baselines; print the error table against its "
                                   "ground truth; write it, a plot and a GIF into a folder.")
    p.add_argument("-o", "--output", default="kinect_recon_demo", metavar="DIR",
                   help="output folder (default ./kinect_recon_demo)")
    p.add_argument("--skeleton", choices=["kinect_v1", "kinect_v2", "nite2"], default="kinect_v1",
                   help="joint set: its bundled sample and default model (kinect_v1)")
    p.add_argument("--joint", metavar="NAME",
                   help="joint of the error plot (the right hand: HandRight, RightHand for nite2)")
    p.add_argument("--no-gif", action="store_true", help="skip the skeleton animation")
    p.add_argument("--engine", choices=["rust", "reference"], default="rust")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Seq[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Command = args.func
    try:
        return func(args)
    except KinectReconError as exc:
        sys.stderr.write(f"error: {exc}\n")
    except OSError as exc:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        sys.stderr.write(f"error: {where}{exc.strerror or exc}\n")
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        return 130
    return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
