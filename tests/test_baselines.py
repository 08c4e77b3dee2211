"""The filter baselines (holt, one-euro, kalman): hand-checked cases, a peer, and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import synthetic_pair  # noqa: E402

from kinect_recon.evaluation.baselines import (FILTERS, HOLT_PRESETS, HoltFilter, KalmanFilter,  # noqa: E402
                                    KalmanParameters, OneEuroFilter, OneEuroParameters,
                                    TransformSmoothParameters, make_filter)
from kinect_recon.errors import KinectReconError  # noqa: E402
from kinect_recon.io import write_pair  # noqa: E402
from kinect_recon.evaluation.methods import METHODS, make_method  # noqa: E402

BASE = np.array([0.3, 0.9, 2.5])
EX = np.array([1.0, 0.0, 0.0])


def holt_run(offsets: list[float], states: list[int], params: TransformSmoothParameters | None = None,
             raw: list[np.ndarray] | None = None) -> np.ndarray:
    """Holt output along x (offset from BASE) of one joint given x offsets of its raw positions."""
    x = np.array(raw) if raw is not None else np.array([BASE + o * EX for o in offsets])
    out = HoltFilter(params).run(x[:, None, :], np.array(states)[:, None], np.arange(len(x)) / 30.0)
    np.testing.assert_allclose(out[:, 0, 1:], np.broadcast_to(BASE[1:], (len(x), 2)), atol=1e-15)
    return out[:, 0, 0] - BASE[0]


# ----------------------------------------------------------------------------------------- holt
# Default parameters: smoothing = correction = prediction = 0.5, jitter 0.05 m, max deviation 0.04 m.


def test_holt_first_second_frame_and_jitter_step_inside_the_radius() -> None:
    out = holt_run([0.0, 0.02, 0.03], [2, 2, 2])
    # Frame 0: F = X. Frame 1: F = (X + X_prev)/2 = 0.01, T = 0.5*0.01 = 0.005, P = F + 0.5*T.
    f1, t1 = 0.01, 0.005
    # Frame 2: d = |0.03 - 0.01| = 0.02 <= 0.05: F' = 0.4*X + 0.6*F_prev, then Holt smoothing.
    fj = 0.4 * 0.03 + 0.6 * f1
    f2 = 0.5 * fj + 0.5 * (f1 + t1)
    t2 = 0.5 * (f2 - f1) + 0.5 * t1
    np.testing.assert_allclose(out, [0.0, f1 + 0.5 * t1, f2 + 0.5 * t2], atol=1e-15)
    np.testing.assert_allclose(out[2], 0.019375, atol=1e-15)


def test_holt_clamps_the_forecast_to_the_max_deviation_radius() -> None:
    out = holt_run([0.0, 0.02, 0.5], [2, 2, 2])
    # d = 0.49 > jitter: F' = X; F = 0.2575, T = 0.12625, P = 0.320625 is 0.179 m from X > 0.04:
    # pulled onto the sphere of radius 0.04 around X.
    np.testing.assert_allclose(out[2], 0.5 - 0.04, atol=1e-15)


def test_holt_inferred_joints_double_both_radii() -> None:
    # Clamp: radius 0.08 instead of 0.04.
    np.testing.assert_allclose(holt_run([0.0, 0.02, 0.5], [2, 2, 1])[2], 0.5 - 0.08, atol=1e-15)
    # Jitter: d = 0.07 is outside 0.05 (tracked: F' = X) but inside 0.1 (inferred: F' = 0.7 X + 0.3 F).
    tracked, inferred = holt_run([0.0, 0.02, 0.08], [2, 2, 2])[2], holt_run([0.0, 0.02, 0.08], [2, 2, 1])[2]
    f1, t1 = 0.01, 0.005
    f2 = 0.5 * 0.08 + 0.5 * (f1 + t1)
    np.testing.assert_allclose(tracked, f2 + 0.5 * (0.5 * (f2 - f1) + 0.5 * t1), atol=1e-15)
    f2 = 0.5 * (0.7 * 0.08 + 0.3 * f1) + 0.5 * (f1 + t1)
    np.testing.assert_allclose(inferred, f2 + 0.5 * (0.5 * (f2 - f1) + 0.5 * t1), atol=1e-15)
    np.testing.assert_allclose([tracked, inferred], [0.058125, 0.045], atol=1e-15)


@pytest.mark.parametrize("how", ["zeros", "not-tracked", "nan"])
def test_holt_resets_a_joint_on_zeros_not_tracked_or_nan(how: str) -> None:
    raw = [BASE.copy(), BASE + 0.02 * EX, BASE + 0.2 * EX, BASE + 0.3 * EX, BASE + 0.32 * EX]
    states = [2, 2, 2, 2, 2]
    if how == "zeros":
        raw[2] = np.zeros(3)                         # what the SDK reports for a lost joint
    elif how == "not-tracked":
        states[2] = 0
    else:
        raw[2] = np.full(3, np.nan)
    out = holt_run([], states, raw=raw)
    # The lost frame holds the last output; the next valid frame is a first frame (output X),
    # the one after it a second frame (mean of the two raw positions).
    f, t = 0.31, 0.5 * (0.31 - 0.3)
    np.testing.assert_allclose(out[2:], [0.0125, 0.3, f + 0.5 * t], atol=1e-15)


def test_holt_presets_and_settings() -> None:
    assert HOLT_PRESETS["default"] == TransformSmoothParameters(0.5, 0.5, 0.5, 0.05, 0.04)
    assert HOLT_PRESETS["high-latency"] == TransformSmoothParameters(0.6, 0.2, 0.1, 0.1, 0.1)
    assert HOLT_PRESETS["low-latency"] == TransformSmoothParameters(0.5, 0.5, 0.5, 0.1, 0.1)
    f = make_filter("holt", {"preset": "high-latency", "prediction": 0.3})
    assert isinstance(f, HoltFilter) and f.params == TransformSmoothParameters(0.6, 0.2, 0.3, 0.1, 0.1)
    with pytest.raises(KinectReconError, match="unknown preset"):
        make_filter("holt", {"preset": "fast"})
    with pytest.raises(KinectReconError, match="smoothing must be in"):
        make_filter("holt", {"smoothing": 1.5})
    with pytest.raises(KinectReconError, match="unknown parameter"):
        make_filter("kalman", {"q": 1})


# ------------------------------------------------------------------------------------- one-euro


@pytest.mark.parametrize("mincutoff, beta, dcutoff", [(1.0, 0.0, 1.0), (0.1, 40.0, 1.0), (0.5, 3.0, 2.0)])
def test_one_euro_matches_the_pypi_package(mincutoff: float, beta: float, dcutoff: float) -> None:
    """PyPI OneEuroFilter 0.2.1 takes the speed against the last *filtered* value (its
    ``lastFilteredValue()``), the convention we follow, so no switch is needed. Its time stamps
    must not start at 0: it tests ``if self.__lasttime and timestamp``, so a first stamp of 0.0
    would keep the nominal frequency for the second sample."""
    peer = pytest.importorskip("OneEuroFilter")
    rng = np.random.default_rng(7)
    T, J = 300, 2
    times = 1.0 + np.cumsum(rng.choice([1 / 30, 2 / 30, 1 / 30, 0.031], size=T))   # dropped frames
    clean = np.stack([np.sin(2 * np.pi * 0.7 * times), np.cos(3.0 * times), 0.2 * times], axis=1)
    x = clean[:, None, :] + np.array([[0.0, 0.0, 2.0], [0.1, -0.3, 2.4]]) + rng.normal(scale=0.01, size=(T, J, 3))
    states = np.full((T, J), 2, np.uint8)
    states[rng.random((T, J)) < 0.1] = 0                       # not tracked: skipped, held
    states[rng.random((T, J)) < 0.1] = 1
    x[states == 0] = np.nan
    ours = OneEuroFilter(OneEuroParameters(mincutoff, beta, dcutoff)).run(x, states, times)
    for j in range(J):
        obs = states[:, j] > 0
        first = int(np.argmax(obs))
        for a in range(3):
            f = peer.OneEuroFilter(30.0, mincutoff, beta, dcutoff)
            theirs = np.array([f(v, t) for v, t in zip(x[obs, j, a], times[obs])])
            np.testing.assert_allclose(ours[obs, j, a], theirs, rtol=0, atol=1e-12)
            # Not-tracked frames hold the last estimate.
            held = np.flatnonzero(~obs)
            held = held[held > first]
            prev = np.array([np.flatnonzero(obs[:k])[-1] for k in held], dtype=int)
            np.testing.assert_array_equal(ours[held, j, a], ours[prev, j, a])


# --------------------------------------------------------------------------------------- kalman


def kalman_1d(z: np.ndarray, states: np.ndarray, times: np.ndarray, **kw) -> np.ndarray:
    x = np.zeros((len(z), 1, 3))
    x[:, 0, 0] = z
    x[:, 0, 2] = 2.0
    return KalmanFilter(KalmanParameters(**kw)).run(x, states[:, None], times)[:, 0, 0]


def test_kalman_converges_on_a_constant() -> None:
    rng = np.random.default_rng(1)
    T = 600
    z = 0.4 + rng.normal(scale=0.01, size=T)
    out = kalman_1d(z, np.full(T, 2), np.arange(T) / 30.0)
    assert abs(out[-100:].mean() - 0.4) < 0.002
    assert out[-300:].std() < 0.95 * z[-300:].std()          # smoother than the measurements
    # A smaller process noise averages over more frames.
    out = kalman_1d(z, np.full(T, 2), np.arange(T) / 30.0, accel_psd=1e-6)
    assert abs(out[-100:].mean() - 0.4) < 0.001 and out[-300:].std() < 0.25 * z[-300:].std()


def test_kalman_tracks_a_ramp_with_bounded_lag_also_across_gaps() -> None:
    times = np.arange(300) / 30.0
    times[150:] += 0.2                                         # six dropped frames
    z = 0.5 * times                                            # 0.5 m/s
    out = kalman_1d(z, np.full(300, 2), times)
    assert np.max(np.abs(out[20:] - z[20:])) < 0.005           # settles from a zero velocity
    assert np.max(np.abs(out[100:] - z[100:])) < 1e-6          # constant velocity: no lag left
    # Short loss of tracking: prediction only, along the velocity; after max_coast it holds.
    states = np.full(300, 2)
    states[200:205] = 0
    out = kalman_1d(np.where(states > 0, z, np.nan), states, times, max_coast=0.5)
    np.testing.assert_allclose(out[200:205], z[200:205], atol=1e-6)
    states[200:260] = 0
    out = kalman_1d(np.where(states > 0, z, np.nan), states, times, max_coast=0.5)
    assert np.all(np.isfinite(out))
    k = np.searchsorted(times, times[199] + 0.5, side="right")
    np.testing.assert_allclose(out[k:260], out[k], atol=1e-12)


def test_kalman_trusts_inferred_joints_less() -> None:
    T = 60
    times = np.arange(T) / 30.0
    z = np.zeros(T)
    z[40:] = 0.1                                               # a jump
    tracked = kalman_1d(z, np.full(T, 2), times)
    states = np.full(T, 2)
    states[40:] = 1
    inferred = kalman_1d(z, states, times)
    np.testing.assert_array_equal(tracked[:40], inferred[:40])
    assert 0 < inferred[40] < tracked[40] < 0.1
    np.testing.assert_allclose(kalman_1d(z, states, times, inferred_noise_gain=1.0), tracked)


# ---------------------------------------------------------------------------------- all filters


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_every_filter_shapes_finite_gaps_and_determinism(name: str) -> None:
    p = synthetic_pair("x", 4, frames=120)
    pos, states, times = p.kinect.positions.copy(), p.kinect.states.copy(), p.kinect.time.copy()
    times[60:] += 0.5                                          # a gap of half a second
    states[10:20, 3] = 0
    pos[10:20, 3] = np.nan
    states[:5, 7] = 0                                          # never seen before frame 5
    pos[:5, 7] = np.nan
    pos[30, 9] = 0.0                                           # SDK zeros, state left tracked
    f = make_filter(name)
    out = f.run(pos, states, times)
    assert out.shape == pos.shape
    assert np.all(np.isnan(out[:5, 7])) and np.all(np.isfinite(out[5:]))
    mask = np.ones(out.shape[:2], bool)
    mask[:5, 7] = False
    assert np.all(np.isfinite(out[mask]))
    np.testing.assert_array_equal(f.run(pos, states, times), out)           # run() starts afresh
    np.testing.assert_array_equal(make_filter(name).run(pos, states, times), out)
    # step() by step() is run().
    g = make_filter(name)
    np.testing.assert_array_equal(np.stack([g.step(pos[k], states[k], times[k]) for k in range(len(times))]), out)
    # It smooths, not invents: close to the input where tracked.
    ok = mask & (states > 0) & np.all(np.isfinite(pos), axis=2)
    assert np.median(np.linalg.norm(out - pos, axis=2)[ok]) < 0.02
    with pytest.raises(KinectReconError):
        g.step(pos[0, :5], states[0, :5], 99.0)


def test_methods_use_tuned_settings_from_the_model() -> None:
    assert {"holt", "one-euro", "kalman"} <= set(METHODS)
    p = synthetic_pair("x", 5, frames=60)
    tuned = {"holt": {"preset": "low-latency"}, "one-euro": {"mincutoff": 2.0, "beta": 0.5},
             "kalman": {"accel_psd": 3.0}}
    model = SimpleNamespace(extras_meta={"filters": tuned})
    for name in FILTERS:
        got = make_method(name, model)(p.kinect)                # type: ignore[arg-type]
        want = make_filter(name, tuned[name]).run(p.kinect.positions, p.kinect.states, p.kinect.time)
        np.testing.assert_array_equal(got, want)
        default = make_method(name, SimpleNamespace(extras_meta={}))(p.kinect)   # type: ignore[arg-type]
        assert not np.array_equal(default, got)
    with pytest.raises(KinectReconError, match="holt, one-euro, kalman"):
        make_method("magic", model)                             # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------ CLI


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kinect_recon", *args], capture_output=True, text=True)


def test_cli_evaluate_and_reconstruct_with_the_filters(tmp_path: Path) -> None:
    train_dir, test_dir = tmp_path / "train", tmp_path / "test"
    for i in range(2):
        p = synthetic_pair(f"dataset-1_wave_s{i}_001", i)
        write_pair(train_dir, p.name, p.kinect, p.mocap)
    p = synthetic_pair("dataset-1_wave_t0_001", 50)
    write_pair(test_dir, p.name, p.kinect, p.mocap, ext=".npz")
    model = tmp_path / "model.npz"
    res = cli("train", str(train_dir), "-o", str(model), "--inducing", "8", "--fit-frames", "100",
              "--max-iter", "5", "--select", "none", "-q")
    assert res.returncode == 0, res.stderr
    js = tmp_path / "e.json"
    names = ["raw", "gp", "holt", "one-euro", "kalman"]
    res = cli("evaluate", str(test_dir), "--model", str(model), "--methods", ",".join(names),
              "--json", str(js), "-q")
    assert res.returncode == 0, res.stderr
    doc = json.loads(js.read_text())
    assert set(doc["methods"]) == set(names)
    for name in names:
        m = doc["methods"][name]
        assert m["frames"] == 150 and len(m["per_joint_cm"]) == 20 and 0 < m["mean_error_cm"] < 50
    for name in names[2:]:
        out = tmp_path / f"{name}.csv"
        res = cli("reconstruct", str(test_dir / "dataset-1_wave_t0_001.kinect.npz"), "-o", str(out),
                  "--model", str(model), "--method", name)
        assert res.returncode == 0, res.stderr
        assert out.is_file()
