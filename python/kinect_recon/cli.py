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
