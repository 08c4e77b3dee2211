"""Capture sources for the live loop: a sensor, a recording or the simulator.

One interface (:class:`Source`: iterate :class:`Frame` objects, each with the tracked users'
skeletons) and three implementations: :class:`OpenNISource` (OpenNI2 + NiTE2, a device or an
``.oni`` file), :class:`ReplaySource` (CSV/NPZ sequences, at their recorded rate or as fast as
possible) and :class:`SyntheticSource` (the Kinect simulator over a BVH clip, SIMULATED).
:func:`open_source` builds one from the ``--source`` text of ``kinect-recon live``.
"""

from __future__ import annotations

from ..skeletons import Skeleton
from .base import CaptureError, Frame, Source, UserSkeleton
from .openni import NiteMapper, OpenNISource, openni_available
from .replay import ReplaySource
from .synthetic import SyntheticSource

__all__ = ["CaptureError", "Frame", "NiteMapper", "OpenNISource", "ReplaySource", "Source",
           "SyntheticSource", "UserSkeleton", "open_source", "openni_available"]

SOURCE_KINDS = ("openni", "replay", "sim")


def open_source(spec: str, skeleton: Skeleton, fast: bool = False, seed: int = 0) -> Source:
    """The source named by ``spec``: ``openni`` (the first device), ``openni:FILE.oni`` or
    ``openni:URI``, ``replay:FILE[,FILE...]`` (one user per file) or ``sim:BVH`` (SIMULATED).

    ``skeleton`` is the model's joint set (an OpenNI source maps NiTE2's joints onto it; a
    recording must already be in it). ``fast`` replays as fast as possible instead of at the
    recorded rate; ``seed`` seeds the simulator.
    """
    kind, _, arg = spec.partition(":")
    if kind == "openni":
        return OpenNISource(skeleton, uri=arg or None)
    if kind in ("replay", "sim") and not arg:
        raise CaptureError(f"--source {spec}: give a file, e.g. {kind}:{'take.csv' if kind == 'replay' else 'clip.bvh'}")
    if kind == "replay":
        src: Source = ReplaySource.from_files([a for a in arg.split(",") if a], realtime=not fast)
    elif kind == "sim":
        src = SyntheticSource(arg, seed=seed, realtime=not fast)
    else:
        raise CaptureError(f"--source {spec!r}: unknown source (use one of: openni, openni:FILE.oni, "
                           "replay:FILE, sim:BVH)")
    if src.skeleton.name != skeleton.name:
        raise CaptureError(f"{arg}: {src.skeleton.name} joints, but the model is for {skeleton.name}")
    return src
