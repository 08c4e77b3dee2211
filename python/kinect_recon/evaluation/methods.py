"""Reconstruction methods by name (the ``--method`` of ``reconstruct`` and ``evaluate``)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import KinectReconError
from ..method.model import Model
from ..sequence import Sequence

METHODS = ("gp", "raw", "mean-offset", "holt", "one-euro", "kalman", "shen-rf", "shum-knn")
FILTER_METHODS = ("holt", "one-euro", "kalman")
LEARNED_METHODS = ("shen-rf", "shum-knn")   # need a model trained with --baselines

MethodFn = Callable[[Sequence], np.ndarray]


ENGINES = ("rust", "reference")


def filter_settings(name: str, model: Model, **options) -> dict:
    """The settings of filter ``name``: tuned ones from ``model.extras_meta["filters"][name]``
    where the model has them, overridden by ``options``; the filter's defaults otherwise."""
    tuned = model.extras_meta.get("filters", {}) if isinstance(model.extras_meta, dict) else {}
    settings = dict(tuned.get(name, {}) if isinstance(tuned, dict) else {})
    settings.update(options)
    return settings


def make_method(name: str, model: Model, engine: str = "rust", **options) -> MethodFn:
    """A function sequence -> reconstructed positions (T, J, 3) for the method ``name``.

    ``options`` go to the gp reconstructor, or for a filter baseline override its settings (for
    ``shum-knn``: ``k``, ``obs_sd``, ``smoothing``). ``shen-rf`` and ``shum-knn`` need a model
    trained with ``--baselines``.
    """
    if name in FILTER_METHODS:
        from .baselines.filters import make_filter
        filt = make_filter(name, filter_settings(name, model, **options))   # validates up front

        def run_filter(seq: Sequence) -> np.ndarray:
            return filt.run(seq.positions, seq.states, seq.time)
        return run_filter
    if name == "raw":
        return lambda seq: seq.positions.copy()
    if name == "mean-offset":
        from .baselines.mean_offset import make_mean_offset
        if options:
            raise KinectReconError(f"mean-offset takes no options, got {', '.join(sorted(options))}")
        return make_mean_offset(model)
    if name == "shen-rf":
        from .baselines.shen_rf import make_shen_rf
        if options:
            raise KinectReconError(f"shen-rf takes no options, got {', '.join(sorted(options))}")
        return make_shen_rf(model)
    if name == "shum-knn":
        from .baselines.shum_knn import make_shum_knn
        return make_shum_knn(model, **options)
    if name == "gp":
        if engine not in ENGINES:
            raise KinectReconError(f"unknown engine {engine!r} (available: {', '.join(ENGINES)})")
        from ..method.engine import reconstruct_recording
        return lambda seq: reconstruct_recording(model, seq, engine=engine, **options)
    raise KinectReconError(f"unknown method {name!r} (available: {', '.join(METHODS)})")
