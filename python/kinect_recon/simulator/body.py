"""The subject's body as capsules, and per-joint visibility by ray casting from the camera.

A capsule is a segment with a radius. Its two ends are fixed linear combinations of joints (a
flank capsule runs from a point between a shoulder and the spine down to a hip), so the whole body
follows the skeleton with one matrix product per frame. The Kinect sees a joint when the ray from
the camera centre to the front of that joint's own body part reaches it before entering any other
body part's capsule.

Everything is vectorised over frames x joints x capsules: a 3000-frame clip is about 1.2 million
ray/capsule tests, a few hundred milliseconds in NumPy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SkeletonError
from ..skeletons import Skeleton

# Capsules of the kinect_v1 body: (name, body part, start {joint: weight}, end {joint: weight}).
# The trunk capsules make a box-like trunk about 0.36 m wide at the chest, 0.30 m at the waist and
# 0.22 m deep for a 1.70 m subject (anthropometric chest and waist breadth/depth), which one
# capsule along the spine cannot: the spine capsule gives the depth, the two flanks the width, the
# girdle and pelvis the top and bottom corners.
_CAPSULES: tuple[tuple[str, str, dict[str, float], dict[str, float]], ...] = (
    ("spine", "torso", {"HipCenter": 1.0}, {"ShoulderCenter": 1.0}),
    ("flank_l", "flank", {"ShoulderLeft": 0.65, "Spine": 0.35}, {"HipLeft": 1.0}),
    ("flank_r", "flank", {"ShoulderRight": 0.65, "Spine": 0.35}, {"HipRight": 1.0}),
    ("girdle", "torso", {"ShoulderLeft": 1.0}, {"ShoulderRight": 1.0}),
    ("pelvis", "pelvis", {"HipLeft": 1.0}, {"HipRight": 1.0}),
    ("neck", "neck", {"ShoulderCenter": 1.0}, {"Head": 1.0}),
    ("head", "head", {"Head": 1.0}, {"Head": 1.0}),
    ("upper_arm_l", "upper_arm", {"ShoulderLeft": 1.0}, {"ElbowLeft": 1.0}),
    ("forearm_l", "forearm", {"ElbowLeft": 1.0}, {"WristLeft": 1.0}),
    # The hand reaches past the Kinect's hand joint (palm centre) to the finger tips.
    ("hand_l", "hand", {"WristLeft": 1.0}, {"HandLeft": 1.6, "WristLeft": -0.6}),
    ("upper_arm_r", "upper_arm", {"ShoulderRight": 1.0}, {"ElbowRight": 1.0}),
    ("forearm_r", "forearm", {"ElbowRight": 1.0}, {"WristRight": 1.0}),
    ("hand_r", "hand", {"WristRight": 1.0}, {"HandRight": 1.6, "WristRight": -0.6}),
    ("thigh_l", "thigh", {"HipLeft": 1.0}, {"KneeLeft": 1.0}),
    ("shin_l", "shin", {"KneeLeft": 1.0}, {"AnkleLeft": 1.0}),
    ("foot_l", "foot", {"AnkleLeft": 1.0}, {"FootLeft": 1.0}),
    ("thigh_r", "thigh", {"HipRight": 1.0}, {"KneeRight": 1.0}),
    ("shin_r", "shin", {"KneeRight": 1.0}, {"AnkleRight": 1.0}),
    ("foot_r", "foot", {"AnkleRight": 1.0}, {"FootRight": 1.0}),
)

# For each joint: its body part (whose radius is the depth of the joint below the visible
# surface) and the capsules it belongs to, which therefore cannot occlude it. A torso joint is not
# "owned" by every torso capsule: the far shoulder or hip of a subject seen side-on must be hidden
# by the near flank, shoulder and arm. (The shoulders own the spine capsule because a round spine
# capsule reaches the shoulder joints of narrow-shouldered rigs, unlike the real, flatter chest.)
_JOINTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "HipCenter": ("pelvis", ("spine", "pelvis", "flank_l", "flank_r", "thigh_l", "thigh_r")),
    "Spine": ("torso", ("spine", "flank_l", "flank_r", "pelvis", "girdle")),
    "ShoulderCenter": ("torso", ("spine", "girdle", "flank_l", "flank_r", "neck")),
    "Head": ("head", ("head", "neck")),
    "ShoulderLeft": ("shoulder", ("girdle", "spine", "flank_l", "upper_arm_l", "neck")),
    "ElbowLeft": ("elbow", ("upper_arm_l", "forearm_l")),
    "WristLeft": ("wrist", ("forearm_l", "hand_l")),
    "HandLeft": ("hand", ("hand_l", "forearm_l")),
    "ShoulderRight": ("shoulder", ("girdle", "spine", "flank_r", "upper_arm_r", "neck")),
    "ElbowRight": ("elbow", ("upper_arm_r", "forearm_r")),
    "WristRight": ("wrist", ("forearm_r", "hand_r")),
    "HandRight": ("hand", ("hand_r", "forearm_r")),
    "HipLeft": ("hip", ("pelvis", "spine", "flank_l", "thigh_l")),
    "KneeLeft": ("knee", ("thigh_l", "shin_l")),
    "AnkleLeft": ("ankle", ("shin_l", "foot_l")),
    "FootLeft": ("foot", ("foot_l", "shin_l")),
    "HipRight": ("hip", ("pelvis", "spine", "flank_r", "thigh_r")),
    "KneeRight": ("knee", ("thigh_r", "shin_r")),
    "AnkleRight": ("ankle", ("shin_r", "foot_r")),
    "FootRight": ("foot", ("foot_r", "shin_r")),
}

#: Body parts that need a radius (capsule parts and joint surface parts).
PARTS = ("torso", "flank", "pelvis", "neck", "head", "upper_arm", "forearm", "hand", "thigh", "shin", "foot",
         "shoulder", "elbow", "wrist", "hip", "knee", "ankle")


@dataclass(frozen=True)
class CapsuleBody:
    """The capsule model of one subject, as matrices over the skeleton's joints.

    Attributes:
        names: capsule names.
        start, end: ``(K, J)`` weights; capsule ends are ``start @ joints`` and ``end @ joints``.
        radius: ``(K,)`` capsule radii in metres (already scaled to the subject).
        own: ``(J, K)`` True where capsule k belongs to joint j's own body part (never occludes it).
        joint_depth: ``(J,)`` metres from a joint's centre to the surface of its body part, i.e.
            how far in front of the joint the camera sees its own skin.
    """

    names: tuple[str, ...]
    start: np.ndarray
    end: np.ndarray
    radius: np.ndarray
    own: np.ndarray
    joint_depth: np.ndarray

    @property
    def n_capsules(self) -> int:
        return len(self.names)

    def segments(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Capsule axis ends ``(T, K, 3)`` for ``(T, J, 3)`` joint positions."""
        return (np.einsum("kj,tjc->tkc", self.start, positions),
                np.einsum("kj,tjc->tkc", self.end, positions))


def build_body(skeleton: Skeleton, radii: dict[str, float], scale: float = 1.0) -> CapsuleBody:
    """The capsule model for ``skeleton`` (kinect_v1) with per-part ``radii`` times ``scale``."""
    missing = [j for j in _JOINTS if j not in skeleton.joints]
    if missing or skeleton.n_joints != len(_JOINTS):
        raise SkeletonError(f"the simulator needs the kinect_v1 joint set, got {skeleton.name!r}")
    absent = [p for p in PARTS if p not in radii]
    if absent:
        raise ValueError(f"no radius for body parts {absent}")
    J, K = skeleton.n_joints, len(_CAPSULES)
    start, end = np.zeros((K, J)), np.zeros((K, J))
    radius = np.zeros(K)
    names = []
    for k, (name, part, a, b) in enumerate(_CAPSULES):
        names.append(name)
        for joint, w in a.items():
            start[k, skeleton.index(joint)] = w
        for joint, w in b.items():
            end[k, skeleton.index(joint)] = w
        radius[k] = radii[part] * scale
    index = {n: k for k, n in enumerate(names)}
    own = np.zeros((J, K), dtype=bool)
    joint_depth = np.zeros(J)
    for joint, (part, owned) in _JOINTS.items():
        j = skeleton.index(joint)
        own[j, [index[c] for c in owned]] = True
        joint_depth[j] = radii[part] * scale
    return CapsuleBody(tuple(names), start, end, radius, own, joint_depth)


def subject_scale(positions: np.ndarray, skeleton: Skeleton, reference_height: float) -> float:
    """Body size relative to a ``reference_height`` subject, from median bone lengths.

    Stature is estimated as spine + neck/head + leg chain lengths plus a fixed 0.16 m for the
    skull above the head joint and the ankle above the sole (Drillis & Contini segment
    proportions); medians over the clip make it robust to poses and mocap glitches.
    """
    def length(chain: list[str]) -> float:
        idx = [skeleton.index(n) for n in chain]
        segs = np.linalg.norm(np.diff(positions[:, idx], axis=1), axis=2)
        return float(np.median(segs.sum(axis=1)))

    trunk = length(["HipCenter", "Spine", "ShoulderCenter", "Head"])
    legs = 0.5 * (length(["HipLeft", "KneeLeft", "AnkleLeft"]) + length(["HipRight", "KneeRight", "AnkleRight"]))
    hip_drop = 0.5 * float(np.median(
        positions[:, skeleton.root, 1] - positions[:, [skeleton.hip_left, skeleton.hip_right], 1].mean(axis=1)))
    stature = trunk + legs + max(hip_drop, 0.0) + 0.16
    return float(np.clip(stature / reference_height, 0.6, 1.4))


def _closest_on_segments(d1: np.ndarray, a: np.ndarray, d2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (s, t) of the closest points between segments ``[0, d1]`` and ``[a, a + d2]``.

    Ericson, *Real-Time Collision Detection* (2005), section 5.1.9, vectorised; the first segment
    starts at the origin (the camera centre). Degenerate segments (spheres) are handled.
    """
    eps = 1e-12
    r = -a
    aa = np.einsum("...c,...c->...", d1, d1)
    e = np.einsum("...c,...c->...", d2, d2)
    f = np.einsum("...c,...c->...", d2, r)
    c = np.einsum("...c,...c->...", d1, r)
    b = np.einsum("...c,...c->...", d1, d2)
    denom = aa * e - b * b
    safe_aa = np.where(aa > eps, aa, 1.0)
    safe_e = np.where(e > eps, e, 1.0)
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / safe_e
    # Clamp t to [0, 1] and recompute s for the clamped t.
    s = np.where(t < 0.0, np.clip(-c / safe_aa, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / safe_aa, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # A sphere (zero-length second segment): t = 0, s from projecting its centre on the ray.
    sphere = e <= eps
    s = np.where(sphere, np.clip(-c / safe_aa, 0.0, 1.0), s)
    t = np.where(sphere, 0.0, t)
    return s, t


@dataclass(frozen=True)
class Visibility:
    """Ray-casting result per frame and joint.

    Attributes:
        occluded: ``(T, J)`` True where another body part hides the joint.
        occluder: ``(T, J)`` index of the nearest occluding capsule (-1 where visible).
        hit_depth: ``(T, J)`` distance from the camera centre to where the joint's ray enters the
            occluder (NaN where visible): the depth the sensor actually measures at that pixel.
        occluder_point: ``(T, J, 3)`` the point of the occluder's axis nearest to the joint's ray
            (NaN where visible): where the occluding limb is.
        clearance: ``(T, J)`` metres by which the joint's ray misses the nearest other body part
            (negative inside it); small values mean the joint touches or grazes another part.
    """

    occluded: np.ndarray
    occluder: np.ndarray
    hit_depth: np.ndarray
    occluder_point: np.ndarray
    clearance: np.ndarray


def cast_rays(cam: np.ndarray, body: CapsuleBody, margin: float) -> Visibility:
    """Ray-cast every joint of ``(T, J, 3)`` camera-space positions against the other capsules.

    The ray runs from the camera centre to the joint's own visible surface (``joint_depth`` in
    front of the joint centre). It counts as blocked by capsule k when it passes within
    ``radius_k - margin`` of k's axis: the margin lets a ray graze a silhouette edge, where the
    tracker still has enough of the joint's pixels to locate it.
    """
    T, J, _ = cam.shape
    A, B = body.segments(cam)                                     # (T, K, 3)
    dist = np.linalg.norm(cam, axis=2)                            # (T, J)
    unit = cam / np.maximum(dist, 1e-9)[..., None]
    reach = np.maximum(dist - body.joint_depth[None, :], 1e-3)    # ray length to the surface
    d1 = (unit * reach[..., None])[:, :, None, :]                 # (T, J, 1, 3)
    a = A[:, None, :, :]                                          # (T, 1, K, 3)
    d2 = (B - A)[:, None, :, :]
    s, t = _closest_on_segments(d1, a, d2)                        # (T, J, K)
    p_ray = s[..., None] * d1
    p_axis = a + t[..., None] * d2
    gap = np.linalg.norm(p_ray - p_axis, axis=3)                  # (T, J, K)
    radius = body.radius[None, None, :]
    clearance_k = np.where(body.own[None], np.inf, gap - radius)
    # The occluder must also lie in front of the joint (its nearest axis point closer to the camera
    # along the ray); otherwise a hand resting on a thigh would count as hidden by that thigh.
    in_front = np.einsum("tjkc,tjc->tjk", p_axis, unit) < dist[..., None]
    blocked = (clearance_k < -margin) & in_front
    # Where the ray enters the capsule: back off from the closest point by the chord half-length.
    half_chord = np.sqrt(np.maximum(radius ** 2 - gap ** 2, 0.0))
    entry = s * reach[..., None] - half_chord
    entry = np.where(blocked, entry, np.inf)
    k_near = np.argmin(entry, axis=2)                             # (T, J)
    occluded = blocked.any(axis=2)
    hit = np.take_along_axis(entry, k_near[..., None], axis=2)[..., 0]
    hit_depth = np.where(occluded, np.maximum(hit, 0.0), np.nan)
    occ_point = np.take_along_axis(p_axis, k_near[..., None, None], axis=2)[:, :, 0, :]
    occ_point = np.where(occluded[..., None], occ_point, np.nan)
    clearance = clearance_k.min(axis=2)
    occluder = np.where(occluded, k_near, -1)
    return Visibility(occluded, occluder, hit_depth, occ_point, clearance)


def surface_distance(points: np.ndarray, cam: np.ndarray, body: CapsuleBody) -> tuple[np.ndarray, np.ndarray]:
    """For ``(T, J, 3)`` points, the signed distance to, and nearest point on, the nearest non-own
    capsule surface of the body posed at ``cam``: ``(T, J)`` and ``(T, J, 3)``."""
    A, B = body.segments(cam)
    ab = (B - A)[:, None]                                         # (T, 1, K, 3)
    ap = points[:, :, None, :] - A[:, None]                       # (T, J, K, 3)
    denom = np.maximum(np.einsum("tjkc,tjkc->tjk", ab, ab), 1e-12)
    u = np.clip(np.einsum("tjkc,tjkc->tjk", ap, ab) / denom, 0.0, 1.0)
    axis_pt = A[:, None] + u[..., None] * ab
    off = points[:, :, None, :] - axis_pt
    gap = np.linalg.norm(off, axis=3)
    sd = np.where(body.own[None], np.inf, gap - body.radius[None, None, :])
    k = np.argmin(sd, axis=2)
    best = np.take_along_axis(sd, k[..., None], axis=2)[..., 0]
    g = np.take_along_axis(gap, k[..., None], axis=2)[..., 0]
    ax = np.take_along_axis(axis_pt, k[..., None, None], axis=2)[:, :, 0, :]
    o = np.take_along_axis(off, k[..., None, None], axis=2)[:, :, 0, :]
    r = body.radius[k]
    surface = ax + o * (r / np.maximum(g, 1e-9))[..., None]
    return best, surface
