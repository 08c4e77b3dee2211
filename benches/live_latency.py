"""The live loop's latency budget: replay at 30 fps with 2 users, recording both.

    python benches/live_latency.py [--seconds 30] [--fast] [--json FILE]

Two users from the bundled SIMULATED sample (``kinect_recon/data``): user 1 is the sample
played three times end to end (30 s), user 2 the same played backwards and 1 m to the side,
so the two never show the same posture at once. ``kinect-recon live``'s loop
(:class:`kinect_recon.live.LiveLoop`, the default model, the Rust engine) reconstructs and
records every frame into a temporary folder. Reported:

- reconstruction per frame (both users' ``Reconstructor.step``), p50 / p99 / max, in us, and
  apart from it the one-off cost of building a new user's Reconstructor;
- frame latency, from the time the frame was due on the 30 fps schedule to its rows written
  and flushed, p50 / p99, in ms (with ``--fast`` the frames are due when produced);
- frames: given by the source, reconstructed, and rows in the recordings; dropped = given -
  reconstructed (must be 0).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

import kinect_recon as kr
from kinect_recon.capture import ReplaySource
from kinect_recon.default import sample_paths
from kinect_recon.live import LiveLoop


def two_users(seconds: float) -> list[kr.Sequence]:
    """User 1: the sample repeated to ``seconds``; user 2: it reversed, 1 m to the side."""
    seq = kr.read_sequence(sample_paths()[0])
    dt = float(np.median(np.diff(seq.time)))
    span = seq.time[-1] - seq.time[0] + dt
    reps = int(np.ceil(seconds / span))
    t0 = seq.time - seq.time[0]
    time = np.concatenate([t0 + k * span for k in range(reps)])
    keep = time < seconds
    pos1 = np.concatenate([seq.positions] * reps)[keep]
    st1 = np.concatenate([seq.states] * reps)[keep]
    rev_p, rev_s = seq.positions[::-1].copy(), seq.states[::-1].copy()
    rev_p[..., 0] += 1.0
    pos2 = np.concatenate([rev_p] * reps)[keep]
    st2 = np.concatenate([rev_s] * reps)[keep]
    return [kr.Sequence(time[keep], pos1, st1, seq.skeleton),
            kr.Sequence(time[keep], pos2, st2, seq.skeleton)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="length of the replay (30)")
    ap.add_argument("--fast", action="store_true", help="as fast as possible, not at 30 fps")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    args = ap.parse_args(argv)

    model = kr.load_default_model()
    users = two_users(args.seconds)
    given = sum(1 for _ in ReplaySource(users, realtime=False))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "take.csv"
        loop = LiveLoop(model, ReplaySource(users, realtime=not args.fast), record=out, status=None)
        stats = loop.run()
        rows = {uid: kr.read_sequence(p).n_frames for uid, p in loop.recorder.paths.items()}
    per_user_given = [u.n_frames for u in users]
    doc = {
        "data": "SIMULATED (the bundled sample, 2 users)", "mode": "fast" if args.fast else "30 fps",
        "seconds": args.seconds, "frames_given": given, "frames_reconstructed": stats.frames,
        "user_frames": stats.user_frames, "rows_recorded": rows, "dropped": given - stats.frames + stats.dropped,
        "reconstruction_us": {"p50": stats.recon_p(50), "p99": stats.recon_p(99), "max": max(stats.recon_us)},
        "new_user_us": stats.new_user_us,
        "frame_latency_ms": {"p50": stats.latency_p(50) / 1000, "p99": stats.latency_p(99) / 1000},
        "wall_s": stats.wall_s, "fps": stats.fps,
    }
    print(f"live loop, 2 users, {doc['mode']}, {args.seconds:g} s of SIMULATED replay "
          f"({given} frames, {sum(per_user_given)} user frames):")
    print(f"  reconstruction per frame (2 users): p50 {doc['reconstruction_us']['p50']:.0f} us, "
          f"p99 {doc['reconstruction_us']['p99']:.0f} us, max {doc['reconstruction_us']['max']:.0f} us")
    print(f"  building a new user's Reconstructor (once per user, outside those): "
          + ", ".join(f"{v:.0f} us" for v in stats.new_user_us))
    print(f"  frame latency (due -> recorded): p50 {doc['frame_latency_ms']['p50']:.2f} ms, "
          f"p99 {doc['frame_latency_ms']['p99']:.2f} ms")
    print(f"  frames reconstructed {stats.frames} of {given}, rows recorded {rows}, "
          f"dropped {doc['dropped']}; {stats.wall_s:.1f} s wall, {stats.fps:.1f} fps")
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2))
    return 0 if doc["dropped"] == 0 and all(r == n for r, n in zip(rows.values(), per_user_given)) else 1


if __name__ == "__main__":
    sys.exit(main())
