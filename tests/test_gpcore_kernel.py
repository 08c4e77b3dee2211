"""The Rust kernel (kinect_recon._gpcore) against a NumPy formula, and its input checks."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_recon import _gpcore


def numpy_kernel(a: np.ndarray, b: np.ndarray, t0: float, t1: float, t2: float) -> np.ndarray:
    d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    return t0 * np.exp(-0.5 * t1 * d2) + t2


def test_kernel_matches_numpy() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(7, 9)), rng.normal(size=(5, 9))
    got = _gpcore.kernel_matrix(a, b, 1.7, 0.4, 0.05)
    np.testing.assert_allclose(got, numpy_kernel(a, b, 1.7, 0.4, 0.05), rtol=1e-13, atol=0)
    assert got.shape == (7, 5) and got.dtype == np.float64


def test_kernel_rejects_bad_input() -> None:
    a = np.zeros((3, 4))
    with pytest.raises(ValueError, match="input dimension"):
        _gpcore.kernel_matrix(a, np.zeros((2, 5)), 1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="t1 must be finite"):
        _gpcore.kernel_matrix(a, a, 1.0, float("nan"), 0.0)
    with pytest.raises(ValueError, match="C-contiguous"):
        _gpcore.kernel_matrix(np.zeros((4, 6))[:, ::2], a, 1.0, 1.0, 0.0)
    with pytest.raises(TypeError):
        _gpcore.kernel_matrix(a.astype(np.float32), a, 1.0, 1.0, 0.0)
    assert issubclass(_gpcore.CoreValueError, ValueError)
