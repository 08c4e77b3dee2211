"""BVH motion-capture files: a reader and forward kinematics in NumPy, and the writer's format.

:func:`~kinect_recon.method.bvh_export.write_bvh` (``kinect_recon.write_bvh``) writes our own output (a constant-bone skeleton fitted to the positions, see
:mod:`kinect_recon.skeleton_fit`) for animation tools; :func:`read_bvh` reads it back.

:func:`read_bvh` parses the HIERARCHY into a flat joint table (end sites included, each named
``<Parent>_End``) and the MOTION block into one ``(T, C)`` float array. :meth:`BVH.world_positions`
runs forward kinematics for all frames at once: the only Python loop is over joints (parents come
before children in a BVH file), every step inside it is vectorised over frames.

Conventions, as in the BVH files written by MotionBuilder, Blender and the CMU conversions:

- A joint's local transform is ``T(offset) @ R``; ``R`` is the product of the joint's rotation
  channels *in the order they are listed*, so ``Zrotation Xrotation Yrotation`` means
  ``R = Rz(z) @ Rx(x) @ Ry(y)`` (column vectors, angles in degrees).
- Position channels, where a joint has them, replace the matching OFFSET component in every frame.
  The Bandai-Namco files give every joint six channels and carry the bone offsets there; their
  OFFSET lines repeat those offsets except for Hips, whose OFFSET lies up to 4.6 m from the clip's
  root positions, so the channels must win.
- World transform of a joint = world transform of its parent @ its local transform.

Malformed files raise :class:`~kinect_recon.errors.BVHError` with the file name and line number.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import BVHError

# Metres per file unit. "cmu": the CMU database's ASF/AMC files (and the BVH conversions of them)
# store lengths in inches times 0.45, so one unit is 1/0.45 inch.
UNIT_SCALES: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": 0.0254 / 0.45,
}

# Longest chain between two end points of a standing adult, measured along the bones (wrist or
# fingertips, up the arm, down the spine and the leg to the toes), in metres: 1.97 m for the Bandai
# rig (no fingers), 2.22 m for CMU subject 131 (with fingers). Unit detection picks the unit that
# brings a figure closest to this, in ratio.
FIGURE_SPAN_M = 2.0

_POSITION_CHANNELS = {"xposition": 0, "yposition": 1, "zposition": 2}
_ROTATION_CHANNELS = {"xrotation": 0, "yrotation": 1, "zrotation": 2}


@dataclass(frozen=True)
class _Channel:
    """One motion column: which joint property it drives (kind ``"pos"`` or ``"rot"``, axis 0-2)."""

    kind: str
    axis: int
    column: int


@dataclass(frozen=True)
class _Joint:
    name: str
    parent: int
    offset: tuple[float, ...]
    channels: tuple[_Channel, ...]
    is_end_site: bool
    line: int


@dataclass
class BVH:
    """One parsed BVH file.

    Attributes:
        joint_names: joints in file order (parents before children); end sites are named
            ``<Parent>_End`` (``<Parent>_End2``, ... when a joint has several).
        parents: parent index of each joint, -1 for a root.
        frame_time: seconds between frames.
        n_frames: number of frames.
        scale_to_m: metres per file unit (applied by :meth:`world_positions`).
        units: the unit name that gave ``scale_to_m`` (a key of :data:`UNIT_SCALES`), or
            ``"custom"`` for an explicit number.
        offsets: ``(N, 3)`` OFFSET of each joint in file units, as written in the file.
        motion: ``(T, C)`` float64 channel values in file order (lengths in file units, angles in
            degrees).
        channels: for each joint, its channel names in file order (``()`` for end sites).
        is_end_site: for each joint, whether it is an End Site.
        path: the file it came from.
    """

    joint_names: list[str]
    parents: list[int]
    frame_time: float
    n_frames: int
    scale_to_m: float
    units: str
    offsets: np.ndarray
    motion: np.ndarray
    channels: list[tuple[str, ...]]
    is_end_site: list[bool]
    path: Path
    _joints: tuple[_Joint, ...] = field(repr=False)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def time(self) -> np.ndarray:
        """``(T,)`` seconds of each frame: ``frame_index * frame_time``."""
        return np.arange(self.n_frames, dtype=np.float64) * self.frame_time

    def index(self, name: str) -> int:
        """Index of the joint (or end site) called ``name``."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise BVHError(f"{self.path}: no joint {name!r} "
                           f"(joints: {', '.join(self.joint_names)})") from None

    def world_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """World rotation ``(T, N, 3, 3)`` and world position ``(T, N, 3)`` (metres) of every joint.

        The rotation maps a joint's local axes into the world frame, so a point fixed in joint
        ``j``'s frame at local ``v`` (file units) sits at ``pos[:, j] + scale_to_m * rot[:, j] @ v``.
        """
        rot, pos = _forward_kinematics(self._joints, self.motion)
        pos *= self.scale_to_m
        return rot, pos

    def local_translations(self) -> np.ndarray:
        """``(T, N, 3)`` each joint's translation from its parent, in the parent's frame (metres).

        This is the OFFSET, or the position channels where the joint has them.
        """
        out = np.empty((self.n_frames, self.n_joints, 3))
        for j, joint in enumerate(self._joints):
            out[:, j] = _local_translation(joint, self.motion)
        return out * self.scale_to_m

    def world_positions(self) -> np.ndarray:
        """``(T, N, 3)`` float64 world position of every joint and end site, in metres."""
        return self.world_transforms()[1]


def read_bvh(path: str | os.PathLike[str], units: str | float = "auto") -> BVH:
    """Read a BVH file.

    Args:
        path: the ``.bvh`` file.
        units: the file's length unit: a name from :data:`UNIT_SCALES` (``"m"``, ``"cm"``,
            ``"mm"``, ``"inch"``, ``"cmu"`` = 1/0.45 inch), a positive number of metres per file
            unit, or ``"auto"``.

    ``"auto"`` measures the figure in the first frame without assuming a pose or an up axis: the
    length, summed along the bones, of the longest chain between two end points of the skeleton
    (for a human, wrist or fingertips to toes; bone lengths come from the first frame's joint
    positions, and links whose translation is animated, such as the root's travel, are left out).
    It then picks the unit that makes this chain closest, in ratio, to :data:`FIGURE_SPAN_M`
    (2.0 m, an adult). Neighbouring units differ by a factor 2.2 or more, so any figure whose
    span is 1.34-2.98 m (adults, most teenagers) gets the right unit whatever unit the file uses;
    pass ``units`` explicitly for a small child, a non-human rig or a rescaled file.

    Raises:
        BVHError: on a missing or malformed file, naming the file and the line.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise BVHError(f"{path}: cannot read ({exc.strerror or exc})") from None
    lines = text.splitlines()
    joints, motion_line = _parse_hierarchy(path, lines)
    n_channels = sum(len(j.channels) for j in joints)
    frame_time, motion = _parse_motion(path, lines, motion_line, n_channels)
    scale, unit_name = _resolve_units(path, units, joints, motion)
    return BVH(
        joint_names=[j.name for j in joints],
        parents=[j.parent for j in joints],
        frame_time=frame_time,
        n_frames=int(motion.shape[0]),
        scale_to_m=scale,
        units=unit_name,
        offsets=np.array([j.offset for j in joints], dtype=np.float64).reshape(-1, 3),
        motion=motion,
        channels=[tuple(_channel_name(c) for c in j.channels) for j in joints],
        is_end_site=[j.is_end_site for j in joints],
        path=path,
        _joints=tuple(joints),
    )


# ---------------------------------------------------------------- HIERARCHY

class _Tokens:
    """The hierarchy's whitespace-separated tokens, each with its 1-based line number."""

    def __init__(self, path: Path, lines: list[str]) -> None:
        self.path = path
        self.items: list[tuple[str, int]] = []
        self.motion_line: int | None = None  # 0-based index of the MOTION line
        for i, line in enumerate(lines):
            words = line.split()
            if words and words[0].upper() == "MOTION":
                self.motion_line = i
                break
            self.items.extend((w, i + 1) for w in words)
        self.pos = 0
        self.last_line = len(lines) if self.motion_line is None else self.motion_line + 1

    def error(self, line: int, msg: str) -> BVHError:
        return BVHError(f"{self.path}:{line}: {msg}")

    def peek(self) -> tuple[str, int] | None:
        return self.items[self.pos] if self.pos < len(self.items) else None

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            where = "MOTION" if self.motion_line is not None else "end of file"
            raise self.error(self.last_line, f"unexpected {where} while reading the hierarchy "
                             f"(expected {what}; file truncated or a '}}' missing?)")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word:
            raise self.error(line, f"expected {word!r}, got {tok!r}")
        return line

    def rest_of_line(self, line: int) -> list[str]:
        """The remaining tokens on ``line`` (a joint name may contain spaces)."""
        out = []
        while self.pos < len(self.items) and self.items[self.pos][1] == line:
            out.append(self.items[self.pos][0])
            self.pos += 1
        return out

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.error(line, f"{what}: {tok!r} is not a number") from None
        if not math.isfinite(value):
            raise self.error(line, f"{what}: {tok!r} is not finite")
        return value


def _parse_hierarchy(path: Path, lines: list[str]) -> tuple[list[_Joint], int]:
    """The joint table and the 0-based index of the MOTION line."""
    toks = _Tokens(path, lines)
    first = toks.peek()
    if first is None or first[0].upper() != "HIERARCHY":
        line = first[1] if first else 1
        raise BVHError(f"{path}:{line}: not a BVH file (it must start with HIERARCHY)")
    toks.next("HIERARCHY")
    joints: list[_Joint] = []
    columns = [0]  # running motion column, shared by the recursive reader
    while toks.peek() is not None:
        tok, line = toks.next("ROOT")
        if tok.upper() != "ROOT":
            raise toks.error(line, f"expected ROOT, got {tok!r}")
        _read_joint(toks, line, -1, joints, columns)
    if not joints:
        raise BVHError(f"{path}: the hierarchy has no ROOT joint")
    if toks.motion_line is None:
        raise BVHError(f"{path}:{len(lines)}: no MOTION section")
    _check_unique_names(path, joints)
    return joints, toks.motion_line


def _read_joint(toks: _Tokens, line: int, parent: int, joints: list[_Joint], columns: list[int]) -> None:
    """Read one ROOT/JOINT block (after its keyword) and, recursively, its children."""
    words = toks.rest_of_line(line)
    brace_on_line = bool(words) and words[-1] == "{"
    name = " ".join(words[:-1] if brace_on_line else words)
    if not name:
        raise toks.error(line, "joint without a name")
    if not brace_on_line:
        toks.expect("{")
    offset: tuple[float, ...] | None = None
    channels: tuple[_Channel, ...] = ()
    index = len(joints)
    # Reserve this joint's index before its children are read (they refer to it as their parent);
    # the entry is completed once the block's OFFSET and CHANNELS are known.
    joints.append(_Joint(name, parent, (0.0, 0.0, 0.0), (), False, line))
    while True:
        tok, tline = toks.next("OFFSET, CHANNELS, JOINT, End Site or '}'")
        key = tok.upper()
        if key == "OFFSET":
            offset = tuple(toks.number("OFFSET") for _ in range(3))
        elif key == "CHANNELS":
            channels = _read_channels(toks, tline, columns)
        elif key == "JOINT":
            _read_joint(toks, tline, index, joints, columns)
        elif key == "END":
            _read_end_site(toks, tline, index, joints)
        elif tok == "}":
            break
        else:
            raise toks.error(tline, f"unexpected {tok!r} in joint {name!r}")
    if offset is None:
        raise toks.error(line, f"joint {name!r} has no OFFSET")
    joints[index] = _Joint(name, parent, offset, channels, False, line)


def _read_channels(toks: _Tokens, line: int, columns: list[int]) -> tuple[_Channel, ...]:
    tok, _ = toks.next("the channel count")
    if not tok.isdigit() or int(tok) > 6:
        raise toks.error(line, f"CHANNELS count must be 0 to 6, got {tok!r}")
    out = []
    for _ in range(int(tok)):
        name, cline = toks.next("a channel name")
        key = name.lower()
        if key in _POSITION_CHANNELS:
            out.append(_Channel("pos", _POSITION_CHANNELS[key], columns[0]))
        elif key in _ROTATION_CHANNELS:
            out.append(_Channel("rot", _ROTATION_CHANNELS[key], columns[0]))
        else:
            raise toks.error(cline, f"unknown channel {name!r} (known: Xposition, Yposition, "
                             "Zposition, Xrotation, Yrotation, Zrotation)")
        columns[0] += 1
    return tuple(out)


def _read_end_site(toks: _Tokens, line: int, parent: int, joints: list[_Joint]) -> None:
    tok, tline = toks.next("'Site'")
    if tok.upper() != "SITE":
        raise toks.error(tline, f"expected 'End Site', got 'End {tok}'")
    toks.expect("{")
    toks.expect("OFFSET")
    offset = tuple(toks.number("OFFSET") for _ in range(3))
    toks.expect("}")
    base = f"{joints[parent].name}_End"
    taken = {j.name for j in joints}
    name, k = base, 2
    while name in taken:  # a joint with several end sites
        name, k = f"{base}{k}", k + 1
    joints.append(_Joint(name, parent, offset, (), True, line))


def _check_unique_names(path: Path, joints: list[_Joint]) -> None:
    seen: dict[str, int] = {}
    for j in joints:
        if j.name in seen:
            raise BVHError(f"{path}:{j.line}: duplicate joint name {j.name!r} "
                           f"(first at line {seen[j.name]})")
        seen[j.name] = j.line


def _channel_name(c: _Channel) -> str:
    return "XYZ"[c.axis] + ("position" if c.kind == "pos" else "rotation")


# ---------------------------------------------------------------- MOTION

def _header_value(path: Path, lines: list[str], i: int, label: str) -> str:
    """The value after ``label:`` on line ``i`` (0-based), e.g. ``Frames: 128``."""
    if i >= len(lines):
        raise BVHError(f"{path}:{len(lines)}: file ends before the {label!r} line of MOTION")
    line = lines[i].strip()
    head, sep, value = line.partition(":")
    if not sep or " ".join(head.split()).lower() != label.lower() or not value.strip():
        raise BVHError(f"{path}:{i + 1}: expected '{label}: VALUE', got {line[:60]!r}")
    return value.strip()


def _parse_motion(path: Path, lines: list[str], motion_line: int, n_channels: int) -> tuple[float, np.ndarray]:
    """Frame time and the ``(T, C)`` channel values of the MOTION block."""
    i = motion_line + 1
    while i < len(lines) and not lines[i].strip():
        i += 1
    frames_text = _header_value(path, lines, i, "Frames")
    if not frames_text.isdigit():
        raise BVHError(f"{path}:{i + 1}: Frames must be a whole number, got {frames_text!r}")
    n_frames = int(frames_text)
    if n_frames == 0:
        raise BVHError(f"{path}:{i + 1}: the file has zero frames")
    dt_text = _header_value(path, lines, i + 1, "Frame Time")
    try:
        frame_time = float(dt_text)
    except ValueError:
        raise BVHError(f"{path}:{i + 2}: Frame Time {dt_text!r} is not a number") from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise BVHError(f"{path}:{i + 2}: Frame Time must be positive, got {dt_text!r}")
    first = i + 2
    body = lines[first:]
    if not any(ln.strip() for ln in body):
        raise BVHError(f"{path}:{len(lines)}: Frames says {n_frames} but the file has no motion "
                       "lines (truncated?)")
    try:
        # numpy's C parser reads the whole block at once; it also rejects ragged lines and text.
        motion = np.loadtxt(body, dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        raise _motion_error(path, body, first, n_frames, n_channels) from None
    if motion.shape != (n_frames, n_channels):
        raise _motion_error(path, body, first, n_frames, n_channels)
    if not np.all(np.isfinite(motion)):
        bad = int(np.argwhere(~np.isfinite(motion))[0][0])
        filled = [k for k, ln in enumerate(body) if ln.strip()]
        raise BVHError(f"{path}:{first + filled[bad] + 1}: motion line has a NaN or infinite value")
    return frame_time, motion


def _motion_error(path: Path, body: list[str], first: int, n_frames: int, n_channels: int) -> BVHError:
    """Find what is wrong with a MOTION block the fast reader refused (error path only).

    ``body`` are the lines after ``Frame Time``; ``first`` is the 0-based index of its first line.
    """
    rows = [(first + k + 1, ln.split()) for k, ln in enumerate(body)]
    rows = [(line, r) for line, r in rows if r]  # blank lines (a trailing newline) are skipped
    for k, (line, row) in enumerate(rows[:n_frames]):
        if len(row) != n_channels:
            hint = " (file truncated?)" if k == len(rows) - 1 and len(row) < n_channels else ""
            return BVHError(f"{path}:{line}: motion line has {len(row)} values, the hierarchy "
                            f"declares {n_channels} channels{hint}")
    if len(rows) > n_frames:
        return BVHError(f"{path}:{rows[n_frames][0]}: more motion lines than Frames ({n_frames})")
    if len(rows) < n_frames:
        return BVHError(f"{path}:{rows[-1][0]}: Frames says {n_frames} but the file has "
                        f"{len(rows)} motion lines (truncated?)")
    for line, row in rows:
        for c, tok in enumerate(row):
            try:
                float(tok)
            except ValueError:
                return BVHError(f"{path}:{line}: value {c + 1} of the motion line, {tok!r}, is "
                                "not a number")
    return BVHError(f"{path}:{first + 1}: the MOTION block cannot be read")


# ---------------------------------------------------------------- forward kinematics

def _axis_rotations(axis: int, degrees: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` rotations by ``degrees`` about the coordinate axis ``axis`` (0 x, 1 y, 2 z)."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros((a.shape[0], 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]  # the plane the axis rotates: y->z, z->x, x->y
    m[:, axis, axis] = 1.0
    m[:, i, i] = c
    m[:, j, j] = c
    m[:, i, j] = -s
    m[:, j, i] = s
    return m


def _local_translation(joint: _Joint, motion: np.ndarray) -> np.ndarray:
    """The joint's translation from its parent: ``(3,)`` when constant, ``(T, 3)`` when it has
    position channels (which replace the matching OFFSET components)."""
    trans = np.asarray(joint.offset, dtype=np.float64)
    cols = [c for c in joint.channels if c.kind == "pos"]
    if cols:
        trans = np.broadcast_to(trans, (motion.shape[0], 3)).copy()
        for ch in cols:
            trans[:, ch.axis] = motion[:, ch.column]
    return trans


def _local_rotation(joint: _Joint, motion: np.ndarray) -> np.ndarray | None:
    """``(T, 3, 3)`` product of the joint's rotation channels in listed order, None if it has none."""
    rot: np.ndarray | None = None
    for ch in joint.channels:
        if ch.kind == "rot":
            r = _axis_rotations(ch.axis, motion[:, ch.column])
            rot = r if rot is None else rot @ r
    return rot


def _forward_kinematics(joints: tuple[_Joint, ...] | list[_Joint],
                        motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations ``(T, N, 3, 3)`` and positions ``(T, N, 3)`` in file units."""
    n_frames = motion.shape[0]
    rot = np.empty((n_frames, len(joints), 3, 3))
    pos = np.empty((n_frames, len(joints), 3))
    for j, joint in enumerate(joints):
        local_rot, trans = _local_rotation(joint, motion), _local_translation(joint, motion)
        if joint.parent < 0:
            rot[:, j] = np.eye(3) if local_rot is None else local_rot
            pos[:, j] = trans
            continue
        parent_rot = rot[:, joint.parent]
        if trans.ndim == 1:
            pos[:, j] = pos[:, joint.parent] + parent_rot @ trans
        else:
            pos[:, j] = pos[:, joint.parent] + np.einsum("tij,tj->ti", parent_rot, trans)
        rot[:, j] = parent_rot if local_rot is None else parent_rot @ local_rot
    return rot, pos


# ---------------------------------------------------------------- units

def _resolve_units(path: Path, units: str | float, joints: list[_Joint],
                   motion: np.ndarray) -> tuple[float, str]:
    if isinstance(units, bool):  # bool is an int; True is not a scale
        raise BVHError(f"{path}: units must be a unit name or a number, got {units!r}")
    if isinstance(units, (int, float)):
        if not (math.isfinite(units) and units > 0):
            raise BVHError(f"{path}: units scale must be a positive number of metres, got {units!r}")
        return float(units), "custom"
    key = str(units).lower()
    if key in UNIT_SCALES:
        return UNIT_SCALES[key], key
    if key != "auto":
        known = ", ".join(["auto", *UNIT_SCALES])
        raise BVHError(f"{path}: unknown units {units!r} (known: {known}, or a number)")
    span = _figure_span(joints, motion)
    if not span > 0:
        raise BVHError(f"{path}: cannot detect the units of a figure with no bone length; pass "
                       "units= explicitly")
    name = min(UNIT_SCALES, key=lambda u: abs(math.log(span * UNIT_SCALES[u] / FIGURE_SPAN_M)))
    return UNIT_SCALES[name], name


def _animated_translation(joint: _Joint, motion: np.ndarray) -> bool:
    """Whether the joint's position channels change over the clip (root travel, not a bone)."""
    cols = [c.column for c in joint.channels if c.kind == "pos"]
    if not cols:
        return False
    values = motion[:, cols]
    spread = np.ptp(values, axis=0)
    return bool(np.any(spread > 1e-6 * (1.0 + np.abs(values).max(axis=0))))


def _figure_span(joints: list[_Joint] | tuple[_Joint, ...], motion: np.ndarray) -> float:
    """Length in file units of the skeleton's longest chain between two childless joints.

    Bone lengths come from the first frame; animated translations count as zero. A skeleton
    without a branch (a single chain) measures from its root to its tip instead.
    """
    _, pos = _forward_kinematics(joints, motion[:1])
    n = len(joints)
    length = np.zeros(n)
    for j, joint in enumerate(joints):
        if joint.parent >= 0 and not _animated_translation(joint, motion):
            length[j] = float(np.linalg.norm(pos[0, j] - pos[0, joint.parent]))
    # Longest downward path from each joint to a childless descendant; children follow parents
    # in the file, so one reverse sweep sees every child before its parent.
    down = np.zeros(n)
    best_two: list[list[float]] = [[] for _ in range(n)]
    span = 0.0
    for j in range(n - 1, -1, -1):
        branches = sorted(best_two[j], reverse=True)
        if branches:
            down[j] = branches[0]
        if len(branches) >= 2:
            span = max(span, branches[0] + branches[1])
        p = joints[j].parent
        if p >= 0:
            best_two[p].append(down[j] + length[j])
        else:
            span = max(span, down[j])
    return float(span)


# ---------------------------------------------------------------- writer

#: The rotation channels every joint of a written BVH carries, in this order:
#: ``R = Rz(z) @ Rx(x) @ Ry(y)`` (column vectors, degrees), as :func:`read_bvh` and Blender read it.
WRITE_ROTATION_ORDER = ("Zrotation", "Xrotation", "Yrotation")
#: Length of the End Site of an end joint (head, hands, feet) as a fraction of its own bone.
END_SITE_FRACTION = 0.25


def euler_zxy(R: np.ndarray) -> np.ndarray:
    """``(..., 3)`` angles (z, x, y) in degrees with ``R = Rz(z) @ Rx(x) @ Ry(y)`` for rotation
    matrices ``(..., 3, 3)``; x in [-90, 90]. At x = +-90 (gimbal lock) y is set to 0."""
    R = np.asarray(R, dtype=np.float64)
    sx = np.clip(R[..., 2, 1], -1.0, 1.0)
    x = np.arcsin(sx)
    lock = np.abs(sx) > 1.0 - 1e-12
    y = np.where(lock, 0.0, np.arctan2(-R[..., 2, 0], R[..., 2, 2]))
    z = np.where(lock, np.arctan2(R[..., 1, 0], R[..., 0, 0]), np.arctan2(-R[..., 0, 1], R[..., 1, 1]))
    return np.degrees(np.stack([z, x, y], axis=-1))


def frame_slots(time: np.ndarray) -> tuple[float, np.ndarray]:
    """The frame time of a recording and the BVH frame of each of its frames.

    The frame time is the median interval between frames (1/30 s for a single frame). Frame
    ``i`` goes to BVH frame ``round((time[i] - time[0]) / frame_time)`` (at least one after the
    previous frame's), so a dropped frame leaves a gap in the slots, which the writer fills.
    """
    t = np.asarray(time, dtype=np.float64)
    if t.size < 2:
        return 1.0 / 30.0, np.zeros(t.size, dtype=np.int64)
    dt = float(np.median(np.diff(t)))
    slots = np.rint((t - t[0]) / dt).astype(np.int64)
    for i in range(1, slots.size):
        slots[i] = max(slots[i], slots[i - 1] + 1)
    return dt, slots
