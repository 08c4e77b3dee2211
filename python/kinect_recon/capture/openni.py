"""Live skeletons from an OpenNI2 depth sensor (or an ``.oni`` recording) through NiTE2.

Uses the PyPI package ``openni`` (``pip install 'kinect_recon[capture]'``): ``openni2`` for the
device and ``nite2.UserTracker`` for the skeletons. Three things must be there, and each one
missing gives a :class:`~.base.CaptureError` that names it and says how to provide it:

1. ``libOpenNI2.so``: Debian/Ubuntu ``apt install libopenni2-dev`` puts it in the multiarch
   folder (``/usr/lib/x86_64-linux-gnu``), which the ``openni`` package does not search by
   itself; :func:`openni2_dirs` adds it. ``OPENNI2_REDIST64`` / ``OPENNI2_REDIST`` (the
   variables ``openni`` reads) name another folder.
2. A device: a sensor OpenNI2 has a driver for, or an ``.oni`` file (``uri``).
3. NiTE2 (proprietary, not packaged): the folder of ``libNiTE2.so`` with its ``NiTE2/`` data
   beside it, in ``NITE2_REDIST64`` / ``NITE2_REDIST``.

NiTE2 frames become :class:`~.base.Frame` by :class:`NiteMapper`: millimetres to metres, the
joint confidence to a tracking state (``>= tracked_at`` tracked, ``> 0`` inferred, ``0`` not
tracked), NiTE2's mirror image to the camera space of FORMATS.md, and its 15 joints to the
model's joint set (``nite2`` as is; ``kinect_v1`` with five joints derived, see ``docs/live.md``).
"""

from __future__ import annotations

import os
import sysconfig
import time
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from ..sequence import INFERRED, NOT_TRACKED, TRACKED
from ..skeletons import NITE2, NITE2_OF_V1, Skeleton, get_skeleton
from .base import CaptureError, Frame, Source, UserSkeleton

__all__ = ["NiteMapper", "OpenNISource", "nite2_dirs", "openni2_dirs", "openni_available"]

_INSTALL_OPENNI = "pip install 'kinect_recon[capture]' (the PyPI package openni >= 2.3)"
_INSTALL_LIB = ("install Debian's libopenni2-dev (apt install libopenni2-dev), or set OPENNI2_REDIST64 "
                "to the folder holding libOpenNI2.so")
_INSTALL_NITE = ("NiTE2 is proprietary and not packaged: get NiTE 2.2 for Linux and set NITE2_REDIST64 "
                 "to its Redist folder (libNiTE2.so with the NiTE2/ data folder beside it)")

# NiTE2 user and skeleton states (NiteUserState is a bit mask: NEW = VISIBLE | 2).
_USER_NEW, _USER_LOST = 2, 4
_SKELETON_TRACKED = 2

# kinect_v1 joints with no NiTE2 counterpart are derived from their neighbours (state INFERRED
# where every source joint is seen, NOT_TRACKED otherwise). Figures from the Kinect v1 rig of the
# bundled SIMULATED sample: elbow-wrist 22 cm and wrist-hand 7 cm put the wrist at 0.76 of the
# elbow-hand segment; the foot joint sits 7.5 cm below and 9 cm in front of the ankle.
WRIST_FRACTION = 0.76
FOOT_DOWN_M, FOOT_FORWARD_M = 0.075, 0.09
_V1_DIRECT = NITE2_OF_V1


def _multiarch_dirs() -> list[str]:
    arch = sysconfig.get_config_var("MULTIARCH") or ""
    names = [arch] if arch else []
    names += ["x86_64-linux-gnu", "aarch64-linux-gnu", "arm-linux-gnueabihf"]
    out = []
    for n in dict.fromkeys(names):
        out += [f"/usr/lib/{n}", f"/lib/{n}"]
    return out


def openni2_dirs(extra: Iterable[str | os.PathLike[str]] = ()) -> list[str]:
    """Folders to look for ``libOpenNI2.so`` in, first first: ``extra``, ``OPENNI2_REDIST64``,
    ``OPENNI2_REDIST``, the multiarch folders (Debian's package), then the ``openni`` package's
    own list (``/usr/lib``, ``/usr/local/lib``, ...)."""
    dirs = [str(d) for d in extra]
    dirs += [os.environ[v] for v in ("OPENNI2_REDIST64", "OPENNI2_REDIST") if os.environ.get(v)]
    dirs += _multiarch_dirs() + ["/usr/lib", "/usr/local/lib", "/lib", "/lib64"]
    return list(dict.fromkeys(dirs))


def nite2_dirs(extra: Iterable[str | os.PathLike[str]] = ()) -> list[str]:
    """Folders to look for ``libNiTE2.so`` in: ``extra``, ``NITE2_REDIST64``, ``NITE2_REDIST``."""
    dirs = [str(d) for d in extra]
    dirs += [os.environ[v] for v in ("NITE2_REDIST64", "NITE2_REDIST") if os.environ.get(v)]
    return list(dict.fromkeys(dirs))


def openni_available() -> bool:
    """Whether ``libOpenNI2.so`` and the ``openni`` package are both there (no device check)."""
    try:
        import openni  # noqa: F401
    except ImportError:
        return False
    return any((Path(d) / "libOpenNI2.so").is_file() for d in openni2_dirs())


def _import_openni() -> tuple[Any, Any]:
    try:
        from openni import nite2, openni2
    except ImportError:
        raise CaptureError(f"openni: the Python package is not installed: {_INSTALL_OPENNI}") from None
    return openni2, nite2


def initialize_openni2(dirs: Iterable[str | os.PathLike[str]] = ()) -> Any:
    """Load ``libOpenNI2.so`` (see :func:`openni2_dirs`) and return the ``openni2`` module."""
    openni2, _ = _import_openni()
    if openni2.is_initialized():
        return openni2
    search = openni2_dirs(dirs)
    if not any((Path(d) / "libOpenNI2.so").is_file() for d in search):
        raise CaptureError(f"libOpenNI2.so: not found in {', '.join(search)}: {_INSTALL_LIB}")
    try:
        openni2.initialize([d for d in search if (Path(d) / "libOpenNI2.so").is_file()])
    except Exception as exc:   # the package's InitializationError, or an OSError of dlopen
        raise CaptureError(f"libOpenNI2.so: could not be loaded ({_one_line(exc)}): {_INSTALL_LIB}") from None
    return openni2


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


class NiteMapper:
    """NiTE2 joints (15, NiTE2 ``JointType`` order, millimetres, confidences) to ``skeleton``.

    Args:
        skeleton: the model's joint set: ``nite2`` or ``kinect_v1``.
        mirrored: NiTE2 tracks on a mirrored depth image by default and reports the user's
            mirror image (x towards the camera's right, a user's right hand labelled left);
            True undoes both (x -> -x, Left <-> Right) into the right-handed camera space of
            FORMATS.md. False for a setup with mirroring switched off.
        tracked_at: the confidence from which a joint counts as tracked (above 0: inferred).
    """

    def __init__(self, skeleton: Skeleton | str = "kinect_v1", mirrored: bool = True,
                 tracked_at: float = 0.5) -> None:
        self.skeleton = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
        if self.skeleton.name not in ("nite2", "kinect_v1"):
            raise CaptureError(f"NiTE2 joints map onto nite2 or kinect_v1 models, not {self.skeleton.name!r}")
        if not 0 < tracked_at <= 1:
            raise ValueError(f"tracked_at must be in (0, 1], got {tracked_at!r}")
        self.mirrored = mirrored
        self.tracked_at = float(tracked_at)
        n = NITE2.index
        # the NiTE2 joint read for each NiTE2 slot: swapped sides when undoing the mirror
        self._source = np.array([NITE2.mirror[j] if mirrored else j for j in range(NITE2.n_joints)])
        if self.skeleton.name == "kinect_v1":
            sk = self.skeleton
            self._direct = np.array([sk.index(k) for k in _V1_DIRECT])
            self._direct_src = np.array([n(v) for v in _V1_DIRECT.values()])
            self._hips = (n("LeftHip"), n("RightHip"))
            self._wrists = [(sk.index(f"Wrist{s}"), n(f"{s}Elbow"), n(f"{s}Hand")) for s in ("Left", "Right")]
            self._feet = [(sk.index(f"Foot{s}"), n(f"{s}Foot")) for s in ("Left", "Right")]

    def states_of(self, confidence: np.ndarray) -> np.ndarray:
        """Tracking states (2/1/0) of NiTE2 joint confidences."""
        c = np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=0.0)
        return np.where(c >= self.tracked_at, TRACKED, np.where(c > 0, INFERRED, NOT_TRACKED)).astype(np.uint8)

    def nite_joints(self, positions_mm: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The 15 NiTE2 joints in metres, FORMATS camera space, anatomical sides, and states."""
        p = np.asarray(positions_mm, dtype=np.float64).reshape(NITE2.n_joints, 3)[self._source] / 1000.0
        st = self.states_of(np.asarray(confidence).reshape(NITE2.n_joints)[self._source])
        if self.mirrored:
            p[:, 0] = -p[:, 0]
        p[st == NOT_TRACKED] = np.nan
        return p, st

    def map(self, positions_mm: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(J, 3)`` metres and states ``(J,)`` in the mapper's joint set."""
        p, st = self.nite_joints(positions_mm, confidence)
        if self.skeleton.name == "nite2":
            return p, st
        J = self.skeleton.n_joints
        out = np.full((J, 3), np.nan)
        ost = np.zeros(J, np.uint8)
        out[self._direct], ost[self._direct] = p[self._direct_src], st[self._direct_src]

        def derive(target: int, sources: tuple[int, ...], value: np.ndarray) -> None:
            if all(st[s] != NOT_TRACKED for s in sources):
                out[target], ost[target] = value, INFERRED

        hl, hr = self._hips
        derive(self.skeleton.root, (hl, hr), 0.5 * (p[hl] + p[hr]))
        for wrist, elbow, hand in self._wrists:
            derive(wrist, (elbow, hand), p[elbow] + WRIST_FRACTION * (p[hand] - p[elbow]))
        across = p[hr] - p[hl]
        forward = np.cross(np.array([0.0, 1.0, 0.0]), across)   # facing direction (FORMATS frame)
        forward[1] = 0.0
        norm = float(np.linalg.norm(forward)) if np.all(np.isfinite(forward)) else 0.0
        for foot, ankle in self._feet:
            if norm > 1e-6:
                value = p[ankle] + FOOT_FORWARD_M * forward / norm - np.array([0.0, FOOT_DOWN_M, 0.0])
                derive(foot, (ankle, hl, hr), value)
        return out, ost

    def parse(self, frame: Any, index: int = 0) -> tuple[Frame, list[int]]:
        """A NiTE2 ``UserTrackerFrame`` (or an object with its attributes) as a :class:`Frame`,
        and the ids of new users (to start skeleton tracking for)."""
        users, lost, new = [], [], []
        for u in frame.users:
            uid, state = int(u.id), int(u.state)
            if state & _USER_LOST:
                lost.append(uid)
                continue
            if state & _USER_NEW:
                new.append(uid)
            skel = u.skeleton
            if int(skel.state) != _SKELETON_TRACKED:
                continue
            joints = [skel.joints[j] for j in range(NITE2.n_joints)]
            mm = np.array([(j.position.x, j.position.y, j.position.z) for j in joints], dtype=np.float64)
            conf = np.array([j.positionConfidence for j in joints], dtype=np.float64)
            pos, st = self.map(mm, conf)
            users.append(UserSkeleton(uid, pos, st))
        stamp = float(frame.timestamp) * 1e-6        # NiTE2 time stamps are microseconds
        return Frame(time=stamp, users=tuple(users), lost=tuple(lost),
                     index=int(getattr(frame, "frameIndex", index))), new


class OpenNISource(Source):
    """Skeletons from an OpenNI2 device or ``.oni`` recording, through a NiTE2 ``UserTracker``.

    Args:
        skeleton: the joint set to deliver (the model's): ``kinect_v1`` or ``nite2``.
        uri: a device URI or an ``.oni`` file; None opens the first device.
        openni2_dirs, nite2_dirs: extra folders to look for the libraries in (see module doc).
        mirrored, tracked_at: see :class:`NiteMapper`.

    Raises:
        CaptureError: the ``openni`` package, ``libOpenNI2.so``, a device or NiTE2 is missing.
    """

    def __init__(self, skeleton: Skeleton | str = "kinect_v1", uri: str | os.PathLike[str] | None = None,
                 openni2_dirs: Iterable[str | os.PathLike[str]] = (),
                 nite2_dirs: Iterable[str | os.PathLike[str]] = (),
                 mirrored: bool = True, tracked_at: float = 0.5) -> None:
        self.mapper = NiteMapper(skeleton, mirrored=mirrored, tracked_at=tracked_at)
        self.skeleton = self.mapper.skeleton
        self._device = self._tracker = None
        self.name = f"openni:{uri}" if uri else "openni"
        openni2 = initialize_openni2(openni2_dirs)
        self._device = self._open_device(openni2, uri)
        self._tracker = self._open_tracker(self._device, nite2_dirs)

    @staticmethod
    def _open_device(openni2: Any, uri: str | os.PathLike[str] | None) -> Any:
        if uri is not None and str(uri).lower().endswith(".oni"):
            if not Path(uri).is_file():
                raise CaptureError(f"{uri}: no such .oni recording")
            try:
                dev = openni2.Device.open_file(os.fsencode(uri))
                if dev.playback is not None:
                    dev.playback.set_repeat_enabled(False)
                return dev
            except Exception as exc:
                raise CaptureError(f"{uri}: OpenNI2 cannot play this recording ({_one_line(exc)})") from None
        try:
            found = openni2.Device.enumerate_uris()
        except Exception as exc:
            raise CaptureError(f"OpenNI2: cannot list devices ({_one_line(exc)})") from None
        if not found:
            raise CaptureError("OpenNI2: no device found: plug in a sensor OpenNI2 has a driver for "
                               "(Kinect v1: the freenect driver), or replay a recording "
                               "(--source openni:FILE.oni, --source replay:FILE)")
        try:
            return openni2.Device.open_any() if uri is None else openni2.Device(os.fsencode(uri))
        except Exception as exc:
            raise CaptureError(f"OpenNI2: cannot open device {uri or found[0]!r} ({_one_line(exc)})") from None

    @staticmethod
    def _open_tracker(device: Any, dirs: Iterable[str | os.PathLike[str]]) -> Any:
        _, nite2 = _import_openni()
        search = nite2_dirs(dirs)
        if not search:
            raise CaptureError(f"NiTE2: not found (NITE2_REDIST64 is not set): {_INSTALL_NITE}")
        try:
            nite2.initialize(search)
            return nite2.UserTracker(device)
        except Exception as exc:
            raise CaptureError(f"NiTE2: could not be loaded from {', '.join(search)} "
                               f"({_one_line(exc)}): {_INSTALL_NITE}") from None

    def frames(self) -> Iterator[Frame]:
        last_index = -1
        while self._tracker is not None:
            raw = self._tracker.read_frame()
            read_at = time.perf_counter()
            frame, new = self.mapper.parse(raw, index=last_index + 1)
            if self._device is not None and self._device.playback is not None and frame.index <= last_index:
                return                       # an .oni recording has ended (no repeat)
            last_index = frame.index
            frame.extra["due"] = read_at             # the loop's latency runs from here
            for uid in new:
                self._tracker.start_skeleton_tracking(uid)
            yield frame

    def close(self) -> None:
        for obj in (self._tracker, self._device):
            if obj is not None:
                try:
                    obj.close()
                except Exception:   # closing a half-open native handle must not mask the error
                    pass
        self._tracker = self._device = None
