"""Synchronising two recordings of one motion that share no clock (the importers of paired data
sets: :mod:`kinect_recon.keraal`, :mod:`kinect_recon.uiprmd`): the lag between two motion signals
by cross-correlation, refined to a fraction of a frame."""

from __future__ import annotations

import numpy as np


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two equally long signals (0 where either is constant)."""
    a, b = a - a.mean(), b - b.mean()
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 0 else 0.0


def estimate_lag(sig_a: np.ndarray, sig_b: np.ndarray, max_lag: int, min_overlap: int = 3) -> tuple[float, float]:
    """``(lag, peak)``: ``sig_a[t]`` best matches ``sig_b[t + lag]``, over integer lags within
    ``+-max_lag`` (each leaving at least ``min_overlap`` samples overlapping), refined by a
    parabola through the peak; ``peak`` is the correlation there."""
    n = min(sig_a.size, sig_b.size)
    max_lag = max(0, min(max_lag, n - min_overlap))
    lags = np.arange(-max_lag, max_lag + 1)
    cs = np.array([correlation(sig_a[max(0, -L):n - max(0, L)], sig_b[max(0, L):n - max(0, -L)])
                   for L in lags.tolist()])
    k = int(np.argmax(cs))
    lag = float(lags[k])
    if 0 < k < len(cs) - 1:
        y0, y1, y2 = cs[k - 1], cs[k], cs[k + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            lag += float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))
    return lag, float(cs[k])
