"""Reconstruction methods by name (the ``--method`` of ``reconstruct`` and ``evaluate``)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .errors import KinectReconError
from .model import Model
from .sequence import Sequence

METHODS = ("gp", "raw")

MethodFn = Callable[[Sequence], np.ndarray]


def make_method(name: str, model: Model, engine: str = "reference", **options) -> MethodFn:
    """A function sequence -> reconstructed positions (T, J, 3) for the method ``name``."""
    if name == "raw":
        return lambda seq: seq.positions.copy()
    if name == "gp":
        if engine != "reference":
            raise KinectReconError(f"unknown engine {engine!r} (available: reference)")
        from .reference.reconstructor import Reconstructor

        def run(seq: Sequence) -> np.ndarray:
            return Reconstructor(model, **options).run(seq.positions, seq.states, seq.time)
        return run
    raise KinectReconError(f"unknown method {name!r} (available: {', '.join(METHODS)})")
