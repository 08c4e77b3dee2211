"""NumPy/SciPy reference implementations: readable, trusted versions the Rust core must match.

``kinect_recon.reference.Reconstructor`` has the same signature as the fast
``kinect_recon.Reconstructor``, so the two are interchangeable in tests and user code.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Reconstructor"]


def __getattr__(name: str) -> Any:
    # Lazy: the model module imports this package's sparse_gp, and the reconstructor imports the
    # model module, so an eager import here would be circular.
    if name == "Reconstructor":
        from .reconstructor import Reconstructor
        return Reconstructor
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
