"""The demo's two figures: one joint's error over the frames per method, and a GIF of the raw,
reconstructed, fitted (constant bones) and ground-truth skeletons side by side.

Matplotlib without pyplot (a ``Figure`` on an Agg canvas), so nothing here touches the user's
backend or opens a window; the GIF is a ``FuncAnimation`` saved with ``PillowWriter``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..skeletons import Skeleton

COLOURS = {"raw": "#888888", "gp": "#1f4fd0", "holt": "#e08020", "one-euro": "#20a040",
           "kalman": "#b03070", "truth": "#000000", "gp+fit": "#7030c0", "gp + skeleton fit": "#7030c0"}


def _figure(width: float, height: float):  # -> matplotlib.figure.Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def plot_joint_error(time: np.ndarray, errors_cm: dict[str, np.ndarray], joint: str, path: Path,
                     title: str) -> Path:
    """``errors_cm[method]``: (T,) error of ``joint`` in cm (NaN where there is no truth)."""
    fig = _figure(8.0, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    t = time - time[0]
    for name, err in errors_cm.items():
        ax.plot(t, err, label=f"{name} (mean {np.nanmean(err):.1f} cm)", color=COLOURS.get(name),
                linewidth=2.0 if name == "gp" else 1.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{joint} error (cm)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    fig.savefig(path)
    return path


def skeleton_gif(skeleton: Skeleton, panels: dict[str, np.ndarray], time: np.ndarray, path: Path,
                 title: str, fps: int = 10, step: int = 3) -> Path:
    """``panels[name]``: (T, J, 3) positions; every ``step``-th frame, front view as seen from
    the sensor (FORMATS x towards the subject's right, drawn to the viewer's left)."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    names = list(panels)
    frames = list(range(0, len(time), step))
    allpos = np.concatenate([p.reshape(-1, 3) for p in panels.values()])
    allpos = allpos[np.all(np.isfinite(allpos), axis=1)]
    lo, hi = allpos.min(0), allpos.max(0)
    centre, half = (lo + hi) / 2, max(hi[0] - lo[0], hi[1] - lo[1]) / 2 + 0.1
    fig = _figure(3.0 * len(names), 3.4)
    fig.suptitle(title, fontsize=8)
    lines = []
    for k, name in enumerate(names):
        ax = fig.add_subplot(1, len(names), k + 1)
        ax.set_xlim(centre[0] + half, centre[0] - half)      # camera view: +x to the left
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(name, fontsize=9)
        colour = COLOURS.get(name, COLOURS.get(name.split()[0], "#1f4fd0"))
        lines.append([ax.plot([], [], color=colour, linewidth=2)[0] for _ in skeleton.bones])
    stamp = fig.text(0.01, 0.01, "", fontsize=8)

    def draw(i: int) -> list:
        for k, name in enumerate(names):
            pos = panels[name][i]
            for line, (a, b) in zip(lines[k], skeleton.bones):
                line.set_data([pos[a, 0], pos[b, 0]], [pos[a, 1], pos[b, 1]])
        stamp.set_text(f"t = {time[i] - time[0]:.2f} s")
        return [ln for row in lines for ln in row] + [stamp]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    return path
