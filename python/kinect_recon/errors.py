"""The package's exception hierarchy: one base class, one subclass per kind of failure.

Every error a user can cause derives from :class:`KinectReconError`, so a caller (and the CLI)
can catch one class. The subclasses also derive from the built-in exception a Python user would
expect (``ValueError`` for bad data), so ``except ValueError`` keeps working.
"""

from __future__ import annotations


class KinectReconError(Exception):
    """Base class of every error raised by kinect_recon on bad input or usage."""


class FormatError(KinectReconError, ValueError):
    """A file or array does not follow the interchange format (FORMATS.md)."""


class SkeletonError(KinectReconError, ValueError):
    """An unknown joint set, or joints that do not match the expected joint set."""


class BVHError(FormatError):
    """A BVH motion-capture file cannot be parsed."""


class ModelError(KinectReconError, ValueError):
    """A model file is missing, corrupt, of another version or of another skeleton."""


class NumericalError(KinectReconError, ArithmeticError):
    """A numerical step failed (for example a Cholesky factorisation even with jitter)."""
