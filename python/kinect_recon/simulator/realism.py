"""How much a skeleton stream behaves like a real sensor's: statistics that need no ground truth.

The simulator is only useful if what it makes looks, statistically, like what a real Kinect
delivers. :func:`stream_stats` measures one set of recordings (real or SIMULATED) with the same
definitions, at one frame rate, so that the two can be set side by side (``scripts/sim_realism.py``
prints the table and draws the plots):

- **bone length**: per recording and bone, the standard deviation of the bone's length over the
  frames where both its joints are tracked (cm), and that sd over the mean length (coefficient of
  variation); averaged over bones and recordings (every recording-bone weighs the same).
- **acceleration**: per tracked joint-frame, the magnitude of the second difference over the real
  time steps (:func:`kinect_recon.metrics.accelerations`), pooled over recordings; its median and
  90th percentile, and the power spectrum of the acceleration along each axis (Welch,
  :data:`SPECTRUM_SEGMENT` frames), summarised by its median frequency (the frequency below which
  half the acceleration power lies).
- **tracking states**: fractions of tracked / inferred / not-tracked joint-frames and the mean
  length (s) of a run of a joint's frames not tracked as ``tracked``.
- **swaps**: frames where the left and right wrists (or ankles) exchange places, i.e. labelling
  them the other way round would shorten their combined frame-to-frame motion to under a third
  and that motion is over :data:`SWAP_MIN_STEP_M`; per minute of recording.
- **glitches**: spikes, a joint stepping more than :data:`GLITCH_STEP_M` away from where it was and
  coming back within :data:`GLITCH_RETURN_FRAMES` frames to within half that distance; per joint
  and minute.

With ground truth (paired recordings), :func:`error_stats` gives the per-joint error
distribution and the error's autocorrelation time (the lag, in seconds, at which the
autocorrelation of each joint's error, its recording mean removed, falls below 1/e).

Comparisons across frame rates are only fair after resampling both to the same rate:
:func:`decimate` takes every n-th frame (MSR Action3D is 15 fps, the simulator 30 fps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import welch

from ..evaluation.metrics import accelerations
from ..sequence import INFERRED, NOT_TRACKED, TRACKED, Sequence

SPECTRUM_SEGMENT = 32
SWAP_MIN_STEP_M = 0.10
GLITCH_STEP_M = 0.10
GLITCH_RETURN_FRAMES = 3


def decimate(seq: Sequence, step: int) -> Sequence:
    """Every ``step``-th frame of ``seq`` (a 30 fps stream as a 15 fps one for ``step=2``)."""
    if step <= 1:
        return seq
    return Sequence(seq.time[::step].copy(), seq.positions[::step].copy(), seq.states[::step].copy(),
                    seq.skeleton)


def _runs(mask: np.ndarray) -> list[int]:
    """Lengths of the runs of True along axis 0, over every column of a ``(T, J)`` mask."""
    out: list[int] = []
    for col in mask.T:
        if not col.any():
            continue
        padded = np.concatenate([[False], col, [False]])
        edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
        out += list(edges[1::2] - edges[::2])
    return out


def _swaps(pos: np.ndarray, tracked: np.ndarray, pairs: list[tuple[int, int]]) -> int:
    n = 0
    for li, ri in pairs:
        ok = tracked[1:, li] & tracked[:-1, li] & tracked[1:, ri] & tracked[:-1, ri]
        same = (np.linalg.norm(pos[1:, li] - pos[:-1, li], axis=1)
                + np.linalg.norm(pos[1:, ri] - pos[:-1, ri], axis=1))
        cross = (np.linalg.norm(pos[1:, li] - pos[:-1, ri], axis=1)
                 + np.linalg.norm(pos[1:, ri] - pos[:-1, li], axis=1))
        n += int(np.sum(ok & (same > SWAP_MIN_STEP_M) & (cross < same / 3.0)))
    return n


def _glitches(pos: np.ndarray, ok: np.ndarray) -> int:
    T = pos.shape[0]
    n = 0
    for t in range(1, T - 1):
        step = np.linalg.norm(pos[t] - pos[t - 1], axis=1)
        cand = ok[t] & ok[t - 1] & (step > GLITCH_STEP_M)
        if not cand.any():
            continue
        back = np.zeros_like(cand)
        for k in range(1, GLITCH_RETURN_FRAMES + 1):
            if t + k >= T:
                break
            back |= ok[t + k] & (np.linalg.norm(pos[t + k] - pos[t - 1], axis=1) < GLITCH_STEP_M / 2)
        n += int(np.sum(cand & back))
    return n


@dataclass
class StreamStats:
    """The statistics of :func:`stream_stats` (see the module docstring for the definitions)."""

    skeleton: str
    fps: float
    recordings: int
    frames: int
    bone_sd_cm: float
    bone_cv: float
    per_bone_sd_cm: dict[str, float]
    per_bone_cv: dict[str, float]
    acc_median: float
    acc_p90: float
    acc_median_freq_hz: float
    tracked_fraction: float
    inferred_fraction: float
    not_tracked_fraction: float
    untracked_run_s: float
    swaps_per_min: float
    glitches_per_joint_min: float
    acc_samples: np.ndarray = field(repr=False)
    spectrum_freq: np.ndarray = field(repr=False)
    spectrum_power: np.ndarray = field(repr=False)

    def summary(self) -> dict[str, float]:
        """The scalar statistics compared in the realism table, by name."""
        return {k: getattr(self, k) for k in SUMMARY_KEYS}


#: The scalar statistics of :class:`StreamStats` in the realism table, in order.
SUMMARY_KEYS = ("bone_sd_cm", "bone_cv", "acc_median", "acc_p90", "acc_median_freq_hz",
                "tracked_fraction", "inferred_fraction", "not_tracked_fraction", "untracked_run_s",
                "swaps_per_min", "glitches_per_joint_min")


def stream_stats(seqs: list[Sequence], max_acc_samples: int = 200_000,
                 seed: int = 0) -> StreamStats:
    """The realism statistics of ``seqs`` (one skeleton, one frame rate), pooled over recordings."""
    if not seqs:
        raise ValueError("no recordings")
    skel = seqs[0].skeleton
    bones = skel.bones
    names = [f"{skel.joints[p]}-{skel.joints[c]}" for p, c in bones]
    sd_rows, cv_rows, accs, specs = [], [], [], []
    states_count = np.zeros(3)
    runs: list[int] = []
    swaps = glitches = 0
    frames = 0
    minutes = 0.0
    joint_minutes = 0.0
    fps_all = []
    pairs = []
    for kind in ("Wrist", "Ankle"):
        for left, right in ((kind + "Left", kind + "Right"), ("Left" + kind, "Right" + kind)):
            if left in skel.joints and right in skel.joints:
                pairs.append((skel.index(left), skel.index(right)))
    if not pairs and "LeftHand" in skel.joints:  # nite2: hands and feet are its end joints
        pairs = [(skel.index("LeftHand"), skel.index("RightHand")),
                 (skel.index("LeftFoot"), skel.index("RightFoot"))]
    for seq in seqs:
        if seq.skeleton.name != skel.name:
            raise ValueError(f"mixed skeletons: {skel.name} and {seq.skeleton.name}")
        pos, st, t = seq.positions, seq.states, seq.time
        T = seq.n_frames
        if T < 3:
            continue
        frames += T
        dt = float(np.median(np.diff(t)))
        fps_all.append(1.0 / dt)
        minutes += T * dt / 60.0
        joint_minutes += T * dt / 60.0 * skel.n_joints
        tracked = st == TRACKED
        for s, v in ((0, NOT_TRACKED), (1, INFERRED), (2, TRACKED)):
            states_count[s] += np.sum(st == v)
        runs += _runs(~tracked)
        sd = np.full(len(bones), np.nan)
        cv = np.full(len(bones), np.nan)
        for b, (p, c) in enumerate(bones):
            ok = tracked[:, p] & tracked[:, c]
            if ok.sum() >= 10:
                length = np.linalg.norm(pos[ok, c] - pos[ok, p], axis=1)
                sd[b] = length.std()
                cv[b] = sd[b] / max(length.mean(), 1e-6)
        sd_rows.append(sd)
        cv_rows.append(cv)
        acc = accelerations(pos, t, tracked)
        accs.append(acc[np.isfinite(acc)])
        # Spectrum of the acceleration along each axis, over joints tracked throughout a segment.
        if T >= SPECTRUM_SEGMENT + 2:
            second = (pos[2:] - 2 * pos[1:-1] + pos[:-2]) * (1.0 / dt) ** 2
            full = tracked[2:] & tracked[1:-1] & tracked[:-2]
            cols = [second[:, j, a] for j in range(skel.n_joints) if full[:, j].mean() > 0.95
                    for a in range(3)]
            if cols:
                x = np.stack(cols, axis=1)
                x = np.where(np.isfinite(x), x, 0.0)
                f, pxx = welch(x, fs=1.0 / dt, nperseg=SPECTRUM_SEGMENT, axis=0)
                specs.append((f, pxx.mean(axis=1), x.shape[0]))
        swaps += _swaps(pos, tracked, pairs)
        glitches += _glitches(pos, tracked)
    sd_all = np.array(sd_rows)
    cv_all = np.array(cv_rows)
    acc_all = np.concatenate(accs) if accs else np.empty(0)
    if acc_all.size > max_acc_samples:
        acc_keep = np.random.default_rng(seed).choice(acc_all, max_acc_samples, replace=False)
    else:
        acc_keep = acc_all
    if specs:
        f = specs[0][0]
        same = [(p, w) for ff, p, w in specs if ff.shape == f.shape and np.allclose(ff, f)]
        power = np.average(np.stack([p for p, _ in same]), axis=0, weights=[w for _, w in same])
        cum = np.cumsum(power)
        median_freq = float(np.interp(0.5 * cum[-1], cum, f))
    else:
        f, power, median_freq = np.empty(0), np.empty(0), float("nan")
    total = states_count.sum()
    fps = float(np.median(fps_all)) if fps_all else float("nan")

    def nanmean(a: np.ndarray) -> float:
        return float(np.nanmean(a)) if np.isfinite(a).any() else float("nan")

    return StreamStats(
        skeleton=skel.name, fps=fps, recordings=len(seqs), frames=frames,
        bone_sd_cm=100 * nanmean(sd_all), bone_cv=nanmean(cv_all),
        per_bone_sd_cm={n: 100 * nanmean(sd_all[:, b]) for b, n in enumerate(names)},
        per_bone_cv={n: nanmean(cv_all[:, b]) for b, n in enumerate(names)},
        acc_median=float(np.median(acc_all)) if acc_all.size else float("nan"),
        acc_p90=float(np.percentile(acc_all, 90)) if acc_all.size else float("nan"),
        acc_median_freq_hz=median_freq,
        tracked_fraction=float(states_count[2] / total), inferred_fraction=float(states_count[1] / total),
        not_tracked_fraction=float(states_count[0] / total),
        untracked_run_s=float(np.mean(runs) / fps) if runs else 0.0,
        swaps_per_min=swaps / minutes if minutes else float("nan"),
        glitches_per_joint_min=glitches / joint_minutes if joint_minutes else float("nan"),
        acc_samples=acc_keep, spectrum_freq=f, spectrum_power=power)


@dataclass
class ErrorStats:
    """Error against ground truth, per joint (only joints the truth has), see :func:`error_stats`."""

    joints: tuple[str, ...]
    median_cm: dict[str, float]
    p90_cm: dict[str, float]
    centred_sd_cm: dict[str, float]
    autocorr_s: dict[str, float]
    samples_cm: dict[str, np.ndarray] = field(repr=False)

    def mean_of(self, what: dict[str, float]) -> float:
        vals = [v for v in what.values() if math.isfinite(v)]
        return float(np.mean(vals)) if vals else float("nan")


def _autocorr_time(e: np.ndarray, fps: float, max_lag_s: float = 3.0) -> float:
    """Lag (s) at which the autocorrelation of the centred ``(T, 3)`` error first drops below 1/e."""
    e = e - e.mean(axis=0)
    var = float(np.sum(e * e))
    if var <= 0 or e.shape[0] < 4:
        return float("nan")
    for lag in range(1, min(int(max_lag_s * fps), e.shape[0] - 1)):
        r = float(np.sum(e[lag:] * e[:-lag])) / var
        if r < 1.0 / math.e:
            return lag / fps
    return max_lag_s


def error_stats(pairs: list[tuple[Sequence, Sequence]], joints: tuple[str, ...] | None = None) -> ErrorStats:
    """Per-joint error of ``(sensor, truth)`` pairs over frames where both are present.

    ``joints`` defaults to the joints the first truth ever tracks. The centred sd is the error's
    standard deviation once each recording's mean error vector is removed (what is left when a
    constant offset, such as a marker sitting beside the joint centre, is taken out).
    """
    sensor0, truth0 = pairs[0]
    skel = sensor0.skeleton
    if joints is None:
        joints = tuple(n for j, n in enumerate(skel.joints) if np.any(truth0.states[:, j] == TRACKED))
    samples: dict[str, list[np.ndarray]] = {n: [] for n in joints}
    centred: dict[str, list[np.ndarray]] = {n: [] for n in joints}
    acorr: dict[str, list[float]] = {n: [] for n in joints}
    for sensor, truth in pairs:
        dt = float(np.median(np.diff(sensor.time)))
        for n in joints:
            j = skel.index(n)
            ok = (truth.states[:, j] == TRACKED) & (sensor.states[:, j] != NOT_TRACKED)
            if ok.sum() < 10:
                continue
            e = sensor.positions[ok, j] - truth.positions[ok, j]
            samples[n].append(np.linalg.norm(e, axis=1))
            centred[n].append(np.linalg.norm(e - e.mean(axis=0), axis=1))
            acorr[n].append(_autocorr_time(e, 1.0 / dt))
    out_s = {n: 100 * np.concatenate(v) for n, v in samples.items() if v}
    cen = {n: 100 * np.concatenate(v) for n, v in centred.items() if v}
    return ErrorStats(
        joints=tuple(out_s),
        median_cm={n: float(np.median(v)) for n, v in out_s.items()},
        p90_cm={n: float(np.percentile(v, 90)) for n, v in out_s.items()},
        centred_sd_cm={n: float(np.sqrt(np.mean(v ** 2))) for n, v in cen.items()},
        autocorr_s={n: float(np.nanmean(acorr[n])) for n in out_s},
        samples_cm=out_s)
