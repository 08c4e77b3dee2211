"""Motion-capture rigs mapped onto the Kinect v1 joint set.

A mocap rig's joints are not Kinect's joints: Kinect places its Head at the centre of the head,
its HandLeft in the palm a few centimetres beyond the wrist, its FootLeft on the front of the foot,
while a BVH rig has a joint where its solver put a rotation centre. :data:`RIGS` says, for every
Kinect v1 joint and every supported rig, which mocap joint, weighted blend of joints, or point
extended along a bone stands for it, and why. ``docs/mocap_mapping.md`` shows the same tables.

Distances that have no joint in a rig come from real Kinect recordings in ``shared/data``
(medians over all frames): wrist to hand 0.069 m (MSR Action3D, a Kinect-v1-era tracker) and
0.067-0.078 m (KERAAL, Kinect v2); shoulder centre to head 0.20 m (KERAAL SpineShoulder-Head) and
0.23 m (MSR Action3D).

Left and right: a rig's ``_L``/``Left`` joints are the subject's own left, and so are Kinect's
``...Left`` joints (the SDK names joints from the user's point of view), so left maps to left.

Output is in metres in the BVH's own world frame (both supported rigs are Y up); no camera
transform is applied.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bvh import BVH, read_bvh
from ..errors import FormatError, SkeletonError
from ..sequence import TRACKED, Sequence
from ..skeletons import KINECT_V1

# Kinect's HandLeft/HandRight sit in the palm, this far beyond the wrist (see the module docstring).
HAND_BEYOND_WRIST_M = 0.07
# Kinect's Head is the head's centre; Bandai's Head joint is the top of the neck, so the centre is
# this far further along the head's axis (0.065 m Neck-Head + 0.14 m = 0.205 m shoulder centre to
# head, as in Kinect data).
BANDAI_HEAD_CENTRE_M = 0.14


@dataclass(frozen=True)
class JointSource:
    """How one Kinect joint is computed from a rig's joints.

    ``rule`` is one of:

    - ``"joint"``: the position of ``joints[0]``.
    - ``"blend"``: the weighted mean of ``joints`` with ``weights`` (they sum to 1).
    - ``"extend"``: ``joints[0]`` plus ``distance_m`` along that joint's own bone axis, turned by
      the joint's rotation (where the bone would continue if the joint were straight); for an end
      point that a rig leaves out (Bandai's hand and head End Sites have zero length).
    - ``"toward"``: ``joints[0]`` plus ``distance_m`` in the direction of ``joints[1]``.
    """

    kinect: str
    rule: str
    joints: tuple[str, ...]
    weights: tuple[float, ...] = ()
    distance_m: float = 0.0
    why: str = ""

    def describe(self) -> str:
        """The rule in a few words, for tables and error messages."""
        if self.rule == "joint":
            return self.joints[0]
        if self.rule == "blend":
            return " + ".join(f"{w:g} {j}" for j, w in zip(self.joints, self.weights))
        if self.rule == "extend":
            return f"{self.joints[0]} + {self.distance_m:g} m along its bone axis"
        return f"{self.joints[0]} + {self.distance_m:g} m toward {self.joints[1]}"


@dataclass(frozen=True)
class Rig:
    """A mocap rig: its name and one :class:`JointSource` per Kinect v1 joint, in Kinect order."""

    name: str
    description: str
    sources: tuple[JointSource, ...]

    @property
    def required_joints(self) -> frozenset[str]:
        return frozenset(j for s in self.sources for j in s.joints)


def _joint(kinect: str, joint: str, why: str) -> JointSource:
    return JointSource(kinect, "joint", (joint,), why=why)


def _blend(kinect: str, weights: dict[str, float], why: str) -> JointSource:
    return JointSource(kinect, "blend", tuple(weights), tuple(weights.values()), why=why)


def _extend(kinect: str, joint: str, distance_m: float, why: str) -> JointSource:
    return JointSource(kinect, "extend", (joint,), distance_m=distance_m, why=why)


def _toward(kinect: str, joint: str, toward: str, distance_m: float, why: str) -> JointSource:
    return JointSource(kinect, "toward", (joint, toward), distance_m=distance_m, why=why)


def _bandai_limbs() -> list[JointSource]:
    out = []
    for side in ("Left", "Right"):
        s = side[0]
        out += [
            _joint(f"Shoulder{side}", f"UpperArm_{s}",
                   "UpperArm is the glenohumeral joint, where Kinect puts the shoulder; "
                   f"Shoulder_{s} is the clavicle's root beside the sternum"),
            _joint(f"Elbow{side}", f"LowerArm_{s}", "the elbow joint"),
            _joint(f"Wrist{side}", f"Hand_{s}", "Hand is the wrist joint (the hand's rotation centre)"),
            _extend(f"Hand{side}", f"Hand_{s}", HAND_BEYOND_WRIST_M,
                    "the hand's End Site has zero length, so the palm point is placed "
                    f"{HAND_BEYOND_WRIST_M} m along the hand's axis (its bone axis, which "
                    "continues the forearm when the wrist is straight)"),
        ]
    for side in ("Left", "Right"):
        s = side[0]
        out += [
            _joint(f"Hip{side}", f"UpperLeg_{s}", "UpperLeg is the hip joint (femoral head)"),
            _joint(f"Knee{side}", f"LowerLeg_{s}", "the knee joint"),
            _joint(f"Ankle{side}", f"Foot_{s}", "Foot is the ankle joint"),
            _joint(f"Foot{side}", f"Toes_{s}",
                   "Toes is the ball of the foot, 0.12 m ahead of the ankle near the floor, "
                   "where Kinect's foot joint sits (0.10 m from the ankle in KERAAL's Kinect v2 "
                   "data, 0.17 m in MSR Action3D); the toes' End Site has zero length"),
        ]
    return out


def _cmu_limbs() -> list[JointSource]:
    out = []
    for side in ("Left", "Right"):
        short = side[0].lower()
        fingers = f"{side[0]}Fingers"
        out += [
            _joint(f"Shoulder{side}", f"{side}Shoulder",
                   f"{side}Shoulder is the glenohumeral joint ({side}Collar is the clavicle's root)"),
            _joint(f"Elbow{side}", f"{side}Elbow", "the elbow joint"),
            _joint(f"Wrist{side}", f"{side}Wrist",
                   f"the wrist joint ({short}hand sits on it with zero offset)"),
            _toward(f"Hand{side}", f"{side}Wrist", fingers, HAND_BEYOND_WRIST_M,
                    f"{HAND_BEYOND_WRIST_M} m from the wrist toward {fingers} (0.037 m out, on the "
                    "hand's axis), so the point follows wrist flexion like Kinect's palm point"),
        ]
    for side in ("Left", "Right"):
        out += [
            _joint(f"Hip{side}", f"{side}Hip",
                   f"{side}Hip is the hip joint ({side[0]}HipJoint is a zero-length pelvis link "
                   "at the root)"),
            _joint(f"Knee{side}", f"{side}Knee", "the knee joint"),
            _joint(f"Ankle{side}", f"{side}Ankle", "the ankle joint"),
            _joint(f"Foot{side}", f"{side}Toe",
                   f"{side}Toe is the ball of the foot, 0.13 m ahead of the ankle (its End Site is "
                   "the toe tip), where Kinect's foot joint sits"),
        ]
    return out


def _ordered(sources: list[JointSource]) -> tuple[JointSource, ...]:
    """The sources in Kinect v1 joint order; every Kinect joint exactly once."""
    by_name = {s.kinect: s for s in sources}
    if sorted(by_name) != sorted(KINECT_V1.joints) or len(by_name) != len(sources):
        raise AssertionError("a rig table must name every Kinect v1 joint exactly once")
    return tuple(by_name[j] for j in KINECT_V1.joints)


BANDAI = Rig(
    name="bandai",
    description="Bandai-Namco-Research-Motiondataset (joint_Root, Hips, ..., Hand_L, Toes_R)",
    sources=_ordered([
        _joint("HipCenter", "Hips",
               "the pelvis centre, 0.02 m above the line between the hip joints, as Kinect's "
               "HipCenter"),
        _joint("Spine", "Spine",
               "0.16 m above Hips, 38 % of the way up to Neck; Kinect v1's Spine is the mid-back, "
               "about 40 % of the way up (MSR Action3D)"),
        _joint("ShoulderCenter", "Neck",
               "the base of the neck, 0.04 m above the shoulder joints, as Kinect's ShoulderCenter"),
        _extend("Head", "Head", BANDAI_HEAD_CENTRE_M,
                "Head is the top of the neck (0.065 m above Neck) and its End Site has zero "
                f"length; the head's centre is {BANDAI_HEAD_CENTRE_M} m further along the head's "
                "axis, which puts it 0.2 m above ShoulderCenter as in Kinect data"),
        *_bandai_limbs(),
    ]),
)

CMU = Rig(
    name="cmu",
    description="CMU Graphics Lab database, cgspeed BVH conversion (31 joints: Hips, LHipJoint, "
                "LeftHip, ..., LeftCollar, LeftShoulder, LeftElbow, LeftWrist, lhand, LFingers)",
    sources=_ordered([
        _blend("HipCenter", {"Hips": 0.25, "LeftHip": 0.375, "RightHip": 0.375},
               "CMU's root sits 0.09 m above and 0.04 m behind the hip joints (near the sacrum); "
               "this blend lies 0.02 m above the hip joints' midpoint, where Bandai's Hips and "
               "Kinect's HipCenter are"),
        _joint("Spine", "Chest",
               "0.11 m above Hips, 35 % of the way up to Neck: the mid-back, as Kinect v1's Spine"),
        _joint("ShoulderCenter", "Neck",
               "the top of the thorax, level with the shoulder joints (lowerneck, the end of "
               "Chest2, lies 0.08 m lower, inside the chest)"),
        _joint("Head", "Head_End",
               "CMU's head segment is short (0.09 m from Head to its End Site), so the End Site "
               "lies near the head's centre rather than the crown, 0.18 m above Neck, close to "
               "Kinect's 0.2 m"),
        *_cmu_limbs(),
    ]),
)

RIGS: dict[str, Rig] = {r.name: r for r in (BANDAI, CMU)}


# ---------------------------------------------------------------- rig detection and mapping

def detect_rig(joint_names: list[str]) -> Rig:
    """The rig whose joints are all present in ``joint_names``.

    Raises:
        SkeletonError: when no known rig matches, listing the joints seen.
    """
    names = set(joint_names)
    for rig in RIGS.values():
        if rig.required_joints <= names:
            return rig
    raise SkeletonError(f"unknown mocap rig (known: {', '.join(RIGS)}); the file's joints are: "
                        f"{', '.join(joint_names)}")


def get_rig(rig: str | Rig, joint_names: list[str]) -> Rig:
    """Resolve ``rig`` (``"auto"``, a rig name or a :class:`Rig`) and check the joints exist."""
    if isinstance(rig, Rig):
        chosen = rig
    elif rig == "auto":
        return detect_rig(joint_names)
    else:
        try:
            chosen = RIGS[rig]
        except KeyError:
            raise SkeletonError(f"unknown rig {rig!r} (known: auto, {', '.join(RIGS)})") from None
    missing = sorted(chosen.required_joints - set(joint_names))
    if missing:
        raise SkeletonError(f"rig {chosen.name!r} needs joints {missing} that the file lacks; its "
                            f"joints are: {', '.join(joint_names)}")
    return chosen


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` scaled to unit length (zero rows stay zero rather than NaN)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def _evaluate(source: JointSource, bvh: BVH, rot: np.ndarray, pos: np.ndarray,
              local: np.ndarray) -> np.ndarray:
    """``(T, 3)`` position of one Kinect joint."""
    idx = [bvh.index(j) for j in source.joints]
    if source.rule == "joint":
        return pos[:, idx[0]]
    if source.rule == "blend":
        return np.einsum("k,tkc->tc", np.asarray(source.weights), pos[:, idx])
    if source.rule == "extend":
        j = idx[0]
        # The incoming bone's direction in the parent's frame. At rest a joint's frame is its
        # parent's, so the same vector in the joint's own frame carries the bone on straight.
        axis = _unit(local[:, j])
        return pos[:, j] + source.distance_m * np.einsum("tij,tj->ti", rot[:, j], axis)
    if source.rule == "toward":
        return pos[:, idx[0]] + source.distance_m * _unit(pos[:, idx[1]] - pos[:, idx[0]])
    raise AssertionError(f"unknown rule {source.rule!r}")


def mocap_to_kinect(bvh: BVH, rig: str | Rig = "auto") -> np.ndarray:
    """``(T, 20, 3)`` Kinect v1 joint positions in metres (Kinect order), from a parsed BVH.

    Raises:
        SkeletonError: for an unknown rig or one whose joints the file lacks.
    """
    chosen = get_rig(rig, bvh.joint_names)
    rot, pos = bvh.world_transforms()
    needs_local = any(s.rule == "extend" for s in chosen.sources)
    local = bvh.local_translations() if needs_local else pos
    out = np.empty((bvh.n_frames, KINECT_V1.n_joints, 3))
    for k, source in enumerate(chosen.sources):
        out[:, k] = _evaluate(source, bvh, rot, pos, local)
    return out


def resample(time: np.ndarray, positions: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of ``(T, ...)`` positions onto the grid ``time[0] + k / fps`` that
    lies within ``[time[0], time[-1]]`` (``time`` must be increasing).

    BVH files print the frame time with about six digits (Bandai's 1/30 s is ``0.0333333``), so
    the last frame can fall a hair short of a grid point; a grid point within that rounding of the
    end is kept (and takes the last frame's value).
    """
    if len(time) == 1:
        return time.copy(), positions.copy()
    steps = (time[-1] - time[0]) * fps
    n = int(np.floor(steps * (1.0 + 2e-6) + 1e-3)) + 1
    grid = time[0] + np.arange(n) / fps
    hi = np.clip(np.searchsorted(time, grid, side="right"), 1, len(time) - 1)
    lo = hi - 1
    span = time[hi] - time[lo]
    w = np.divide(grid - time[lo], span, out=np.zeros_like(grid), where=span > 0)
    w = np.clip(w, 0.0, 1.0).reshape((-1,) + (1,) * (positions.ndim - 1))
    return grid, (1.0 - w) * positions[lo] + w * positions[hi]


def load_mocap(path: str | os.PathLike[str], rig: str | Rig = "auto", units: str | float = "auto",
               fps: float | None = None) -> Sequence:
    """Read a BVH file as a ``kinect_v1`` :class:`~kinect_recon.sequence.Sequence`.

    Positions are in metres in the BVH's world frame (Y up for both supported rigs), states are
    all 2 (tracked) and ``time = frame_index * frame_time``. With ``fps`` the joints are resampled
    by linear interpolation onto ``0, 1/fps, 2/fps, ...`` up to the last frame's time (CMU is
    120 fps; ``fps=30`` gives Kinect's rate).

    Raises:
        BVHError: on a malformed file.
        SkeletonError: for an unknown rig.
        FormatError: for a bad ``fps``.
    """
    bvh = read_bvh(path, units=units)
    try:
        positions = mocap_to_kinect(bvh, rig)
    except SkeletonError as exc:
        raise SkeletonError(f"{bvh.path}: {exc}") from None
    time = bvh.time
    if fps is not None:
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not np.isfinite(fps) or fps <= 0:
            raise FormatError(f"{bvh.path}: fps must be a positive number, got {fps!r}")
        time, positions = resample(time, positions, float(fps))
    states = np.full(positions.shape[:2], TRACKED, dtype=np.uint8)
    return Sequence(time, positions, states, KINECT_V1)


def list_bvh(paths_or_dirs: str | os.PathLike[str] | Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Every ``.bvh`` file named or found (recursively) under the given folders, sorted, once each.

    Raises:
        FormatError: for a path that does not exist or a named file that is not ``.bvh``.
    """
    if isinstance(paths_or_dirs, (str, os.PathLike)):
        paths_or_dirs = [paths_or_dirs]
    found: set[Path] = set()
    for p in map(Path, paths_or_dirs):
        if p.is_dir():
            found.update(q for q in p.rglob("*") if q.suffix.lower() == ".bvh" and q.is_file())
        elif p.is_file():
            if p.suffix.lower() != ".bvh":
                raise FormatError(f"{p}: not a .bvh file")
            found.add(p)
        else:
            raise FormatError(f"{p}: no such file or directory")
    return sorted(found)
