"""The ``kinect-recon`` command line (FORMATS.md): one sub-command per job.

Every command exits 0 on success; on bad input or usage it prints one line ``error: ...`` on
stderr, naming the file and what is wrong, and exits 2 (no traceback).
"""

from __future__ import annotations

import argparse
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


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .mocap import list_bvh
    from .simulator import CameraConfig, SimulatorConfig, simulate_paths

    inputs = list_bvh(args.inputs)
    config = SimulatorConfig(camera=CameraConfig.parse(args.camera) if args.camera else CameraConfig())
    reports = simulate_paths(inputs, Path(args.output), seed=args.seed, config=config,
                             ext=args.format, progress=not args.quiet)
    if not args.quiet:
        frames = sum(r.frames for r in reports)
        print(f"wrote {len(reports)} simulated pairs ({frames} frames) to {args.output}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    import time

    from .io import load_pairs
    from .model import save_model
    from .train import TrainConfig, train_model

    pairs = load_pairs(*args.pairs_dirs)
    config = TrainConfig(inducing=args.inducing, method=args.gp, fit_frames=args.fit_frames,
                         max_iter=args.max_iter, prior_mean=not args.no_prior_mean, up=args.up,
                         inputs=args.inputs, seed=args.seed)
    t0 = time.perf_counter()
    if args.tune:
        from .tune import tune_and_train
        model = tune_and_train(pairs, config, progress=not args.quiet)
    else:
        model = train_model(pairs, config, progress=not args.quiet)
    save_model(model, args.output)
    if not args.quiet:
        print(f"trained on {len(pairs)} pairs, {model.summary['frames']} frames in "
              f"{time.perf_counter() - t0:.1f} s -> {args.output}")
        print(f"{'joint':<16}{'frames':>8}{'noise cm':>10}{'|mean| cm':>11}")
        for joint, row in model.summary["per_joint"].items():
            if row.get("gp") is None and "noise_sd_cm" not in row:
                print(f"{joint:<16}{row['frames']:>8}{'(no ground truth: no GP)':>21}")
            else:
                print(f"{joint:<16}{row['frames']:>8}{row['noise_sd_cm']:>10.2f}{row['mean_offset_cm']:>11.2f}")
        if "tuning" in model.summary:
            print("tuned energy:", model.summary["tuning"]["chosen"])
    return 0


def _load_model(arg: str | None, skeleton: str):
    """The model named on the command line (``--model``), checked against the data's joint set."""
    from .model import load_model
    if arg is None:
        from .errors import ModelError
        raise ModelError("no --model given")
    return load_model(arg, skeleton=skeleton)


def _reconstruct_fn(model, method: str, engine: str):
    from .methods import make_method
    return make_method(method, model, engine=engine)


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from .io import read_sequence, write_sequence

    seq = read_sequence(args.input)
    model = _load_model(args.model, seq.skeleton.name)
    out = _reconstruct_fn(model, args.method, args.engine)(seq)
    write_sequence(seq.with_positions(out), args.output,
                   comments=[f"reconstructed by kinect-recon {args.method} from {Path(args.input).name}"])
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    import json

    from .evaluate import evaluate_methods, motion_of
    from .io import load_pairs

    pairs = load_pairs(args.pairs_dir)
    model = _load_model(args.model, pairs[0].kinect.skeleton.name)
    names = [m.strip() for m in args.methods.split(",") if m.strip()]
    methods = {n: _reconstruct_fn(model, n, args.engine) for n in names}
    overall, grouped = evaluate_methods(pairs, methods, progress=not args.quiet, group=motion_of)
    width = max(10, *(len(n) + 2 for n in names))
    print(f"{'motion':<16}" + "".join(f"{n:>{width}}" for n in names) + "   (mean joint error, cm)")
    for motion in sorted(grouped):
        print(f"{motion:<16}" + "".join(f"{grouped[motion][n].mean_cm:>{width}.2f}" for n in names))
    print(f"{'all':<16}" + "".join(f"{overall[n].mean_cm:>{width}.2f}" for n in names))
    if args.json:
        doc = {"methods": {n: overall[n].to_json() for n in names},
               "motions": {g: {n: grouped[g][n].to_json() for n in names} for g in sorted(grouped)}}
        Path(args.json).write_text(json.dumps(doc, indent=2))
    return 0


def _cmd_import_keraal(args: argparse.Namespace) -> int:
    from .keraal import format_reports, import_keraal

    reports = import_keraal(Path(args.source), Path(args.output), progress=not args.quiet)
    print(format_reports(reports))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="kinect-recon", description=__doc__.splitlines()[0])
    from . import __version__
    parser.add_argument("--version", action="version", version=f"kinect-recon {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("simulate", help="simulate Kinect recordings from BVH mocap (SIMULATED pairs)",
                       description="Turn BVH motion capture into paired folders: a SIMULATED Kinect v1 "
                                   "recording beside its mocap ground truth, in camera space.")
    p.add_argument("inputs", nargs="+", metavar="BVH_OR_DIR", help="BVH files or folders of them")
    p.add_argument("-o", "--output", required=True, metavar="PAIRS_DIR", help="output folder")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--camera", metavar="SPEC", help="e.g. distance=2.5,height=0.8,yaw=30")
    p.add_argument("--format", choices=[".csv", ".npz"], default=".csv", help="output file type")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("import-keraal", help="import the KERAAL dataset (REAL Kinect v2 + Vicon) as pairs",
                       description="Convert KERAAL group-3 recordings (Kinect v2 + Vicon/ART) into paired "
                                   "folders: resampled, lag-corrected, mapped to kinect_v2, registered.")
    p.add_argument("source", metavar="KERAAL_DIR", help="the dataset root or its group3 folder")
    p.add_argument("-o", "--output", required=True, metavar="PAIRS_DIR")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_import_keraal)

    p = sub.add_parser("train", help="learn a model from paired data",
                       description="Learn a per-joint sparse-GP reconstruction model from paired folders.")
    p.add_argument("pairs_dirs", nargs="+", metavar="PAIRS_DIR")
    p.add_argument("-o", "--output", required=True, metavar="MODEL", help="model file to write")
    p.add_argument("--inducing", type=int, default=128, metavar="M", help="inducing inputs per joint (128)")
    p.add_argument("--gp", choices=["fitc", "vfe"], default="fitc", help="sparse approximation (fitc)")
    p.add_argument("--fit-frames", type=int, default=2000, help="frames per joint for hyper-parameters")
    p.add_argument("--max-iter", type=int, default=100, help="L-BFGS-B iterations per joint")
    p.add_argument("--no-prior-mean", action="store_true", help="zero prior mean instead of the mean offset")
    p.add_argument("--up", choices=["camera", "auto"], default="camera",
                   help="vertical axis: camera y (level sensor) or estimated (tilted sensor)")
    p.add_argument("--inputs", choices=["neighbours", "extended"], default="neighbours",
                   help="GP input joints: the joint and its neighbours (paper), or two bones away")
    p.add_argument("--tune", action="store_true",
                   help="choose the energy weights by cross-validation on the training pairs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("reconstruct", help="reconstruct a skeleton sequence",
                       description="Reconstruct INPUT (.csv/.npz) into OUTPUT with the same joints, "
                                   "times, rows and states.")
    p.add_argument("input", metavar="INPUT")
    p.add_argument("-o", "--output", required=True, metavar="OUTPUT")
    p.add_argument("--model", required=True, metavar="MODEL")
    p.add_argument("--method", default="gp",
                   help="gp (default), raw, or a filter baseline: holt, one-euro, kalman")
    p.add_argument("--engine", choices=["rust", "reference"], default="rust",
                   help="implementation of the gp method: rust (default) or the NumPy reference")
    p.set_defaults(func=_cmd_reconstruct)

    p = sub.add_parser("evaluate", help="compare methods against ground truth",
                       description="Run methods on every pair of PAIRS_DIR and report the mean joint "
                                   "error (cm) per motion and overall.")
    p.add_argument("pairs_dir", metavar="PAIRS_DIR")
    p.add_argument("--model", required=True, metavar="MODEL")
    p.add_argument("--methods", default="raw,gp",
                   help="comma-separated method names (raw,gp); also holt, one-euro, kalman")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON (FORMATS.md)")
    p.add_argument("--engine", choices=["rust", "reference"], default="rust")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_evaluate)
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
