"""BVH export of a fitted motion: :func:`write_bvh` (``kinect_recon.write_bvh``, ``kinect-recon
fit``; docs/animation.md). The format itself (reading, :func:`~kinect_recon.io.bvh.euler_zxy`,
:func:`~kinect_recon.io.bvh.frame_slots`) is :mod:`kinect_recon.io.bvh`; the writer sits here, above
it, because a :class:`~kinect_recon.sequence.Sequence` is first fitted with the skeleton fit
(:mod:`.skeleton_fit`) of the method layer (issue 26)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import BVHError
from ..io.bvh import END_SITE_FRACTION, WRITE_ROTATION_ORDER, euler_zxy, frame_slots

if TYPE_CHECKING:
    from .skeleton_fit import FittedMotion


def write_bvh(path: str | os.PathLike[str], motion, *, units: str = "cm", **fit_options) -> "FittedMotion":
    """Write a BVH file that Blender, MotionBuilder and ``bvhio`` open.

    Args:
        path: the ``.bvh`` file to write (written to a temporary name, then renamed).
        motion: a :class:`~kinect_recon.skeleton_fit.FittedMotion`, or a
            :class:`~kinect_recon.sequence.Sequence` of positions, which is first fitted with
            :func:`~kinect_recon.skeleton_fit.fit_sequence` (``fit_options`` go there).
        units: length unit of the file, ``"cm"`` (default) or ``"m"``.

    The file: the joint set's tree with every joint named as in the joint set, rooted at its root
    (hip centre / spine base / torso) with six channels ``Xposition Yposition Zposition Zrotation
    Xrotation Yrotation``, every other joint three, ``Zrotation Xrotation Yrotation``
    (``R = Rz @ Rx @ Ry``, degrees, :data:`WRITE_ROTATION_ORDER`); end joints carry an End Site
    along their bone (:data:`END_SITE_FRACTION` of it). OFFSETs are the user's rest skeleton
    (constant bones); the root's is zero and its position channels carry the root's position.
    Axes are the camera's (y up, metres scaled to ``units``). Frame Time is the recording's median
    frame interval; a dropped frame (a gap of about k intervals) becomes k - 1 frames that hold
    the last frame before the gap (:func:`frame_slots`).

    Returns:
        the fitted motion that was written (positions at the recording's own frames).
    """
    from .skeleton_fit import FittedMotion, fit_sequence
    from ..reference.skeleton_fit import quat_to_matrix
    from ..sequence import Sequence

    if units not in ("cm", "m"):
        raise BVHError(f"{path}: units must be 'cm' or 'm', got {units!r}")
    if isinstance(motion, Sequence):
        motion = fit_sequence(motion, **fit_options)
    elif not isinstance(motion, FittedMotion):
        raise BVHError(f"{path}: write_bvh needs a Sequence or a FittedMotion, got {type(motion).__name__}")
    elif fit_options:
        raise BVHError(f"{path}: fit options apply to a Sequence only")
    sk = motion.skeleton
    k = 100.0 if units == "cm" else 1.0
    dt, slots = frame_slots(motion.time)
    n_out = int(slots[-1]) + 1 if slots.size else 0
    # Each output frame takes the last input frame at or before it (a gap holds the last one).
    src = np.searchsorted(slots, np.arange(n_out), side="right") - 1
    angles = euler_zxy(quat_to_matrix(motion.rotations))           # (T, J, 3)
    root = sk.root
    lines = ["HIERARCHY"]

    # Lengths to 1e-8 m, angles to 1e-7 degree: read back, the positions agree to well below 1e-6 m.
    digits = 6 if units == "cm" else 8

    def num(v: float, d: int = digits) -> str:
        s = f"{v:.{d}f}"
        return s[1:] if s.startswith("-") and float(s) == 0.0 else s

    def joint(j: int, depth: int) -> None:
        pad = "  " * depth
        kind = "ROOT" if j == root else "JOINT"
        off = np.zeros(3) if j == root else motion.offsets[j] * k
        lines.append(f"{pad}{kind} {sk.joints[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(num(v) for v in off)}")
        rot = " ".join(WRITE_ROTATION_ORDER)
        lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition {rot}" if j == root
                     else f"{pad}  CHANNELS 3 {rot}")
        kids = sk.children[j]
        for c in kids:
            joint(c, depth + 1)
        if not kids:
            own = motion.offsets[j]
            length = float(np.sqrt(own @ own))
            end = own * END_SITE_FRACTION if length > 1e-9 else np.array([0.0, 0.05, 0.0])
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {' '.join(num(v) for v in end * k)}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    joint(root, 0)
    order = []

    def walk(j: int) -> None:
        order.append(j)
        for c in sk.children[j]:
            walk(c)

    walk(root)
    lines += ["MOTION", f"Frames: {n_out}", f"Frame Time: {dt:.9f}"]
    for f in src:
        lines.append(" ".join([num(v) for v in motion.positions[f, root] * k]
                              + [num(v, 7) for j in order for v in angles[f, j]]))
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise BVHError(f"{path}: cannot write ({exc.strerror or exc})") from None
    return motion
