"""Causal per-joint filter baselines: Kinect SDK smoothing (``holt``), 1-euro, constant-velocity Kalman.

All three share one small interface (:class:`JointFilter`): ``step(positions (J,3), states (J,),
time) -> (J,3)`` for one frame, ``reset()``, and ``run(positions, states, times) -> (T,J,3)`` for a
whole recording. A joint counts as *observed* in a frame when its state is tracked (2) or inferred
(1) and its position is finite; not-tracked joints (state 0, FORMATS.md: their positions are
meaningless, zeros or NaN) and NaN/inf positions are not observed. Once a joint was observed its
output stays finite (a not-observed frame holds, or for the Kalman filter predicts, the estimate);
before a joint was ever observed the output is its input, unchanged.

Every filter works on all joints of a frame at once (vectorised over joints), so one ``step`` costs a
handful of NumPy operations whatever the joint set.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, Mapping

import numpy as np

from ...errors import KinectReconError

TRACKED, INFERRED = 2, 1


def _observed(positions: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(J,) bool: tracked or inferred with a finite position."""
    return (states > 0) & np.all(np.isfinite(positions), axis=1)


class JointFilter:
    """A causal filter over the joints of a skeleton; subclasses implement ``_step``."""

    name: ClassVar[str] = ""

    def __init__(self) -> None:
        self._out: np.ndarray | None = None      # (J,3) last output of observed-once joints
        self._seen: np.ndarray | None = None     # (J,) bool: joint observed at least once

    def reset(self) -> None:
        """Forget every joint's history (the next frame is a first frame)."""
        self._out = None
        self._seen = None

    def _init(self, n_joints: int) -> None:
        """Allocate the per-joint state for ``n_joints`` joints (called on the first step)."""
        self._out = np.zeros((n_joints, 3))
        self._seen = np.zeros(n_joints, dtype=bool)

    def step(self, positions: np.ndarray, states: np.ndarray, time: float) -> np.ndarray:
        """Filter one frame: positions (J,3) metres, states (J,) 0/1/2, time in seconds."""
        x = np.asarray(positions, dtype=np.float64)
        s = np.asarray(states)
        if x.ndim != 2 or x.shape[1] != 3 or s.shape != (x.shape[0],):
            raise KinectReconError(f"{self.name}: positions must be (J, 3) and states (J,), "
                                   f"got {x.shape} and {s.shape}")
        if self._seen is None:
            self._init(x.shape[0])
        elif self._seen.shape[0] != x.shape[0]:
            raise KinectReconError(f"{self.name}: {x.shape[0]} joints after {self._seen.shape[0]}; "
                                   "call reset() between skeletons")
        assert self._out is not None
        obs = _observed(x, s)
        est = self._step(x, s, obs, float(time))         # (J,3), valid where seen (after update)
        self._seen |= obs
        self._out[self._seen] = est[self._seen]
        return np.where(self._seen[:, None], self._out, x)

    def _step(self, x: np.ndarray, states: np.ndarray, obs: np.ndarray, time: float) -> np.ndarray:
        raise NotImplementedError

    def run(self, positions: np.ndarray, states: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Filter a whole recording from a fresh state: (T,J,3), (T,J), (T,) -> (T,J,3)."""
        positions = np.asarray(positions, dtype=np.float64)
        states = np.asarray(states)
        times = np.asarray(times, dtype=np.float64)
        if positions.ndim != 3 or positions.shape[2] != 3 or states.shape != positions.shape[:2] \
                or times.shape != positions.shape[:1]:
            raise KinectReconError(f"{self.name}: positions must be (T, J, 3), states (T, J) and "
                                   f"times (T,), got {positions.shape}, {states.shape}, {times.shape}")
        self.reset()
        out = np.empty_like(positions)
        for k in range(positions.shape[0]):
            out[k] = self.step(positions[k], states[k], times[k])
        return out


def _params_from(cls: type, values: Mapping[str, Any], what: str) -> Any:
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise KinectReconError(f"{what}: unknown parameter(s) {', '.join(unknown)} "
                               f"(known: {', '.join(sorted(known))})")
    try:
        return cls(**{k: float(v) for k, v in values.items()})
    except (TypeError, ValueError) as exc:
        raise KinectReconError(f"{what}: bad parameter value ({exc})") from None


# ---------------------------------------------------------------------------------------------
# Kinect SDK 1.x skeleton smoothing (Holt double exponential smoothing)


@dataclass(frozen=True)
class TransformSmoothParameters:
    """``NUI_TRANSFORM_SMOOTH_PARAMETERS`` of the Kinect SDK 1.x (metres for the two radii)."""

    smoothing: float = 0.5
    correction: float = 0.5
    prediction: float = 0.5
    jitter_radius: float = 0.05
    max_deviation_radius: float = 0.04

    def __post_init__(self) -> None:
        for name in ("smoothing", "correction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise KinectReconError(f"holt: {name} must be in [0, 1], got {v}")
        for name in ("prediction", "jitter_radius", "max_deviation_radius"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise KinectReconError(f"holt: {name} must be finite and >= 0, got {v}")


# The SDK documentation's default, and the two settings the SDK's adaptive smoothing sample blends
# by joint speed (NOTES.md, "Kinect SDK 1.x skeleton smoothing").
HOLT_PRESETS: dict[str, TransformSmoothParameters] = {
    "default": TransformSmoothParameters(0.5, 0.5, 0.5, 0.05, 0.04),
    "high-latency": TransformSmoothParameters(0.6, 0.2, 0.1, 0.1, 0.1),
    "low-latency": TransformSmoothParameters(0.5, 0.5, 0.5, 0.1, 0.1),
}


class HoltFilter(JointFilter):
    """Microsoft's reference skeleton smoothing (``FilterDoubleExponential::Update``, ATG sample).

    Per joint and frame, X raw, F filtered, T trend: the jitter radius pulls a raw position within
    it toward the last filtered one; Holt double exponential smoothing gives F and T; the output is
    the forecast ``P = F + prediction*T``, clamped to within ``max_deviation_radius`` of X. Inferred
    joints double both radii. History keeps X, F and T (never P). The filter counts frames, not
    seconds: time stamps are ignored, as in the SDK.

    A raw position of exactly (0,0,0), a not-tracked joint or a NaN position resets that joint's
    history; the output holds the last one meanwhile. One deliberate departure from the sample:
    there the resetting frame itself becomes the "first frame" (F = X = 0), so the next valid frame
    is averaged with the origin, a half-way jump of metres. Here the next valid frame is the first.
    """

    name = "holt"

    def __init__(self, params: TransformSmoothParameters | None = None) -> None:
        super().__init__()
        self.params = params or HOLT_PRESETS["default"]

    def _init(self, n_joints: int) -> None:
        super()._init(n_joints)
        self._count = np.zeros(n_joints, dtype=np.int64)   # frames since the last reset
        self._raw = np.zeros((n_joints, 3))
        self._filtered = np.zeros((n_joints, 3))
        self._trend = np.zeros((n_joints, 3))

    def _step(self, x: np.ndarray, states: np.ndarray, obs: np.ndarray, time: float) -> np.ndarray:
        p = self.params
        valid = obs & np.any(x != 0.0, axis=1)
        self._count[~valid] = 0
        # 1e-4 m: the sample's guard against dividing by a zero jitter radius.
        scale = np.where(states == INFERRED, 2.0, 1.0)
        jitter = max(p.jitter_radius, 1e-4) * scale
        max_dev = p.max_deviation_radius * scale
        xv = np.where(valid[:, None], x, 0.0)           # keeps NaN out of the arithmetic below
        f_prev, t_prev, x_prev = self._filtered, self._trend, self._raw

        # Third and later frames: jitter step, then double exponential smoothing.
        d = np.linalg.norm(xv - f_prev, axis=1)
        w = np.where(d <= jitter, d / jitter, 1.0)[:, None]
        f_jit = xv * w + f_prev * (1.0 - w)
        f = f_jit * (1.0 - p.smoothing) + (f_prev + t_prev) * p.smoothing
        # Second frame: the mean of the two raw positions.
        second = (self._count == 1)[:, None]
        f = np.where(second, 0.5 * (xv + x_prev), f)
        trend = p.correction * (f - f_prev) + (1.0 - p.correction) * t_prev
        # First frame: F = X, T = 0.
        first = (self._count == 0)[:, None]
        f = np.where(first, xv, f)
        trend = np.where(first, 0.0, trend)

        pred = f + p.prediction * trend
        e = np.linalg.norm(pred - xv, axis=1)
        over = e > max_dev
        r = np.where(over, max_dev / np.where(over, e, 1.0), 1.0)[:, None]
        pred = np.where(over[:, None], pred * r + xv * (1.0 - r), pred)

        v = valid[:, None]
        self._raw = np.where(v, xv, self._raw)
        self._filtered = np.where(v, f, self._filtered)
        self._trend = np.where(v, trend, self._trend)
        self._count[valid] += 1
        assert self._out is not None
        return np.where(v, pred, self._out)


# ---------------------------------------------------------------------------------------------
# 1-euro filter


@dataclass(frozen=True)
class OneEuroParameters:
    """1-euro filter settings: cut-offs in Hz, ``beta`` in s/m (cut-off Hz per m/s of speed).

    Defaults: MediaPipe's pose-landmark smoothing (NOTES.md: ``min_cutoff 0.1, beta 40,
    derivate_cutoff 1.0``). MediaPipe filters landmarks scaled by the body's size in the image,
    about a metre and a half here, so its beta is of the same order per m/s; not tuned on our data.
    """

    mincutoff: float = 0.1
    beta: float = 40.0
    dcutoff: float = 1.0

    def __post_init__(self) -> None:
        if not (self.mincutoff > 0 and self.dcutoff > 0 and math.isfinite(self.mincutoff)
                and math.isfinite(self.dcutoff)):
            raise KinectReconError("one-euro: mincutoff and dcutoff must be finite and > 0")
        if not (math.isfinite(self.beta) and self.beta >= 0):
            raise KinectReconError(f"one-euro: beta must be finite and >= 0, got {self.beta}")


def _alpha(cutoff: np.ndarray | float, dt: np.ndarray) -> np.ndarray:
    """Smoothing factor of a first-order low-pass at ``cutoff`` Hz for a step of ``dt`` s."""
    tau = 1.0 / (2.0 * np.pi * cutoff)
    return 1.0 / (1.0 + tau / dt)


class OneEuroFilter(JointFilter):
    """The 1-euro filter (Casiez, Roussel, Vogel, CHI 2012), per joint and axis.

    The sampling period of each joint is the time since that joint's last observation, so dropped
    frames and gaps are handled. The speed is taken against the last *filtered* value, as in the
    authors' reference code since 2023 (and PyPI ``OneEuroFilter`` 0.2.1); the first observation
    of a joint passes through with a zero speed. A not-observed frame holds the estimate.
    """

    name = "one-euro"

    def __init__(self, params: OneEuroParameters | None = None) -> None:
        super().__init__()
        self.params = params or OneEuroParameters()

    def _init(self, n_joints: int) -> None:
        super()._init(n_joints)
        self._x = np.zeros((n_joints, 3))
        self._dx = np.zeros((n_joints, 3))
        self._last_t = np.zeros(n_joints)

    def _step(self, x: np.ndarray, states: np.ndarray, obs: np.ndarray, time: float) -> np.ndarray:
        p = self.params
        assert self._seen is not None
        upd = obs & self._seen
        first = obs & ~self._seen
        if upd.any():
            dt = time - self._last_t[upd]
            if np.any(dt <= 0):
                raise KinectReconError(f"one-euro: time must increase, got {time} after "
                                       f"{self._last_t[upd].max()}")
            dt = dt[:, None]
            xu, xhat = x[upd], self._x[upd]
            dx = (xu - xhat) / dt
            a_d = _alpha(p.dcutoff, dt)
            edx = a_d * dx + (1.0 - a_d) * self._dx[upd]
            a = _alpha(p.mincutoff + p.beta * np.abs(edx), dt)
            self._x[upd] = a * xu + (1.0 - a) * xhat
            self._dx[upd] = edx
        self._x[first] = x[first]
        self._dx[first] = 0.0
        self._last_t[obs] = time
        return self._x


# ---------------------------------------------------------------------------------------------
# Constant-velocity Kalman filter


@dataclass(frozen=True)
class KalmanParameters:
    """Constant-velocity Kalman filter settings (SI units).

    ``accel_psd``: spectral density q (m^2/s^3) of the white acceleration driving each axis;
    ``measurement_sd``: sd (m) of a tracked joint's position per axis; ``inferred_noise_gain``:
    factor on the measurement *variance* of inferred joints; ``initial_velocity_sd`` (m/s): prior
    sd of the velocity at the first observation; ``max_coast`` (s): after this long without an
    observation the velocity is set to zero, so a long gap holds the joint instead of letting it
    drift off at its last velocity.

    Defaults are hand-chosen, not tuned: about 1 cm of Kinect v1 joint jitter; q = 20 m^2/s^3,
    limb accelerations of a few m/s^2 changing over a fraction of a second; ``max_coast`` 0.1 s
    (three frames at 30 Hz): on the simulated pairs, coasting longer at constant velocity through
    lost joints did worse than holding them (0.5 s: +0.3 cm mean error).
    """

    accel_psd: float = 20.0
    measurement_sd: float = 0.01
    inferred_noise_gain: float = 10.0
    initial_velocity_sd: float = 1.0
    max_coast: float = 0.1

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v > 0):
                raise KinectReconError(f"kalman: {f.name} must be finite and > 0, got {v}")


class KalmanFilter(JointFilter):
    """Constant-velocity Kalman filter, three independent axes per joint.

    State per axis: position and velocity; process noise of white acceleration with density q,
    ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``; the step dt is the time since the previous frame.
    The three axes of a joint share one 2x2 covariance (same model and noise on each). A tracked
    joint's measurement variance is ``measurement_sd^2``, an inferred joint's that times
    ``inferred_noise_gain``; a not-observed joint is predicted only (infinite measurement noise).
    A joint starts at its first observation with zero velocity.
    """

    name = "kalman"

    def __init__(self, params: KalmanParameters | None = None) -> None:
        super().__init__()
        self.params = params or KalmanParameters()

    def reset(self) -> None:
        super().reset()
        self._time: float | None = None

    def _init(self, n_joints: int) -> None:
        super()._init(n_joints)
        self._pos = np.zeros((n_joints, 3))
        self._vel = np.zeros((n_joints, 3))
        self._cov = np.zeros((n_joints, 2, 2))
        self._last_obs = np.zeros(n_joints)
        self._time = None

    def _step(self, x: np.ndarray, states: np.ndarray, obs: np.ndarray, time: float) -> np.ndarray:
        p = self.params
        assert self._seen is not None
        seen = self._seen
        if self._time is not None:
            dt = time - self._time
            if dt <= 0:
                raise KinectReconError(f"kalman: time must increase, got {time} after {self._time}")
            q = p.accel_psd
            F = np.array([[1.0, dt], [0.0, 1.0]])
            Q = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
            self._pos[seen] += self._vel[seen] * dt
            self._cov[seen] = F @ self._cov[seen] @ F.T + Q
            coast = seen & ~obs & (time - self._last_obs > p.max_coast)
            self._vel[coast] = 0.0
        self._time = time

        r = p.measurement_sd ** 2 * np.where(states == INFERRED, p.inferred_noise_gain, 1.0)
        upd = obs & seen
        if upd.any():
            P = self._cov[upd]
            S = P[:, 0, 0] + r[upd]
            K = P[:, :, 0] / S[:, None]                     # (n, 2) gain for [pos, vel]
            innov = x[upd] - self._pos[upd]
            self._pos[upd] += K[:, 0:1] * innov
            self._vel[upd] += K[:, 1:2] * innov
            # Joseph form keeps the covariance symmetric positive definite.
            IKH = np.eye(2)[None] - K[:, :, None] * np.array([1.0, 0.0])[None, None, :]
            P = IKH @ P @ IKH.transpose(0, 2, 1) + (K[:, :, None] * K[:, None, :]) * r[upd][:, None, None]
            self._cov[upd] = P
        first = obs & ~seen
        if first.any():
            self._pos[first] = x[first]
            self._vel[first] = 0.0
            self._cov[first] = 0.0
            self._cov[first, 0, 0] = r[first]
            self._cov[first, 1, 1] = p.initial_velocity_sd ** 2
        self._last_obs[obs] = time
        return self._pos


# ---------------------------------------------------------------------------------------------

FILTERS: dict[str, type[JointFilter]] = {"holt": HoltFilter, "one-euro": OneEuroFilter,
                                         "kalman": KalmanFilter}


def make_filter(name: str, settings: Mapping[str, Any] | None = None) -> JointFilter:
    """A filter by name with its settings (defaults where absent).

    ``holt`` also takes ``preset`` (``default``, ``high-latency``, ``low-latency``, see
    :data:`HOLT_PRESETS`), which the other settings then override.
    """
    settings = dict(settings or {})
    if name == "holt":
        preset = settings.pop("preset", "default")
        if preset not in HOLT_PRESETS:
            raise KinectReconError(f"holt: unknown preset {preset!r} (known: {', '.join(HOLT_PRESETS)})")
        base = asdict(HOLT_PRESETS[preset])
        base.update(settings)
        return HoltFilter(_params_from(TransformSmoothParameters, base, "holt"))
    if name == "one-euro":
        return OneEuroFilter(_params_from(OneEuroParameters, settings, "one-euro"))
    if name == "kalman":
        return KalmanFilter(_params_from(KalmanParameters, settings, "kalman"))
    raise KinectReconError(f"unknown filter {name!r} (available: {', '.join(FILTERS)})")


__all__ = ["FILTERS", "HOLT_PRESETS", "HoltFilter", "JointFilter", "KalmanFilter", "KalmanParameters",
           "OneEuroFilter", "OneEuroParameters", "TransformSmoothParameters", "make_filter"]
