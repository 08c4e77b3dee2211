"""The fast path: :class:`Reconstructor` runs the paper's online method in the Rust core.

Same signature and results (to 1e-9 m, see ``tests/test_parity.py``) as the NumPy reference
:class:`kinect_recon.reference.reconstructor.Reconstructor`; the Rust object is built once from
the :class:`~kinect_recon.model.Model` and each :meth:`Reconstructor.step` costs microseconds,
with the GIL released while it runs.

A Reconstructor belongs to one thread at a time: calling it from a second thread while a call
is running raises ``RuntimeError``. Separate Reconstructors run concurrently; :func:`run_many`
runs many sequences in parallel.
"""

from __future__ import annotations

import math
import os
from typing import Any, Iterable, Iterator, Sequence as Seq

import numpy as np
import numpy.typing as npt

from .. import _gpcore
from ..errors import FormatError, ModelError
from .model import Model
from ..options import EnergyConfig
from ..reference.reconstructor import STATUS_NAMES, FrameInfo
from ..sequence import Sequence, real_array, state_array
from .skeleton_fit import OutputFit
from ..skeletons import Skeleton

__all__ = ["Reconstructor", "reconstruct_recording", "run_many"]


def _shoulders(skeleton: Skeleton) -> tuple[int, int] | None:
    """The (left, right) pair the body frame falls back to: the reference's mirrored children
    of ``spine_top`` (see :func:`kinect_recon.reference.normalize.body_frame`)."""
    kids = [c for c in skeleton.children[skeleton.spine_top] if skeleton.mirror[c] != c]
    if len(kids) != 2:
        return None
    left = kids[0] if "Left" in skeleton.joints[kids[0]] else kids[1]
    return left, skeleton.mirror[left]


def _gp(gp: Any) -> _gpcore.SparseGP | None:
    if gp is None:
        return None
    c = np.ascontiguousarray
    return _gpcore.SparseGP(gp.t0, gp.t1, gp.t2, gp.beta, c(gp.Z, dtype=np.float64),
                            c(gp.alpha, dtype=np.float64), c(gp.W, dtype=np.float64),
                            c(gp.prior, dtype=np.float64), c(gp.input_scale, dtype=np.float64),
                            gp.shrink, gp.gate_reach, gp.knee)


def build_core(model: Model, config: EnergyConfig) -> _gpcore.RustReconstructor:
    """The Rust reconstructor of ``model`` with the energy options ``config``."""
    sk = model.skeleton
    rel = config.reliability
    f64 = np.float64
    return _gpcore.RustReconstructor(
        parents=list(sk.parents), inputs=[list(model.input_joints(j)) for j in range(sk.n_joints)],
        root=sk.root,
        hip_left=sk.hip_left, hip_right=sk.hip_right, spine_top=sk.spine_top,
        shoulders=_shoulders(sk),
        ref_lengths=np.ascontiguousarray(model.ref_lengths, dtype=f64),
        ref_pose=np.ascontiguousarray(model.ref_pose, dtype=f64),
        gps=[_gp(gp) for gp in model.gps],
        var_temporal=np.ascontiguousarray(model.var_temporal, dtype=f64),
        var_offset=np.ascontiguousarray(model.var_offset, dtype=f64),
        up=model.up, w_spatial=config.w_spatial, w_temporal=config.w_temporal,
        w_reliability=config.w_reliability, w_continuity=config.w_continuity, w_bone=config.w_bone, form=config.form,
        paper_unit=config.paper_unit, solver=config.solver, coupled_inputs=config.coupled_inputs,
        gn_iterations=config.gn_iterations, gn_tol=config.gn_tol, bone_sd=config.bone_sd,
        max_gap=config.max_gap, teleport_speed=config.teleport_speed,
        teleport_min=config.teleport_min, frame_dt=config.frame_dt, scale_offsets=config.scale_offsets,
        dead_zone=rel.dead_zone, length_tol=rel.length_tol, inferred=rel.inferred,
        combine=rel.combine, absent=sorted(model.absent_indices),
        passthrough=sorted(model.passthrough_indices))


def _states(states: npt.ArrayLike) -> np.ndarray:
    """Tracking states as C-contiguous uint8; anything but 0, 1, 2 is a FormatError (uint8
    values above 2 are the core's to refuse, with the joint named)."""
    return state_array("states", states)


class Reconstructor:
    """Online reconstruction of one user's skeleton stream with a trained :class:`Model`.

    ``Reconstructor(model, **options)``: options override the model's energy settings (see
    :class:`kinect_recon.options.EnergyConfig`; reliability options may be given flat).
    ``skeleton_fit=True`` (or a model trained to use it) makes every output frame the user's
    constant-bone skeleton (:class:`kinect_recon.skeleton_fit.OutputFit`); :attr:`rotations`
    then gives the last frame's joint rotations. An ensemble (:attr:`Model.members`) runs one
    Rust reconstructor per model of :attr:`Model.ensemble`, all with these options, and outputs
    the mean of their reconstructions (before the skeleton fit); the diagnostics are the first's.
    """

    def __init__(self, model: Model, **options: Any) -> None:
        self.model = model
        self.skeleton = model.skeleton
        self.config = model.energy_with(**options)
        self._core = build_core(model, self.config)
        self._members = [build_core(m, self.config) for m in model.members]
        self._fit: OutputFit | None = OutputFit(model, self.config) if self.config.skeleton_fit else None

    @property
    def core(self) -> _gpcore.RustReconstructor:
        """The Rust object (for :func:`run_many` and diagnostics)."""
        return self._core

    def reset(self) -> None:
        """Forget the user: history, bone lengths, vertical estimate (and fitted skeleton)."""
        for core in (self._core, *self._members):
            core.reset()
        if self._fit is not None:
            self._fit.reset()

    @property
    def rotations(self) -> np.ndarray | None:
        """With the skeleton fit, the last frame's local joint rotations ``(J, 4)`` ``(w, x, y,
        z)`` (see :class:`kinect_recon.skeleton_fit.SkeletonFit`); else None."""
        return None if self._fit is None else self._fit.rotations.copy()

    @property
    def fitted_offsets(self) -> np.ndarray | None:
        """With the skeleton fit, the user's rest skeleton so far ``(J, 3)``; else None."""
        return None if self._fit is None else self._fit.fit.offsets

    @property
    def info(self) -> FrameInfo:
        """Diagnostics of the last frame (built on access; the hot path keeps them in Rust)."""
        c = self._core
        unanchored = c.passthrough or c.held
        return FrameInfo(reset=c.was_reset, teleport=c.teleported, held=c.held,
                         passthrough=c.passthrough, iterations=c.iterations, scale=c.scale,
                         reliability=None if unanchored else c.reliability)

    @property
    def last_status(self) -> str:
        """What happened to the last frame: ``"ok"``, ``"held"`` (nothing tracked: the previous
        output repeated) or ``"reset"`` (a long gap or another person: the state was dropped)."""
        return STATUS_NAMES[self._core.status]

    def user_lengths(self) -> np.ndarray:
        """The user's bone lengths so far (reference lengths where no bone was seen yet)."""
        return self._core.user_lengths()

    def step(self, positions: npt.ArrayLike, states: npt.ArrayLike, time: float,
             out: np.ndarray | None = None) -> np.ndarray:
        """Reconstruct one frame: positions (J,3) metres camera space, states (J,), time (s).

        With ``out`` (a writeable C-contiguous float64 (J,3) array, not ``positions``) the
        result is written there and no array is allocated.
        """
        J = self.skeleton.n_joints
        X = real_array("positions", positions)
        st = _states(states)
        if X.shape != (J, 3) or st.shape != (J,):
            raise FormatError(f"step expects positions ({J}, 3) and states ({J},) for "
                              f"{self.skeleton.name}, got {X.shape} and {st.shape}")
        try:
            M = self._core.step(X, st, float(time), out)
            if self._members:
                M = _mean_into(M, [core.step(X, st, float(time)) for core in self._members])
        except _gpcore.CoreValueError as exc:
            # The package's error for bad frame data, as the reference raises (a ValueError too).
            raise FormatError(str(exc)) from None
        return M if self._fit is None else self._fit.step(M, st, self._core.status)

    @property
    def novelty(self) -> float:
        """How far the last frame lies from the model's training data, in [0, 1]: the mean over
        the joints with a GP of its latent variance at the frame's input relative to far from
        every inducing input (:mod:`kinect_recon.novelty`); NaN for a frame without a body frame.
        An ensemble's is its first model's."""
        return self._core.novelty

    def run(self, positions: npt.ArrayLike, states: npt.ArrayLike, times: npt.ArrayLike,
            return_status: bool = False,
            novelty: np.ndarray | None = None) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Reconstruct a whole sequence (T,J,3) frame by frame, continuing the current state.

        With ``return_status`` also each frame's status code (T,) uint8: 0 ok, 1 held, 2 reset
        (see :attr:`last_status`). ``novelty``: a writeable C-contiguous (T,) float64 array that
        receives each frame's :attr:`novelty`.
        """
        positions, states = real_array("positions", positions), _states(states)
        times = real_array("times", times)
        T = positions.shape[0] if positions.ndim == 3 else -1
        if positions.ndim != 3 or states.shape[:1] != (T,) or times.shape != (T,):
            raise FormatError(f"run expects positions (T, J, 3), states (T, J), times (T,); got "
                              f"{positions.shape}, {states.shape}, {times.shape}")
        J = self.skeleton.n_joints
        if positions.shape[1:] != (J, 3) or states.shape != (T, J):
            raise FormatError(f"run expects positions ({T}, {J}, 3) and states ({T}, {J}) for "
                              f"{self.skeleton.name}, got {positions.shape} and {states.shape}")
        status = np.zeros(T, dtype=np.uint8) if return_status or self._fit is not None else None
        try:
            # real_array / _states above already gave C-contiguous float64 and uint8.
            out = self._core.run(positions, states, times, status, novelty)
            if self._members:
                out = _mean_into(out, [core.run(positions, states, times, None, None) for core in self._members])
        except _gpcore.CoreValueError as exc:
            raise FormatError(str(exc)) from None
        if self._fit is not None:
            assert status is not None
            self._fit.run(out, states, status)
        return (out, status) if return_status and status is not None else out


def reconstruct_recording(model: Model, seq: Sequence, engine: str = "rust",
                          reconstructor: Reconstructor | None = None, **options: Any) -> np.ndarray:
    """A whole recording from a fresh state: ``Reconstructor(model, **options).run``, except that
    with the skeleton fit (``skeleton_fit``, the model's or an option) the fit is offline, the
    rest skeleton from all of the user's frames (:func:`kinect_recon.skeleton_fit.fit_reconstruction`),
    so every frame has the same bones; streaming (:meth:`Reconstructor.step`, ``live``) fits
    online. What ``reconstruct``, ``evaluate`` and the batch commands give. ``engine``:
    ``"rust"`` or ``"reference"`` (the NumPy reconstructor and fit). ``reconstructor``: a Rust
    ``Reconstructor(model, skeleton_fit=False, **options)`` to reset and use instead of building
    one (a batch reuses one per thread: building it copies the model)."""
    if reconstructor is not None:
        if reconstructor.model is not model or reconstructor.config.skeleton_fit:
            raise ValueError("reconstructor must be Reconstructor(model, skeleton_fit=False) of this model")
        reconstructor.reset()
        rec: Any = reconstructor
    elif engine == "rust":
        rec = Reconstructor(model, **{**options, "skeleton_fit": False})
    else:
        from ..reference.reconstructor import Reconstructor as Reference
        rec = Reference(model, **{**options, "skeleton_fit": False})
    if not model.energy_with(**options).skeleton_fit:
        return np.asarray(rec.run(seq.positions, seq.states, seq.time))
    from .skeleton_fit import fit_reconstruction
    free, status = rec.run(seq.positions, seq.states, seq.time, return_status=True)
    return fit_reconstruction(model, free, status, engine=engine, states=seq.states,
                              share=model.energy_with(**options).fit_blend)


def run_many(model: Model, sequences: Seq[Sequence], threads: int = 0,
             **options: Any) -> list[np.ndarray]:
    """Reconstruct many sequences in parallel (``threads`` workers; 0: one per core), each from
    a fresh state, with the GIL released: :func:`reconstruct_recording` of each, in order
    (``Reconstructor(model, **options).run`` of each, without the skeleton fit)."""
    if model.energy_with(**options).skeleton_fit:
        # The fit is a per-user stage: each sequence on its own (the Rust parts release the GIL,
        # so the threads still run in parallel).
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(max_workers=threads or os.cpu_count() or 1) as pool:
            return list(pool.map(lambda s: reconstruct_recording(model, s, **options), sequences))
    rec = Reconstructor(model, **options)
    args = ([s.positions for s in sequences], [_states(s.states) for s in sequences], [s.time for s in sequences])
    try:
        return _mean_of_runs(_gpcore.run_many(core, *args, threads=threads) for core in (rec.core, *rec._members))
    except _gpcore.CoreValueError as exc:
        raise FormatError(str(exc)) from None


def run_many_settings(model: Model, sequences: Seq[Sequence], settings: Seq[dict[str, Any]],
                      threads: int = 0) -> list[list[np.ndarray]]:
    """:func:`run_many` of ``sequences`` with each of ``settings`` (option dicts, as
    ``run_many(model, sequences, **options)`` takes them): one list of reconstructions per
    setting, the same as :func:`run_many` of each gives, each sequence's body frames and GP
    predictions made once for all the settings that can share them (:func:`run_many_variants`)."""
    return run_many_variants([model] * len(settings), sequences, settings, threads)


#: What the settings reconstructed together must agree on (the part before the GP and the solve).
_SHARED_OPTIONS = ("max_gap", "teleport_speed", "teleport_min", "scale_offsets")


def run_many_variants(models: Seq[Model], sequences: Seq[Sequence], settings: Seq[dict[str, Any]],
                      threads: int = 0) -> list[list[np.ndarray]]:
    """:func:`run_many` of ``sequences`` with each model of ``models`` and its options of
    ``settings`` (paired): one list of reconstructions per variant, the same as :func:`run_many`
    of each gives. The models must be one model but for their GPs' fallbacks (``select.
    with_shrink`` / ``with_gates`` of it) and the joints they leave uncorrected. The variants
    that keep the GP inputs at the observation and share the part before the solve
    (``max_gap``, ``teleport_speed``, ``teleport_min``, ``scale_offsets``) with the first such
    variant are reconstructed together: each sequence's body frames and raw GP predictions are
    made once for all of them (most of the cost: the gates and the energy weights only change
    what follows). The others, and those with the skeleton fit, run one by one."""
    if len(models) != len(settings):
        raise ValueError(f"run_many_variants needs one option dict per model, got {len(models)} models "
                         f"and {len(settings)} option dicts")
    configs = [m.energy_with(**opts) for m, opts in zip(models, settings)]
    together = [k for k, c in enumerate(configs)
                if not c.skeleton_fit and not (c.solver == "gauss-newton" and c.coupled_inputs)]
    if together:
        first = configs[together[0]]
        together = [k for k in together if all(getattr(configs[k], a) == getattr(first, a) for a in _SHARED_OPTIONS)]
    out: list[list[np.ndarray] | None] = [None] * len(configs)
    if len(together) > 1:
        # The core predicts with the first variant's GPs: one whose fallbacks are all partial,
        # since a complete one (the pass-through's) may have its prior zeroed.
        together.sort(key=lambda k: any(gp is not None and math.isinf(gp.shrink)
                                        for m in models[k].ensemble for gp in m.gps))
        sizes = {len(models[k].ensemble) for k in together}
        if len(sizes) != 1:
            raise ModelError("run_many_variants needs models of one ensemble size")
        args = ([s.positions for s in sequences], [_states(s.states) for s in sequences], [s.time for s in sequences])
        n = len(sequences)

        def member_runs(i: int) -> list[np.ndarray]:
            """Member ``i`` of every variant, flat: variant by variant, sequence by sequence."""
            cores = [build_core(models[k].ensemble[i], configs[k]) for k in together]
            return [a for per_variant in _gpcore.run_many_variants(cores, *args, threads=threads) for a in per_variant]
        try:
            means = _mean_of_runs(member_runs(i) for i in range(sizes.pop()))
        except _gpcore.CoreValueError as exc:
            raise FormatError(str(exc)) from None
        for v, k in enumerate(together):
            out[k] = means[v * n:(v + 1) * n]
    for k, opts in enumerate(settings):
        if out[k] is None:
            out[k] = run_many(models[k], sequences, threads=threads, **opts)
    return [o for o in out if o is not None]


#: Fewest variants :func:`iter_many_variants` reconstructs together (more where they fit in
#: :data:`VARIANT_BYTES`).
VARIANTS_AT_ONCE = 16
#: Bytes of reconstructions :func:`iter_many_variants` holds at once (each variant's, and an
#: ensemble's running sum beside one member's): the GP predictions, most of a run's cost, are
#: made once per group of variants (81 REAL UI-PRMD pairs, one model, a busy 2-core machine:
#: one variant 0.27 s, seven 0.40 s).
VARIANT_BYTES = 1 << 30


def variants_at_once(sequences: Seq[Sequence], n_models: int = 1) -> int:
    """How many variants :func:`iter_many_variants` reconstructs together for ``sequences`` (of
    an ensemble of ``n_models``): as many as :data:`VARIANT_BYTES` holds, at least
    :data:`VARIANTS_AT_ONCE`."""
    per_variant = 8 * sum(int(np.asarray(s.positions).size) for s in sequences) * (2 if n_models > 1 else 1)
    return max(VARIANTS_AT_ONCE, VARIANT_BYTES // max(per_variant, 1))


def iter_many_variants(models: Seq[Model], sequences: Seq[Sequence], settings: Seq[dict[str, Any]],
                       threads: int = 0) -> Iterator[list[np.ndarray]]:
    """:func:`run_many_variants`, one variant's reconstructions at a time, :func:`variants_at_once`
    variants sharing each sequence's body frames and raw GP predictions (what ``train``'s
    selection scores its gates and energy settings with)."""
    step = variants_at_once(sequences, len(models[0].ensemble)) if len(models) else 1
    for start in range(0, len(settings), step):
        stop = start + step
        yield from run_many_variants(models[start:stop], sequences, settings[start:stop], threads)


def _mean_of_runs(runs: Iterable[list[np.ndarray]]) -> list[np.ndarray]:
    """The element-wise mean of the lists of reconstructions that ``runs`` gives, one list per
    model of an ensemble (one held at a time): summed in order into the first, then divided, as
    :func:`_mean_into` does for one array."""
    it = iter(runs)
    sums = next(it)
    count = 1
    for more in it:
        for a, b in zip(sums, more):
            a += b
        count += 1
    if count > 1:
        for a in sums:
            a /= count
    return sums


def _mean_into(first: np.ndarray, rest: list[np.ndarray]) -> np.ndarray:
    """The mean of ``first`` and ``rest`` (an ensemble's reconstructions), written into ``first``."""
    for r in rest:
        first += r
    first /= 1 + len(rest)
    return first
