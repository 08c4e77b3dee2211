"""Animation-ready output: a skeleton with constant bone lengths fitted to joint positions.

:class:`SkeletonFit` turns a stream of (reconstructed) joint positions into the user's rest
skeleton (constant bone offsets) and, per frame, one rotation per joint, so that forward
kinematics from the root position reproduces the fitted positions exactly: the fitted output's
bone lengths do not vary at all once the rest skeleton is fixed. The work is done in the Rust
core (``gpcore::SkeletonFit``, allocation-free per frame); the NumPy reference is
:mod:`kinect_recon.reference.skeleton_fit` (``engine="reference"``).

The method (the core's module documentation has the details):

- **Rest skeleton** (per user): every joint's child offsets in the joint's own frame, the rest
  pose being the user upright with every rotation the identity. A joint with several children
  (pelvis, shoulder girdle, a Kinect v2 wrist) is a rigid cluster: its offsets are the
  component-wise medians, over the calibration frames, of the child offsets in the cluster's data
  frame (y along the first child, x from the second child to the last). A joint with one child
  gets the median bone length along the bone's median direction in the root's frame. Medians make
  it robust to the odd glitch. Online (:meth:`SkeletonFit.step`), the first ``calib_frames``
  frames (default 30, one second at 30 Hz) re-estimate it at the 1st, 2nd, 4th, 8th, ... and the
  ``calib_frames``-th frame (the bones move at those frames only); with ``refine_frames``
  (default: no refinement) it is then refined while the user is tracked: the frames that
  ``step(..., tracked=True)`` marks keep being collected up to ``refine_frames``, and it is
  re-estimated from all of them when their count reaches ``calib_frames * 2^k`` and
  ``refine_frames`` (a few rarer and rarer small updates, each from twice the frames of the last),
  after which it is frozen until :meth:`~SkeletonFit.reset`; offline
  (:func:`fit_sequence`, the CLI's ``.bvh`` and ``--skeleton-fit`` output), it is estimated from
  the whole recording (or its first ``calib_seconds``) before any frame is fitted, so every output
  frame has the same bones. Or give it (``offsets=``).
- **Weights**: each joint's squared error can be weighted; fitting a model's output, the joints
  the model reconstructs weigh 1 and the ones it passes through from the sensor 0
  (:func:`model_weights`; the Kinect v2 KERAAL model has ground truth, hence GPs, for 9 of 25).
- **Per frame**: world rotations warm-started at the previous frame's; a follow-the-leader pass
  (each joint's children aimed at their targets from the fitted joint), then ``sweeps`` exact
  block-coordinate-descent sweeps of the summed squared position error (root translation; each
  joint's rotation with its subtrees moving rigidly: the minimal rotation aiming a single bone,
  twist kept from the previous frame; Horn's closed form for a cluster). A **knee limit**
  (``knee_limit``, :data:`DEFAULT_KNEE_LIMIT` degrees): a knee's shin is kept from pointing more
  than that ahead of the thigh line (towards the body's front for a hanging thigh), the aim moved
  to the nearest allowed direction. Elbows get none: which way an elbow bends depends on the
  upper arm's twist, which joint positions do not show.
- **Output**: fitted positions ``(J, 3)`` and local rotations ``(J, 4)`` as unit quaternions
  ``(w, x, y, z)`` with ``w >= 0``: the root's relative to the camera axes, every other joint's
  relative to its parent's frame (end joints, which have no bone to turn, the identity).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .. import _gpcore
from ..errors import FormatError
from ..reference import skeleton_fit as ref
from ..reference.reconstructor import STATUS_NAMES
from ..sequence import NOT_TRACKED, Sequence, real_array
from ..skeletons import Skeleton

__all__ = ["FittedMotion", "OutputFit", "SkeletonFit", "blend", "bone_lengths", "fit_reconstruction",
           "fit_sequence", "model_weights"]

DEFAULT_CALIB_FRAMES = 30
DEFAULT_SWEEPS = 4
#: A frame refines the rest skeleton online when at least this share of the fitted joints (weight
#: > 0) are tracked (state 2): inferred and lost joints give poor bone lengths.
TRACKED_SHARE = 0.9
#: Degrees a knee may bend the wrong way (its shin ahead of the thigh line): real knees
#: hyperextend a few degrees; the sensor's bend them backwards when it loses the legs.
DEFAULT_KNEE_LIMIT = 10.0


def knee_joints(skeleton: Skeleton) -> list[int]:
    """The joint set's knees (the joints named ``*Knee*``)."""
    return [j for j, name in enumerate(skeleton.joints) if "Knee" in name]


class SkeletonFit:
    """The constant-bone fit of one user's stream.

    Args:
        skeleton: the joint set.
        offsets: a known rest skeleton ``(J, 3)`` (see :attr:`offsets`); else it is estimated
            from the first ``calib_frames`` frames.
        calib_frames: frames that estimate the rest skeleton online.
        refine_frames: tracked frames that keep refining it after that (``None``: as many as
            ``calib_frames``, no refinement); at least ``calib_frames``.
        sweeps: descent sweeps per frame after the follow-the-leader pass.
        weights: ``(J,)`` weight of each joint's squared error (default 1 each; see
            :func:`model_weights`).
        engine: ``"rust"`` (default) or ``"reference"`` (NumPy).
        knee_limit: degrees a knee may bend the wrong way (``None``: no limit); see
            :data:`DEFAULT_KNEE_LIMIT` and ``docs/animation.md``.
    """

    def __init__(self, skeleton: Skeleton, offsets: npt.ArrayLike | None = None,
                 calib_frames: int = DEFAULT_CALIB_FRAMES, sweeps: int = DEFAULT_SWEEPS,
                 weights: npt.ArrayLike | None = None, engine: str = "rust",
                 refine_frames: int | None = None, knee_limit: float | None = DEFAULT_KNEE_LIMIT) -> None:
        if calib_frames < 1:
            raise FormatError(f"calib_frames must be at least 1, got {calib_frames}")
        if refine_frames is not None and refine_frames < calib_frames:
            raise FormatError(f"refine_frames must be at least calib_frames ({calib_frames}), got {refine_frames}")
        if sweeps < 0:
            raise FormatError(f"sweeps must be >= 0, got {sweeps}")
        if engine not in ("rust", "reference"):
            raise FormatError(f"engine must be 'rust' or 'reference', got {engine!r}")
        self.skeleton, self.engine = skeleton, engine
        self._core: Any = (_gpcore.RustSkeletonFit(list(skeleton.parents), calib_frames, sweeps)
                           if engine == "rust" else ref.SkeletonFit(skeleton, calib_frames, sweeps))
        if refine_frames is not None and refine_frames > calib_frames:
            self._core.set_refine_frames(int(refine_frames))
        self._given = None if offsets is None else self._offsets_array(offsets)
        if self._given is not None:
            self._core.set_offsets(self._given)
        if weights is not None:
            w = real_array("weights", weights)
            J = skeleton.n_joints
            if w.shape != (J,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
                raise FormatError(f"weights must be ({J},) finite, >= 0 and not all 0, got shape {w.shape}")
            self._core.set_weights(np.ascontiguousarray(w))
        if knee_limit is not None:
            if not (isinstance(knee_limit, (int, float)) and 0 <= knee_limit < 90):
                raise FormatError(f"knee_limit must be degrees in [0, 90) or None, got {knee_limit!r}")
            knees = knee_joints(skeleton)
            if knees and len(skeleton.children[skeleton.root]) >= 3:
                self._core.set_knee_limit(knees, float(np.radians(knee_limit)))

    def _offsets_array(self, offsets: npt.ArrayLike) -> np.ndarray:
        o = real_array("offsets", offsets)
        J = self.skeleton.n_joints
        if o.shape != (J, 3) or not np.all(np.isfinite(o)):
            raise FormatError(f"offsets must be finite ({J}, 3) for {self.skeleton.name}, got {o.shape}")
        return np.ascontiguousarray(o)

    @property
    def calibrated(self) -> bool:
        """Whether the rest skeleton is fixed (calibration window full, calibrated, or given)."""
        return bool(self._core.calibrated)

    @property
    def collected(self) -> int:
        """Frames collected towards the rest skeleton so far (0: none fitted since the reset)."""
        return int(self._core.calib_count) if self.engine == "rust" else len(self._core.buf)

    @property
    def frozen(self) -> bool:
        """Whether the rest skeleton will change no more (refinement done, calibrated or given)."""
        return bool(self._core.frozen)

    @property
    def offsets(self) -> np.ndarray:
        """``(J, 3)`` each joint's rest offset from its parent in the parent's rest frame (m)."""
        return np.array(self._core.offsets() if self.engine == "rust" else self._core.rest)

    @property
    def lengths(self) -> np.ndarray:
        """``(J,)`` bone length of each joint from its parent (0 for the root), metres."""
        return np.sqrt((self.offsets ** 2).sum(axis=1))

    def reset(self) -> None:
        """Forget the user: the estimated rest skeleton (a given one is kept) and the last frame."""
        self._core.reset()
        if self._given is not None:
            self._core.set_offsets(self._given)

    def calibrate(self, frames: npt.ArrayLike) -> None:
        """Estimate the rest skeleton from ``frames`` ``(F, J, 3)`` (the first ``calib_frames``)."""
        X = self._frames("frames", frames)
        if X.shape[0] == 0:
            raise FormatError("calibrate needs at least one frame")
        self._core.calibrate(X)

    def _frames(self, name: str, frames: npt.ArrayLike) -> np.ndarray:
        X = real_array(name, frames)
        J = self.skeleton.n_joints
        if X.ndim != 3 or X.shape[1:] != (J, 3):
            raise FormatError(f"{name} must have shape (T, {J}, 3) for {self.skeleton.name}, got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise FormatError(f"{name}: positions must be finite (fill untracked joints first)")
        return np.ascontiguousarray(X)

    def step(self, positions: npt.ArrayLike, out: np.ndarray | None = None,
             out_quats: np.ndarray | None = None, tracked: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Fit one frame ``(J, 3)``: (fitted positions ``(J, 3)``, local rotations ``(J, 4)``).

        ``tracked``: whether this frame may calibrate or refine the rest skeleton (say False
        where the sensor lost joints; the very first frame is used regardless)."""
        J = self.skeleton.n_joints
        if self.engine == "rust":
            # The core checks the shape and finiteness itself: no copy or scan here (hot path).
            X = positions if (type(positions) is np.ndarray and positions.dtype == np.float64
                              and positions.flags.c_contiguous) else \
                np.ascontiguousarray(real_array("positions", positions))
            try:
                return self._core.step(X, out, out_quats, bool(tracked))
            except ValueError as exc:          # CoreValueError (non-finite) or a shape error
                raise FormatError(f"step ({self.skeleton.name}, {J} joints): {exc}") from None
        X = real_array("positions", positions)
        if X.shape != (J, 3) or not np.all(np.isfinite(X)):
            raise FormatError(f"step expects finite positions ({J}, 3) for {self.skeleton.name}, got {X.shape}")
        p, q = self._core.step(X, bool(tracked))
        if out is not None:
            out[...] = p
            p = out
        if out_quats is not None:
            out_quats[...] = q
            q = out_quats
        return p, q

    def run(self, positions: npt.ArrayLike, tracked: npt.ArrayLike | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step` over ``(T, J, 3)`` frames: ``(T, J, 3)`` positions, ``(T, J, 4)`` rotations;
        ``tracked`` ``(T,)``: each frame's ``tracked`` (default: every frame)."""
        X = self._frames("positions", positions)
        mask = None
        if tracked is not None:
            mask = np.ascontiguousarray(np.asarray(tracked), dtype=bool)
            if mask.shape != (X.shape[0],):
                raise FormatError(f"tracked must have shape ({X.shape[0]},), got {mask.shape}")
        if self.engine == "rust":
            try:
                return self._core.run(X, mask)
            except _gpcore.CoreValueError as exc:
                raise FormatError(str(exc)) from None
        flags = np.ones(X.shape[0], dtype=bool) if mask is None else mask
        outs = [self._core.step(x, bool(t)) for x, t in zip(X, flags)]
        J = self.skeleton.n_joints
        return (np.array([o[0] for o in outs]).reshape(-1, J, 3),
                np.array([o[1] for o in outs]).reshape(-1, J, 4))


# The reconstructors' per-frame status codes (FrameInfo.status: "ok", "held", "reset").
STATUS_HELD, STATUS_RESET = STATUS_NAMES.index("held"), STATUS_NAMES.index("reset")


def user_segments(status: npt.ArrayLike | None, frames: int) -> list[tuple[int, int]]:
    """``(start, end)`` of each user's frames in a reconstruction of ``frames`` frames: a frame
    with the reset status (another person) starts the next user; no status, one user."""
    resets = [] if status is None else [int(t) for t in np.flatnonzero(np.asarray(status) == STATUS_RESET) if t > 0]
    cuts = [0] + resets + [frames]
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]


class OutputFit:
    """The skeleton fit as a reconstructor's output stage (``EnergyConfig.skeleton_fit``, or
    ``Reconstructor(model, skeleton_fit=True)``): every output frame is replaced by the fitted
    constant-bone skeleton, online (:class:`SkeletonFit` with ``fit_calib_frames`` and
    ``fit_refine_frames``, :func:`model_weights`). A frame refines the rest skeleton when at
    least :data:`TRACKED_SHARE` of the fitted joints are tracked and it was not held; a reset
    (another person) starts a new skeleton. A frame the fit cannot take (non-finite positions,
    or held before anything was fitted) is passed through unchanged.
    """

    def __init__(self, model: Any, config: Any, engine: str = "rust") -> None:
        sk = model.skeleton
        w = model_weights(model)
        self.fit = SkeletonFit(sk, calib_frames=config.fit_calib_frames, refine_frames=config.fit_refine_frames,
                               weights=w, engine=engine)
        self._watched = np.arange(sk.n_joints) if w is None else np.flatnonzero(w > 0)
        self._all = self._watched.size == sk.n_joints
        self.rotations = np.zeros((sk.n_joints, 4))
        self.rotations[:, 0] = 1.0
        self._buf = np.zeros((sk.n_joints, 3))
        self._model = model
        self._blend = float(config.fit_blend)

    def reset(self) -> None:
        self.fit.reset()

    def tracked(self, states: np.ndarray) -> np.ndarray | bool:
        """Whether each frame of ``states`` (``(J,)`` or ``(T, J)``) may refine the skeleton."""
        watched = states if self._all else np.asarray(states)[..., self._watched]
        return np.count_nonzero(watched == 2, axis=-1) / self._watched.size >= TRACKED_SHARE

    def step(self, M: np.ndarray, states: np.ndarray, status: int) -> np.ndarray:
        """Fit one reconstructed frame ``M`` ``(J, 3)`` in place (and return it)."""
        if status == STATUS_RESET:
            self.fit.reset()
        if status == STATUS_HELD and self.fit.collected == 0:
            return M
        tracked = status != STATUS_HELD and self.tracked(states)
        try:
            # The core checks finiteness before it touches its state (hot path: no scan here).
            p, _ = self.fit.step(M, out=self._buf, out_quats=self.rotations, tracked=bool(tracked))
        except FormatError:
            return M                        # non-finite positions: passed through unchanged
        M[...] = blend(keep_passed(self._model, p, M, states), M, self._blend)
        return M

    def run(self, M: np.ndarray, states: np.ndarray, status: np.ndarray) -> np.ndarray:
        """Fit a reconstructed sequence ``M`` ``(T, J, 3)`` in place (and return it), each frame
        as :meth:`step` with its status (resets split it into users)."""
        tracked = self.tracked(states) & (status != STATUS_HELD)
        for a, b in user_segments(status, M.shape[0]):
            if status[a] == STATUS_RESET:
                self.fit.reset()
            seg = M[a:b]
            if np.all(np.isfinite(seg)) and not (status[a] == STATUS_HELD and self.fit.collected == 0):
                p, q = self.fit.run(seg, tracked=tracked[a:b])
                seg[...] = blend(keep_passed(self._model, p, seg, states[a:b]), seg, self._blend)
                self.rotations[...] = q[-1]
            else:
                for t in range(a, b):
                    self.step(M[t], states[t], 0 if t == a and status[t] == STATUS_RESET else int(status[t]))
        return M


@dataclass(frozen=True)
class FittedMotion:
    """A fitted recording: what :func:`kinect_recon.bvh.write_bvh` writes.

    Attributes:
        skeleton: the joint set.
        time: ``(T,)`` seconds of each frame (the recording's).
        positions: ``(T, J, 3)`` fitted positions, metres.
        rotations: ``(T, J, 4)`` local rotations ``(w, x, y, z)`` (see :class:`SkeletonFit`).
        offsets: ``(J, 3)`` rest offsets (the BVH OFFSETs), metres.
    """

    skeleton: Skeleton
    time: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    offsets: np.ndarray

    @property
    def lengths(self) -> np.ndarray:
        return np.sqrt((self.offsets ** 2).sum(axis=1))


def fill_missing(positions: np.ndarray) -> np.ndarray:
    """Non-finite joint positions replaced by the joint's last finite one (its first, before it
    is first seen): the fit needs every joint. A joint never seen is an error."""
    X = np.array(positions, dtype=np.float64)
    ok = np.all(np.isfinite(X), axis=2)
    for j in range(X.shape[1]):
        seen = np.flatnonzero(ok[:, j])
        if seen.size == 0:
            raise FormatError(f"joint {j} has no finite position in any frame: nothing to fit")
        if seen.size == X.shape[0]:
            continue
        idx = np.maximum.accumulate(np.where(ok[:, j], np.arange(X.shape[0]), -1))
        idx[idx < 0] = seen[0]
        X[:, j] = X[idx, j]
    return X


def fit_sequence(seq: Sequence, offsets: npt.ArrayLike | None = None,
                 calib_seconds: float | None = None, sweeps: int = DEFAULT_SWEEPS,
                 weights: npt.ArrayLike | None = None, engine: str = "rust",
                 knee_limit: float | None = DEFAULT_KNEE_LIMIT) -> FittedMotion:
    """Fit a whole recording offline: the rest skeleton from all of it (the user as tracked over
    the whole recording), or from its first ``calib_seconds`` (at least one frame, as the online
    fit does), or given (``offsets``); then every frame. Non-finite positions (joints the raw
    stream lost) are held at their last finite value first (:func:`fill_missing`). ``knee_limit``:
    as :class:`SkeletonFit`."""
    if seq.n_frames == 0:
        raise FormatError("the recording has no frames: nothing to fit")
    X = fill_missing(seq.positions)
    n_cal = seq.n_frames if calib_seconds is None else \
        max(1, int(np.sum(seq.time < seq.time[0] + calib_seconds)))
    fit = SkeletonFit(seq.skeleton, offsets=offsets, calib_frames=n_cal, sweeps=sweeps, weights=weights,
                      engine=engine, knee_limit=knee_limit)
    if offsets is None:
        fit.calibrate(X[:n_cal])
    pos, quats = fit.run(X)
    return FittedMotion(seq.skeleton, seq.time.copy(), pos, quats, fit.offsets)


def blend(fitted: np.ndarray, free: np.ndarray, share: float) -> np.ndarray:
    """The output of a partial fit (``EnergyConfig.fit_blend``): ``fitted + share (free -
    fitted)``, in place in ``fitted`` (returned); ``share`` 0 leaves the fit as it is, and so
    does a free position that is not finite (a joint the fit held at its last position)."""
    if share:
        step = free - fitted
        fitted += share * np.where(np.isfinite(step), step, 0.0)
    return fitted


def fit_reconstruction(model: Any, positions: npt.ArrayLike, status: npt.ArrayLike | None = None,
                       engine: str = "rust", states: npt.ArrayLike | None = None,
                       share: float = 0.0) -> np.ndarray:
    """The output stage for a whole recording (``EnergyConfig.skeleton_fit`` in ``reconstruct``,
    ``evaluate``, batches and :func:`kinect_recon.engine.run_many`): a model's reconstruction
    ``positions`` ``(T, J, 3)`` fitted offline with :func:`model_weights`, one rest skeleton per
    user, each from all of that user's frames (a reset ``status``, 2, starts the next user), so
    the bones are constant in every frame of a user; with the sensor's ``states``, the joints
    left uncorrected keep the sensor's position (:func:`keep_passed`); ``share``: of the free
    positions mixed back in (:func:`blend`, ``EnergyConfig.fit_blend``). Returns the fitted positions."""
    X = np.array(positions, dtype=np.float64)
    free = X.copy()
    w = model_weights(model)
    for a, b in user_segments(status, X.shape[0]):
        seg = fill_missing(X[a:b])
        fit = SkeletonFit(model.skeleton, calib_frames=b - a, weights=w, engine=engine)
        fit.calibrate(seg)
        X[a:b] = fit.run(seg)[0]
    if states is not None:
        keep_passed(model, X, free, states)
    return blend(X, free, share)


def keep_passed(model: Any, fitted: np.ndarray, free: np.ndarray, states: npt.ArrayLike) -> np.ndarray:
    """The joints a model leaves uncorrected (``Model.passthrough``) keep the reconstructor's
    output, the sensor's position, wherever the sensor tracks or infers them, after the fit too:
    ``fitted[..., j, :] = free[..., j, :]`` there (``(J, 3)`` or ``(T, J, 3)``, in place)."""
    passed = sorted(getattr(model, "passthrough_indices", ()))
    if passed:
        seen = np.asarray(states)[..., passed] != NOT_TRACKED
        fitted[..., passed, :] = np.where(seen[..., None], free[..., passed, :], fitted[..., passed, :])
    return fitted


def model_weights(model: Any) -> np.ndarray | None:
    """Joint weights for fitting a model's output: 1 for the joints the model reconstructs (those
    with a GP), 0 for the others (they had no training target, so they are the sensor's and
    follow the fitted skeleton); None (uniform) when every joint has a GP."""
    has = np.array([gp is not None for gp in model.gps])
    return None if has.all() or not has.any() else has.astype(np.float64)


def bone_lengths(skeleton: Skeleton, positions: np.ndarray) -> np.ndarray:
    """``(T, B)`` length of every bone (``skeleton.bones`` order) in each frame."""
    P = np.asarray(positions, dtype=np.float64)
    b = np.array(skeleton.bones)
    return np.linalg.norm(P[:, b[:, 1]] - P[:, b[:, 0]], axis=-1)
