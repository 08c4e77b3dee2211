"""kinect_recon: real-time Kinect posture reconstruction with sparse Gaussian processes.

The public API: the skeleton data model (:mod:`kinect_recon.skeletons`,
:class:`~kinect_recon.sequence.Sequence`), the interchange formats (:mod:`kinect_recon.io`),
motion-capture import (:mod:`kinect_recon.io.bvh`, :mod:`kinect_recon.io.mocap`) and the Kinect
simulator (:mod:`kinect_recon.simulator`). The numeric hot path is the Rust extension
``kinect_recon._gpcore``. The subpackages, by job and in their import order, are in
docs/layout.md; the module paths from before that layout still import (:mod:`._aliases`).
"""

from __future__ import annotations

from . import _aliases

_aliases.install()

from .errors import (BVHError, FormatError, KinectReconError, ModelError, NumericalError,
                     SkeletonError)
from .io import Pair, load_pairs, read_sequence, write_sequence
from .io.bvh import read_bvh
from .method.bvh_export import write_bvh  # BVH export of the skeleton fit (issue 16)
from .method.default import default_model_path, load_default_model  # bundled model (issue 6)
from .method.engine import Reconstructor
from .method.model import load_model
from .method.skeleton_fit import FittedMotion, SkeletonFit, fit_sequence
from .sequence import INFERRED, NOT_TRACKED, TRACKED, Sequence
from .skeletons import KINECT_V1, KINECT_V2, NITE2, Skeleton, get_skeleton

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    """``kinect_recon.engine`` and the other old module paths as attributes (docs/layout.md)."""
    if name in _aliases.OLD_PATHS:
        import importlib
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "BVHError", "FormatError", "INFERRED", "KINECT_V1", "KINECT_V2", "KinectReconError",
    "ModelError", "NITE2", "NOT_TRACKED", "NumericalError", "Pair", "Reconstructor", "Sequence",
    "Skeleton", "SkeletonError", "TRACKED", "__version__", "default_model_path", "get_skeleton",
    "load_default_model", "load_model",
    "load_pairs", "read_sequence", "write_sequence",
    "FittedMotion", "SkeletonFit", "fit_sequence", "read_bvh", "write_bvh",
]
