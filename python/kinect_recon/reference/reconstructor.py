"""The NumPy reference Reconstructor: the paper's online method, one frame at a time.

Per frame (``step``):
1. joints with NaN/inf positions (or beyond ``MAX_COORD``) become not tracked;
2. the user's bone lengths are updated from tracked bones (median of the last ``window``
   samples) and give the user's size ``s`` against the model's reference skeleton;
3. the body frame (root translation, rotation about the vertical) is taken from the hips
   (or the shoulders; or the previous frame's when neither is tracked);
4. not-tracked joints are imputed with their last offset from their parent in the body frame
   (:func:`~kinect_recon.reference.normalize.impute_lost`: a lost joint moves with what is
   still tracked), or the scaled reference pose before any; the sensor's value for them is
   never used;
5. the posture is retargeted to the reference skeleton and fed to each joint's GP, which gives
   the offset's mean ``mu`` and variance (scaled by ``s`` and ``s^2``);
6. reliability per joint (behaviour, kinematics, tracking state);
7. the energy is minimised (closed form or Gauss-Newton) for the offset ``Y``; the result
   ``M = X + Y`` is mapped back to camera space;
8. the joints the model has no GP for (no ground truth, or absent from the training sensor)
   take the carried corrections of their neighbours with one (:func:`carried_corrections`), in
   the output only.

Frame faults: a frame with no joint tracked or inferred holds the previous output (zeros before
any) and leaves the state alone (``held``); a gap over ``max_gap`` drops the temporal history and
a root jump faster than a person moves (``teleport_speed`` beyond ``teleport_min``: the tracker
gave the id to someone else) forgets the user (``reset``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import FormatError
from ..sequence import NOT_TRACKED, TRACKED, real_array, state_array
from ..skeletons import Skeleton
from . import normalize as nz
from .reliability import reliability
from .sparse_gp import SparseGPModel
from .solver import BoneTerm, FrameProblem, solve_closed, solve_gauss_newton

def mean_gradient(gp: SparseGPModel, x: np.ndarray, gate: float = 1.0) -> np.ndarray:
    """d mean / d x of a sparse GP at one input ``x`` (D,): shape (3, D), in the original
    (unscaled) input space. ``gate``: the fallback weight ``(1 - r)^shrink`` at ``x``, held
    constant (its own derivative is left out, as the retargeting's)."""
    xs = x * gp.input_scale
    diff = xs[None, :] - gp.Z
    kr = gp.t0 * np.exp(-0.5 * gp.t1 * (diff * diff).sum(1))
    return (-gate * gp.t1) * (gp.alpha.T @ (kr[:, None] * diff)) * gp.input_scale


PREDICTION_VARIANCE_FACTOR = 5.0   # 1^2 + 2^2: variance of 2 M1 - M2 per unit estimate variance
MIN_STEP = 1e-9   # s: the shortest frame step the temporal weights see (finite weights)
BONE_WINDOW = 90       # frames of tracked bone lengths kept for the user's length estimate
UP_FRAMES = 30         # tracked frames averaged for the vertical when up == "auto"


STATUS_NAMES = ("ok", "held", "reset")   # by status code 0, 1, 2


@dataclass
class FrameInfo:
    """Diagnostics of the last frame (for tests, benchmarks and the live status)."""

    reset: bool = False
    teleport: bool = False
    held: bool = False
    passthrough: bool = False
    iterations: int = 0
    scale: float = 1.0
    reliability: np.ndarray | None = None


#: Added to the diagonal of the carried corrections' Laplacian block (a chain that reaches no GP
#: solves to zero); weights at or below ``CARRY_MIN_WEIGHT`` are dropped. As the core's.
CARRY_REGULARISATION = 1e-9
CARRY_MIN_WEIGHT = 1e-6


def carried_corrections(skeleton: Skeleton, has_gp: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(carried, carriers, A)``: the joints the model has no GP for (``has_gp`` False: no ground
    truth, as 16 of KERAAL's 25 Kinect joints, or ``absent``: the training sensor never gave
    them), the joints with a GP, and the ``(len(carried), len(carriers))`` weights by which the carriers'
    final corrections (output minus the imputed observation) move the carried joints' output.
    The weights are the harmonic interpolation along the bones: the carried corrections minimise
    the summed squared difference of correction across every bone, the carriers' held fixed. A
    joint between two carriers takes a mix of both by how many bones away each is; an end joint
    (a foot, a hand tip), its neighbour's. So the bones between corrected and uncorrected joints
    do not stretch by the correction. A carried joint whose chain reaches no carrier, and a
    model with a GP for every joint, carry nothing. An absent joint moves from where the
    pass-through put it; it is no carrier, so what the sensor reports for it still moves no other
    joint. Output only: the temporal and continuity
    terms see the solve's result (a carried correction fed back into them would grow)."""
    J = skeleton.n_joints
    has = np.asarray(has_gp, dtype=bool)
    free, fixed = np.flatnonzero(~has), np.flatnonzero(has)
    none = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros((0, 0)))
    if free.size == 0 or fixed.size == 0:
        return none
    L = np.zeros((J, J))
    for p, c in skeleton.bones:
        L[p, p] += 1.0
        L[c, c] += 1.0
        L[p, c] -= 1.0
        L[c, p] -= 1.0
    A = -np.linalg.solve(L[np.ix_(free, free)] + CARRY_REGULARISATION * np.eye(free.size), L[np.ix_(free, fixed)])
    A[np.abs(A) <= CARRY_MIN_WEIGHT] = 0.0
    keep = np.any(A != 0.0, axis=1)
    return free[keep], fixed, A[keep]


class Reconstructor:
    """Online reconstruction of one user's skeleton stream with a trained :class:`Model`.

    ``Reconstructor(model, **options)``: options override the model's energy settings (see
    :class:`kinect_recon.options.EnergyConfig`; reliability options may be given flat). An
    ensemble (``model.members``) reconstructs with one reconstructor per model of
    ``model.ensemble``, all with these settings, and outputs the mean of their reconstructions
    (before the skeleton fit); the diagnostics are the first's.
    """

    def __init__(self, model: Any, **options: Any) -> None:
        # model: a kinect_recon.method.model.Model; not imported, as reference/ sits below method/ (docs/layout.md)
        self.model = model
        self.skeleton = model.skeleton
        self.config = model.energy_with(**options)
        self._inputs = [np.array(model.input_joints(j)) for j in range(self.skeleton.n_joints)]
        self._absent = np.zeros(self.skeleton.n_joints, dtype=bool)
        self._absent[list(model.absent_indices)] = True
        self._passthrough = np.zeros(self.skeleton.n_joints, dtype=bool)
        self._passthrough[list(model.passthrough_indices)] = True
        self._carried, self._carriers, self._carry = carried_corrections(
            self.skeleton, [gp is not None for gp in model.gps])
        self._fit = None
        if self.config.skeleton_fit:
            self._fit = model.output_fit(self.config, engine="reference")
        self._members = [Reconstructor(m, skeleton_fit=False) for m in getattr(model, "members", ())]
        for r in self._members:
            r.config = self.config.replace(skeleton_fit=False)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the user: history, bone lengths, vertical estimate."""
        J = self.skeleton.n_joints
        self._times: list[float] = []
        self._raw: list[np.ndarray] = []         # last two raw postures (camera)
        self._rec: list[np.ndarray] = []         # last two reconstructions (camera)
        self._frame: tuple[np.ndarray, np.ndarray] | None = None
        self._held: np.ndarray | None = None     # last body-frame observation (J,3), for imputation
        self._bone_buf = np.full((BONE_WINDOW, J), np.nan)
        self._bone_n = np.zeros(J, dtype=np.int64)
        self._up_sum = np.zeros(3)
        self._up_n = 0
        self._last_root: tuple[np.ndarray, float] | None = None
        self._last_out: np.ndarray | None = None
        self.info = FrameInfo()
        if self._fit is not None:
            self._fit.reset()
        for r in self._members:
            r.reset()

    @property
    def rotations(self) -> np.ndarray | None:
        """With the skeleton fit, the last frame's local joint rotations (J, 4); else None."""
        return None if self._fit is None else self._fit.rotations.copy()

    @property
    def status_code(self) -> int:
        """The last frame's status: 0 ok, 1 held, 2 reset."""
        return 1 if self.info.held else 2 if self.info.reset else 0

    @property
    def last_status(self) -> str:
        """What happened to the last frame: ``"ok"``, ``"held"`` or ``"reset"``."""
        return STATUS_NAMES[self.status_code]

    def _forget_user(self) -> None:
        """Another person: drop everything but the history (the caller's) and the last output."""
        J = self.skeleton.n_joints
        self._frame = None
        self._held = None
        self._bone_buf = np.full((BONE_WINDOW, J), np.nan)
        self._bone_n = np.zeros(J, dtype=np.int64)
        self._up_sum = np.zeros(3)
        self._up_n = 0
        self._last_root = None

    def _unanchored(self, positions: np.ndarray, held: bool) -> np.ndarray:
        """Output without a body frame: the previous output if held, else the input; non-finite
        joints as zeros."""
        if held and self._last_out is not None:
            out = self._last_out.copy()
        else:
            out = np.array(positions, dtype=np.float64)
            out[~nz.usable(out) | held] = 0.0
        self._last_out = out.copy()
        return out

    def _forget_history(self) -> None:
        self._times.clear()
        self._raw.clear()
        self._rec.clear()

    # ------------------------------------------------------------------ pieces
    def _up(self, X: np.ndarray, states: np.ndarray) -> np.ndarray:
        if self.model.up != "auto":
            return nz.CAMERA_UP
        r, s = self.skeleton.root, self.skeleton.spine_top
        if self._up_n < UP_FRAMES and states[r] == TRACKED and states[s] == TRACKED:
            d = X[s] - X[r]
            n = float(np.linalg.norm(d))
            if n > 1e-6:
                self._up_sum += d / n
                self._up_n += 1
        if self._up_n == 0:
            return nz.CAMERA_UP
        return self._up_sum / np.linalg.norm(self._up_sum)

    def user_lengths(self) -> np.ndarray:
        """The user's bone lengths so far (reference lengths where no bone was seen yet)."""
        out = self.model.ref_lengths.copy()
        for j in range(self.skeleton.n_joints):
            n = min(int(self._bone_n[j]), BONE_WINDOW)
            if n and self.skeleton.parents[j] >= 0:
                out[j] = float(np.median(self._bone_buf[:n, j]))
        return out

    def _update_bones(self, X: np.ndarray, states: np.ndarray) -> None:
        for p, c in self.skeleton.bones:
            if states[c] == TRACKED and states[p] == TRACKED:
                length = np.linalg.norm(X[c] - X[p])
                if length >= nz.MIN_BONE:
                    self._bone_buf[self._bone_n[c] % BONE_WINDOW, c] = length
                    self._bone_n[c] += 1

    def _features(self, F: np.ndarray, j: int) -> np.ndarray:
        return F[self._inputs[j]].ravel()

    def _predict(self, F: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
        J = self.skeleton.n_joints
        mu, var = np.zeros((J, 3)), np.full(J, 1.0)
        for j, gp in enumerate(self.model.gps):
            if gp is None:
                continue
            m, v = gp.predict_one(self._features(F, j), include_noise=True)
            mu[j], var[j] = m * scale, v * scale * scale
        return mu, var

    def _mean_fn(self, scale: float, lengths_ref: np.ndarray):
        J = self.skeleton.n_joints
        sk, model = self.skeleton, self.model

        def mean_fn(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            F = nz.retarget(M, sk, lengths_ref, model.ref_pose)
            mu = np.zeros((J, 3))
            dmu = np.zeros((J, 3, 3 * J))
            for j, gp in enumerate(model.gps):
                if gp is None:
                    continue
                x = self._features(F, j)
                m, _, g = gp.predict_gated(x)
                mu[j] = m * scale
                G = mean_gradient(gp, x, g)    # (3, D); d x / d M_q ~ I / s for q != root
                for k, q in enumerate(self._inputs[j]):
                    if q != sk.root:
                        dmu[j, :, 3 * q:3 * q + 3] += G[:, 3 * k:3 * k + 3]
            return mu, dmu

        return mean_fn

    # ------------------------------------------------------------------ step
    def step(self, positions: np.ndarray, states: np.ndarray, time: float) -> np.ndarray:
        """Reconstruct one frame: positions (J,3) metres camera space, states (J,), time (s)."""
        M = self._reconstruct(positions, states, time)
        if self._members:
            M = np.mean([M, *(r._reconstruct(positions, states, time) for r in self._members)], axis=0)
        if self._fit is not None:
            M = self._fit.step(np.array(M), np.asarray(states), self.status_code)
        return M

    def _reconstruct(self, positions: np.ndarray, states: np.ndarray, time: float) -> np.ndarray:
        J = self.skeleton.n_joints
        X = np.array(real_array("positions", positions))
        st = np.array(state_array("states", states))
        if X.shape != (J, 3) or st.shape != (J,):
            raise FormatError(f"step expects positions ({J}, 3) and states ({J},) for "
                              f"{self.skeleton.name}, got {X.shape} and {st.shape}")
        time = float(time)
        if not np.isfinite(time):
            raise FormatError(f"time must be finite, got {time!r}")
        if st.size and not np.all(np.isin(st, (0, 1, 2))):
            raise FormatError("states must be 0 (not tracked), 1 (inferred) or 2 (tracked)")
        st = st.astype(np.uint8)
        st[~nz.usable(X)] = NOT_TRACKED
        # Joints the training sensor never gave count as not tracked in everything below, and
        # their output is the input (passed through) wherever it is usable; so is the output of
        # the joints left uncorrected (computed as usual) wherever the sensor tracks or infers them.
        passed = (self._absent | self._passthrough) & (st != NOT_TRACKED)
        given = X.copy()
        st[self._absent] = NOT_TRACKED
        X[st == NOT_TRACKED] = np.nan
        cfg = self.config
        info = FrameInfo()

        if self._times:
            dt = time - self._times[-1]
            if dt <= 0:
                raise FormatError(f"time must increase from frame to frame: got {time!r} after "
                                  f"{self._times[-1]!r} (call reset() to start a new recording)")
            if dt > cfg.max_gap:
                self._forget_history()
                info.reset = True

        if np.all(st == NOT_TRACKED):
            info.held = True
            self.info = info
            return self._unanchored(positions, True)
        root = self.skeleton.root
        if st[root] != NOT_TRACKED:
            if self._last_root is not None:
                p, t = self._last_root
                if np.linalg.norm(X[root] - p) > cfg.teleport_min + cfg.teleport_speed * (time - t):
                    self._forget_history()
                    self._forget_user()
                    info.reset = info.teleport = True
            self._last_root = (X[root].copy(), time)

        self._update_bones(X, st)
        user_len = self.user_lengths()
        scale = nz.subject_scale(user_len, self.model.ref_lengths) if cfg.scale_offsets else 1.0
        info.scale = scale
        up = self._up(X, st)
        frame = nz.body_frame(X, st, self.skeleton, up)
        if frame is None:
            frame = self._frame
        if frame is None:                  # nothing to anchor the body to yet: pass through
            info.passthrough = True
            self.info = info
            return self._unanchored(positions, False)
        self._frame = frame
        R, o = frame

        Xl = nz.to_local(X, R, o)
        prev = [nz.to_local(m, R, o) for m in self._rec]
        P, b, D, e = None, np.zeros(J), None, None
        if prev:
            dt = max(time - self._times[-1], MIN_STEP)
            # The previous correction, camera space rotated into this body frame; a drifting
            # correction changes in proportion to the time since, so its weight goes as (dt0/dt)^2.
            if cfg.w_continuity > 0:
                D = prev[-1] - nz.to_local(self._raw[-1], R, o)
                e = np.full(J, cfg.w_continuity * (cfg.frame_dt / dt) ** 2)
            if len(prev) == 2:
                dt1 = max(self._times[-1] - self._times[-2], MIN_STEP)
                P = prev[-1] + (dt / dt1) * (prev[-1] - prev[-2])
                g = 2.0 * cfg.frame_dt ** 2 / (dt * (dt + dt1))
            else:
                P = prev[-1].copy()
                g = (cfg.frame_dt / dt) ** 2
            b = np.full(J, cfg.w_temporal * g * g)  # times kT, once the GP variance is known
        missing = st == NOT_TRACKED
        if missing.any():
            # From the observations, not the reconstructions: imputing from the output would
            # feed the GP's offset back into the observation and accumulate it over a long
            # occlusion.
            fill = self._held if self._held is not None else scale * self.model.ref_pose
            nz.impute_lost(Xl, missing, fill, self.skeleton)
        self._held = Xl.copy()
        Xc = nz.to_camera(Xl, R, o)        # imputed camera-space observation, for reliability

        F = nz.retarget(Xl, self.skeleton, self.model.ref_lengths, self.model.ref_pose)
        mu, var = self._predict(F, scale)
        r = reliability(Xc, st, self._raw[-1] if self._raw else None,
                        self._raw[-2] if len(self._raw) > 1 else None, self.skeleton, user_len,
                        cfg.reliability)
        if cfg.form == "calibrated":
            # P extrapolates two earlier estimates (2 M1 - M2), each about as uncertain as this
            # frame's GP prediction: its variance is the motion's plus 5 var_GP.
            b = b / (2.0 * (self.model.var_temporal + PREDICTION_VARIANCE_FACTOR * var))
            kR = 1.0 / (2.0 * self.model.var_offset)
        else:
            b = b / cfg.paper_unit ** 2
            kR = np.full(J, 1.0 / cfg.paper_unit ** 2)
        # E_R and E_C measure the offset on one scale: the training offsets' spread.
        pb = FrameProblem(X=Xl, mu=mu, var=var, P=P, a=cfg.w_spatial / 2.0, b=b,
                          c=cfg.w_reliability * kR, r=r, e=None if e is None else e * kR, D=D)
        if cfg.solver == "closed":
            Ml = Xl + solve_closed(pb)
            info.iterations = 1
        else:
            kB = 1.0 / (2.0 * cfg.bone_sd ** 2) if cfg.form == "calibrated" else 1.0 / cfg.paper_unit ** 2
            bone = BoneTerm(cfg.w_bone * kB, user_len) if cfg.w_bone > 0 else None
            mean_fn = self._mean_fn(scale, self.model.ref_lengths) if cfg.coupled_inputs else None
            # Started at the closed-form solution (the exact minimiser with the GP inputs at the
            # observation): accepted steps only lower the coupled energy from there.
            M0 = Xl + solve_closed(pb)
            res = solve_gauss_newton(pb, M0, self.skeleton, mean_fn, bone, cfg.gn_iterations, cfg.gn_tol)
            Ml, info.iterations = res.M, res.iterations
        M = nz.to_camera(Ml, R, o)

        info.reliability = r
        self.info = info
        self._times = (self._times + [time])[-2:]
        self._raw = (self._raw + [Xc])[-2:]
        self._rec = (self._rec + [M])[-2:]
        self._last_out = M.copy()
        if passed.any() or self._carried.size:
            M = M.copy()                   # the history above keeps the solve's result
        if passed.any():
            M[passed] = given[passed]
        if self._carried.size:
            # Output only (see carried_corrections).
            M[self._carried] += np.einsum("ng,gd->nd", self._carry, M[self._carriers] - Xc[self._carriers])
            self._last_out[self._carried] = M[self._carried]
        return M

    def run(self, positions: np.ndarray, states: np.ndarray, times: np.ndarray,
            return_status: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Reconstruct a whole sequence (T,J,3) frame by frame, continuing the current state.

        With ``return_status`` also each frame's status code (T,) uint8: 0 ok, 1 held, 2 reset.
        """
        positions, states, times = np.asarray(positions), np.asarray(states), np.asarray(times)
        T = positions.shape[0] if positions.ndim == 3 else -1
        if positions.ndim != 3 or states.shape[:1] != (T,) or times.shape != (T,):
            raise FormatError(f"run expects positions (T, J, 3), states (T, J), times (T,); got "
                              f"{positions.shape}, {states.shape}, {times.shape}")
        out = np.empty(positions.shape, dtype=np.float64)
        status = np.zeros(T, dtype=np.uint8)
        for t in range(T):
            out[t] = self.step(positions[t], states[t], times[t])
            status[t] = self.status_code
        return (out, status) if return_status else out
