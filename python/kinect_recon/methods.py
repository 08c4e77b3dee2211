"""Reconstruction methods by name (the ``--method`` of ``reconstruct`` and ``evaluate``)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .errors import KinectReconError
from .model import Model
from .sequence import Sequence

METHODS = ("gp", "raw")

MethodFn = Callable[[Sequence], np.ndarray]


ENGINES = ("rust", "reference")


def make_method(name: str, model: Model, engine: str = "rust", **options) -> MethodFn:
    """A function sequence -> reconstructed positions (T, J, 3) for the method ``name``."""
    if name == "raw":
        return lambda seq: seq.positions.copy()
    if name == "gp":
        if engine not in ENGINES:
            raise KinectReconError(f"unknown engine {engine!r} (available: {', '.join(ENGINES)})")
        if engine == "rust":
            from .engine import Reconstructor
        else:
            from .reference.reconstructor import Reconstructor  # type: ignore[assignment]

        def run(seq: Sequence) -> np.ndarray:
            return Reconstructor(model, **options).run(seq.positions, seq.states, seq.time)
        return run
    raise KinectReconError(f"unknown method {name!r} (available: {', '.join(METHODS)})")
