"""The live loop's ``--show``: one PNG per frame, raw (grey) and reconstructed (blue) skeletons.

Drawn with Pillow (a dependency of matplotlib) in a few milliseconds a frame, so it keeps up
with 30 fps where matplotlib would not; front view as in a mirror (the user's right on the
right), one panel per user, 1 m = 120 px around the user's hips.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..capture.base import Frame
from ..sequence import NOT_TRACKED
from ..skeletons import Skeleton

PANEL, SCALE = 300, 120.0
RAW, FIXED, BACKGROUND = (150, 150, 150), (40, 90, 220), (255, 255, 255)


class FrameWriter:
    """Writes ``frame_000000.png``, ... into ``folder`` (created)."""

    def __init__(self, folder: Path, skeleton: Skeleton) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder, self.skeleton, self.count = folder, skeleton, 0

    def _points(self, pos: np.ndarray, centre: np.ndarray, left: int) -> np.ndarray:
        xy = np.empty((pos.shape[0], 2))
        xy[:, 0] = left + PANEL / 2 + SCALE * (pos[:, 0] - centre[0])
        xy[:, 1] = PANEL / 2 - SCALE * (pos[:, 1] - centre[1])
        return xy

    def _draw(self, draw: object, xy: np.ndarray, ok: np.ndarray, colour: tuple[int, int, int], width: int) -> None:
        for p, c in self.skeleton.bones:
            if ok[p] and ok[c]:
                draw.line([tuple(xy[p]), tuple(xy[c])], fill=colour, width=width)  # type: ignore[attr-defined]

    def write(self, frame: Frame, results: dict[int, np.ndarray]) -> Path:
        from PIL import Image, ImageDraw

        users = [u for u in frame.users if u.user_id in results]
        img = Image.new("RGB", (PANEL * max(1, len(users)), PANEL), BACKGROUND)
        draw = ImageDraw.Draw(img)
        for k, user in enumerate(users):
            fixed = results[user.user_id]
            centre = fixed[self.skeleton.root]
            raw_ok = (user.states > NOT_TRACKED) & np.all(np.isfinite(user.positions), axis=1)
            self._draw(draw, self._points(user.positions, centre, k * PANEL), raw_ok, RAW, 2)
            self._draw(draw, self._points(fixed, centre, k * PANEL), np.all(np.isfinite(fixed), axis=1), FIXED, 3)
            draw.text((k * PANEL + 6, 6), f"user {user.user_id}  t={frame.time:.2f}s", fill=(0, 0, 0))
        path = self.folder / f"frame_{self.count:06d}.png"
        img.save(path)
        self.count += 1
        return path
