"""Small synthetic paired data for fast tests (SIMULATED: not the project's simulator, just a
moving stick figure with a pose-dependent sensor bias and noise)."""

from __future__ import annotations

import numpy as np

from kinect_recon.io import Pair
from kinect_recon.sequence import Sequence
from kinect_recon.skeletons import KINECT_V1

# A standing kinect_v1 figure facing the sensor (its left side at -x, FORMATS.md camera space),
# metres, root at the origin.
BASE = np.array([
    [0, 0, 0], [0, 0.25, 0], [0, 0.5, 0], [0, 0.68, 0],
    [-0.18, 0.45, 0], [-0.2, 0.18, 0], [-0.21, -0.06, 0], [-0.22, -0.14, 0],
    [0.18, 0.45, 0], [0.2, 0.18, 0], [0.21, -0.06, 0], [0.22, -0.14, 0],
    [-0.09, -0.05, 0], [-0.1, -0.48, 0], [-0.1, -0.9, 0], [-0.1, -0.95, -0.1],
    [0.09, -0.05, 0], [0.1, -0.48, 0], [0.1, -0.9, 0], [0.1, -0.95, -0.1],
], dtype=float)


def synthetic_pair(name: str, seed: int, frames: int = 150, distance: float = 2.5) -> Pair:
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 30.0
    phase = rng.uniform(0, 2 * np.pi, size=4)
    speed = rng.uniform(0.5, 1.5, size=4)
    truth = np.repeat(BASE[None], frames, axis=0)
    # Arms swing forward/up, legs a little; amplitudes in metres.
    for k, (joints, amp) in enumerate((((5, 6, 7), 0.25), ((9, 10, 11), 0.25), ((13, 14, 15), 0.08),
                                        ((17, 18, 19), 0.08))):
        s = np.sin(2 * np.pi * speed[k] * t / 2 + phase[k])
        for depth, j in enumerate(joints, start=1):
            truth[:, j, 2] -= amp * depth / len(joints) * (1 + s)
            truth[:, j, 1] += 0.5 * amp * depth / len(joints) * (1 + s)
    truth += np.array([0.0, 0.9, distance])
    # Sensor: a bias that depends on the posture (hands pulled toward the body when raised),
    # a constant per-joint bias, and white noise.
    const = rng.normal(scale=0.02, size=(20, 3))
    height = truth[:, :, 1:2] - truth[:, :1, 1:2]
    kinect = truth + const + 0.05 * np.tanh(height) * np.array([0.0, -1.0, 0.5]) \
        + rng.normal(scale=0.005, size=truth.shape)
    states = np.full((frames, 20), 2, np.uint8)
    states[rng.random((frames, 20)) < 0.05] = 1
    return Pair(name, Sequence(t, kinect, states, KINECT_V1),
                Sequence(t, truth, np.full((frames, 20), 2, np.uint8), KINECT_V1))
