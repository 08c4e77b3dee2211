"""The figures of the evaluation report (matplotlib, Agg backend): one function per file.

Every figure's title starts with the data source label (SIMULATED / REAL / UNLABELLED), so a
figure taken out of the report still says where its data came from.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection  # noqa: E402

from ..sequence import INFERRED, NOT_TRACKED, Sequence  # noqa: E402

if TYPE_CHECKING:
    from ..evaluation.collect import Collection

#: The animation shows at most this many seconds of the clip (its middle), at about GIF_FPS.
GIF_SECONDS = 6.0
GIF_FPS = 10.0
DPI = 80


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def joint_error_plot(col: Collection, joint: str, path: Path, label: str) -> Path:
    """Error of ``joint`` over the frames of the report's clip, one line per method (Figure 6)."""
    clip = col.shown
    j = clip.kinect.skeleton.index(joint)
    t = clip.kinect.time - clip.kinect.time[0]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for m in col.methods:
        ax.plot(t, 100 * col.shown_errors[m][:, j], lw=1.4 if m == "gp" else 1.0, label=m)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{joint} error (cm)")
    ax.set_title(f"{label}: error of {joint}, {clip.name}")
    ax.set_ylim(0, 1.3 * ax.get_ylim()[1])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=min(6, len(col.methods)), loc="upper center")
    return _save(fig, path)


def motion_bars(col: Collection, path: Path, label: str) -> Path:
    """Mean joint error per motion (and over all clips), one bar per method."""
    groups = [*sorted(col.grouped), "all"]
    width = 0.8 / len(col.methods)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(groups) + 2), 3.8))
    x = np.arange(len(groups))
    for k, m in enumerate(col.methods):
        vals = [(col.overall if g == "all" else col.grouped[g])[m].mean_cm for g in groups]
        ax.bar(x + (k - (len(col.methods) - 1) / 2) * width, vals, width, label=m)
    ax.set_xticks(x, groups)
    ax.set_ylabel("mean joint error (cm)")
    ax.set_title(f"{label}: mean joint error per motion")
    ax.set_ylim(0, 1.3 * ax.get_ylim()[1])      # room for the legend above the bars
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=min(6, len(col.methods)), loc="upper center")
    return _save(fig, path)


def error_vs_jitter(col: Collection, path: Path, label: str) -> Path:
    """Each method's mean error against its jitter; the ground truth's jitter as a dashed line."""
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for m in col.methods:
        run = col.runs[m]
        assert run.errors is not None
        ax.scatter(run.smooth.jitter, run.errors.mean_cm, s=40, zorder=3)
        ax.annotate(m, (run.smooth.jitter, run.errors.mean_cm), textcoords="offset points",
                    xytext=(5, 4), fontsize=8)
    if col.truth_smooth is not None and np.isfinite(col.truth_smooth.jitter):
        ax.axvline(col.truth_smooth.jitter, ls="--", color="grey", lw=1)
        ax.annotate("ground truth jitter", (col.truth_smooth.jitter, 0), textcoords="offset points",
                    xytext=(3, 3), fontsize=7, color="grey")
    ax.set_xlim(left=0, right=1.15 * ax.get_xlim()[1])
    ax.set_ylim(bottom=0, top=1.12 * ax.get_ylim()[1])
    ax.set_xlabel("jitter: mean |acceleration| (m/s^2)")
    ax.set_ylabel("mean joint error (cm)")
    ax.set_title(f"{label}: accuracy against smoothness")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def smoothness_bars(col: Collection, path: Path, label: str) -> Path:
    """Bone-length sd and jitter per method, side by side (the no-ground-truth report)."""
    names = list(col.methods)
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 1.2 * len(names) + 3), 3.6))
    for ax, what, unit in ((axes[0], "bone_sd_cm", "bone-length sd (cm)"), (axes[1], "jitter", "jitter (m/s^2)")):
        vals = [getattr(col.runs[m].smooth, what) for m in names]
        ax.bar(names, vals, color=[f"C{k}" for k in range(len(names))])
        ax.set_ylabel(unit)
        ax.grid(axis="y", alpha=0.3)
        ax.tick_params(axis="x", labelrotation=30)
    fig.suptitle(f"{label}: smoothness per method (no ground truth)")
    return _save(fig, path)


def _window(seq: Sequence) -> np.ndarray:
    """Frame indices of the animation: the middle GIF_SECONDS of the clip at about GIF_FPS."""
    t = seq.time
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / 30
    step = max(1, int(round(1.0 / (GIF_FPS * dt))))
    mid = 0.5 * (t[0] + t[-1])
    half = 0.5 * min(GIF_SECONDS, t[-1] - t[0])
    idx = np.flatnonzero((t >= mid - half) & (t <= mid + half))
    return idx[::step] if idx.size else np.arange(len(t))[::step]


def _limits(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A cube (lo, hi) around the 1-99th percentiles of ``points`` (N, 3), 15 cm margin."""
    lo, hi = np.nanpercentile(points, 1, axis=0), np.nanpercentile(points, 99, axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 0.15
    return centre - half, centre + half


def skeleton_gif(col: Collection, path: Path, label: str, method: str | None = None) -> Path:
    """Side-by-side animation of raw / reconstructed / its skeleton fit (where the report has it)
    / ground truth (Figure 4), oblique 3-D view.

    Camera space is drawn with y up and the sensor in front (looking along +z); the raw panel
    leaves not-tracked joints out and draws inferred ones in orange.
    """
    clip = col.shown
    if method is None:
        method = "gp" if "gp" in col.methods else next((m for m in col.methods if m != "raw"), col.methods[0])
    skel = clip.kinect.skeleton
    bones = np.array(skel.bones, dtype=np.intp)
    present = clip.kinect.states > NOT_TRACKED
    panels: list[tuple[str, np.ndarray, np.ndarray]] = [
        ("raw sensor", clip.kinect.positions, present),
        (f"{method} (reconstructed)", col.shown_outputs[method], np.ones_like(present)),
    ]
    fitted = col.fit_outputs.get(method)
    if fitted is not None:                     # evaluate --report: the constant-bone skeleton fit
        panels.append((f"{method} + skeleton fit", fitted, np.ones_like(present)))
    if clip.truth is not None:
        panels.append(("ground truth", clip.truth.positions, clip.truth.states > NOT_TRACKED))
    frames = _window(clip.kinect)
    ref = panels[-1]
    lo, hi = _limits(ref[1][frames][ref[2][frames]])
    # Plot axes (x, depth, up) = camera (x, z, y); the view looks at the subject from the sensor's side.
    order = [0, 2, 1]
    fig = plt.figure(figsize=(2.4 * len(panels), 3.0))
    artists = []
    for k, (title, _, _) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1, projection="3d")
        for set_lim, a in ((ax.set_xlim, 0), (ax.set_ylim, 2), (ax.set_zlim, 1)):
            set_lim(lo[a], hi[a])
        ax.set_box_aspect((1, 1, 1), zoom=1.3)
        ax.view_init(elev=12, azim=-115)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
        ax.set_title(title, fontsize=9)
        lines = Line3DCollection([], lw=2, colors="C0")
        ax.add_collection3d(lines, autolim=False)
        (dots,) = ax.plot([], [], [], "k.", ms=4)
        (orange,) = ax.plot([], [], [], ".", color="tab:orange", ms=6)
        artists.append((lines, dots, orange))
    text = fig.suptitle("", fontsize=9)
    inferred = clip.kinect.states == INFERRED

    def draw(k: int) -> list:
        f = frames[k]
        for (lines, dots, orange), (_, pos, ok) in zip(artists, panels):
            p, okf = pos[f][:, order], ok[f]
            keep = okf[bones[:, 0]] & okf[bones[:, 1]]
            lines.set_segments(p[bones[keep]])
            inf = okf & inferred[f] if pos is clip.kinect.positions else np.zeros_like(okf)
            for artist, sel in ((dots, okf & ~inf), (orange, inf)):
                artist.set_data_3d(p[sel, 0], p[sel, 1], p[sel, 2])
        text.set_text(f"{label}: {clip.name}  t = {clip.kinect.time[f] - clip.kinect.time[0]:.2f} s")
        return [a for group in artists for a in group] + [text]

    fps = 1.0 / float(np.median(np.diff(clip.kinect.time[frames]))) if len(frames) > 1 else GIF_FPS
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.9, wspace=0)
    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    anim.save(str(path), writer=PillowWriter(fps=max(1, round(fps))), dpi=DPI)
    plt.close(fig)
    return path
