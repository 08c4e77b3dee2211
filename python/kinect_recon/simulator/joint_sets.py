"""The simulator's kinect_v1 joints as the other joint sets: ``kinect_v2`` and ``nite2``.

The simulator models the body, the camera and the tracker on the 20 kinect_v1 joints. A Kinect v2
or NiTE2 stream is made from them by the same fixed rule for the SIMULATED sensor and for the
ground truth, so that a pair stays a pair:

- ``nite2``: the 15 NiTE2 joints are the kinect_v1 joints that ``capture.openni`` maps them onto
  (Neck = ShoulderCenter, Torso = Spine, NiTE's foot joint at the ankle); states carried over.
- ``kinect_v2``: SpineBase = HipCenter, SpineMid = Spine, SpineShoulder = ShoulderCenter, the
  limbs and head as named; three kinds of joint kinect_v1 lacks are placed by rule, with lengths
  *measured* on the REAL KERAAL Kinect v2 streams (medians over all frames): Neck 0.063 m above
  SpineShoulder toward the head (Neck-Head 0.141 m), HandTip 0.078 m beyond the hand along the
  wrist-hand axis, Thumb 0.095 m from the wrist, between the hand axis and the body's forward
  axis. The sensor's hand tips and thumbs flicker far more than its other joints (REAL KERAAL:
  median acceleration 26-55 m/s^2 against 17-21 at the wrists), so the SIMULATED ones get an
  extra white shake of ``hand_tip_jitter`` / ``thumb_jitter`` (per axis).
"""

from __future__ import annotations

import numpy as np

from ..sequence import Sequence
from ..skeletons import KINECT_V1, get_skeleton

NECK_ABOVE_SPINE_SHOULDER_M = 0.063
HAND_TIP_BEYOND_HAND_M = 0.078
THUMB_FROM_WRIST_M = 0.095
#: Weight of the body's forward axis against the hand axis in the thumb's direction.
THUMB_FORWARD_WEIGHT = 0.6

_V2_FROM_V1 = {"SpineBase": "HipCenter", "SpineMid": "Spine", "SpineShoulder": "ShoulderCenter"}


def _nite2_from_v1() -> dict[str, str]:
    from ..skeletons import NITE2_OF_V1
    return {nite: v1 for v1, nite in NITE2_OF_V1.items()}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def v1_positions_as(name: str, pos: np.ndarray, states: np.ndarray,
                    rng: np.random.Generator | None = None, hand_tip_jitter: float = 0.0,
                    thumb_jitter: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """kinect_v1 ``(T, 20, 3)`` positions and ``(T, 20)`` states as joint set ``name``.

    ``rng`` with the jitters adds the hand tips' and thumbs' extra shake (the SIMULATED sensor);
    without it the rule is exact (the ground truth).
    """
    if name == "kinect_v1":
        return pos.copy(), states.copy()
    skel = get_skeleton(name)
    v1 = KINECT_V1.index
    T = pos.shape[0]
    out = np.zeros((T, skel.n_joints, 3))
    st = np.zeros((T, skel.n_joints), dtype=np.uint8)
    if name == "nite2":
        for j, joint in enumerate(skel.joints):
            src = v1(_nite2_from_v1()[joint])
            out[:, j], st[:, j] = pos[:, src], states[:, src]
        return out, st
    for j, joint in enumerate(skel.joints):
        src_name = _V2_FROM_V1.get(joint, joint)
        if src_name in KINECT_V1.joints:
            out[:, j], st[:, j] = pos[:, v1(src_name)], states[:, v1(src_name)]
    sc, head = v1("ShoulderCenter"), v1("Head")
    out[:, skel.index("Neck")] = pos[:, sc] + NECK_ABOVE_SPINE_SHOULDER_M * _unit(pos[:, head] - pos[:, sc])
    st[:, skel.index("Neck")] = np.minimum(states[:, sc], states[:, head])
    # The body's forward axis: up (hip centre to shoulder centre) x right (left to right hip).
    up = _unit(pos[:, sc] - pos[:, v1("HipCenter")])
    right = _unit(pos[:, v1("HipRight")] - pos[:, v1("HipLeft")])
    forward = _unit(np.cross(up, right))
    for side in ("Left", "Right"):
        wrist, hand = v1("Wrist" + side), v1("Hand" + side)
        axis = _unit(pos[:, hand] - pos[:, wrist])
        tip = pos[:, hand] + HAND_TIP_BEYOND_HAND_M * axis
        thumb = pos[:, wrist] + THUMB_FROM_WRIST_M * _unit(axis + THUMB_FORWARD_WEIGHT * forward)
        if rng is not None:
            tip = tip + hand_tip_jitter * rng.standard_normal(tip.shape)
            thumb = thumb + thumb_jitter * rng.standard_normal(thumb.shape)
        out[:, skel.index("HandTip" + side)] = tip
        out[:, skel.index("Thumb" + side)] = thumb
        state = np.minimum(states[:, wrist], states[:, hand])
        st[:, skel.index("HandTip" + side)] = state
        st[:, skel.index("Thumb" + side)] = state
    return out, st


def v1_as(name: str, seq: Sequence, rng: np.random.Generator | None = None,
          hand_tip_jitter: float = 0.0, thumb_jitter: float = 0.0) -> Sequence:
    """A kinect_v1 :class:`Sequence` as joint set ``name`` (see :func:`v1_positions_as`)."""
    if name == "kinect_v1":
        return seq
    pos, st = v1_positions_as(name, seq.positions, seq.states, rng, hand_tip_jitter, thumb_jitter)
    return Sequence(seq.time.copy(), pos, st, get_skeleton(name))
