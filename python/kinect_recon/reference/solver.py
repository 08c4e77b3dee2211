"""The per-frame energy minimisation (paper section 4.4), in the body frame of the current frame.

Unknowns: the reconstructed posture ``M`` (J,3), or equivalently the offset ``Y = M - X``.
Per joint ``j`` (see :mod:`kinect_recon.options` for the two forms and their units)::

    E = a/var_j |Y_j - mu_j|^2  +  b_j |X_j + Y_j - P_j|^2  +  c_j r_j^2 |Y_j|^2
        +  e_j |Y_j - D_j|^2  (+ bone terms)

with ``a = wS/2``, ``b_j = wT g^2 kT_j``, ``c_j = wR kR_j``, ``e_j = wC q^2 kR_j`` (``D`` the
previous frame's correction). Every term is a squared residual, so
``E = sum(residual^2)`` and the Gauss-Newton normal equations are exact for the quadratic part.

- :func:`solve_closed`: GP inputs fixed at the observed posture; the energy is quadratic and
  separable per joint,
  ``Y_j = (a mu_j/var_j + b_j (P_j - X_j) + e_j D_j) / (a/var_j + b_j + c_j r_j^2 + e_j)``.
- :func:`solve_gauss_newton`: the coupled variant. GP inputs are built from the current estimate
  (``coupled_inputs``) and a bone-length term ``wB * kB * (|M_c - M_p| - L_c)^2`` keeps limbs at the
  user's lengths. Levenberg-Marquardt damped Gauss-Newton, started at the warm start, accepting a
  step only when the energy falls. The GP variance is held at its value for the observed
  posture, so the energy being minimised is a fixed sum of squares. The Jacobian of the GP mean
  through the retargeting is approximated by the kernel gradient times ``d(retarget)/dM ~ I / s``
  (exact when the bones already have the user's proportions): the iteration is then an inexact
  Gauss-Newton whose accepted steps still decrease the true energy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..skeletons import Skeleton


@dataclass
class FrameProblem:
    """Everything the solvers need for one frame, in body-frame metres."""

    X: np.ndarray          # (J,3) observed posture (not-tracked joints imputed)
    mu: np.ndarray         # (J,3) GP mean offset at the observed posture
    var: np.ndarray        # (J,) GP predictive variance (m^2)
    P: np.ndarray | None   # (J,3) constant-velocity prediction, None without history
    a: float               # spatial weight wS/2
    b: np.ndarray          # (J,) temporal weights wT g^2 kT_j (zeros without history)
    c: np.ndarray          # (J,) reliability weights wR kR_j
    r: np.ndarray          # (J,) reliability in [0, 1]
    e: np.ndarray | None = None   # (J,) continuity weights wC q^2 kR_j (None: no term)
    D: np.ndarray | None = None   # (J,3) the previous frame's correction, this body frame


def solve_closed(pb: FrameProblem) -> np.ndarray:
    """The offset ``Y`` (J,3) minimising the separable quadratic energy."""
    ws = pb.a / pb.var
    num = ws[:, None] * pb.mu
    den = ws + pb.c * pb.r ** 2
    if pb.e is not None and pb.D is not None:
        num = num + pb.e[:, None] * pb.D
        den = den + pb.e
    if pb.P is not None:
        num = num + pb.b[:, None] * (pb.P - pb.X)
        den = den + pb.b
    return np.where(den[:, None] > 0, num / np.where(den > 0, den, 1.0)[:, None], 0.0)


@dataclass
class BoneTerm:
    weight: float          # wB * kB
    lengths: np.ndarray    # (J,) target length of the bone from each joint to its parent


# Mean of joint j's GP and its Jacobian (3, 3J) with respect to the flattened posture.
MeanFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def residuals(pb: FrameProblem, M: np.ndarray, mu: np.ndarray, skeleton: Skeleton,
              bone: BoneTerm | None) -> np.ndarray:
    parts = [np.sqrt(pb.a / pb.var)[:, None] * (M - pb.X - mu),
             np.sqrt(pb.c)[:, None] * pb.r[:, None] * (M - pb.X)]
    if pb.e is not None and pb.D is not None:
        parts.append(np.sqrt(pb.e)[:, None] * (M - pb.X - pb.D))
    if pb.P is not None:
        parts.append(np.sqrt(pb.b)[:, None] * (M - pb.P))
    out = [p.ravel() for p in parts]
    if bone is not None and bone.weight > 0:
        sw = np.sqrt(bone.weight)
        out.append(np.array([sw * (np.linalg.norm(M[c] - M[p]) - bone.lengths[c]) for p, c in skeleton.bones]))
    return np.concatenate(out)


def jacobian(pb: FrameProblem, M: np.ndarray, dmu: np.ndarray | None, skeleton: Skeleton,
             bone: BoneTerm | None) -> np.ndarray:
    """Jacobian of :func:`residuals` (n_res, 3J); ``dmu`` (J,3,3J) the GP mean Jacobian or None."""
    J = M.shape[0]
    eye = np.eye(3 * J)
    ws = np.repeat(np.sqrt(pb.a / pb.var), 3)
    blocks = [ws[:, None] * (eye - (dmu.reshape(3 * J, 3 * J) if dmu is not None else 0.0)),
              np.repeat(np.sqrt(pb.c) * pb.r, 3)[:, None] * eye]
    if pb.e is not None and pb.D is not None:
        blocks.append(np.repeat(np.sqrt(pb.e), 3)[:, None] * eye)
    if pb.P is not None:
        blocks.append(np.repeat(np.sqrt(pb.b), 3)[:, None] * eye)
    if bone is not None and bone.weight > 0:
        sw = np.sqrt(bone.weight)
        Jb = np.zeros((len(skeleton.bones), 3 * J))
        for k, (p, c) in enumerate(skeleton.bones):
            d = M[c] - M[p]
            n = np.linalg.norm(d)
            u = d / n if n > 1e-12 else np.zeros(3)
            Jb[k, 3 * c:3 * c + 3] = sw * u
            Jb[k, 3 * p:3 * p + 3] = -sw * u
        blocks.append(Jb)
    return np.vstack(blocks)


MAX_TRIES = 3   # damped steps tried per iteration before the solve stops (see the Rust core)


@dataclass
class GNResult:
    M: np.ndarray
    iterations: int
    energy: float


def solve_gauss_newton(pb: FrameProblem, M0: np.ndarray, skeleton: Skeleton,
                       mean_fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None,
                       bone: BoneTerm | None, iterations: int, tol: float) -> GNResult:
    """Minimise the coupled energy from the warm start ``M0`` (J,3).

    ``mean_fn(M) -> (mu (J,3), dmu (J,3,3J))`` gives the GP mean offset at the posture ``M`` and
    its Jacobian; None keeps the GP inputs fixed (``mu = pb.mu``), which makes the energy the
    closed form's quadratic plus the bone term.
    """
    J = M0.shape[0]

    def evaluate(M: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, float]:
        mu, dmu = mean_fn(M) if mean_fn is not None else (pb.mu, None)
        res = residuals(pb, M, mu, skeleton, bone)
        return mu, dmu, float(res @ res)

    M = M0.copy()
    mu, dmu, E = evaluate(M)
    lam = 1e-6
    done = 0
    for it in range(iterations):
        done = it + 1
        res = residuals(pb, M, mu, skeleton, bone)
        Jm = jacobian(pb, M, dmu, skeleton, bone)
        H = Jm.T @ Jm
        g = Jm.T @ res
        step_taken = False
        for _ in range(MAX_TRIES):
            A = H + lam * np.diag(np.diag(H) + 1e-12)
            try:
                delta = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            M_new = M + delta.reshape(J, 3)
            mu_new, dmu_new, E_new = evaluate(M_new)
            if E_new <= E:
                M, mu, dmu, E = M_new, mu_new, dmu_new, E_new
                lam = max(lam / 10.0, 1e-9)
                step_taken = True
                break
            lam *= 10.0
        if not step_taken or np.max(np.abs(delta)) < tol:
            break
    return GNResult(M, done, E)
