"""The sensor's errors: joint-definition bias, depth jitter, occlusion behaviour, tracker glitches.

Each function models one effect of Kinect v1 skeleton tracking and takes its parameters from
:class:`~kinect_recon.simulator.simulate.SimulatorConfig`, where every value is documented with its
source. All functions work in camera space on ``(T, J, 3)`` arrays; the only loop over frames is
the occlusion filter, whose state (how long a joint has been hidden, where it was last reported)
is inherently sequential, and even that loop is vectorised over joints.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import lfilter
from scipy.special import ndtr

from ..sequence import INFERRED, NOT_TRACKED, TRACKED
from ..skeletons import Skeleton
from .body import CapsuleBody, Visibility

if TYPE_CHECKING:
    from .config import SimulatorConfig


def joint_kind(name: str) -> str:
    """A joint's name without its side: ``ElbowLeft`` -> ``Elbow``."""
    for side in ("Left", "Right"):
        if name.endswith(side):
            return name[: -len(side)]
    return name


def side_sign(skeleton: Skeleton) -> np.ndarray:
    """``(J,)`` -1 for left joints, +1 for right joints, 0 on the midline."""
    return np.array([-1.0 if n.endswith("Left") else 1.0 if n.endswith("Right") else 0.0
                     for n in skeleton.joints])


_JITTER_GROUP = {"HipCenter": "torso", "Spine": "torso", "ShoulderCenter": "torso", "Shoulder": "torso",
                 "Hip": "torso", "Head": "head", "Elbow": "arm", "Wrist": "arm", "Hand": "hand",
                 "Knee": "leg", "Ankle": "leg", "Foot": "foot"}


def body_axes(cam: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """``(T, 3, 3)`` per-frame body frame; rows are the subject's right, up and forward axes.

    Up follows the spine (hip centre to shoulder centre), right the hips (left to right), made
    orthogonal to up; forward = up x right.
    """
    up = cam[:, skeleton.spine_top] - cam[:, skeleton.root]
    up /= np.maximum(np.linalg.norm(up, axis=1, keepdims=True), 1e-9)
    right = cam[:, skeleton.hip_right] - cam[:, skeleton.hip_left]
    right -= np.einsum("tc,tc->t", right, up)[:, None] * up
    right /= np.maximum(np.linalg.norm(right, axis=1, keepdims=True), 1e-9)
    forward = np.cross(up, right)
    return np.stack([right, up, forward], axis=1)


# ---------------------------------------------------------------- systematic bias

def draw_subject_bias(config: "SimulatorConfig", skeleton: Skeleton,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """This subject's joint-definition offsets: ``(J, 3)`` in the body frame and ``(J,)`` along bones.

    The typical offsets (``config.joint_bias``, given per joint kind as outward/up/forward) are
    mirrored between the left and right side; the per-subject variation is drawn once per joint
    kind and mirrored too, because it comes from body shape (a broad pelvis shifts both hips
    outward), plus a small independent part per joint.
    """
    table = dict((k, (o, u, f)) for k, o, u, f in config.joint_bias)
    kinds = sorted({joint_kind(n) for n in skeleton.joints})
    shared = {k: rng.normal(0.0, config.bias_subject_sd, 3) for k in kinds}
    bone_shared = {k: rng.normal(0.0, config.bias_bone_sd) for k in kinds}
    side = side_sign(skeleton)
    J = skeleton.n_joints
    body = np.zeros((J, 3))
    bone = np.zeros(J)
    for j, name in enumerate(skeleton.joints):
        k = joint_kind(name)
        outward, up, forward = table.get(k, (0.0, 0.0, 0.0))
        var = shared[k] + rng.normal(0.0, config.bias_joint_sd, 3)
        # Body frame x is the subject's right: "outward" is +x on the right, -x on the left; a
        # midline joint takes the lateral variation as it is.
        lateral = side[j] * (outward + var[0]) if side[j] else var[0]
        body[j] = (lateral, up + var[1], forward + var[2])
        bone[j] = bone_shared[k] + rng.normal(0.0, 0.3 * config.bias_bone_sd)
    return body, bone


def systematic_offset(cam: np.ndarray, axes: np.ndarray, body: CapsuleBody, skeleton: Skeleton,
                      config: "SimulatorConfig", subject_body: np.ndarray,
                      subject_bone: np.ndarray) -> np.ndarray:
    """``(T, J, 3)`` offset of Kinect's joint centres from the mocap joint centres.

    Three parts: (1) the depth offset of Shotton et al.: the tracker puts a joint at its body-part
    pixels' surface pushed back by a learned ``surface_push`` (0.039 m), short of the centre of a
    thick part (torso, hips), so those joints sit toward the camera; (2) the joint-definition
    offsets in the body frame (hips higher and wider, shoulders on top of the shoulder, ...);
    (3) an offset along each bone (the tracker's limb lengths differ from the mocap rig's).
    """
    dist = np.linalg.norm(cam, axis=2, keepdims=True)
    toward_camera = -cam / np.maximum(dist, 1e-9)
    push = (body.joint_depth - config.surface_push)[None, :, None]
    offset = toward_camera * push
    offset += np.einsum("jb,tbc->tjc", subject_body, axes)
    parents = np.array(skeleton.parents)
    has_parent = parents >= 0
    bone_vec = cam[:, has_parent] - cam[:, parents[has_parent]]
    bone_dir = bone_vec / np.maximum(np.linalg.norm(bone_vec, axis=2, keepdims=True), 1e-9)
    offset[:, has_parent] += bone_dir * subject_bone[has_parent][None, :, None]
    return offset


def upright_prior(cam: np.ndarray, skeleton: Skeleton, up_cam: np.ndarray,
                  config: "SimulatorConfig") -> np.ndarray:
    """The tracker's pull toward upright poses: a bent trunk is reported less bent.

    Kinect v1's per-pixel classifier was trained mostly on upright poses (Shotton et al. 2011),
    and ergonomic studies of the sensor (e.g. Plantard et al. 2015) find its accuracy degrading
    in strongly bent postures. Beyond ``upright_free_deg`` of flexion, the upper body is rotated
    about the hip centre back toward vertical by ``upright_pull`` times the excess angle (half as
    much for the mid-spine joint).
    """
    root = cam[:, skeleton.root]
    trunk = cam[:, skeleton.spine_top] - root
    trunk /= np.maximum(np.linalg.norm(trunk, axis=1, keepdims=True), 1e-9)
    cos_flex = np.clip(trunk @ up_cam, -1.0, 1.0)
    flex = np.degrees(np.arccos(cos_flex))
    theta = np.radians(config.upright_pull * np.maximum(flex - config.upright_free_deg, 0.0))
    if not np.any(theta > 0):
        return cam.copy()
    axis = np.cross(trunk, up_cam)
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
    upper = {"Spine": 0.5, "ShoulderCenter": 1.0, "Head": 1.0}
    for n in skeleton.joints:
        if joint_kind(n) in ("Shoulder", "Elbow", "Wrist", "Hand"):
            upper[n] = 1.0
    out = cam.copy()
    for name, w in upper.items():
        j = skeleton.index(name)
        v = cam[:, j] - root
        a = (w * theta)[:, None]
        # Rodrigues' rotation of v about the unit axis by angle a.
        out[:, j] = root + (v * np.cos(a) + np.cross(axis, v) * np.sin(a)
                            + axis * np.einsum("tc,tc->t", axis, v)[:, None] * (1.0 - np.cos(a)))
    return out


def contact_shift(cam: np.ndarray, surface_gap: np.ndarray, surface_point: np.ndarray,
                  skeleton: Skeleton, config: "SimulatorConfig") -> np.ndarray:
    """``(T, J, 3)`` pull of limb joints close to another body part toward that part's surface.

    The classifier labels a pixel from depth differences around it (Shotton et al. 2011); where a
    hand or knee touches the body those differences vanish and the labels bleed into the other
    part, dragging the joint estimate onto it. The pull grows linearly from nothing at
    ``contact_distance`` from the other surface to ``contact_pull`` of the way onto it.
    """
    kinds = np.array([joint_kind(n) in ("Elbow", "Wrist", "Hand", "Knee", "Ankle", "Foot")
                      for n in skeleton.joints])
    finite = np.isfinite(surface_gap)
    gap = np.where(finite, surface_gap, config.contact_distance)
    w = config.contact_pull * np.clip(1.0 - gap / config.contact_distance, 0.0, 1.0)
    w = np.where(kinds[None, :] & finite, w, 0.0)
    return w[..., None] * (surface_point - cam)


# ---------------------------------------------------------------- jitter

def unit_ar1(rng: np.random.Generator, shape: tuple[int, ...], tau_frames: float) -> np.ndarray:
    """Stationary unit-variance AR(1) noise along axis 0, correlation time ``tau_frames`` frames."""
    e = rng.standard_normal(shape)
    a = math.exp(-1.0 / max(tau_frames, 1e-6))
    if shape[0] < 2 or a < 1e-9:
        return e
    out = np.empty(shape)
    out[0] = e[0]  # the stationary distribution is N(0, 1), so start there
    zi = (a * e[0])[None, ...]
    out[1:], _ = lfilter([math.sqrt(1.0 - a * a)], [1.0, -a], e[1:], axis=0, zi=zi)
    return out


def smooth_unit(rng: np.random.Generator, shape: tuple[int, ...], tau_frames: float) -> np.ndarray:
    """Stationary unit-variance *smooth* noise along axis 0, autocorrelation 1/e at ``tau_frames``.

    White noise through a Gaussian kernel of standard deviation ``tau_frames / 2`` (whose
    autocorrelation is ``exp(-lag^2 / tau^2)``), rescaled to unit variance. Unlike an AR(1) path,
    which is continuous but rough (its frame-to-frame steps are as large as a white process's
    over short lags), it is differentiable: a slow error made of it adds almost no acceleration.
    This is what a real sensor's slow error looks like (``scripts/sim_realism.py``: Kinect v1's
    median acceleration is only ~2.7x the mocap's; a slow AR(1) error of the calibrated size
    made the simulator's 7x).
    """
    s = tau_frames / 2.0
    if s < 0.5 or shape[0] < 2:
        return unit_ar1(rng, shape, tau_frames)
    e = rng.standard_normal(shape)
    out = gaussian_filter1d(e, s, axis=0, mode="wrap", truncate=3.0)
    # The variance of unit white noise through a unit-sum Gaussian kernel of sd s is
    # 1 / (2 sqrt(pi) s) (for s well above one frame); measure it instead, on the kernel itself.
    radius = int(3.0 * s + 0.5)
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / s) ** 2)
    k /= k.sum()
    return out / math.sqrt(float(np.sum(k * k)))


def fit_bone_lengths(pos: np.ndarray, skeleton: Skeleton, lengths: np.ndarray,
                     strength: float) -> np.ndarray:
    """``(T, J, 3)`` the reported skeleton refitted to the subject's limb lengths.

    The tracker does not report independent joint proposals: it fits them to a skeleton whose
    limb lengths hardly change within a recording (measured: REAL MSR Action3D bone-length
    coefficient of variation 0.012, against 0.21 with independent per-joint errors). From the
    root outward, each child keeps the direction from its (refitted) parent to its own report,
    and its distance becomes ``strength * lengths[b] + (1 - strength) * reported length``.
    """
    if strength <= 0:
        return pos.copy()
    out = pos.copy()
    parents = skeleton.parents
    bone_of = {c: b for b, (_, c) in enumerate(skeleton.bones)}
    for j in skeleton.topological_order:
        p = parents[j]
        if p < 0:
            continue
        v = pos[:, j] - pos[:, p]
        norm = np.linalg.norm(v, axis=1, keepdims=True)
        length = strength * lengths[bone_of[j]] + (1.0 - strength) * norm
        out[:, j] = out[:, p] + v / np.maximum(norm, 1e-9) * length
    return out


def jitter(cam: np.ndarray, near_floor: np.ndarray, skeleton: Skeleton, config: "SimulatorConfig",
           rng: np.random.Generator, fps: float) -> np.ndarray:
    """``(T, J, 3)`` temporally correlated, depth-dependent joint jitter.

    The depth sensor's random error grows with the square of the distance (Khoshelham & Elberink
    2012: ~1.5 mm at 1 m, ~4 cm at 5 m), on top of a distance-independent tracker floor. It is
    heavier along z (depth) than across the image, larger for hands and feet, and larger for feet
    near the floor (where the floor and foot pixels mix). The process is the sum of a fast and a
    slow AR(1) component: frame-to-frame shake plus a slow "swim" of the joint.
    """
    T, J, _ = cam.shape
    fast = unit_ar1(rng, (T, J, 3), config.jitter_tau_fast * fps)
    slow = smooth_unit(rng, (T, J, 3), config.jitter_tau_slow * fps)
    share = config.jitter_slow_share
    unit = math.sqrt(1.0 - share) * fast + math.sqrt(share) * slow
    factor = np.array([getattr(config, f"jitter_factor_{_JITTER_GROUP[joint_kind(n)]}") for n in skeleton.joints])
    z = np.maximum(cam[..., 2], 0.0)
    sigma_z = factor[None, :] * (config.jitter_floor + config.jitter_depth_coef * z * z)
    sigma_z = sigma_z * (1.0 + config.floor_jitter_gain * near_floor)
    scale = np.stack([config.jitter_lateral_ratio * sigma_z, config.jitter_lateral_ratio * sigma_z, sigma_z], axis=2)
    return unit * scale


def pose_field(cam: np.ndarray, axes: np.ndarray, skeleton: Skeleton, scale: float,
               config: "SimulatorConfig") -> np.ndarray:
    """``(T, J, 3)`` a smooth, deterministic function of the posture with unit variance per axis.

    The tracker's per-pixel decision forest is a fixed function of the depth image: the same
    body in the same pose gets the same joint proposals, so most of its pose error is
    *systematic* in the pose (Shen et al. 2012 learn exactly this bias from paired data). It is
    modelled as a random Fourier-feature field over the joint's and its parent's body-frame
    positions (divided by the subject's size), drawn once from ``tracker_seed``: the same for
    every subject and recording, as the tracker software is.
    """
    T, J, _ = cam.shape
    rng = np.random.default_rng(config.tracker_seed)
    local = np.einsum("tij,tkj->tki", axes, cam - cam[:, skeleton.root:skeleton.root + 1]) / scale
    parents = np.array([p if p >= 0 else j for j, p in enumerate(skeleton.parents)])
    x = np.concatenate([local, local[:, parents]], axis=2)            # (T, J, 6)
    K = config.pose_field_features
    W = rng.normal(scale=1.0 / config.pose_field_length_scale, size=(J, K, 6))
    b = rng.uniform(0.0, 2.0 * np.pi, size=(J, K))
    A = rng.normal(size=(J, K, 3))
    phase = np.einsum("tjd,jkd->tjk", x, W) + b[None]
    return np.sqrt(2.0 / K) * np.einsum("tjk,jkc->tjc", np.cos(phase), A)


def tracker_error(cam: np.ndarray, surface_gap: np.ndarray, skeleton: Skeleton,
                  config: "SimulatorConfig", rng: np.random.Generator, fps: float,
                  axes: np.ndarray, scale: float) -> np.ndarray:
    """``(T, J, 3)`` the body-part classifier's pose error on joints it does see.

    Even unoccluded, Kinect v1's joint proposals miss: Shotton et al. (2011) report a mean
    average precision of only 0.73 for proposals within 0.1 m of the true joint on real data,
    worst for hands, elbows, knees and feet. The error is slow (it persists while the pose
    persists), with correlation time ``pose_error_tau`` for its random part.
    grows with what makes a pose hard for the classifier. A fraction ``pose_error_systematic`` of
    its variance is a deterministic function of the pose (:func:`pose_field`), the rest an AR(1)
    process per recording (clothing, background, the subject's shape). Its size grows with:

    - the joint lies close to another body part (``surface_gap`` below
      ``pose_error_near_distance``): the depth differences that label its pixels vanish;
    - its bone points at the camera (foreshortening): the limb is a blob whose joints are
      ambiguous along the ray;
    - it moves fast: structured-light depth breaks up on fast-moving edges and the tracker's
      per-frame proposals scatter.
    """
    T, J, _ = cam.shape
    base = np.array([getattr(config, f"pose_error_{_JITTER_GROUP[joint_kind(n)]}") for n in skeleton.joints])
    finite = np.isfinite(surface_gap)
    gap = np.where(finite, surface_gap, config.pose_error_near_distance)
    near = np.clip(1.0 - gap / config.pose_error_near_distance, 0.0, 1.0)
    parents = np.array(skeleton.parents)
    has_parent = parents >= 0
    bone = np.zeros_like(cam)
    bone[:, has_parent] = cam[:, has_parent] - cam[:, parents[has_parent]]
    ray = cam / np.maximum(np.linalg.norm(cam, axis=2, keepdims=True), 1e-9)
    cos = np.abs(np.einsum("tjc,tjc->tj", bone, ray)) / np.maximum(np.linalg.norm(bone, axis=2), 1e-9)
    limb = np.array([joint_kind(n) in ("Elbow", "Wrist", "Hand", "Knee", "Ankle", "Foot")
                     for n in skeleton.joints])
    foreshort = np.where(limb[None, :], np.clip((cos - 0.5) / 0.5, 0.0, 1.0), 0.0)
    speed = np.zeros((T, J))
    if T > 1:
        speed = np.linalg.norm(np.gradient(cam, axis=0), axis=2) * fps
    # Beyond a few m/s the limb is a smear either way; the cap keeps a 6 m/s kick from making
    # the foot's error unbounded.
    speed = np.minimum(speed, config.pose_error_speed_cap)
    sigma = base[None, :] * (1.0 + config.pose_error_near_gain * near
                             + config.pose_error_foreshort_gain * foreshort
                             + config.pose_error_speed_gain * speed)
    rho = config.pose_error_systematic
    shape = np.sqrt(rho) * pose_field(cam, axes, skeleton, scale, config) \
        + np.sqrt(1.0 - rho) * smooth_unit(rng, (T, J, 3), config.pose_error_tau * fps)
    return shape * sigma[..., None]


def lag(x: np.ndarray, tau_frames: float) -> np.ndarray:
    """First-order low-pass along axis 0 (starting settled on the first frame)."""
    if tau_frames <= 0 or x.shape[0] < 2:
        return x.copy()
    a = math.exp(-1.0 / tau_frames)
    out, _ = lfilter([1.0 - a], [1.0, -a], x, axis=0, zi=(a * x[0])[None, ...])
    return out


def contact_lost(surface_gap: np.ndarray, skeleton: Skeleton, config: "SimulatorConfig") -> np.ndarray:
    """``(T, J)`` limb joints pressed into another body part, which the tracker reports inferred.

    With no depth edge between a hand and the chest (or a knee and the other thigh), the
    classifier cannot separate their pixels, and the SDK falls back on inference for the limb
    joint.
    """
    limb = np.array([joint_kind(n) in ("Elbow", "Wrist", "Hand", "Knee", "Ankle", "Foot")
                     for n in skeleton.joints])
    return limb[None, :] & np.isfinite(surface_gap) & (surface_gap < config.contact_inferred_gap)


def floor_lost(near_floor: np.ndarray, cam: np.ndarray, skeleton: Skeleton, config: "SimulatorConfig",
               rng: np.random.Generator, fps: float) -> np.ndarray:
    """``(T, J)`` feet (and, half as often, ankles) the tracker loses in the floor.

    Kinect v1 removes the floor plane before classifying pixels, and a foot on the floor loses
    most of its pixels with it, more so far from the sensor where the foot covers few pixels; such
    feet are reported inferred. Episodes come from thresholding a slow AR(1) process, so the foot
    is lost for stretches rather than single frames; the chance is ``floor_lost_fraction`` on
    the floor at depth ``floor_lost_depth`` and scales with depth squared.
    """
    T, J = near_floor.shape
    weight = np.array([1.0 if joint_kind(n) == "Foot" else 0.5 if joint_kind(n) == "Ankle" else 0.0
                       for n in skeleton.joints])
    depth = np.maximum(cam[..., 2], 0.0) / config.floor_lost_depth
    p = np.clip(config.floor_lost_fraction * weight[None, :] * near_floor * depth ** 2, 0.0, 1.0)
    u = unit_ar1(rng, (T, J), config.floor_lost_tau * fps)
    return ndtr(u) < p


def low_confidence(skeleton: Skeleton, n_frames: int, config: "SimulatorConfig",
                   rng: np.random.Generator, fps: float) -> np.ndarray:
    """``(T, J)`` joints the tracker sees but reports with low confidence (state inferred).

    Besides occlusion, a real tracker's per-joint confidence dips below its threshold for
    stretches on joints it sees: the hips and hip centre, whose pixels lie inside the pelvis
    silhouette with no depth edge, and the hands, which cover few pixels. Such joints keep their
    measured position but are reported inferred. Episodes come from thresholding a slow AR(1)
    process with correlation time ``low_confidence_tau``, at the per-kind fraction of
    ``config.low_confidence``.
    """
    table = dict(config.low_confidence)
    p = np.array([table.get(joint_kind(n), 0.0) for n in skeleton.joints])
    if not np.any(p > 0):
        return np.zeros((n_frames, skeleton.n_joints), dtype=bool)
    u = unit_ar1(rng, (n_frames, skeleton.n_joints), config.low_confidence_tau * fps)
    return ndtr(u) < p[None, :]


def near_floor_weight(height: np.ndarray, skeleton: Skeleton, config: "SimulatorConfig") -> np.ndarray:
    """``(T, J)`` in [0, 1]: how deep an ankle or foot joint is in the floor band (1 on the floor)."""
    is_foot = np.array([joint_kind(n) in ("Ankle", "Foot") for n in skeleton.joints])
    w = np.clip(1.0 - height / config.floor_band, 0.0, 1.0)
    return np.where(is_foot[None, :], w, 0.0)


# ---------------------------------------------------------------- occlusion behaviour

def remove_blips(mask: np.ndarray, min_frames: int) -> np.ndarray:
    """Drop runs of True shorter than ``min_frames`` along axis 0 (the tracker's hysteresis:
    a joint grazed for a single frame keeps its tracked state)."""
    if min_frames <= 1 or mask.shape[0] == 0:
        return mask.copy()
    out = mask.copy()
    T = mask.shape[0]
    # Run lengths forward and backward; a True frame survives if its run is long enough.
    fwd = np.zeros(mask.shape, dtype=np.int64)
    bwd = np.zeros(mask.shape, dtype=np.int64)
    run = np.zeros(mask.shape[1:], dtype=np.int64)
    for t in range(T):
        run = np.where(mask[t], run + 1, 0)
        fwd[t] = run
    run[...] = 0
    for t in range(T - 1, -1, -1):
        run = np.where(mask[t], run + 1, 0)
        bwd[t] = run
    out &= (fwd + bwd - 1) >= min_frames
    return out


def rest_pose(cam: np.ndarray, axes: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """``(T, J, 3)`` each limb joint as if its limb hung straight down from its shoulder or hip.

    The pose prior's "default" for a limb it cannot see: Kinect v1's inferred arms and legs are
    pulled toward a neutral standing pose. Bone lengths are this frame's; the arm hangs slightly
    outward (arms rest beside the thighs, not inside them). Torso and head joints are unchanged.
    """
    out = cam.copy()
    down = -axes[:, 1]
    right = axes[:, 0]
    side = side_sign(skeleton)
    for root_kind, chain in (("Shoulder", ("Elbow", "Wrist", "Hand")), ("Hip", ("Knee", "Ankle", "Foot"))):
        for s_name in ("Left", "Right"):
            prev = skeleton.index(root_kind + s_name)
            sign = side[prev]
            direction = down + (0.15 * sign * right if root_kind == "Shoulder" else 0.0)
            direction = direction / np.linalg.norm(direction, axis=1, keepdims=True)
            pos = cam[:, prev]
            for kind in chain:
                j = skeleton.index(kind + s_name)
                length = np.linalg.norm(cam[:, j] - cam[:, prev], axis=1, keepdims=True)
                if kind == "Foot":
                    # The foot points forward from the ankle, not down.
                    pos = pos + length * axes[:, 2]
                else:
                    pos = pos + length * direction
                out[:, j] = pos
                prev = j
    return out


def hidden_targets(gt: np.ndarray, base: np.ndarray, offset: np.ndarray, rest: np.ndarray,
                   occluded: np.ndarray, vis: Visibility, out_of_view: np.ndarray, clamped: np.ndarray,
                   lost_in_floor: np.ndarray, up_cam: np.ndarray, config: "SimulatorConfig",
                   rng: np.random.Generator, fps: float) -> np.ndarray:
    """``(T, J, 3)`` where the tracker would put each joint if it had to guess it this frame.

    An occluded joint's pixels show the occluder, so its depth comes out near the occluder's
    front surface (the measured depth along the joint's ray) and its position is dragged toward
    the occluding limb, and the pose prior drags it toward a neutral pose (``rest``: the limb
    hanging down) (``occluded`` is ``vis.occluded`` with one-frame blips removed, so the
    ray-casting geometry is defined wherever it is set). A joint outside the picture is put at
    the image border; a foot lost in the floor at the bottom of what remains of the leg, raised by
    ``floor_lost_lift``. The guess also carries a slow error of its own, larger than the jitter
    (the pose prior's uncertainty).
    """
    dist = np.linalg.norm(gt, axis=2, keepdims=True)
    unit = gt / np.maximum(dist, 1e-9)
    surface = unit * np.nan_to_num(vis.hit_depth, nan=0.0)[..., None]
    occ_point = np.nan_to_num(vis.occluder_point, nan=0.0)
    pulled = (base + offset + config.inferred_pull_surface * (surface - gt)
              + config.inferred_pull_limb * (occ_point - gt) + config.inferred_pull_rest * (rest - gt))
    target = base + offset
    target = np.where(lost_in_floor[..., None], target + config.floor_lost_lift * up_cam, target)
    target = np.where(occluded[..., None], pulled, target)
    target = np.where(out_of_view[..., None], clamped + offset, target)
    noise = smooth_unit(rng, gt.shape, config.inferred_noise_tau * fps) * config.inferred_noise_sd
    return target + noise


def track_hidden(measured: np.ndarray, hidden: np.ndarray, target: np.ndarray,
                 config: "SimulatorConfig", rng: np.random.Generator,
                 fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Run the tracker's per-joint state through the clip: ``(reported (T, J, 3), states (T, J))``.

    Visible joints report their measurement (tracked). A hidden joint is inferred: its report
    lags toward the guess (a first-order low-pass with time constant ``inferred_tau``, starting
    from the last report); after ``not_tracked_after`` seconds hidden it is not tracked and its
    report freezes, drifting slowly. When it reappears the report converges back to the
    measurement within ``recover_tau`` instead of snapping.
    """
    T, J, _ = measured.shape
    dt = 1.0 / fps
    alpha = 1.0 - math.exp(-dt / config.inferred_tau)
    decay = math.exp(-dt / config.recover_tau)
    limit = config.not_tracked_after * fps
    drift = rng.standard_normal((T, J, 3)) * (config.not_tracked_drift * math.sqrt(dt))
    reported = np.empty_like(measured)
    states = np.empty((T, J), dtype=np.uint8)
    prev = measured[0].copy()
    offset = np.zeros((J, 3))
    run = np.zeros(J)
    was_hidden = np.zeros(J, dtype=bool)
    for t in range(T):
        h = hidden[t]
        run = np.where(h, run + 1.0, 0.0)
        inferred = h & (run <= limit)
        lost = h & ~inferred
        back = ~h & was_hidden
        offset = np.where(back[:, None], prev - measured[t], offset) * decay
        rep = measured[t] + offset
        rep = np.where(inferred[:, None], prev + alpha * (target[t] - prev), rep)
        rep = np.where(lost[:, None], prev + drift[t], rep)
        reported[t] = rep
        states[t] = np.where(lost, NOT_TRACKED, np.where(inferred, INFERRED, TRACKED))
        prev = rep
        was_hidden = h
    return reported, states


# ---------------------------------------------------------------- tracker glitches

def _pairs(skeleton: Skeleton, kinds: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    left = [skeleton.index(k + "Left") for k in kinds]
    right = [skeleton.index(k + "Right") for k in kinds]
    return np.array(left), np.array(right)


def swap_mask(gt: np.ndarray, skeleton: Skeleton, config: "SimulatorConfig", scale: float,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(T,)`` masks of frames whose arms, resp. legs, the tracker labels the wrong way round.

    When two limbs cross close together in the image, the per-pixel left/right labels can flip
    for a few frames (a well-known Kinect v1 failure in crossed-arm poses). A swap starts with
    probability ``swap_probability_*`` at each frame where the wrists (ankles) come within
    ``swap_distance`` of each other in the image with their left/right order reversed relative
    to the shoulders (hips), and lasts ``swap_min_frames``-``swap_max_frames`` frames.
    """
    T = gt.shape[0]
    masks = []
    probes = (("Wrist", "Shoulder", config.swap_probability_arms),
              ("Ankle", "Hip", config.swap_probability_legs))
    for limb, anchor, p in probes:
        li, ri = skeleton.index(limb + "Left"), skeleton.index(limb + "Right")
        la, ra = skeleton.index(anchor + "Left"), skeleton.index(anchor + "Right")
        z = np.maximum(gt[:, [li, ri], 2].mean(axis=1), 1e-3)
        img = gt[:, :, :2] / np.maximum(gt[:, :, 2:3], 1e-3)   # normalised image coordinates
        gap = np.linalg.norm(img[:, li] - img[:, ri], axis=1) * z  # metres at the limbs' depth
        crossed = np.sign(gt[:, li, 0] - gt[:, ri, 0]) != np.sign(gt[:, la, 0] - gt[:, ra, 0])
        trigger = crossed & (gap < config.swap_distance * scale)
        onset = trigger & ~np.concatenate([[False], trigger[:-1]])
        draws = rng.random(T)
        lengths = rng.integers(config.swap_min_frames, config.swap_max_frames + 1, size=(T,))
        mask = np.zeros(T, dtype=bool)
        for t in np.flatnonzero(onset & (draws < p)):
            mask[t:t + lengths[t]] = True
        masks.append(mask)
    return masks[0], masks[1]


def facing_away(gt: np.ndarray, skeleton: Skeleton, up_cam: np.ndarray, config: "SimulatorConfig",
                fps: float) -> np.ndarray:
    """``(T,)`` frames where the subject has turned its back to the sensor.

    Kinect v1 assumes a user who faces it; seen from behind, it reports a mirrored skeleton
    (left and right exchanged) with tracked states. The body's heading is taken from the hips
    and the shoulders together (a kick that swings the pelvis alone does not turn the body), and
    it must stay beyond ``facing_away_deg`` for ``facing_away_min`` seconds before the tracker
    flips.
    """
    hip_l, hip_r = skeleton.hip_left, skeleton.hip_right
    sh_l, sh_r = skeleton.index("ShoulderLeft"), skeleton.index("ShoulderRight")
    left = (gt[:, hip_l] - gt[:, hip_r]) + (gt[:, sh_l] - gt[:, sh_r])
    front = np.cross(left, up_cam)
    to_cam = -gt[:, skeleton.root]
    front -= np.outer(front @ up_cam, up_cam)
    to_cam = to_cam - np.outer(to_cam @ up_cam, up_cam)
    cosang = np.einsum("tc,tc->t", front, to_cam) / np.maximum(
        np.linalg.norm(front, axis=1) * np.linalg.norm(to_cam, axis=1), 1e-9)
    away = cosang < math.cos(math.radians(config.facing_away_deg))
    return remove_blips(away, max(1, int(round(config.facing_away_min * fps))))


def apply_swaps(pos: np.ndarray, states: np.ndarray, skeleton: Skeleton, arms: np.ndarray,
                legs: np.ndarray, mirrored: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exchange left and right reports on the masked frames (positions and states together)."""
    pos, states = pos.copy(), states.copy()
    groups = ((arms, ("Elbow", "Wrist", "Hand")), (legs, ("Knee", "Ankle", "Foot")),
              (mirrored, ("Shoulder", "Elbow", "Wrist", "Hand", "Hip", "Knee", "Ankle", "Foot")))
    for mask, kinds in groups:
        if not mask.any():
            continue
        li, ri = _pairs(skeleton, kinds)
        rows = np.flatnonzero(mask)[:, None]
        pos[rows, li], pos[rows, ri] = pos[rows, ri], pos[rows, li]
        states[rows, li], states[rows, ri] = states[rows, ri], states[rows, li]
    return pos, states


def twitches(states: np.ndarray, config: "SimulatorConfig", rng: np.random.Generator,
             fps: float) -> np.ndarray:
    """``(T, J, 3)`` rare jumps: a joint leaps ``twitch_min``-``twitch_max`` metres for 1-3 frames.

    Single-frame misclassifications of a body part's pixels move its joint estimate abruptly;
    they are more frequent for joints the tracker is already unsure of (inferred).
    """
    T, J = states.shape
    rate = config.twitch_rate * np.where(states == INFERRED, config.twitch_inferred_gain, 1.0)
    events = rng.random((T, J)) < rate / fps
    size = rng.uniform(config.twitch_min, config.twitch_max, (T, J))
    direction = rng.standard_normal((T, J, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=2, keepdims=True), 1e-9)
    length = rng.integers(1, config.twitch_max_frames + 1, (T, J))
    out = np.zeros((T, J, 3))
    for t, j in np.argwhere(events):
        out[t:t + length[t, j], j] += size[t, j] * direction[t, j]
    return out


def dropped_frames(n_frames: int, config: "SimulatorConfig", rng: np.random.Generator) -> np.ndarray:
    """``(T,)`` True for frames the sensor never delivered (USB bandwidth, host load).

    A drop starts with probability ``drop_probability`` per frame and lasts a geometric number of
    frames with mean ``drop_burst_mean``; the first and last frames are always kept.
    """
    starts = rng.random(n_frames) < config.drop_probability
    p = 1.0 / max(config.drop_burst_mean, 1.0)
    lengths = rng.geometric(p, n_frames)
    drop = np.zeros(n_frames, dtype=bool)
    for t in np.flatnonzero(starts):
        drop[t:t + lengths[t]] = True
    drop[0] = False
    drop[-1] = False
    return drop
