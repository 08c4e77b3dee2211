"""The virtual Kinect v1 depth camera: where it stands, where it looks, what it can see.

The camera is placed relative to the subject, not to the BVH world frame, so any clip works
whatever its origin and heading: the hip centre of the first frames is put ``distance`` metres in
front of the camera, the subject's facing direction is estimated from the hips, and the camera then
moves ``yaw`` degrees around the subject and stands ``height`` metres above the floor (the floor is
estimated from the lowest foot joints).

Camera space is the one of FORMATS.md and of the Kinect SDK: metres, y up, z along the optical axis
(depth, away from the sensor), x = y cross z, a right-handed frame. The Kinect's x axis therefore
points to the sensor's own left, which is the right-hand side of a subject who faces the sensor:
such a subject's *left* hand has the smaller x. (Real Kinect recordings agree: in the KERAAL
Kinect v2 files in ``shared/data/keraal`` a subject facing the sensor has ShoulderLeft.x <
ShoulderRight.x.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.ndimage import uniform_filter1d

from ..errors import KinectReconError
from ..skeletons import Skeleton

#: World up in every BVH the project imports (``load_mocap`` returns Y up).
WORLD_UP = np.array([0.0, 1.0, 0.0])


class CameraSpecError(KinectReconError, ValueError):
    """A camera specification (``--camera distance=2.5,...``) has a bad key or value."""


class SubjectOutOfRangeError(KinectReconError, ValueError):
    """The subject leaves the sensor's working range or field of view (a locomotion clip)."""


@dataclass(frozen=True)
class CameraConfig:
    """Where the virtual Kinect v1 stands relative to the subject, and what it can see.

    Attributes:
        distance: metres, horizontal distance from the camera to the subject's hip centre in the
            first frames. 2.5 m is the middle of Kinect v1's recommended 0.8-4 m skeleton-tracking
            range (Kinect for Windows SDK 1.x documentation, "default range").
        height: metres of the optical centre above the floor. 0.8 m is the usual table/TV-stand
            placement the SDK's Human Interface Guidelines recommend (0.6-1.8 m).
        yaw: degrees the camera is moved around the subject from straight in front of it,
            counter-clockwise seen from above (positive: toward the subject's left side). The
            camera still looks at the subject's hip centre.
        pitch: degrees of camera tilt, positive up. Kinect v1's tilt motor covers +-27 degrees.
        follow: move the camera horizontally with the subject's root (smoothed over
            ``follow_window`` seconds) so that locomotion clips stay in range. A real Kinect stands
            still, so this removes the subject's global translation from the simulated recording;
            it is off by default and clips that leave the range are refused instead.
        follow_window: seconds of the moving average that smooths the followed root path, so that
            the camera glides like a dolly instead of copying every sway of the pelvis.
        h_fov, v_fov: degrees, the depth camera's field of view (Kinect v1: 57 x 43 degrees).
        min_depth, max_depth: metres, the depth range in which the SDK tracks skeletons
            (0.8-4.0 m in default mode).
        max_out_of_range: fraction of frames the hip centre may spend outside the range or field of
            view before the clip is refused with :class:`SubjectOutOfRangeError` (a few frames of a
            sway to the edge are tolerated; a walk across the room is not).
        placement_frames: number of first frames whose hip positions give the subject's place and
            facing direction (a few frames average out the first frame's noise in the mocap).
    """

    distance: float = 2.5
    height: float = 0.8
    yaw: float = 0.0
    pitch: float = 0.0
    follow: bool = False
    follow_window: float = 1.0
    h_fov: float = 57.0
    v_fov: float = 43.0
    min_depth: float = 0.8
    max_depth: float = 4.0
    max_out_of_range: float = 0.05
    placement_frames: int = 5

    def __post_init__(self) -> None:
        checks = [
            ("distance", 0.3 <= self.distance <= 8.0, "must be between 0.3 and 8 metres"),
            ("height", 0.0 <= self.height <= 3.0, "must be between 0 and 3 metres"),
            ("yaw", math.isfinite(self.yaw), "must be a finite number of degrees"),
            ("pitch", -27.0 <= self.pitch <= 27.0, "must be within Kinect v1's tilt range, -27 to 27 degrees"),
            ("follow_window", 0.0 <= self.follow_window <= 10.0, "must be between 0 and 10 seconds"),
            ("h_fov", 1.0 <= self.h_fov <= 170.0, "must be between 1 and 170 degrees"),
            ("v_fov", 1.0 <= self.v_fov <= 170.0, "must be between 1 and 170 degrees"),
            ("min_depth", 0.0 <= self.min_depth < self.max_depth, "must be >= 0 and below max_depth"),
            ("max_depth", self.max_depth <= 20.0, "must be at most 20 metres"),
            ("max_out_of_range", 0.0 <= self.max_out_of_range <= 1.0, "must be a fraction in [0, 1]"),
            ("placement_frames", self.placement_frames >= 1, "must be at least 1"),
        ]
        for name, ok, why in checks:
            # `not ok` is also true for NaN, whose comparisons are all false.
            if not ok:
                raise CameraSpecError(f"camera {name}={getattr(self, name)!r} {why}")

    @classmethod
    def parse(cls, text: str, base: "CameraConfig | None" = None) -> "CameraConfig":
        """Parse a command-line specification such as ``distance=2.5,height=0.8,yaw=30``.

        Keys are the field names (``distance``, ``height``, ``yaw``, ``pitch``, ``follow``, ...);
        unnamed fields keep their values from ``base`` (default: the defaults). ``follow`` takes
        1/0, true/false, yes/no or on/off. Raises :class:`CameraSpecError` (a ``ValueError``) on an
        unknown key, a repeated key, a malformed item or a value out of range.
        """
        base = base or cls()
        known = {f.name: f for f in fields(cls)}
        values: dict[str, object] = {}
        for item in (s.strip() for s in text.split(",")):
            if not item:
                continue
            key, sep, raw = item.partition("=")
            key, raw = key.strip(), raw.strip()
            if not sep or not key or not raw:
                raise CameraSpecError(f"camera spec item {item!r} is not KEY=VALUE "
                                      f"(e.g. distance=2.5,height=0.8,yaw=30)")
            if key not in known:
                raise CameraSpecError(f"unknown camera key {key!r} (known: {', '.join(known)})")
            if key in values:
                raise CameraSpecError(f"camera key {key!r} given twice")
            values[key] = _parse_value(key, raw, type(getattr(base, key)))
        return replace(base, **values)  # type: ignore[arg-type]


def _parse_value(key: str, raw: str, kind: type) -> object:
    if kind is bool:
        low = raw.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise CameraSpecError(f"camera {key}={raw!r}: expected 1/0, true/false, yes/no or on/off")
    try:
        value = kind(raw)
    except ValueError:
        raise CameraSpecError(f"camera {key}={raw!r}: not {'an integer' if kind is int else 'a number'}") from None
    if kind is float and not math.isfinite(value):
        raise CameraSpecError(f"camera {key}={raw!r}: must be finite")
    return value


@dataclass(frozen=True)
class CameraPose:
    """The camera's placement for one clip: a fixed orientation and a (possibly moving) centre.

    Attributes:
        rotation: ``(3, 3)`` world-to-camera rotation; its rows are the camera's x, y, z axes in
            world coordinates.
        centre: ``(T, 3)`` optical centre in world coordinates per frame (constant unless the
            camera follows the subject).
        floor_y: world height of the floor.
        up_cam: world up expressed in camera coordinates (differs from (0, 1, 0) when tilted).
        height: metres of the optical centre above the floor.
    """

    rotation: np.ndarray
    centre: np.ndarray
    floor_y: float
    up_cam: np.ndarray
    height: float

    def to_camera(self, world: np.ndarray) -> np.ndarray:
        """Map ``(T, J, 3)`` world points to camera space."""
        return np.einsum("ij,tkj->tki", self.rotation, world - self.centre[:, None, :])

    def height_above_floor(self, cam: np.ndarray) -> np.ndarray:
        """Height above the floor of ``(..., 3)`` camera-space points."""
        return cam @ self.up_cam + self.height


def estimate_floor(world: np.ndarray, skeleton: Skeleton) -> float:
    """The floor's world height: a low percentile of the lowest foot/ankle joint over the clip.

    A percentile (not the minimum) so one glitched mocap frame cannot sink the floor; the foot
    joints of mocap rigs sit a few centimetres above the sole, which is ignored here because the
    camera height is only specified to that precision anyway.
    """
    names = [n for n in ("FootLeft", "FootRight", "AnkleLeft", "AnkleRight") if n in skeleton.joints]
    idx = [skeleton.index(n) for n in names] or list(range(skeleton.n_joints))
    lowest = world[:, idx, 1].min(axis=1)
    return float(np.percentile(lowest, 2.0))


def facing_direction(world: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Horizontal unit vector the subject faces in the given ``(T, J, 3)`` frames (mean over them).

    For a subject with up U and left L (from the right hip to the left hip) the front is L x U.
    The hips are used, not the shoulders, because in-place gestures turn the shoulders far more
    than the pelvis.
    """
    left = (world[:, skeleton.hip_left] - world[:, skeleton.hip_right]).mean(axis=0)
    front = np.cross(left, WORLD_UP)
    front[1] = 0.0
    norm = float(np.linalg.norm(front))
    if norm < 1e-9:
        raise SubjectOutOfRangeError("cannot estimate the subject's facing direction: the hip "
                                     "joints coincide or are vertical in the first frames")
    return front / norm


def _rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def place_camera(world: np.ndarray, skeleton: Skeleton, config: CameraConfig, fps: float) -> CameraPose:
    """Place the camera for a clip of ``(T, J, 3)`` world positions (metres, Y up)."""
    n = min(config.placement_frames, world.shape[0])
    first = world[:n]
    hip = first[:, skeleton.root].mean(axis=0)
    front = _rot_y(config.yaw) @ facing_direction(first, skeleton)
    floor_y = estimate_floor(world, skeleton)
    centre0 = np.array([hip[0], floor_y + config.height, hip[2]]) + config.distance * front
    forward_h = -front  # the camera looks back at the subject
    pitch = math.radians(config.pitch)
    z_axis = math.cos(pitch) * forward_h + math.sin(pitch) * WORLD_UP
    y_axis = -math.sin(pitch) * forward_h + math.cos(pitch) * WORLD_UP
    x_axis = np.cross(y_axis, z_axis)  # right-handed: x = y cross z
    rotation = np.stack([x_axis, y_axis, z_axis])
    T = world.shape[0]
    centre = np.repeat(centre0[None, :], T, axis=0)
    if config.follow:
        root = world[:, skeleton.root].copy()
        width = max(1, int(round(config.follow_window * fps)))
        smooth = uniform_filter1d(root, size=width, axis=0, mode="nearest") if width > 1 else root
        shift = smooth - smooth[0]
        shift[:, 1] = 0.0  # the camera glides on the floor; it does not rise with a jump
        centre = centre + shift
    return CameraPose(rotation=rotation, centre=centre, floor_y=floor_y,
                      up_cam=rotation @ WORLD_UP, height=config.height)


def in_view(cam: np.ndarray, config: CameraConfig) -> np.ndarray:
    """Boolean mask of camera-space points inside the depth range and the field of view."""
    z = cam[..., 2]
    tan_h = math.tan(math.radians(config.h_fov) / 2.0)
    tan_v = math.tan(math.radians(config.v_fov) / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = ((z >= config.min_depth) & (z <= config.max_depth)
              & (np.abs(cam[..., 0]) <= tan_h * z) & (np.abs(cam[..., 1]) <= tan_v * z))
    return ok


def clamp_to_view(cam: np.ndarray, config: CameraConfig) -> np.ndarray:
    """Project camera-space points onto the closest point of the viewing frustum.

    This is where the tracker puts a joint that has left the picture: at the image border and
    within the depth range (its best remaining guess from the body pixels it still sees).
    """
    out = cam.copy()
    z = np.clip(out[..., 2], config.min_depth, config.max_depth)
    tan_h = math.tan(math.radians(config.h_fov) / 2.0)
    tan_v = math.tan(math.radians(config.v_fov) / 2.0)
    out[..., 0] = np.clip(out[..., 0], -tan_h * z, tan_h * z)
    out[..., 1] = np.clip(out[..., 1], -tan_v * z, tan_v * z)
    out[..., 2] = z
    return out


def check_range(cam_root: np.ndarray, config: CameraConfig, name: str = "clip") -> None:
    """Refuse a clip whose hip centre leaves the sensor's range for too many frames.

    Raises :class:`SubjectOutOfRangeError` naming the depth span, so the caller can skip the clip
    with a message (or retry with ``follow=1``).
    """
    outside = ~in_view(cam_root, config)
    frac = float(outside.mean()) if outside.size else 0.0
    if frac > config.max_out_of_range:
        z = cam_root[:, 2]
        raise SubjectOutOfRangeError(
            f"{name}: the subject leaves the Kinect's range in {100 * frac:.0f}% of frames "
            f"(hip depth {z.min():.1f}-{z.max():.1f} m, lateral {cam_root[:, 0].min():+.1f} to "
            f"{cam_root[:, 0].max():+.1f} m; range {config.min_depth}-{config.max_depth} m, "
            f"{config.h_fov:g} deg wide); locomotion clips need the camera to follow the subject "
            f"(camera spec follow=1)")
