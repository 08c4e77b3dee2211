r"""Per-joint sparse Gaussian process, FITC and VFE: the NumPy/SciPy reference implementation.

This is the readable, trusted version of the paper's per-joint regressor (Zhou, Liu, Leung, Shum,
"Posture Reconstruction Using Kinect with a Probabilistic Model"): a GP maps the D-dimensional
input of one joint (its normalised position and those of its bone neighbours, D = 6..15) to the
P-dimensional offset y = mocap - Kinect (P = 3). The Rust core must match it to 1e-9, so every
step is deterministic and written out; the formulas implemented are the ones below.

Model
-----
Kernel ``k(a, b) = t0 * exp(-t1/2 * |a - b|^2) + t2`` (an RBF plus a bias) and Gaussian noise of
variance ``s2 = 1/beta``. The P outputs are independent GPs that share the kernel, the noise and
the inducing inputs (GPy's behaviour with a Y of P columns). A prior mean ``mu`` (P,) is
subtracted from Y before fitting and added back in prediction: the per-output mean of the
training targets when ``prior_mean=True``, zero otherwise. Below, Y is the centred target.

Sparse approximations (Quinonero-Candela & Rasmussen 2005), with inducing inputs Z (M x D)::

    Kmm = k(Z, Z) + j I        j: jitter, 1e-10 * mean(diag k(Z, Z)) or more (see below)
    Kmn = k(Z, X),  knn = t0 + t2 (the prior variance, the same for every point)
    L  = chol(Kmm),  V = L^-1 Kmn (M x N),  q_i = |V[:, i]|^2 = diag(Qnn),  Qnn = V^T V
    lam_i = max(knn - q_i, 0) + s2      FITC   (the clamp only catches round-off)
    lam_i = s2                          VFE / DTC
    A  = I + V Lambda^-1 V^T = LA LA^T,  U = LA^-1 V,  c = U Lambda^-1 Y   (M x P)

The approximate marginal covariance of each output is ``C = Qnn + Lambda`` and::

    log p(Y) = -N P/2 log(2 pi) - P/2 log|C| - 1/2 tr(Y^T C^-1 Y)
    log|C|          = sum_i log lam_i + 2 sum_m log LA_mm                 (matrix determinant lemma)
    tr(Y^T C^-1 Y)  = sum_i |Y_i|^2 / lam_i - |c|_F^2                     (Woodbury)
    VFE (Titsias 2009) adds the trace term  - P/(2 s2) * sum_i (knn - q_i),  giving the ELBO.

Gradient (everything in log space: theta = log t0, log t1, log t2, log s2). With
``a = C^-1 Y = Lambda^-1 (Y - U^T c)``, ``G = 1/2 (a a^T - P C^-1)`` and ``dF = tr(G dC)`` for
the Gaussian part, pushing dC through Qnn = Knm Kmm^-1 Kmn without ever forming an N x N matrix::

    alpha = Kmm^-1 Kmn a = L^-T LA^-T c                                   (M x P)
    Sigma = (Kmm + Kmn Lambda^-1 Knm)^-1 = L^-T A^-1 L^-1
    W     = Kmm^-1 - Sigma = L^-T (I - A^-1) L^-1                         (M x M)
    T     = A^-1 V = LA^-T U,   diag(C^-1)_i = 1/lam_i - |U[:, i]|^2 / lam_i^2
    g_i   = 1/2 (|a_i|^2 - P diag(C^-1)_i)                               (= G_ii)
    h_i   = g_i (FITC)  or  -P/(2 s2) (VFE):  the weight of d(knn - q_i)

    dF/dKmn = L^-T [ (LA^-T c) a^T - P T Lambda^-1 - 2 V diag(h) ]        (M x N)
    dF/dKmm = -1/2 alpha alpha^T + P/2 W + L^-T (V diag(h) V^T) L^-1     (M x M)
    dF/dknn = sum_i h_i
    dF/ds2  = sum_i g_i   (+ P/(2 s2^2) sum_i (knn - q_i) for VFE)

and the chain rule through the kernel, with E = exp(-t1/2 r^2)::

    dk/dlog t0 = t0 E,  dk/dlog t1 = -t1/2 r^2 t0 E,  dk/dlog t2 = t2,  dknn/dlog t0|t2 = t0|t2
    dF/dZ_m = -t1 [ sum_n S_mn (Z_m - X_n) + sum_m' (R_mm' + R_m'm) (Z_m - Z_m') ]
              with S = dF/dKmn * t0 E(Z, X),  R = dF/dKmm * t0 E(Z, Z)  (element-wise)

The jitter is treated as a constant in the gradient (it is 1e-10 of the diagonal).

Prediction
----------
Everything that does not depend on the query is precomputed (``alpha``, ``W``)::

    mean(x)        = mu + k(x, Z) alpha                                  O(M D + M P)
    var_latent(x)  = max(t0 + t2 - k(x, Z) W k(Z, x), 1e-12 (t0 + t2))  O(M^2)
    var_noisy(x)   = var_latent(x) + 1/beta

For FITC ``W = Kmm^-1 - Sigma`` with the FITC Lambda; for VFE the same expression with
``Lambda = s2 I`` is the DTC/Titsias predictive. Both equal ``k** - Q** + k*m Sigma km*``. The
variance floor guards against round-off making a variance zero or negative; in exact arithmetic
the latent variance is never below 0.

Precision of the variance: near the data ``k W k`` is close to ``t0 + t2`` and ``W`` is as
ill-conditioned as Kmm, so the variance carries an absolute round-off of order
``eps * cond(Kmm) * (t0 + t2)``, not a relative one (about 1e-13 of ``t0 + t2`` on a trained
model here). Compare implementations with a tolerance scaled by ``t0 + t2``.

Numerics
--------
Kmm is factorised with a jitter ladder: ``j = r * mean(diag k(Z, Z))`` for r = 1e-10, 1e-9, ...,
1e-4, the first that succeeds wins. The first rung is always applied, even to a matrix that would
factorise without it, so that a Cholesky that barely succeeds (exactly duplicated inducing
inputs) gives the same answer in every implementation instead of depending on round-off order.
Beyond 1e-4 a :class:`~kinect_recon.errors.NumericalError` names the matrix and the jitter tried.
Only Cholesky factors and triangular solves are used in the likelihood; ``W`` and the gradient
use ``L^-1`` and ``LA^-1`` obtained by triangular solves against the identity (O(M^3)), so that
their O(N M^2) work is matrix products.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal, cast

import numpy as np
import numpy.typing as npt

from ..errors import ModelError, NumericalError

Array = npt.NDArray[np.float64]
Method = Literal["fitc", "vfe"]

METHODS: tuple[str, ...] = ("fitc", "vfe")
#: Integer codes of the methods in :meth:`SparseGPModel.to_arrays` (a model file holds numbers only).
METHOD_CODES: dict[str, int] = {"fitc": 0, "vfe": 1}
#: Jitter rungs, relative to the mean diagonal of k(Z, Z); explicit so a port can copy them.
JITTER_LADDER: tuple[float, ...] = (1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4)
#: Floor of the latent predictive variance, relative to the prior variance t0 + t2.
VARIANCE_FLOOR: float = 1e-12
#: Version of the :meth:`SparseGPModel.to_arrays` layout.
FORMAT_VERSION: int = 1

_LOG_2PI = math.log(2.0 * math.pi)
# Training bounds, relative to the data scale (see `_log_bounds`): wide enough never to bind on
# sensible data, narrow enough that Kmm, Lambda and A stay finite and factorisable.
# The signal variance is capped at 100x the targets' second moment: a latent offset far larger
# than any offset seen is no sensible prior, and letting t0 grow (the optimiser trades it against
# the noise) makes W = Kmm^-1 - Sigma huge, so that t0 + t2 - k W k loses 6 digits to cancellation
# (measured: the prediction moved 1e-8 m with summation order at t0 <= 1e4 x, 1e-10 m at 100 x,
# with the same held-out error on the simulated benchmark).
_T0_RANGE = (1e-4, 1e2)
_T1_RANGE = (1e-4, 1e4)
_T2_RANGE = (1e-8, 1e4)
_NOISE_RANGE = (1e-6, 1e2)
_MEDIAN_SUBSAMPLE = 1000


# ------------------------------------------------------------------------------------------------
# Hyper-parameters and kernel


@dataclass(frozen=True)
class GPParams:
    """Kernel and noise hyper-parameters, all strictly positive.

    Attributes:
        t0: signal variance of the RBF part.
        t1: inverse squared length scale (``lengthscale = 1/sqrt(t1)``).
        t2: variance of the bias (constant) part.
        beta: noise precision; the noise variance is ``1/beta``.
    """

    t0: float
    t1: float
    t2: float
    beta: float

    def __post_init__(self) -> None:
        for name in ("t0", "t1", "t2", "beta"):
            raw = getattr(self, name)
            try:
                value = float(raw)
            except (TypeError, ValueError):
                value = math.nan
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"GP hyper-parameter {name} must be finite and > 0, got {raw!r}")
            object.__setattr__(self, name, value)

    @property
    def noise_variance(self) -> float:
        return 1.0 / self.beta

    def log_vector(self) -> Array:
        """``[log t0, log t1, log t2, log(1/beta)]``: the coordinates the optimiser works in."""
        return np.array([math.log(self.t0), math.log(self.t1), math.log(self.t2),
                         math.log(1.0 / self.beta)])

    @classmethod
    def from_log_vector(cls, theta: npt.ArrayLike) -> GPParams:
        t = np.asarray(theta, dtype=np.float64)
        if t.shape != (4,):
            raise ValueError(f"expected 4 log hyper-parameters, got shape {t.shape}")
        return cls(t0=math.exp(t[0]), t1=math.exp(t[1]), t2=math.exp(t[2]),
                   beta=1.0 / math.exp(t[3]))


def squared_distances(a: Array, b: Array) -> Array:
    """``|a_i - b_j|^2`` for the rows of ``a`` (n x d) and ``b`` (m x d), shape (n, m).

    Summed from coordinate differences in dimension order (a loop over the <= 15 dimensions, each
    step vectorised over n x m), not through ``|a|^2 + |b|^2 - 2 a.b``: equal points give exactly
    0 and the arithmetic is the Rust kernel's, term for term.
    """
    out = np.zeros((a.shape[0], b.shape[0]))
    for d in range(a.shape[1]):
        diff = a[:, d, None] - b[None, :, d]
        out += diff * diff
    return out


def kernel_matrix(a: Array, b: Array, t0: float, t1: float, t2: float) -> Array:
    """``k(a_i, b_j) = t0 * exp(-t1/2 * |a_i - b_j|^2) + t2``, shape (n, m); no noise term."""
    return t0 * np.exp(-0.5 * t1 * squared_distances(a, b)) + t2


# ------------------------------------------------------------------------------------------------
# Cholesky factorisation


def cholesky_with_jitter(K: Array, name: str = "Kmm") -> tuple[Array, float]:
    """Lower Cholesky factor of ``K + j I`` and the jitter ``j`` used.

    ``j = r * mean(diag K)`` for the first r of :data:`JITTER_LADDER` (1e-10 ... 1e-4) that
    makes the factorisation succeed; the first rung is always applied (see the module notes).

    Raises:
        NumericalError: ``K`` holds NaN or infinite entries, has a non-positive mean diagonal, or
            is not positive definite even with the largest jitter.
    """
    if not np.all(np.isfinite(K)):
        bad = int(np.count_nonzero(~np.isfinite(K)))
        raise NumericalError(f"{name} ({K.shape[0]}x{K.shape[1]}) has {bad} NaN or infinite "
                             "entries: check the inputs and hyper-parameters (no jitter can help)")
    scale = float(np.mean(np.diag(K)))
    if not scale > 0.0:
        raise NumericalError(f"{name} has mean diagonal {scale!r} <= 0: not a covariance matrix")
    eye = np.eye(K.shape[0])
    for rel in JITTER_LADDER:
        jitter = rel * scale
        try:
            factor = _sla().cholesky(K + jitter * eye, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            continue
        return factor, jitter
    raise NumericalError(
        f"Cholesky factorisation of {name} ({K.shape[0]}x{K.shape[1]}) failed even with jitter "
        f"{JITTER_LADDER[-1]:g} * mean diagonal = {JITTER_LADDER[-1] * scale:.3g} (tried "
        f"{JITTER_LADDER[0]:g} to {JITTER_LADDER[-1]:g} times {scale:.3g}): the matrix is not "
        "positive definite")


def _sla():  # type: ignore[no-untyped-def]
    """scipy.linalg, imported on first use: prediction (and so a reconstruct worker) needs no
    SciPy, only training and building a posterior do."""
    import scipy.linalg  # type: ignore[import-untyped]
    return scipy.linalg


def _minimize():  # type: ignore[no-untyped-def]
    import scipy.optimize  # type: ignore[import-untyped]
    return scipy.optimize.minimize


def _cholesky(K: Array, name: str) -> Array:
    """Cholesky factor of a matrix that is positive definite by construction (no jitter)."""
    if not np.all(np.isfinite(K)):
        raise NumericalError(f"{name} has NaN or infinite entries")
    try:
        return _sla().cholesky(K, lower=True, check_finite=False)
    except np.linalg.LinAlgError as exc:
        raise NumericalError(f"Cholesky factorisation of {name} ({K.shape[0]}x{K.shape[1]}) "
                             f"failed: {exc}") from None


def _solve_lower(L: Array, B: Array, *, transpose: bool = False) -> Array:
    """``L^-1 B`` or, with ``transpose``, ``L^-T B`` for a lower-triangular ``L``."""
    return _sla().solve_triangular(L, B, lower=True, trans="T" if transpose else "N",
                                check_finite=False)


# ------------------------------------------------------------------------------------------------
# Log marginal likelihood and gradient


@dataclass(frozen=True)
class LMLResult:
    """The (approximate) log marginal likelihood and, when asked for, its gradient.

    Attributes:
        value: log p(Y) under FITC, or the VFE evidence lower bound.
        grad: d value / d[log t0, log t1, log t2, log(1/beta)], or None.
        grad_Z: d value / dZ (M x D), or None.
        jitter: the jitter added to the diagonal of k(Z, Z).
    """

    value: float
    grad: Array | None
    grad_Z: Array | None
    jitter: float
    grad_scale: Array | None = None


@dataclass(frozen=True)
class _Evaluation:
    lml: LMLResult
    alpha: Array
    W: Array


def _evaluate(X: Array, Y: Array, Z: Array, params: GPParams, method: str, *, need_grad: bool,
              need_grad_Z: bool, r2_zx: Array | None = None,
              r2_zz: Array | None = None, need_grad_scale: bool = False) -> _Evaluation:
    """The formulas of the module docstring, for a zero-mean GP (Y already centred).

    ``r2_zx`` (M x N) and ``r2_zz`` (M x M) may be passed in so a training loop with fixed Z
    computes the distances once.
    """
    n, p = Y.shape
    m = Z.shape[0]
    t0, t1, t2, s2 = params.t0, params.t1, params.t2, params.noise_variance
    vfe = method == "vfe"
    if r2_zx is None:
        r2_zx = squared_distances(Z, X)
    if r2_zz is None:
        r2_zz = squared_distances(Z, Z)
    e_zx = np.exp(-0.5 * t1 * r2_zx)
    e_zz = np.exp(-0.5 * t1 * r2_zz)
    kmn = t0 * e_zx + t2
    kmm = t0 * e_zz + t2
    knn = t0 + t2

    L, jitter = cholesky_with_jitter(kmm, "Kmm = k(Z, Z)")
    V = _solve_lower(L, kmn)
    q = np.einsum("mn,mn->n", V, V)
    resid = knn - q                          # diag(Knn - Qnn), >= 0 up to round-off
    lam = np.full(n, s2) if vfe else np.maximum(resid, 0.0) + s2
    v_scaled = V / np.sqrt(lam)
    A = v_scaled @ v_scaled.T
    A[np.diag_indices(m)] += 1.0
    LA = _cholesky(A, "A = I + V Lambda^-1 V^T")
    U = _solve_lower(LA, V)
    y_over_lam = Y / lam[:, None]
    c = U @ y_over_lam

    log_det = float(np.sum(np.log(lam)) + 2.0 * np.sum(np.log(np.diag(LA))))
    quad = float(np.sum(Y * y_over_lam) - np.sum(c * c))
    trace = float(np.sum(resid))
    value = -0.5 * n * p * _LOG_2PI - 0.5 * p * log_det - 0.5 * quad
    if vfe:
        value -= 0.5 * p / s2 * trace

    la_t_c = _solve_lower(LA, c, transpose=True)     # LA^-T c = L^T alpha
    alpha = _solve_lower(L, la_t_c, transpose=True)
    eye = np.eye(m)
    L_inv = _solve_lower(L, eye)
    LA_inv = _solve_lower(LA, eye)
    # I - A^-1 has eigenvalues in [0, 1): forming it before the sandwich keeps W's round-off at
    # the scale of Kmm^-1 instead of subtracting two large matrices Kmm^-1 and Sigma.
    W = L_inv.T @ (eye - LA_inv.T @ LA_inv) @ L_inv
    W = 0.5 * (W + W.T)
    if not need_grad:
        return _Evaluation(LMLResult(value, None, None, jitter), alpha, W)

    # The gradient's O(N M^2) products go through L^-1 and LA^-1 as matrix products: BLAS gemm
    # is several times faster than a triangular solve with N right-hand sides here.
    a = (Y - U.T @ c) / lam[:, None]
    T = LA_inv.T @ U                                  # A^-1 V
    diag_c_inv = 1.0 / lam - np.einsum("mn,mn->n", U, U) / lam**2
    g = 0.5 * (np.einsum("np,np->n", a, a) - p * diag_c_inv)
    h = np.full(n, -0.5 * p / s2) if vfe else g
    inner = la_t_c @ a.T
    inner -= T * (p / lam)
    inner -= V * (2.0 * h)
    d_kmn = L_inv.T @ inner
    d_kmm = -0.5 * (alpha @ alpha.T) + 0.5 * p * W + L_inv.T @ ((V * h) @ V.T) @ L_inv
    d_knn = float(np.sum(h))
    d_s2 = float(np.sum(g)) + (0.5 * p / s2**2 * trace if vfe else 0.0)

    S = d_kmn * (t0 * e_zx)
    R = d_kmm * (t0 * e_zz)
    grad = np.array([
        float(np.sum(S) + np.sum(R)) + t0 * d_knn,
        -0.5 * t1 * float(np.sum(S * r2_zx) + np.sum(R * r2_zz)),
        t2 * (float(np.sum(d_kmn) + np.sum(d_kmm)) + d_knn),
        s2 * d_s2,
    ])
    grad_Z = None
    if need_grad_Z:
        R_sym = R + R.T
        grad_Z = -t1 * (Z * np.sum(S, axis=1)[:, None] - S @ X
                        + Z * np.sum(R_sym, axis=1)[:, None] - R_sym @ Z)
    grad_scale = None
    if need_grad_scale:
        # X and Z are the scaled inputs s * x, s * z; dk/dlog s_d = -t1 (s_d (a_d - b_d))^2 t0 E,
        # summed without forming the per-dimension distance matrices.
        sq_zx = (Z * Z * np.sum(S, axis=1)[:, None]).sum(0) - 2.0 * np.einsum("md,md->d", Z, S @ X) \
            + (X * X * np.sum(S, axis=0)[:, None]).sum(0)
        sq_zz = (Z * Z * (np.sum(R, axis=1) + np.sum(R, axis=0))[:, None]).sum(0) \
            - 2.0 * np.einsum("md,md->d", Z, R @ Z)
        grad_scale = -t1 * (sq_zx + sq_zz)
    return _Evaluation(LMLResult(value, grad, grad_Z, jitter, grad_scale), alpha, W)


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"unknown sparse GP method {method!r}; expected one of {METHODS}")
    return method


def _as_matrix(name: str, value: npt.ArrayLike, *, cols: int | None = None) -> Array:
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name} must be a non-empty 2-D array, got shape {arr.shape}")
    if cols is not None and arr.shape[1] != cols:
        raise ValueError(f"{name} must have {cols} columns, got shape {arr.shape}")
    finite = np.isfinite(arr)
    if not np.all(finite):
        row = int(np.argwhere(~finite)[0][0])
        raise NumericalError(f"{name} has {int(np.count_nonzero(~finite))} NaN or infinite "
                             f"values (first in row {row}); a GP cannot use them")
    return arr


def _as_data(X: npt.ArrayLike, Y: npt.ArrayLike) -> tuple[Array, Array]:
    x = _as_matrix("X", X)
    y = _as_matrix("Y", Y)
    if y.shape[0] != x.shape[0]:
        raise ValueError(f"X and Y must have the same number of rows, got {x.shape[0]} and "
                         f"{y.shape[0]}")
    return x, y


def log_marginal_likelihood(X: npt.ArrayLike, Y: npt.ArrayLike, Z: npt.ArrayLike,
                            params: GPParams, method: Method = "fitc", *, grad: bool = True,
                            grad_Z: bool = False) -> LMLResult:
    """FITC log marginal likelihood or VFE lower bound of a zero-mean GP, with its gradient.

    ``Y`` is used as given (subtract a prior mean first if there is one). The gradient is with
    respect to ``[log t0, log t1, log t2, log(1/beta)]`` and, with ``grad_Z``, the inducing
    inputs. Cost O(N M^2) time, O(N M) memory; formulas in the module docstring.
    """
    x, y = _as_data(X, Y)
    z = _as_matrix("Z", Z, cols=x.shape[1])
    return _evaluate(x, y, z, params, _check_method(method), need_grad=grad or grad_Z,
                     need_grad_Z=grad_Z).lml


# ------------------------------------------------------------------------------------------------
# The fitted model


@dataclass(frozen=True, eq=False)
class SparseGPModel:
    """A fitted per-joint sparse GP: everything prediction needs, and a summary of training.

    Build it with :func:`fit_sparse_gp` (training) or :func:`build_sparse_gp` (given
    hyper-parameters); store it with :meth:`to_arrays` / :meth:`from_arrays`. The arrays are
    read-only copies.

    Attributes:
        method: ``"fitc"`` or ``"vfe"``.
        t0, t1, t2, beta: the hyper-parameters (see :class:`GPParams`).
        Z: inducing inputs (M, D).
        alpha: (M, P), ``mean(x) = prior + k(x, Z) @ alpha``.
        W: (M, M) symmetric, ``var(x) = t0 + t2 - k(x, Z) @ W @ k(Z, x)`` (latent).
        prior: (P,) prior mean (zeros when fitted with ``prior_mean=False``).
        n_train: number of training points N.
        lml: log marginal likelihood (FITC) or ELBO (VFE) at the final parameters.
        n_iter: L-BFGS-B iterations run (0 when not optimised).
        jitter: jitter added to the diagonal of k(Z, Z).
        input_scale: (D,) per-dimension input scale ``s``: the kernel sees ``s * x`` (an ARD
            kernel with length scales ``1 / (sqrt(t1) s_d)``; ones for the paper's isotropic
            kernel). ``Z`` is stored in the scaled space.
        shrink: exponent ``p`` of the fallback to the prior mean: the mean is
            ``prior + max(0, 1 - (r(x) / reach)^knee)^p (mean(x) - prior)``, ``r`` the
            :meth:`relative_variance` (0: no fallback, the paper's GP; inf: the mean is the
            prior, the floor).
        reach: the relative variance in (0, 1] at which the mean is the prior (1: only far
            from every training input; smaller: the fallback is complete already where an
            input is only somewhat novel).
        knee: the power of ``r / reach`` in the gate, >= 1 (1: the gate falls from the start;
            2: it stays near 1 close to the training data, then falls to the reach).
    """

    method: str
    t0: float
    t1: float
    t2: float
    beta: float
    Z: Array
    alpha: Array
    W: Array
    prior: Array
    n_train: int
    lml: float
    n_iter: int
    jitter: float
    input_scale: Array | None = None
    shrink: float = 0.0
    reach: float = 1.0
    knee: float = 1.0
    #: Where this GP's relative variance runs on another scale than the model it stands in for
    #: (a smooth copy, ``train.with_smooth_copies``): the gate reads ``r / gate_scale``, in
    #: (0, 1]; 1: its own ``r``. Only the gate: ``relative_variance`` (the novelty) is unchanged.
    gate_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ModelError(f"unknown sparse GP method {self.method!r}; expected one of {METHODS}")
        try:
            GPParams(self.t0, self.t1, self.t2, self.beta)
        except ValueError as exc:
            raise ModelError(str(exc)) from None
        arrays = {}
        for name in ("Z", "alpha", "W", "prior"):
            arr = np.array(getattr(self, name), dtype=np.float64, order="C")
            if not np.all(np.isfinite(arr)):
                raise ModelError(f"sparse GP array {name} has NaN or infinite values")
            arr.flags.writeable = False
            arrays[name] = arr
        z, alpha, w, prior = arrays["Z"], arrays["alpha"], arrays["W"], arrays["prior"]
        if z.ndim != 2 or z.shape[0] < 1 or z.shape[1] < 1:
            raise ModelError(f"Z must be (M, D), got shape {z.shape}")
        m = z.shape[0]
        if prior.ndim != 1 or prior.shape[0] < 1:
            raise ModelError(f"prior must be (P,), got shape {prior.shape}")
        if alpha.shape != (m, prior.shape[0]):
            raise ModelError(f"alpha must have shape ({m}, {prior.shape[0]}), got {alpha.shape}")
        if w.shape != (m, m):
            raise ModelError(f"W must have shape ({m}, {m}), got {w.shape}")
        scale = np.ones(z.shape[1]) if self.input_scale is None else np.array(self.input_scale, dtype=np.float64)
        if scale.shape != (z.shape[1],) or not np.all(np.isfinite(scale)) or not np.all(scale > 0):
            raise ModelError(f"input_scale must be {z.shape[1]} finite values > 0, got shape {scale.shape}")
        scale.flags.writeable = False
        arrays["input_scale"] = scale
        shrink = float(self.shrink)
        if not shrink >= 0:
            raise ModelError(f"shrink must be >= 0 (inf: the mean is the prior), got {self.shrink!r}")
        object.__setattr__(self, "shrink", shrink)
        reach = float(self.reach)
        if not 0.0 < reach <= 1.0:
            raise ModelError(f"reach must be in (0, 1], got {self.reach!r}")
        object.__setattr__(self, "reach", reach)
        knee = float(self.knee)
        if not (knee >= 1.0 and math.isfinite(knee)):
            raise ModelError(f"knee must be finite and >= 1, got {self.knee!r}")
        object.__setattr__(self, "knee", knee)
        gate_scale = float(self.gate_scale)
        if not 0.0 < gate_scale <= 1.0:
            raise ModelError(f"gate_scale must be in (0, 1], got {self.gate_scale!r}")
        object.__setattr__(self, "gate_scale", gate_scale)
        for name, arr in arrays.items():
            object.__setattr__(self, name, arr)
        # Latent variance far from every inducing input, where k(x, Z) = t2: what r(x) is
        # relative to (the RBF part has nothing left to say there).
        far = (self.t0 + self.t2) - self.t2 * self.t2 * float(np.sum(self.W))
        object.__setattr__(self, "_far_variance", max(far, VARIANCE_FLOOR * (self.t0 + self.t2)))
        for name in ("lml", "jitter"):
            value = float(getattr(self, name))
            if math.isnan(value):
                raise ModelError(f"{name} is NaN")
            object.__setattr__(self, name, value)
        for name in ("n_train", "n_iter"):
            object.__setattr__(self, name, int(getattr(self, name)))

    @property
    def params(self) -> GPParams:
        return GPParams(self.t0, self.t1, self.t2, self.beta)

    @property
    def input_dim(self) -> int:
        return int(self.Z.shape[1])

    @property
    def n_inducing(self) -> int:
        return int(self.Z.shape[0])

    @property
    def output_dim(self) -> int:
        return int(self.prior.shape[0])

    def _variance(self, latent: Array, include_noise: bool) -> Array:
        var = np.maximum(latent, VARIANCE_FLOOR * (self.t0 + self.t2))
        return var + 1.0 / self.beta if include_noise else var

    @property
    def far_variance(self) -> float:
        """Latent variance far from the data (``k(x, Z) = t2``): ``t0 + t2 - t2^2 1^T W 1``."""
        return float(self._far_variance)  # type: ignore[attr-defined]

    def relative_variance(self, latent: Array) -> Array:
        """``r = latent / far_variance`` clipped to [0, 1]: 0 on the data, 1 far from it."""
        return np.clip(np.asarray(latent) / self.far_variance, 0.0, 1.0)

    @property
    def gate_reach(self) -> float:
        """``reach * gate_scale``: the relative variance at which the gate reaches the prior
        (what the Rust core is given as its reach)."""
        return self.reach * self.gate_scale

    def gate(self, latent: Array) -> Array:
        """The fallback weight ``max(0, 1 - (r / reach')^knee)^shrink`` of the mean's departure
        from the prior, ``reach' = reach * gate_scale`` (:attr:`gate_reach`)."""
        if self.shrink == 0.0:
            return np.ones_like(np.asarray(latent, dtype=np.float64))
        x = self.relative_variance(latent) / self.gate_reach
        return np.maximum(1.0 - (x if self.knee == 1.0 else x ** self.knee), 0.0) ** self.shrink

    def _scaled(self, xq: Array) -> Array:
        return xq * cast(Array, self.input_scale)   # an array from __post_init__ on

    def predict(self, Xq: npt.ArrayLike, *, include_noise: bool = False) -> tuple[Array, Array]:
        """Vectorised prediction for a batch of queries ``Xq`` (n, D).

        Returns ``mean`` (n, P) and ``var`` (n,), the latent variance of f(x) (shared by the P
        outputs), or that plus the noise ``1/beta`` with ``include_noise``; floored at
        ``VARIANCE_FLOOR * (t0 + t2)``. The mean falls back to the prior with ``shrink``.
        """
        xq = self._scaled(_as_matrix("Xq", Xq, cols=self.input_dim))
        k = kernel_matrix(xq, self.Z, self.t0, self.t1, self.t2)
        latent = self._variance((self.t0 + self.t2) - np.einsum("nm,nm->n", k @ self.W, k), False)
        mean = self.prior + self.gate(latent)[:, None] * (k @ self.alpha)
        return mean, latent + 1.0 / self.beta if include_noise else latent

    def predict_one(self, x: npt.ArrayLike, *, include_noise: bool = False) -> tuple[Array, float]:
        """One query ``x`` (D,): ``mean`` (P,) and ``var``; the per-frame path the Rust core runs.

        Cost: k(x, Z) O(M D), the mean O(M P), the variance O(M^2).
        """
        m, v, _ = self.predict_gated(x, include_noise=include_noise)
        return m, v

    def predict_gated(self, x: npt.ArrayLike, *, include_noise: bool = False) -> tuple[Array, float, float]:
        """:meth:`predict_one` and the gate ``(1 - r)^shrink`` it applied (1 without shrink)."""
        xq = _as_matrix("x", np.reshape(np.asarray(x, dtype=np.float64), (1, -1)),
                        cols=self.input_dim)
        k = kernel_matrix(self._scaled(xq), self.Z, self.t0, self.t1, self.t2)[0]
        latent = float(self._variance(np.array([(self.t0 + self.t2) - float(k @ (self.W @ k))]), False)[0])
        g = float(self.gate(np.array([latent]))[0])
        mean = self.prior + g * (k @ self.alpha)
        return mean, latent + 1.0 / self.beta if include_noise else latent, g

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The model as named float64/int64 arrays (scalars 0-d), for ``np.savez``; no pickle.

        ``method`` is stored as its code in :data:`METHOD_CODES`.
        """
        return {
            "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
            "method": np.array(METHOD_CODES[self.method], dtype=np.int64),
            "t0": np.array(self.t0), "t1": np.array(self.t1), "t2": np.array(self.t2),
            "beta": np.array(self.beta),
            "Z": self.Z.copy(), "alpha": self.alpha.copy(), "W": self.W.copy(),
            "prior": self.prior.copy(),
            "n_train": np.array(self.n_train, dtype=np.int64),
            "lml": np.array(self.lml),
            "n_iter": np.array(self.n_iter, dtype=np.int64),
            "jitter": np.array(self.jitter),
            "input_scale": self.input_scale.copy(),  # type: ignore[union-attr]
            "shrink": np.array(self.shrink),
            **({"reach": np.array(self.reach)} if self.reach != 1.0 else {}),
            **({"knee": np.array(self.knee)} if self.knee != 1.0 else {}),
            **({"gate_scale": np.array(self.gate_scale)} if self.gate_scale != 1.0 else {}),
        }

    @classmethod
    def from_arrays(cls, d: Mapping[str, npt.ArrayLike]) -> SparseGPModel:
        """Inverse of :meth:`to_arrays` (exact). Raises :class:`ModelError` on a bad mapping."""
        required = ("format_version", "method", "t0", "t1", "t2", "beta", "Z", "alpha", "W",
                    "prior", "n_train", "lml", "n_iter", "jitter")
        missing = [k for k in required if k not in d]
        if missing:
            raise ModelError(f"sparse GP arrays lack {', '.join(missing)}")

        def scalar(name: str) -> float:
            arr = np.asarray(d[name])
            if arr.shape != () or arr.dtype.kind not in "iuf":
                raise ModelError(f"sparse GP field {name} must be a numeric scalar, got "
                                 f"shape {arr.shape} dtype {arr.dtype}")
            return float(arr)

        def integer(name: str) -> int:
            value = scalar(name)
            if value != int(value):
                raise ModelError(f"sparse GP field {name} must be an integer, got {value!r}")
            return int(value)

        version = integer("format_version")
        if version != FORMAT_VERSION:
            raise ModelError(f"sparse GP arrays have format version {version}, this code reads "
                             f"{FORMAT_VERSION}")
        code = integer("method")
        methods = {v: k for k, v in METHOD_CODES.items()}
        if code not in methods:
            raise ModelError(f"unknown sparse GP method code {code}")
        # input_scale and shrink came later: files without them hold isotropic, unshrunk GPs.
        scale = np.asarray(d["input_scale"]) if "input_scale" in d else None
        if scale is not None and scale.dtype.kind not in "iuf":
            raise ModelError(f"sparse GP field input_scale must be numeric, got dtype {scale.dtype}")
        return cls(method=methods[code], t0=scalar("t0"), t1=scalar("t1"), t2=scalar("t2"),
                   beta=scalar("beta"), Z=np.asarray(d["Z"]), alpha=np.asarray(d["alpha"]),
                   W=np.asarray(d["W"]), prior=np.asarray(d["prior"]), n_train=integer("n_train"),
                   lml=scalar("lml"), n_iter=integer("n_iter"), jitter=scalar("jitter"),
                   input_scale=scale, shrink=scalar("shrink") if "shrink" in d else 0.0,
                   reach=scalar("reach") if "reach" in d else 1.0, knee=scalar("knee") if "knee" in d else 1.0,
                   gate_scale=scalar("gate_scale") if "gate_scale" in d else 1.0)


def build_sparse_gp(X: npt.ArrayLike, Y: npt.ArrayLike, Z: npt.ArrayLike, params: GPParams,
                    method: Method = "fitc", *, prior_mean: bool = True,
                    n_iter: int = 0, input_scale: npt.ArrayLike | None = None,
                    shrink: float = 0.0, reach: float = 1.0, knee: float = 1.0) -> SparseGPModel:
    """The posterior of the sparse GP for given hyper-parameters and inducing inputs.

    ``Y`` is the raw target; with ``prior_mean`` its per-output mean is the prior mean, which is
    subtracted before conditioning and added back in prediction. ``X`` is in the original input
    space and ``Z`` in the scaled one (``input_scale`` times the original; ones by default).
    """
    x, y = _as_data(X, Y)
    z = _as_matrix("Z", Z, cols=x.shape[1])
    _check_method(method)
    scale = np.ones(x.shape[1]) if input_scale is None else np.asarray(input_scale, dtype=np.float64)
    prior = y.mean(axis=0) if prior_mean else np.zeros(y.shape[1])
    ev = _evaluate(x * scale, y - prior, z, params, method, need_grad=False, need_grad_Z=False)
    return SparseGPModel(method=method, t0=params.t0, t1=params.t1, t2=params.t2,
                         beta=params.beta, Z=z, alpha=ev.alpha, W=ev.W, prior=prior,
                         n_train=x.shape[0], lml=ev.lml.value, n_iter=n_iter,
                         jitter=ev.lml.jitter, input_scale=scale, shrink=shrink, reach=reach, knee=knee)


# ------------------------------------------------------------------------------------------------
# Training


def kmeans_inducing(X: npt.ArrayLike, M: int, *, seed: int = 0, n_iter: int = 10) -> Array:
    """Inducing inputs: k-means++ seeding then ``n_iter`` Lloyd iterations (deterministic).

    ``numpy.random.default_rng(seed)`` drives the seeding: the first centre is a uniform draw,
    each next one a draw with probability proportional to the squared distance to the nearest
    centre so far. With N <= M every training point is used (duplicates included: the jitter
    copes). If fewer than M distinct points exist the seeding stops early, so fewer than M
    centres come back rather than duplicates. Lloyd iterations keep an empty cluster's centre.
    """
    x = _as_matrix("X", X)
    if M < 1:
        raise ValueError(f"the number of inducing inputs must be >= 1, got {M}")
    n = x.shape[0]
    if n <= M:
        return x.copy()
    rng = np.random.default_rng(seed)
    centres = [x[int(rng.integers(n))]]
    d2 = squared_distances(x, centres[0][None, :])[:, 0]
    while len(centres) < M:
        total = float(np.sum(d2))
        if not total > 0.0:
            break                       # every point already coincides with a centre
        u = rng.random() * total
        idx = min(int(np.searchsorted(np.cumsum(d2), u, side="right")), n - 1)
        centres.append(x[idx])
        d2 = np.minimum(d2, squared_distances(x, x[idx][None, :])[:, 0])
    z = np.array(centres)
    for _ in range(n_iter):
        labels = np.argmin(squared_distances(x, z), axis=1)
        counts = np.bincount(labels, minlength=z.shape[0])
        filled = counts > 0
        new = z.copy()
        for d in range(x.shape[1]):
            sums = np.bincount(labels, weights=x[:, d], minlength=z.shape[0])
            new[filled, d] = sums[filled] / counts[filled]
        if np.array_equal(new, z):
            break
        z = new
    return z


def median_squared_distance(X: npt.ArrayLike, *, seed: int = 0) -> float:
    """Median of ``|x_i - x_j|^2`` over pairs i < j (of a seeded 1000-point subsample if N is
    larger); 1.0 when undefined (N < 2 or all points equal)."""
    x = _as_matrix("X", X)
    n = x.shape[0]
    if n > _MEDIAN_SUBSAMPLE:
        rng = np.random.default_rng(seed)
        x = x[np.sort(rng.permutation(n)[:_MEDIAN_SUBSAMPLE])]
        n = _MEDIAN_SUBSAMPLE
    if n < 2:
        return 1.0
    med = float(np.median(squared_distances(x, x)[np.triu_indices(n, k=1)]))
    return med if med > 0.0 else 1.0


def _data_scales(Y: Array) -> tuple[float, float]:
    """Mean per-output variance and mean second moment of the (centred) targets; 1.0 if zero."""
    var = float(np.mean(np.var(Y, axis=0)))
    second = float(np.mean(Y * Y))
    var = var if var > 0.0 else (second if second > 0.0 else 1.0)
    return var, max(second, var)


def initial_params(X: npt.ArrayLike, Y: npt.ArrayLike, *, seed: int = 0) -> GPParams:
    """Starting point from the data: ``t0 = var(Y)``, ``t1 = 1/median |x_i - x_j|^2``,
    ``t2 = 0.01 var(Y)``, noise ``0.1 var(Y)`` (var: the mean per-output variance of the
    already-centred Y)."""
    x, y = _as_data(X, Y)
    var, _ = _data_scales(y)
    return GPParams(t0=var, t1=1.0 / median_squared_distance(x, seed=seed), t2=0.01 * var,
                    beta=1.0 / (0.1 * var))


def _log_bounds(y: Array, med: float) -> list[tuple[float, float]]:
    """Bounds on [log t0, log t1, log t2, log s2] scaled to the data (see the ``_*_RANGE``)."""
    var, second = _data_scales(y)

    def rng(lo_scale: float, hi_scale: float, bounds: tuple[float, float]) -> tuple[float, float]:
        return math.log(bounds[0] * lo_scale), math.log(bounds[1] * hi_scale)

    # t0, t2 and the noise may need the second moment when there is no prior mean to remove.
    return [rng(var, second, _T0_RANGE), rng(1.0 / med, 1.0 / med, _T1_RANGE),
            rng(var, second, _T2_RANGE), rng(var, second, _NOISE_RANGE)]


KERNELS: tuple[str, ...] = ("iso", "ard")
#: How far (x or /) the fitted ARD scales may move from the standardised start.
_ARD_RANGE = 100.0


def standardising_scale(X: npt.ArrayLike) -> Array:
    """``1 / std`` of each input column (1 for a constant column): the ARD starting scales."""
    x = _as_matrix("X", X)
    sd = np.std(x, axis=0)
    return np.where(sd > 1e-12, 1.0 / np.where(sd > 1e-12, sd, 1.0), 1.0)


def fit_sparse_gp(X: npt.ArrayLike, Y: npt.ArrayLike, *, M: int = 128, method: Method = "fitc",
                  prior_mean: bool = True, optimize_inducing: bool = False, max_iter: int = 200,
                  seed: int = 0, kmeans_iter: int = 10, kernel: str = "iso") -> SparseGPModel:
    """Fit a sparse GP: k-means inducing inputs, then L-BFGS-B on the log marginal likelihood.

    Args:
        X: (N, D) inputs.  Y: (N, P) targets.
        M: number of inducing inputs (all N points when N <= M).
        method: ``"fitc"`` or ``"vfe"`` (maximise the Titsias bound).
        prior_mean: subtract (and learn) the per-output mean of Y; otherwise the prior mean is 0.
        optimize_inducing: optimise Z jointly with the hyper-parameters (``kernel="iso"`` only).
        max_iter: L-BFGS-B iteration limit (0 keeps the initial hyper-parameters).
        seed: seed of the k-means++ draws and of the median-distance subsample.
        kmeans_iter: Lloyd iterations after the k-means++ seeding.
        kernel: ``"iso"`` (the paper's: one length scale) or ``"ard"`` (one per input
            dimension, GPy's ``RBF(ARD=True)``): the inputs are scaled by ``s`` (D,), fitted in
            log space with ``t1 = 1``, starting from the standardised inputs
            (:func:`standardising_scale` times ``1/sqrt(median squared distance)``); k-means
            runs on the standardised inputs.

    The optimiser minimises ``-lml / (N P)`` (per-datum, so its tolerances mean the same for
    any N) in log coordinates, within bounds scaled to the data, starting from
    :func:`initial_params`. Deterministic for given inputs and seed.

    Raises:
        NumericalError: X or Y holds NaN or infinite values, or a factorisation fails.
    """
    x, y = _as_data(X, Y)
    _check_method(method)
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; expected one of {KERNELS}")
    if max_iter < 0:
        raise ValueError(f"max_iter must be >= 0, got {max_iter}")
    if kernel == "ard":
        return _fit_ard(x, y, M=M, method=method, prior_mean=prior_mean, max_iter=max_iter,
                        seed=seed, kmeans_iter=kmeans_iter)
    prior = y.mean(axis=0) if prior_mean else np.zeros(y.shape[1])
    yc = y - prior
    z0 = kmeans_inducing(x, M, seed=seed, n_iter=kmeans_iter)
    med = median_squared_distance(x, seed=seed)
    start = initial_params(x, yc, seed=seed)
    n, p = yc.shape
    m, dim = z0.shape
    scale = float(n * p)
    r2_zx = None if optimize_inducing else squared_distances(z0, x)
    r2_zz = None if optimize_inducing else squared_distances(z0, z0)

    def objective(theta: Array) -> tuple[float, Array]:
        params = GPParams.from_log_vector(theta[:4])
        z = theta[4:].reshape(m, dim) if optimize_inducing else z0
        res = _evaluate(x, yc, z, params, method, need_grad=True, need_grad_Z=optimize_inducing,
                        r2_zx=r2_zx, r2_zz=r2_zz).lml
        assert res.grad is not None
        grad = res.grad if res.grad_Z is None else np.concatenate([res.grad, res.grad_Z.ravel()])
        return -res.value / scale, -grad / scale

    theta0 = start.log_vector()
    bounds = _log_bounds(yc, med)
    theta0 = np.clip(theta0, [b[0] for b in bounds], [b[1] for b in bounds])
    if optimize_inducing:
        theta0 = np.concatenate([theta0, z0.ravel()])
        bounds = bounds + [(None, None)] * (m * dim)  # type: ignore[list-item]
    n_iter = 0
    if max_iter > 0:
        result = _minimize()(objective, theta0, jac=True, method="L-BFGS-B",
                                         bounds=bounds, options={"maxiter": max_iter})
        theta0, n_iter = result.x, int(result.nit)
    params = GPParams.from_log_vector(theta0[:4])
    z = theta0[4:].reshape(m, dim) if optimize_inducing else z0
    return build_sparse_gp(x, y, z, params, method, prior_mean=prior_mean, n_iter=n_iter)


def _fit_ard(x: Array, y: Array, *, M: int, method: Method, prior_mean: bool, max_iter: int,
             seed: int, kmeans_iter: int) -> SparseGPModel:
    """:func:`fit_sparse_gp` with ``kernel="ard"``: theta = log t0, log t2, log s2, log s (D)."""
    prior = y.mean(axis=0) if prior_mean else np.zeros(y.shape[1])
    yc = y - prior
    std_scale = standardising_scale(x)
    xs = x * std_scale
    z_std = kmeans_inducing(xs, M, seed=seed, n_iter=kmeans_iter)
    med = median_squared_distance(xs, seed=seed)
    scale0 = std_scale / math.sqrt(med)
    z0 = z_std / std_scale                          # the inducing inputs in the original space
    iso = initial_params(xs / math.sqrt(med), yc, seed=seed)   # t1 = 1 at the median distance
    n, p = yc.shape
    norm = float(n * p)
    bounds_iso = _log_bounds(yc, 1.0)

    def unpack(theta: Array) -> tuple[GPParams, Array]:
        return (GPParams(t0=math.exp(theta[0]), t1=1.0, t2=math.exp(theta[1]), beta=math.exp(-theta[2])),
                np.exp(theta[3:]))

    def objective(theta: Array) -> tuple[float, Array]:
        params, scale = unpack(theta)
        xs_, zs_ = x * scale, z0 * scale
        # The distances by one matrix product while searching (round-off ~1e-16 of |x|^2, far
        # below what moves the optimum); the final posterior sums them exactly, as everywhere.
        r2_zx = np.maximum((zs_ * zs_).sum(1)[:, None] + (xs_ * xs_).sum(1)[None, :] - 2.0 * zs_ @ xs_.T, 0.0)
        r2_zz = np.maximum((zs_ * zs_).sum(1)[:, None] + (zs_ * zs_).sum(1)[None, :] - 2.0 * zs_ @ zs_.T, 0.0)
        res = _evaluate(xs_, yc, zs_, params, method, need_grad=True, need_grad_Z=False,
                        need_grad_scale=True, r2_zx=r2_zx, r2_zz=r2_zz).lml
        assert res.grad is not None and res.grad_scale is not None
        grad = np.concatenate([[res.grad[0], res.grad[2], res.grad[3]], res.grad_scale])
        return -res.value / norm, -grad / norm

    log_s0 = np.log(scale0)
    theta0 = np.concatenate([[math.log(iso.t0), math.log(iso.t2), math.log(1.0 / iso.beta)], log_s0])
    span = math.log(_ARD_RANGE)
    bounds = [bounds_iso[0], bounds_iso[2], bounds_iso[3]] + [(v - span, v + span) for v in log_s0]
    theta0 = np.clip(theta0, [b[0] for b in bounds], [b[1] for b in bounds])
    n_iter = 0
    if max_iter > 0:
        result = _minimize()(objective, theta0, jac=True, method="L-BFGS-B",
                                         bounds=bounds, options={"maxiter": max_iter})
        theta0, n_iter = result.x, int(result.nit)
    params, scale = unpack(theta0)
    return build_sparse_gp(x, y, z0 * scale, params, method, prior_mean=prior_mean, n_iter=n_iter,
                           input_scale=scale)
