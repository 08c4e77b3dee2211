"""The floor every learned correction must beat: ``mean-offset``, a constant per-joint offset.

The per-joint mean of the training offsets ``(mocap - kinect) / s`` in the body frame (what the
GPs are trained on; ``model.extras["mean-offset/offset"]``, or the GPs' prior means for a model
trained before it was stored), scaled by the user's size and added to the sensor's joint in the
body frame, with the gp method's normalisation (:func:`~.learned.normalise_sequence`: causal
user size, body frame, lost joints imputed). Joints without ground truth get no offset.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ...method.model import Model
from ...sequence import Sequence
from ...method.normalise import normalise_sequence

KEY = "mean-offset/offset"


def mean_offsets(model: Model) -> np.ndarray:
    """(J, 3) the model's per-joint mean training offset (in units of the reference size)."""
    if KEY in model.extras:
        return np.asarray(model.extras[KEY], dtype=np.float64)
    J = model.skeleton.n_joints
    return np.array([gp.prior if gp is not None else np.zeros(3) for gp in model.gps]).reshape(J, 3)


def make_mean_offset(model: Model) -> Callable[[Sequence], np.ndarray]:
    offset = mean_offsets(model)

    def run(seq: Sequence) -> np.ndarray:
        n = normalise_sequence(seq, model)
        local = n.local + n.scale[:, None, None] * offset[None]
        return n.to_camera(local, seq.positions)
    return run
