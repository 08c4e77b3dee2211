"""Per-joint reliability in [0, 1] from three measures (after Shum et al. 2013, section 4.3 of
the paper). 1 means "trust the sensor": the energy's ``E_R`` term pulls the joint's offset to zero
with a strength of ``r**2``; 0 means the sensor says nothing and the GP and the motion prior decide.

Formulas (all positions in metres, camera space, raw sensor values):

- behaviour ``r_b``: jitter reverses the motion from frame to frame, real motion rarely does.
  With displacements ``d1 = x_t - x_{t-1}`` and ``d0 = x_{t-1} - x_{t-2}``,
  ``c = cos(d1, d0)`` and ``w = clip((min(|d0|, |d1|) - dz) / dz, 0, 1)`` (a dead zone ``dz``:
  below it the motion is too small for its direction to mean anything),
  ``r_b = 1 - w * (1 - c) / 2``: 1 for straight motion, 0 for a full reversal of a large motion.
- kinematics ``r_k``: a tracked bone keeps its length. With ``e`` the largest relative change
  ``|l - L| / L`` over the bones at the joint (to its parent and to its children; ``L`` the
  user's length), ``r_k = exp(-(e / tol)^2 / 2)``.
- tracking ``r_s``: 1 for tracked, ``inferred`` (default 0.3) for inferred, 0 for not tracked.

Combination: ``product`` (default, ``r_b * r_k * r_s``) or ``min``; configurable.
"""

from __future__ import annotations

import numpy as np

from ..options import ReliabilityConfig
from ..sequence import INFERRED, TRACKED
from ..skeletons import Skeleton

def behaviour(x_t: np.ndarray, x_t1: np.ndarray | None, x_t2: np.ndarray | None,
              dead_zone: float) -> np.ndarray:
    """``r_b`` per joint from three consecutive raw postures (J,3); 1 without enough history."""
    J = x_t.shape[0]
    if x_t1 is None or x_t2 is None:
        return np.ones(J)
    d1, d0 = x_t - x_t1, x_t1 - x_t2
    n1, n0 = np.linalg.norm(d1, axis=1), np.linalg.norm(d0, axis=1)
    denom = n1 * n0
    c = np.where(denom > 0, (d1 * d0).sum(1) / np.where(denom > 0, denom, 1.0), 1.0)
    w = np.clip((np.minimum(n0, n1) - dead_zone) / dead_zone, 0.0, 1.0)
    return 1.0 - w * (1.0 - c) / 2.0


def kinematics(x_t: np.ndarray, skeleton: Skeleton, user_lengths: np.ndarray,
               length_tol: float) -> np.ndarray:
    """``r_k`` per joint: Gaussian in the largest relative length change of its bones."""
    J = skeleton.n_joints
    rel = np.zeros(J)  # relative change of the bone from each joint to its parent
    for p, c in skeleton.bones:
        L = user_lengths[c]
        if L > 1e-6:
            rel[c] = abs(float(np.linalg.norm(x_t[c] - x_t[p])) - L) / L
    worst = rel.copy()
    for p, c in skeleton.bones:
        worst[p] = max(worst[p], rel[c])
    return np.exp(-0.5 * (worst / length_tol) ** 2)


def tracking(states: np.ndarray, inferred: float) -> np.ndarray:
    """``r_s`` per joint from the tracking states."""
    return np.where(states == TRACKED, 1.0, np.where(states == INFERRED, inferred, 0.0))


def reliability(x_t: np.ndarray, states: np.ndarray, x_t1: np.ndarray | None,
                x_t2: np.ndarray | None, skeleton: Skeleton, user_lengths: np.ndarray,
                config: ReliabilityConfig) -> np.ndarray:
    """The combined reliability (J,) in [0, 1]."""
    rb = behaviour(x_t, x_t1, x_t2, config.dead_zone)
    rk = kinematics(x_t, skeleton, user_lengths, config.length_tol)
    rs = tracking(states, config.inferred)
    if config.combine == "min":
        return np.minimum(np.minimum(rb, rk), rs)
    return rb * rk * rs
