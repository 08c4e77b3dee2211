"""Soak test: 6 users x 30 fps x 1 hour of SIMULATED input (648,000 user-frames), fast-forwarded,
with faults injected at random; nothing may be lost, nothing may be NaN, memory must stay flat.

    .venv/bin/python benches/soak.py [--minutes 60] [--users 6] [--seed 0] [--model MODEL] [--out out/soak]

Input: the bundled SIMULATED sample (``kinect_recon/data``, the project's Kinect simulator on
Bandai-Namco mocap), played forwards and backwards (no jump at the turn) for each user from a
different phase and place (x in -1..1 m, depth 2..3.5 m). The clock is simulated: frames are
stepped as fast as the engine goes, in the order a live loop would see them (every user at each
30 fps tick). Model: the bundled default model (``--model`` for another). Engine: Rust.

Faults, drawn independently for every user-frame (``FAULTS``): NaN joints (1-5 joints of a frame
NaN while their state still says tracked), frames with nothing tracked (all states 0, positions
0 as the SDK reports), teleports (another person takes the user id: the body moves 1-3 m for
good), dropped frames (the sensor skips a frame: no call), irregular time steps (every step
jittered by up to +-8 ms, and stalls of 0.6-3 s), and out-of-distribution postures (every joint
but the root moved at random by 0.5 m: no human posture).

Reported (JSON and a plot in ``--out``): RSS at start (after the model, the users and every
buffer are made) and at the end, and at each window; ``Reconstructor.step`` latency p50/p99/max
per window of simulated time; frames given / reconstructed / lost (raised or no output) and
frames with a non-finite output; statuses; the largest distance of a joint's output from its
input per frame (the correction), on out-of-distribution frames (max) and on the others (median,
p99, max of every 97th tick). A held frame (nothing tracked) must repeat the previous output.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time as wallclock
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import kinect_recon as kr
from kinect_recon.default import load_default_model, sample_paths
from kinect_recon.model import load_model

FPS = 30.0
#: Probability per user-frame of each fault (a teleport about once per user-minute).
FAULTS = {
    "nan_joints": 0.01,
    "nothing_tracked": 0.005,
    "teleport": 1.0 / (60 * FPS),
    "dropped": 0.01,
    "stall": 0.0005,
    "out_of_distribution": 0.002,
}
JITTER_S = 0.008
STATUS = ("ok", "held", "reset")


def rss_bytes() -> int:
    """Resident set size now (Linux /proc; the peak from getrusage elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        import resource
        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


@dataclass
class User:
    """One tracked person: where the clip is played, and the user's own clock."""

    rec: kr.Reconstructor
    phase: int
    offset: np.ndarray
    time: float = 0.0
    out: np.ndarray = field(default_factory=lambda: np.zeros(0))
    last_out: np.ndarray = field(default_factory=lambda: np.zeros(0))
    has_out: bool = False


def ping_pong(positions: np.ndarray, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The clip forwards then backwards, so looping it never jumps."""
    return (np.concatenate([positions, positions[-2:0:-1]]), np.concatenate([states, states[-2:0:-1]]))


def soak(model: kr.model.Model, minutes: float, users: int, seed: int, window_min: float) -> dict:
    rng = np.random.default_rng(seed)
    clip = kr.read_sequence(sample_paths()[0])
    clip_pos, clip_st = ping_pong(clip.positions, clip.states)
    clip_pos = clip_pos - clip_pos[:, :1].mean(axis=0)           # root path about the origin
    n_clip, J = clip_pos.shape[0], clip_pos.shape[1]
    ticks = int(round(minutes * 60 * FPS))
    ticks_per_window = max(1, int(round(window_min * 60 * FPS)))
    n_windows = -(-ticks // ticks_per_window)

    people = []
    for u in range(users):
        rec = kr.Reconstructor(model)
        offset = np.array([rng.uniform(-1, 1), 0.0, rng.uniform(2.0, 3.5)])
        people.append(User(rec, int(rng.integers(n_clip)), offset, out=np.zeros((J, 3)),
                           last_out=np.zeros((J, 3))))
    # Every buffer is made before the first RSS reading: what grows after it is the engine's.
    # np.full writes every page now (np.zeros would map them lazily, as the soak fills them in,
    # and that would read as growth).
    latency = np.full(ticks * users, -1, dtype=np.int64)
    window_of = np.full(ticks * users, -1, dtype=np.int32)
    normal_dev = np.full(ticks * users // 97 + users, np.nan)
    n_normal = 0
    frame_pos, frame_st = np.zeros((J, 3)), np.zeros(J, dtype=np.uint8)
    non_root = np.arange(J) != model.skeleton.root
    counts = dict.fromkeys(FAULTS, 0)
    counts["jittered_steps"] = 0
    status_counts = dict.fromkeys(STATUS, 0)
    given = reconstructed = lost = nonfinite = held_mismatch = 0
    ood_max_dev = 0.0
    errors: list[str] = []
    rss_windows: list[int] = []
    perf = wallclock.perf_counter_ns
    start_rss = rss_bytes()
    wall0 = wallclock.perf_counter()
    k = 0
    for tick in range(ticks):
        w = tick // ticks_per_window
        for user in people:
            step = 1.0 / FPS + rng.uniform(-JITTER_S, JITTER_S)
            counts["jittered_steps"] += 1
            if rng.random() < FAULTS["stall"]:
                step += rng.uniform(0.6, 3.0)
                counts["stall"] += 1
            user.time += step
            i = (user.phase + tick) % n_clip
            if rng.random() < FAULTS["teleport"]:
                user.offset = user.offset + rng.choice([-1, 1]) * np.array([rng.uniform(1, 3), 0, 0])
                user.offset[0] = np.clip(user.offset[0], -2.5, 2.5)
                counts["teleport"] += 1
            if rng.random() < FAULTS["dropped"]:
                counts["dropped"] += 1
                continue
            np.add(clip_pos[i], user.offset, out=frame_pos)
            frame_st[:] = clip_st[i]
            ood = False
            if rng.random() < FAULTS["nan_joints"]:
                frame_pos[rng.integers(J, size=rng.integers(1, 6))] = np.nan
                counts["nan_joints"] += 1
            if rng.random() < FAULTS["nothing_tracked"]:
                frame_st[:] = 0
                frame_pos[:] = 0.0
                counts["nothing_tracked"] += 1
            elif rng.random() < FAULTS["out_of_distribution"]:
                frame_pos[non_root] += rng.normal(scale=0.5, size=(J - 1, 3))   # the root stays put
                ood = True
                counts["out_of_distribution"] += 1
            given += 1
            t0 = perf()
            try:
                user.rec.step(frame_pos, frame_st, user.time, out=user.out)
            except Exception as exc:  # noqa: BLE001 - a soak counts failures, it does not stop
                lost += 1
                if len(errors) < 10:
                    errors.append(f"{type(exc).__name__}: {exc}")
                continue
            latency[k] = perf() - t0
            window_of[k] = w
            k += 1
            reconstructed += 1
            status = user.rec.last_status
            status_counts[status] += 1
            if not np.isfinite(user.out).all():
                nonfinite += 1
            if status == "held" and user.has_out and not np.array_equal(user.out, user.last_out):
                held_mismatch += 1
            present = (frame_st > 0) & np.isfinite(frame_pos).all(axis=1)
            if present.any() and status == "ok":
                dev = float(np.abs(user.out[present] - frame_pos[present]).max())
                if ood:
                    ood_max_dev = max(ood_max_dev, dev)
                elif tick % 97 == 0:
                    normal_dev[n_normal] = dev
                    n_normal += 1
            user.last_out[:] = user.out
            user.has_out = True
        if (tick + 1) % ticks_per_window == 0 or tick == ticks - 1:
            rss_windows.append(rss_bytes())
    wall = wallclock.perf_counter() - wall0
    end_rss = rss_bytes()

    lat_us = latency[:k] / 1e3
    normal_dev = normal_dev[:n_normal]
    windows = []
    for w in range(n_windows):
        sel = lat_us[window_of[:k] == w]
        if sel.size:
            windows.append({"window": w, "start_min": w * window_min, "frames": int(sel.size),
                            "p50_us": float(np.percentile(sel, 50)), "p99_us": float(np.percentile(sel, 99)),
                            "max_us": float(sel.max()),
                            "rss_mb_at_end": rss_windows[min(w, len(rss_windows) - 1)] / 2**20})
    return {
        "data": "SIMULATED (bundled sample: the project's Kinect simulator on Bandai-Namco mocap)",
        "config": {"minutes": minutes, "users": users, "fps": FPS, "seed": seed, "window_min": window_min,
                   "faults_per_user_frame": FAULTS, "jitter_s": JITTER_S, "engine": "rust"},
        "user_frames_scheduled": ticks * users,
        "frames_given": given, "frames_reconstructed": reconstructed, "frames_lost": lost,
        "frames_nonfinite": nonfinite, "held_frames_not_repeating": held_mismatch,
        "faults_injected": counts, "statuses": status_counts, "errors": errors,
        "correction_m": {"out_of_distribution_max": ood_max_dev,
                         "normal_median": float(np.median(normal_dev)) if n_normal else None,
                         "normal_p99": float(np.percentile(normal_dev, 99)) if n_normal else None,
                         "normal_max": float(np.max(normal_dev)) if n_normal else None},
        "latency_us": {"p50": float(np.percentile(lat_us, 50)), "p99": float(np.percentile(lat_us, 99)),
                       "max": float(lat_us.max())},
        "rss_mb": {"start": start_rss / 2**20, "end": end_rss / 2**20, "growth": (end_rss - start_rss) / 2**20},
        "windows": windows,
        "wall_s": wall, "user_frames_per_s": given / wall,
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()},
    }


def plot(report: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = report["windows"]
    x = [r["start_min"] for r in w]
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    a.plot(x, [r["p99_us"] for r in w], "o-", label="p99")
    a.plot(x, [r["p50_us"] for r in w], "s-", label="p50")
    a.set_ylabel("step latency (us)")
    a.set_ylim(bottom=0)
    a.legend()
    end = [min(r["start_min"] + report["config"]["window_min"], report["config"]["minutes"]) for r in w]
    b.plot([0.0] + end, [report["rss_mb"]["start"]] + [r["rss_mb_at_end"] for r in w], "o-")
    rss = [report["rss_mb"]["start"]] + [r["rss_mb_at_end"] for r in w]
    b.set_ylim(min(rss) - 10, max(rss) + 10)   # a +-10 MiB frame: growth shows, page noise does not
    b.set_ylabel("RSS (MiB)")
    b.set_xlabel("simulated time (min); latency per window from its start, RSS at its end")
    c = report["config"]
    fig.suptitle(f"Soak, SIMULATED input: {c['users']} users x {c['fps']:.0f} fps x {c['minutes']:g} min, "
                 f"faults injected; lost {report['frames_lost']}, NaN {report['frames_nonfinite']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="simulated minutes (60)")
    ap.add_argument("--users", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--window", type=float, default=5.0, help="minutes per latency/RSS window (5)")
    ap.add_argument("--model", help="model file (default: the bundled default model)")
    ap.add_argument("--out", default="out/soak", help="folder for soak.json and soak.png")
    args = ap.parse_args(argv)
    if args.minutes <= 0 or args.users < 1 or args.window <= 0:
        ap.error("--minutes and --window must be > 0, --users >= 1")
    model = load_model(args.model) if args.model else load_default_model()
    report = soak(model, args.minutes, args.users, args.seed, min(args.window, args.minutes))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    plot(report, out / "soak.png")
    r = report
    print(f"soak (SIMULATED input): {r['user_frames_scheduled']} user-frames scheduled, {r['frames_given']} given "
          f"({r['faults_injected']['dropped']} dropped by the sensor), {r['frames_reconstructed']} reconstructed, "
          f"lost {r['frames_lost']}, non-finite {r['frames_nonfinite']}, held not repeating "
          f"{r['held_frames_not_repeating']}")
    print(f"statuses {r['statuses']}; faults {r['faults_injected']}")
    print(f"step latency p50 {r['latency_us']['p50']:.1f} us, p99 {r['latency_us']['p99']:.1f} us, "
          f"max {r['latency_us']['max']:.0f} us; p99 per window: "
          + ", ".join(f"{w['p99_us']:.1f}" for w in r["windows"]))
    print(f"RSS start {r['rss_mb']['start']:.1f} MiB, end {r['rss_mb']['end']:.1f} MiB "
          f"(growth {r['rss_mb']['growth']:+.2f} MiB); wall {r['wall_s']:.1f} s, "
          f"{r['user_frames_per_s']:.0f} user-frames/s")
    c = r["correction_m"]
    print(f"largest joint correction |output - input| per frame: out-of-distribution frames max "
          f"{c['out_of_distribution_max']:.3f} m; other frames median {c['normal_median']:.3f} m, "
          f"p99 {c['normal_p99']:.3f} m, max {c['normal_max']:.3f} m")
    print(f"wrote {out / 'soak.json'} and {out / 'soak.png'}")
    bad = r["frames_lost"] or r["frames_nonfinite"] or r["held_frames_not_repeating"]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
