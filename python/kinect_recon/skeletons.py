"""Skeleton definitions as data: joint names and order, bones, neighbours, mirror pairs.

A :class:`Skeleton` is immutable and built once per joint set. Joint order is the one given in
FORMATS.md (the sensor SDK's enumeration order), and everything else (bones, neighbours, mirror
pairs) is expressed as indices into that order so numeric code never looks names up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

from .errors import SkeletonError


@dataclass(frozen=True)
class Skeleton:
    """A joint set.

    Attributes:
        name: identifier used in files (``# skeleton: NAME``).
        joints: joint names in file order.
        parents: parent index of each joint (-1 for the root); bones are (parent, child) pairs.
        mirror: index of each joint's left/right mirror (itself for joints on the midline).
        root: index of the root joint (the hip centre / spine base / torso).
        hip_left, hip_right: indices of the hip joints, which define the body's facing direction.
        spine_top: index of the joint at the top of the spine (between the shoulders).
    """

    name: str
    joints: tuple[str, ...]
    parents: tuple[int, ...]
    mirror: tuple[int, ...]
    root: int
    hip_left: int
    hip_right: int
    spine_top: int
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.joints)
        if len(set(self.joints)) != n:
            raise SkeletonError(f"skeleton {self.name!r}: duplicate joint names")
        if len(self.parents) != n or len(self.mirror) != n:
            raise SkeletonError(f"skeleton {self.name!r}: parents/mirror must have {n} entries")
        if self.parents[self.root] != -1 or sum(p == -1 for p in self.parents) != 1:
            raise SkeletonError(f"skeleton {self.name!r}: exactly the root must have no parent")
        for j in range(n):
            if self.mirror[self.mirror[j]] != j:
                raise SkeletonError(f"skeleton {self.name!r}: mirror is not an involution")
        object.__setattr__(self, "_index", {name: i for i, name in enumerate(self.joints)})
        # Every joint must reach the root, i.e. the parent links form a tree.
        for j in range(n):
            seen, k = 0, j
            while k != -1:
                k = self.parents[k]
                seen += 1
                if seen > n:
                    raise SkeletonError(f"skeleton {self.name!r}: parent links form a cycle")

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @cached_property
    def bones(self) -> tuple[tuple[int, int], ...]:
        """(parent, child) index pairs, in child order."""
        return tuple((p, c) for c, p in enumerate(self.parents) if p != -1)

    @cached_property
    def children(self) -> tuple[tuple[int, ...], ...]:
        return tuple(tuple(c for c, p in enumerate(self.parents) if p == j) for j in range(self.n_joints))

    @cached_property
    def neighbours(self) -> tuple[tuple[int, ...], ...]:
        """For each joint, the joints that share a bone with it (parent first, then children)."""
        out = []
        for j, p in enumerate(self.parents):
            nb = ([p] if p != -1 else []) + list(self.children[j])
            out.append(tuple(nb))
        return tuple(out)

    @cached_property
    def topological_order(self) -> tuple[int, ...]:
        """Joint indices ordered so that every parent comes before its children (root first)."""
        order, stack = [], [self.root]
        children = self.children
        while stack:
            j = stack.pop()
            order.append(j)
            stack.extend(reversed(children[j]))
        return tuple(order)

    def index(self, joint: str) -> int:
        try:
            return self._index[joint]
        except KeyError:
            raise SkeletonError(f"skeleton {self.name!r} has no joint {joint!r}") from None


def _build(name: str, joints: list[str], parent_of: dict[str, str | None], root: str,
           hips: tuple[str, str], spine_top: str, left: str, right: str) -> Skeleton:
    """Build a skeleton from names; mirror pairs come from swapping the ``left``/``right`` tokens."""
    idx = {j: i for i, j in enumerate(joints)}
    parents = tuple(-1 if parent_of[j] is None else idx[parent_of[j]] for j in joints)  # type: ignore[index]

    def mirror_name(j: str) -> str:
        if left in j:
            return j.replace(left, right)
        if right in j:
            return j.replace(right, left)
        return j

    mirror = tuple(idx[mirror_name(j)] for j in joints)
    return Skeleton(name=name, joints=tuple(joints), parents=parents, mirror=mirror, root=idx[root],
                    hip_left=idx[hips[0]], hip_right=idx[hips[1]], spine_top=idx[spine_top])


_V1 = ["HipCenter", "Spine", "ShoulderCenter", "Head", "ShoulderLeft", "ElbowLeft", "WristLeft",
       "HandLeft", "ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HipLeft", "KneeLeft",
       "AnkleLeft", "FootLeft", "HipRight", "KneeRight", "AnkleRight", "FootRight"]
_V1_PARENT: dict[str, str | None] = {
    "HipCenter": None, "Spine": "HipCenter", "ShoulderCenter": "Spine", "Head": "ShoulderCenter",
    "ShoulderLeft": "ShoulderCenter", "ElbowLeft": "ShoulderLeft", "WristLeft": "ElbowLeft",
    "HandLeft": "WristLeft", "ShoulderRight": "ShoulderCenter", "ElbowRight": "ShoulderRight",
    "WristRight": "ElbowRight", "HandRight": "WristRight", "HipLeft": "HipCenter",
    "KneeLeft": "HipLeft", "AnkleLeft": "KneeLeft", "FootLeft": "AnkleLeft", "HipRight": "HipCenter",
    "KneeRight": "HipRight", "AnkleRight": "KneeRight", "FootRight": "AnkleRight",
}

_V2 = ["SpineBase", "SpineMid", "Neck", "Head", "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
       "ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HipLeft", "KneeLeft", "AnkleLeft",
       "FootLeft", "HipRight", "KneeRight", "AnkleRight", "FootRight", "SpineShoulder",
       "HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight"]
# Bones as drawn by the Kinect SDK 2.0 samples (thumbs hang off the wrists).
_V2_PARENT: dict[str, str | None] = {
    "SpineBase": None, "SpineMid": "SpineBase", "SpineShoulder": "SpineMid", "Neck": "SpineShoulder",
    "Head": "Neck", "ShoulderLeft": "SpineShoulder", "ElbowLeft": "ShoulderLeft",
    "WristLeft": "ElbowLeft", "HandLeft": "WristLeft", "HandTipLeft": "HandLeft",
    "ThumbLeft": "WristLeft", "ShoulderRight": "SpineShoulder", "ElbowRight": "ShoulderRight",
    "WristRight": "ElbowRight", "HandRight": "WristRight", "HandTipRight": "HandRight",
    "ThumbRight": "WristRight", "HipLeft": "SpineBase", "KneeLeft": "HipLeft",
    "AnkleLeft": "KneeLeft", "FootLeft": "AnkleLeft", "HipRight": "SpineBase",
    "KneeRight": "HipRight", "AnkleRight": "KneeRight", "FootRight": "AnkleRight",
}

_NITE2 = ["Head", "Neck", "LeftShoulder", "RightShoulder", "LeftElbow", "RightElbow", "LeftHand",
          "RightHand", "Torso", "LeftHip", "RightHip", "LeftKnee", "RightKnee", "LeftFoot",
          "RightFoot"]
_NITE2_PARENT: dict[str, str | None] = {
    "Torso": None, "Neck": "Torso", "Head": "Neck", "LeftShoulder": "Neck",
    "RightShoulder": "Neck", "LeftElbow": "LeftShoulder", "RightElbow": "RightShoulder",
    "LeftHand": "LeftElbow", "RightHand": "RightElbow", "LeftHip": "Torso", "RightHip": "Torso",
    "LeftKnee": "LeftHip", "RightKnee": "RightHip", "LeftFoot": "LeftKnee", "RightFoot": "RightKnee",
}

KINECT_V1 = _build("kinect_v1", _V1, _V1_PARENT, "HipCenter", ("HipLeft", "HipRight"),
                   "ShoulderCenter", "Left", "Right")
KINECT_V2 = _build("kinect_v2", _V2, _V2_PARENT, "SpineBase", ("HipLeft", "HipRight"),
                   "SpineShoulder", "Left", "Right")
NITE2 = _build("nite2", _NITE2, _NITE2_PARENT, "Torso", ("LeftHip", "RightHip"), "Neck",
               "Left", "Right")

#: The NiTE2 name of each kinect_v1 joint that NiTE2 gives directly (the live source's mapping,
#: :mod:`kinect_recon.capture.openni`, and the simulator's NiTE2 joint set share it).
NITE2_OF_V1 = {
    "Head": "Head", "ShoulderCenter": "Neck", "Spine": "Torso",
    "ShoulderLeft": "LeftShoulder", "ElbowLeft": "LeftElbow", "HandLeft": "LeftHand",
    "ShoulderRight": "RightShoulder", "ElbowRight": "RightElbow", "HandRight": "RightHand",
    "HipLeft": "LeftHip", "KneeLeft": "LeftKnee", "AnkleLeft": "LeftFoot",
    "HipRight": "RightHip", "KneeRight": "RightKnee", "AnkleRight": "RightFoot",
}

SKELETONS: dict[str, Skeleton] = {s.name: s for s in (KINECT_V1, KINECT_V2, NITE2)}
DEFAULT_SKELETON = "kinect_v1"


def get_skeleton(name: str) -> Skeleton:
    """The joint set called ``name`` (``kinect_v1``, ``kinect_v2`` or ``nite2``)."""
    try:
        return SKELETONS[name]
    except KeyError:
        known = ", ".join(sorted(SKELETONS))
        raise SkeletonError(f"unknown skeleton {name!r} (known: {known})") from None


def find_skeleton_by_joints(joints: list[str] | tuple[str, ...]) -> Skeleton | None:
    """The known skeleton whose joint order is exactly ``joints``, or None."""
    for s in SKELETONS.values():
        if tuple(joints) == s.joints:
            return s
    return None
