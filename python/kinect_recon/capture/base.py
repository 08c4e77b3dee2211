"""The capture interface: a source yields frames, each with the skeletons of the users it sees.

Every source (:mod:`.openni`, :mod:`.replay`, :mod:`.synthetic`) is an iterable of
:class:`Frame` in the joint set of :attr:`Source.skeleton`, positions in metres in the camera
space of FORMATS.md (y up, z depth, right-handed), states 2/1/0. A source is a context manager;
leaving the ``with`` block (or :meth:`Source.close`) releases the sensor or file.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from ..errors import KinectReconError
from ..skeletons import Skeleton

__all__ = ["CaptureError", "Frame", "Source", "UserSkeleton"]


class CaptureError(KinectReconError, RuntimeError):
    """A capture source cannot be opened or read: a missing library, driver or device."""


@dataclass(frozen=True)
class UserSkeleton:
    """One tracked user's skeleton in one frame.

    Attributes:
        user_id: the sensor's id of the user (stable while the user stays tracked).
        positions: ``(J, 3)`` float64 metres; not-tracked joints may hold NaN.
        states: ``(J,)`` uint8, 2 tracked, 1 inferred, 0 not tracked.
    """

    user_id: int
    positions: np.ndarray
    states: np.ndarray


@dataclass(frozen=True)
class Frame:
    """One frame of a source.

    Attributes:
        time: seconds (the sensor's clock or the recording's), increasing from frame to frame.
        users: the users with a tracked skeleton in this frame.
        lost: ids of users the source says have left (their state can be dropped).
        index: the frame's number in the source, from 0.
    """

    time: float
    users: tuple[UserSkeleton, ...]
    lost: tuple[int, ...] = ()
    index: int = 0
    extra: dict = field(default_factory=dict, compare=False)

    def user(self, user_id: int) -> UserSkeleton | None:
        """The skeleton of ``user_id`` in this frame, or None."""
        return next((u for u in self.users if u.user_id == user_id), None)


class Source(abc.ABC):
    """A stream of :class:`Frame`: iterate it; close it when done (or use ``with``)."""

    #: the joint set of every frame's skeletons
    skeleton: Skeleton
    #: a short description for messages and file comments (``replay:take.csv``)
    name: str = "source"

    @abc.abstractmethod
    def frames(self) -> Iterator[Frame]:
        """The frames, in order, until the source ends (a recording) or is closed."""

    def close(self) -> None:
        """Release the sensor or file (idempotent)."""

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
