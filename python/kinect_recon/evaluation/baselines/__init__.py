"""Baseline methods the project's reconstruction is compared against (the evaluation issue).

:mod:`.filters`: causal per-joint filters, ``holt`` (Kinect SDK 1.x skeleton smoothing),
``one-euro`` and ``kalman`` (constant velocity).
"""

from .filters import (FILTERS, HOLT_PRESETS, HoltFilter, JointFilter, KalmanFilter, KalmanParameters,
                      OneEuroFilter, OneEuroParameters, TransformSmoothParameters, make_filter)

__all__ = ["FILTERS", "HOLT_PRESETS", "HoltFilter", "JointFilter", "KalmanFilter", "KalmanParameters",
           "OneEuroFilter", "OneEuroParameters", "TransformSmoothParameters", "make_filter"]
