"""How far a recording lies from a model's training data (the out-of-distribution signal).

Per frame: the mean over the joints with a GP of ``r = var_latent(x) / var_far``, each GP's
latent variance at this frame's input relative to its value far from every inducing input
(:meth:`~kinect_recon.reference.sparse_gp.SparseGPModel.relative_variance`): 0 on the training
data, 1 where the GP knows nothing. The input is the gp method's (:func:`~.baselines.learned.
normalise_sequence`: causal user size, body frame, lost joints imputed, retargeted). Frames
before the first body frame are NaN. An ensemble's (:attr:`Model.members`) is its first model's.

Measured (REAL KERAAL, Kinect v2, the offset study's splits): about 0.09 on a held-out repetition
of the trained exercises, 0.5-0.6 on an exercise training never saw. A recording whose median
frame is above :data:`WARN_LEVEL` is "mostly outside" the training data: :func:`warning` says so
in one line, naming the model and what to do.
"""

from __future__ import annotations

import numpy as np

from .model import Model
from ..sequence import Sequence

#: The median per-frame novelty above which a recording is mostly outside the training data.
WARN_LEVEL = 0.5


#: Frames the command-line warning looks at (evenly spread over a recording): a median needs no
#: more (the NumPy reference's normalisation costs about 0.6 ms a frame; the Rust core's, a few us).
WARN_FRAMES = 60


def novelty(model: Model, seq: Sequence, max_frames: int | None = None, engine: str = "rust") -> np.ndarray:
    """(T,) per-frame novelty of ``seq`` for ``model`` in [0, 1] (NaN without a body frame).

    ``max_frames``: look at every k-th frame only (at most that many; the result then has one
    value per frame looked at), for a quick estimate such as the warning's. ``engine``:
    ``"rust"`` (the Rust reconstructor's per-frame novelty, :attr:`kinect_recon.engine.
    Reconstructor.novelty`, a by-product of its GP predictions) or ``"reference"`` (NumPy)."""
    if max_frames is not None and seq.n_frames > max_frames:
        step = -(-seq.n_frames // max_frames)
        seq = Sequence(seq.time[::step].copy(), seq.positions[::step].copy(), seq.states[::step].copy(),
                       seq.skeleton)
    if engine == "rust":
        from .engine import Reconstructor
        out = np.full(seq.n_frames, np.nan)
        Reconstructor(model, skeleton_fit=False).run(seq.positions, seq.states, seq.time, novelty=out)
        return out
    if engine != "reference":
        raise ValueError(f"unknown engine {engine!r} (rust or reference)")
    from .normalise import normalise_sequence

    n = normalise_sequence(seq, model)
    T = seq.n_frames
    rs = []
    for j, gp in enumerate(model.gps):
        if gp is None:
            continue
        x = n.features[:, list(model.input_joints(j))].reshape(T, -1)
        _, latent = gp.predict(x)
        rs.append(gp.relative_variance(latent))
    if not rs:
        return np.full(T, np.nan)
    out = np.mean(rs, axis=0)
    out[~n.valid] = np.nan
    return out


def trained_on(model: Model) -> str:
    """A few words on what the model was trained on (from its summary)."""
    pairs = model.summary.get("pairs", []) if isinstance(model.summary, dict) else []
    if not pairs:
        return "unknown data"
    return f"{len(pairs)} recordings ({', '.join(pairs[:2])}{', ...' if len(pairs) > 2 else ''})"


def warning(model: Model, values: np.ndarray, what: str, model_name: str = "the model") -> str | None:
    """One line when ``values`` (per-frame novelty) say the input is mostly outside the
    training data, else None."""
    ok = np.isfinite(values)
    if not ok.any():
        return None
    # The median by sorting: np.median's first call imports numpy.ma (about 10 ms of a
    # single-file reconstruct).
    v = np.sort(values[ok])
    n = v.size
    med = float(v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2]))
    if med <= WARN_LEVEL:
        return None
    return (f"warning: {what} lies mostly outside the training data of {model_name} (median novelty "
            f"{med:.2f} > {WARN_LEVEL}; trained on {trained_on(model)}): the correction falls back toward "
            f"the mean offset there; for this sensor and these motions train a model on pairs from them "
            f"(kinect-recon train)")
