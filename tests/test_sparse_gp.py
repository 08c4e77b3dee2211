"""The NumPy reference sparse GP (kinect_recon.reference.sparse_gp): GPy agreement, gradients,
training, storage and numerical failure modes.

GPy 1.15.0 is a declared test dependency (``pip install .[test]``): these tests fail, not skip,
without it.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from kinect_recon.errors import ModelError, NumericalError
from kinect_recon.reference.sparse_gp import (JITTER_LADDER, METHODS, VARIANCE_FLOOR, GPParams,
                                              Method, SparseGPModel, build_sparse_gp,
                                              cholesky_with_jitter, fit_sparse_gp,
                                              initial_params, kernel_matrix, kmeans_inducing,
                                              log_marginal_likelihood)

with warnings.catch_warnings():
    # GPy's import chain (paramz, matplotlib probing) may warn under pytest's filterwarnings=error.
    warnings.simplefilter("ignore", DeprecationWarning)
    warnings.simplefilter("ignore", PendingDeprecationWarning)
    import GPy  # type: ignore[import-untyped]
    from GPy.inference.latent_function_inference import FITC  # type: ignore[import-untyped]

N_GPY, D_GPY, M_GPY = 200, 6, 15
PARAMS = GPParams(t0=0.8, t1=0.7, t2=0.05, beta=1.0 / 0.02)


def _smooth(X: np.ndarray) -> np.ndarray:
    return 0.1 * np.column_stack([np.sin(2 * X[:, 0]), np.cos(1.5 * X[:, 1]),
                                  np.sin(X[:, 2] + X[:, 3])])


@pytest.fixture(scope="module")
def gpy_data() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(20240611)
    X = rng.uniform(-1, 1, (N_GPY, D_GPY))
    Y = 10 * _smooth(X) + np.array([0.5, -0.3, 0.2]) + 0.1 * rng.standard_normal((N_GPY, 3))
    Z = X[rng.permutation(N_GPY)[:M_GPY]] + 0.05 * rng.standard_normal((M_GPY, D_GPY))
    Xq = rng.uniform(-1.5, 1.5, (40, D_GPY))
    return X, Y, Z, Xq


def _gpy_kernel(params: GPParams, dim: int) -> GPy.kern.Kern:
    return (GPy.kern.RBF(dim, variance=params.t0, lengthscale=1.0 / np.sqrt(params.t1))
            + GPy.kern.Bias(dim, variance=params.t2))


def _gpy_model(method: str, X: np.ndarray, Y: np.ndarray, Z: np.ndarray, jitter: float):
    """GPy's FITC or VarDTC model at PARAMS, factorising the same Kmm + jitter*I as ours.

    GPy always adds its own ``const_jitter`` to Kmm (1e-6 for FITC, 1e-8 for VarDTC); setting it
    to the jitter our implementation used makes both factorise the same matrix.
    """
    kern = _gpy_kernel(PARAMS, X.shape[1])
    if method == "fitc":
        inference = FITC()
        inference.const_jitter = jitter
        return GPy.core.SparseGP(X, Y, Z.copy(), kern,
                                 GPy.likelihoods.Gaussian(variance=PARAMS.noise_variance),
                                 inference_method=inference)
    model = GPy.models.SparseGPRegression(X, Y, kernel=kern, Z=Z.copy())
    model.inference_method.const_jitter = jitter
    model.likelihood.variance = PARAMS.noise_variance    # re-runs inference with the new jitter
    return model


def _gpy_lml(model) -> float:
    return float(np.asarray(model.log_likelihood()).reshape(()))   # VarDTC gives a (1, 1) array


def _gpy_log_grad(model, params: GPParams) -> np.ndarray:
    """GPy's d log p / d(natural parameter), mapped to our [log t0, log t1, log t2, log s2]."""
    rbf, bias = model.kern.rbf, model.kern.bias
    lengthscale = float(rbf.lengthscale[0])
    return np.array([
        float(rbf.variance.gradient[0]) * params.t0,
        float(rbf.lengthscale.gradient[0]) * (-0.5 * lengthscale),  # l = t1^-1/2
        float(bias.variance.gradient[0]) * params.t2,
        float(model.likelihood.variance.gradient[0]) * params.noise_variance,
    ])


# ------------------------------------------------------------------------------------------------
# Kernel and agreement with GPy


def test_kernel_matches_hand_computed_values() -> None:
    a = np.array([[0.0, 0.0], [3.0, 4.0]])
    b = np.array([[1.0, 2.0], [3.0, 4.0]])
    k = kernel_matrix(a, b, 2.0, 0.5, 0.1)
    assert k[0, 0] == pytest.approx(2.0 * np.exp(-1.25) + 0.1, rel=1e-15)
    assert k[1, 1] == 2.1                       # equal points: distance exactly 0


@pytest.mark.parametrize("method", METHODS)
def test_agrees_with_gpy(method: Method, gpy_data) -> None:
    X, Y, Z, Xq = gpy_data
    mu = Y.mean(axis=0)
    ours = build_sparse_gp(X, Y, Z, PARAMS, method, prior_mean=True)
    assert ours.jitter == pytest.approx(JITTER_LADDER[0] * (PARAMS.t0 + PARAMS.t2), rel=1e-12)
    # GPy has a zero prior mean: give it the centred targets and add the mean back.
    gpy = _gpy_model(method, X, Y - mu, Z, ours.jitter)

    np.testing.assert_allclose(ours.lml, _gpy_lml(gpy), rtol=1e-9)
    for include_noise in (False, True):
        mean, var = ours.predict(Xq, include_noise=include_noise)
        g_mean, g_var = gpy.predict(Xq, include_likelihood=include_noise)
        np.testing.assert_allclose(mean, g_mean + mu, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(var, g_var[:, 0], rtol=1e-8)
    # The latent variance is really latent: the noisy one adds exactly 1/beta.
    np.testing.assert_allclose(ours.predict(Xq, include_noise=True)[1] - ours.predict(Xq)[1],
                               PARAMS.noise_variance, rtol=1e-12)


def test_vfe_gradient_agrees_with_gpy(gpy_data) -> None:
    X, Y, Z, _ = gpy_data
    Yc = Y - Y.mean(axis=0)
    ours = log_marginal_likelihood(X, Yc, Z, PARAMS, "vfe", grad_Z=True)
    assert ours.grad is not None and ours.grad_Z is not None
    gpy = _gpy_model("vfe", X, Yc, Z, ours.jitter)
    np.testing.assert_allclose(ours.grad, _gpy_log_grad(gpy, PARAMS), rtol=1e-8)
    np.testing.assert_allclose(ours.grad_Z, np.asarray(gpy.Z.gradient), rtol=1e-7, atol=1e-8)


def test_fitc_gradient_agrees_with_gpy_single_output(gpy_data) -> None:
    # GPy 1.15's FITC gradient is right for one output column only (its checkgrad fails with
    # three; our gradient matches central differences of GPy's own likelihood there, see the
    # finite-difference tests), so compare on the first output.
    X, Y, Z, _ = gpy_data
    Y1 = Y[:, :1] - Y[:, :1].mean()
    ours = log_marginal_likelihood(X, Y1, Z, PARAMS, "fitc", grad_Z=True)
    assert ours.grad is not None and ours.grad_Z is not None
    gpy = _gpy_model("fitc", X, Y1, Z, ours.jitter)
    np.testing.assert_allclose(ours.value, _gpy_lml(gpy), rtol=1e-9)
    np.testing.assert_allclose(ours.grad, _gpy_log_grad(gpy, PARAMS), rtol=1e-7)
    np.testing.assert_allclose(ours.grad_Z, np.asarray(gpy.Z.gradient), rtol=1e-6, atol=1e-7)


# ------------------------------------------------------------------------------------------------
# Gradients against central finite differences


@pytest.mark.parametrize("method", METHODS)
def test_gradient_matches_finite_differences(method: Method) -> None:
    rng = np.random.default_rng(5)
    n, d, m = 60, 6, 8
    X = rng.uniform(-1, 1, (n, d))
    Y = _smooth(X) * 10 + 0.1 * rng.standard_normal((n, 3))
    Y -= Y.mean(axis=0)
    Z = X[:m] + 0.1 * rng.standard_normal((m, d))
    params = GPParams(t0=0.6, t1=1.3, t2=0.08, beta=1.0 / 0.05)
    res = log_marginal_likelihood(X, Y, Z, params, method, grad_Z=True)
    assert res.grad is not None and res.grad_Z is not None

    def value(theta: np.ndarray, z: np.ndarray) -> float:
        return log_marginal_likelihood(X, Y, z, GPParams.from_log_vector(theta), method,
                                       grad=False).value

    step = 1e-5
    theta = params.log_vector()
    fd = np.array([(value(theta + step * e, Z) - value(theta - step * e, Z)) / (2 * step)
                   for e in np.eye(4)])
    np.testing.assert_allclose(res.grad, fd, rtol=1e-6, atol=1e-6 * abs(res.value))
    fd_z = np.zeros_like(Z)
    for idx in np.ndindex(*Z.shape):
        dz = np.zeros_like(Z)
        dz[idx] = step
        fd_z[idx] = (value(theta, Z + dz) - value(theta, Z - dz)) / (2 * step)
    np.testing.assert_allclose(res.grad_Z, fd_z, rtol=1e-5, atol=1e-6 * np.abs(fd_z).max())


def test_sparse_approximations_are_exact_when_z_is_x() -> None:
    # With Z = X the sparse approximations are exact: FITC, VFE and the full GP coincide.
    rng = np.random.default_rng(8)
    X = rng.uniform(-1, 1, (25, 6))
    Y = rng.standard_normal((25, 3))
    fitc = log_marginal_likelihood(X, Y, X, PARAMS, "fitc", grad=False).value
    vfe = log_marginal_likelihood(X, Y, X, PARAMS, "vfe", grad=False).value
    K = kernel_matrix(X, X, PARAMS.t0, PARAMS.t1, PARAMS.t2) + PARAMS.noise_variance * np.eye(25)
    sign, logdet = np.linalg.slogdet(K)
    exact = -0.5 * (np.sum(Y * np.linalg.solve(K, Y)) + 3 * logdet + 75 * np.log(2 * np.pi))
    np.testing.assert_allclose([fitc, vfe], [exact, exact], rtol=1e-7)
    # and with fewer inducing inputs the VFE value is a lower bound on the exact one
    assert log_marginal_likelihood(X, Y, X[:6], PARAMS, "vfe", grad=False).value < exact


# ------------------------------------------------------------------------------------------------
# Training


@pytest.fixture(scope="module")
def smooth_data() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    offset = np.array([0.3, -0.2, 0.1])
    X = rng.uniform(-1, 1, (400, 6))
    Y = _smooth(X) + offset + 0.005 * rng.standard_normal((400, 3))
    Xt = rng.uniform(-0.9, 0.9, (200, 6))
    return X, Y, Xt, _smooth(Xt) + offset


@pytest.mark.parametrize("method", METHODS)
def test_training_increases_lml_and_predicts_held_out_points(method: Method, smooth_data) -> None:
    X, Y, Xt, Yt = smooth_data
    start = fit_sparse_gp(X, Y, M=40, method=method, max_iter=0)
    assert start.n_iter == 0
    # max_iter=0 is exactly the documented initial point on the k-means inducing inputs
    Yc = Y - Y.mean(axis=0)
    init = log_marginal_likelihood(X, Yc, kmeans_inducing(X, 40), initial_params(X, Yc),
                                   method, grad=False)
    assert start.lml == pytest.approx(init.value, rel=1e-12)

    model = fit_sparse_gp(X, Y, M=40, method=method, max_iter=100)
    assert model.n_iter > 0 and model.n_train == 400 and model.n_inducing == 40
    assert model.lml > start.lml + 100
    mean, var = model.predict(Xt)
    rel_rmse = np.sqrt(np.mean((mean - Yt) ** 2, axis=0)) / Yt.std(axis=0)
    assert np.all(rel_rmse < 0.3), rel_rmse
    assert np.all(var > 0) and np.all(np.isfinite(var))
    # The noise found is near the one put in (std 0.005). VFE's trace term makes the noise also
    # absorb what 40 inducing inputs cannot explain, so it is looser there (Bauer et al. 2016).
    upper = 2.0 if method == "fitc" else 4.0
    assert 0.5 < np.sqrt(1.0 / model.beta) / 0.005 < upper


def test_optimizing_inducing_inputs_moves_them_and_helps(smooth_data) -> None:
    X, Y, _, _ = smooth_data
    fixed = fit_sparse_gp(X, Y, M=20, method="fitc", max_iter=60)
    moved = fit_sparse_gp(X, Y, M=20, method="fitc", max_iter=60, optimize_inducing=True)
    assert not np.array_equal(moved.Z, fixed.Z)
    assert moved.lml > fixed.lml


def test_training_is_deterministic(smooth_data) -> None:
    X, Y, _, _ = smooth_data
    a = fit_sparse_gp(X[:150], Y[:150], M=15, method="vfe", max_iter=30, seed=7)
    b = fit_sparse_gp(X[:150], Y[:150], M=15, method="vfe", max_iter=30, seed=7)
    for key, value in a.to_arrays().items():
        assert np.array_equal(value, b.to_arrays()[key]), key


def test_prior_mean_is_the_far_field_mean(smooth_data) -> None:
    X, Y, _, _ = smooth_data
    far = np.full((2, 6), 50.0)
    with_prior = fit_sparse_gp(X, Y, M=30, method="fitc", max_iter=50)
    np.testing.assert_array_equal(with_prior.prior, Y.mean(axis=0))
    mean, var = with_prior.predict(far)
    # k(far, Z) = t2 exactly, so the mean is prior + t2 * sum(alpha), and sum(alpha) ~ 0 for
    # centred data: the prediction falls back to the prior mean
    expected = with_prior.prior + with_prior.t2 * with_prior.alpha.sum(axis=0)
    np.testing.assert_allclose(mean, np.broadcast_to(expected, mean.shape), rtol=1e-12)
    np.testing.assert_allclose(mean, np.broadcast_to(Y.mean(axis=0), mean.shape), atol=2e-3)
    assert np.all(var > 0.9 * with_prior.t0)          # and the variance to the prior variance

    without = build_sparse_gp(X, Y, with_prior.Z, dataclasses.replace(with_prior.params, t2=1e-8),
                              "fitc", prior_mean=False)
    np.testing.assert_array_equal(without.prior, np.zeros(3))
    np.testing.assert_allclose(without.predict(far)[0], 0.0, atol=1e-6)


def test_kmeans_is_seeded_and_uses_all_points_when_few() -> None:
    rng = np.random.default_rng(0)
    X = rng.standard_normal((300, 9))
    a, b = kmeans_inducing(X, 32, seed=4), kmeans_inducing(X, 32, seed=4)
    assert a.shape == (32, 9) and np.array_equal(a, b)
    assert not np.array_equal(a, kmeans_inducing(X, 32, seed=5))
    np.testing.assert_array_equal(kmeans_inducing(X[:20], 32), X[:20])
    # fewer distinct points than M: no duplicated centres
    z = kmeans_inducing(np.repeat(X[:5], 20, axis=0), 10)
    assert z.shape == (5, 9)


# ------------------------------------------------------------------------------------------------
# The model object


def test_predict_one_matches_batched_predict(smooth_data) -> None:
    X, Y, Xt, _ = smooth_data
    model = fit_sparse_gp(X, Y, M=20, method="vfe", max_iter=20)
    mean, var = model.predict(Xt[:10], include_noise=True)
    for i in range(10):
        m1, v1 = model.predict_one(Xt[i], include_noise=True)
        np.testing.assert_allclose(m1, mean[i], rtol=1e-12, atol=1e-15)
        assert v1 == pytest.approx(var[i], rel=1e-12)
    k = kernel_matrix(Xt[:10], model.Z, model.t0, model.t1, model.t2)
    np.testing.assert_allclose(mean, model.prior + k @ model.alpha, rtol=1e-13)
    # var = t0 + t2 - k W k cancels (k W k is close to t0 + t2 and W is as ill-conditioned as
    # Kmm), so another summation order differs at ~1e-12 of the prior variance, not of var.
    prior_var = model.t0 + model.t2
    np.testing.assert_allclose(
        var, prior_var - np.einsum("ij,jk,ik->i", k, model.W, k) + 1.0 / model.beta,
        rtol=0, atol=1e-11 * prior_var)


def test_array_round_trip_is_exact(tmp_path, smooth_data) -> None:
    X, Y, Xt, _ = smooth_data
    model = fit_sparse_gp(X, Y, M=20, method="fitc", max_iter=20)
    path = tmp_path / "joint.npz"
    np.savez(path, **model.to_arrays())  # type: ignore[arg-type]
    with np.load(path, allow_pickle=False) as stored:
        back = SparseGPModel.from_arrays(dict(stored))
    for field in dataclasses.fields(SparseGPModel):
        a, b = getattr(model, field.name), getattr(back, field.name)
        assert np.array_equal(a, b) and np.asarray(a).dtype == np.asarray(b).dtype, field.name
    for include_noise in (False, True):
        for ours, theirs in zip(model.predict(Xt, include_noise=include_noise),
                                back.predict(Xt, include_noise=include_noise)):
            np.testing.assert_array_equal(ours, theirs)


def test_model_is_immutable_and_validated(smooth_data) -> None:
    X, Y, _, _ = smooth_data
    model = build_sparse_gp(X[:50], Y[:50], X[:5], PARAMS, "vfe")
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.t0 = 2.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        model.W[0, 0] = 1.0
    arrays = model.to_arrays()
    with pytest.raises(ModelError, match="lack W"):
        SparseGPModel.from_arrays({k: v for k, v in arrays.items() if k != "W"})
    with pytest.raises(ModelError, match="alpha"):
        SparseGPModel.from_arrays({**arrays, "alpha": arrays["alpha"][:3]})
    with pytest.raises(ModelError, match="method code"):
        SparseGPModel.from_arrays({**arrays, "method": np.array(7)})
    with pytest.raises(ModelError, match="beta"):
        SparseGPModel.from_arrays({**arrays, "beta": np.array(-1.0)})


def test_variance_is_floored() -> None:
    # A W that over-explains the prior variance stands in for round-off: the floor holds.
    model = SparseGPModel(method="fitc", t0=1.0, t1=1.0, t2=0.0 + 1e-3, beta=100.0,
                          Z=np.zeros((1, 2)), alpha=np.zeros((1, 3)), W=np.full((1, 1), 10.0),
                          prior=np.zeros(3), n_train=1, lml=0.0, n_iter=0, jitter=0.0)
    _, var = model.predict(np.zeros((1, 2)))
    assert var[0] == VARIANCE_FLOOR * (1.0 + 1e-3)
    _, var = model.predict(np.zeros((1, 2)), include_noise=True)
    assert var[0] == pytest.approx(0.01 + VARIANCE_FLOOR * 1.001, rel=1e-12)


# ------------------------------------------------------------------------------------------------
# Numerical failure modes


def test_jitter_retry_on_duplicated_inputs() -> None:
    rng = np.random.default_rng(11)
    base = rng.uniform(-1, 1, (12, 6))
    Z = np.vstack([base, base])                       # exact duplicates: Kmm is singular
    K = kernel_matrix(Z, Z, 1.0, 1.0, 0.1)
    L, jitter = cholesky_with_jitter(K)
    scale = float(np.mean(np.diag(K)))
    assert jitter == JITTER_LADDER[0] * scale          # the first rung suffices for exact PSD
    # Shifted down by 5e-9 of its diagonal (round-off of that size), the rungs 1e-10 and 1e-9
    # fail and 1e-8 succeeds.
    K_bad = K - 5e-9 * scale * np.eye(24)
    L, jitter = cholesky_with_jitter(K_bad)
    assert jitter == 1e-8 * float(np.mean(np.diag(K_bad)))
    np.testing.assert_allclose(L @ L.T, K_bad + jitter * np.eye(24), atol=1e-14)

    # The whole model copes with duplicated training inputs (N < M: Z = X, duplicates included).
    X = np.vstack([base, base])
    Y = _smooth(X) + np.vstack([np.full((12, 3), 0.01), np.full((12, 3), -0.01)])
    model = fit_sparse_gp(X, Y, M=64, method="fitc", max_iter=30)
    assert model.n_inducing == 24 and np.isfinite(model.lml)
    mean, var = model.predict(base)
    assert np.all(np.isfinite(mean)) and np.all(var > 0)
    # at a duplicated point the fit is close to the average of its two targets
    np.testing.assert_allclose(mean, _smooth(base), atol=0.03)


def test_hopeless_cases_raise_numerical_error(smooth_data) -> None:
    X, Y, _, _ = smooth_data
    with pytest.raises(NumericalError, match=r"Kmm.*failed even with jitter 0\.0001"):
        cholesky_with_jitter(np.diag([1.0, -1.0, 1.0]))       # indefinite
    with pytest.raises(NumericalError, match="NaN"):
        cholesky_with_jitter(np.full((2, 2), np.nan), "Kmm")
    bad = X.copy()
    bad[7, 2] = np.nan
    with pytest.raises(NumericalError, match=r"X has 1 NaN .*row 7"):
        fit_sparse_gp(bad, Y, M=10, max_iter=5)
    with pytest.raises(NumericalError, match="Y has"):
        fit_sparse_gp(X, np.where(Y > 0.35, np.inf, Y), M=10, max_iter=5)
    model = build_sparse_gp(X[:50], Y[:50], X[:5], PARAMS, "fitc")
    with pytest.raises(NumericalError, match="Xq"):
        model.predict(np.full((1, 6), np.nan))
    with pytest.raises(ValueError, match="6 columns"):
        model.predict(np.zeros((1, 5)))
    with pytest.raises(ValueError, match="method"):
        fit_sparse_gp(X, Y, method="sor")  # type: ignore[arg-type]
