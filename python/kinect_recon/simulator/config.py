"""The simulator's settings: :class:`SimulatorConfig` (every number the sensor model uses, with the
reason for its default beside it) and the measured :data:`KINECT_V2_CHANGES`. Below both
:mod:`.simulate` and :mod:`.noise`, which read it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from .body import PARTS
from .camera import CameraConfig

@dataclass(frozen=True)
class SimulatorConfig:
    """Every parameter of the Kinect v1 skeleton-tracking model, with its source or reason.

    Lengths are metres, times seconds, angles degrees; body sizes are for a ``reference_height``
    subject and scale with the subject's estimated stature. Values marked *calibrated* were set so
    that the raw error on the in-place Bandai motions as a whole lands in the 12.5-14.5 cm the
    seed paper reports for real Kinect v1 recordings of occlusion-heavy motions
    (``scripts/sim_calibration.py`` prints the figures); values marked *measured* were set so that
    a statistic of the SIMULATED stream matches the REAL sensor's within +-30%
    (``scripts/sim_realism.py``: REAL MSR Action3D for these kinect_v1 defaults, REAL KERAAL for
    :data:`KINECT_V2_CHANGES`), and say which statistic; the others come from the sensor
    literature, anthropometry or the SDK's documented behaviour, as stated. ``docs/simulator.md``
    lists the measured ones with their values before and after.
    """

    #: Joint set of the SIMULATED stream and its ground truth: ``kinect_v1`` (the model's own),
    #: ``kinect_v2`` or ``nite2``, made from the kinect_v1 joints by ``joint_sets.v1_as``. Use
    #: :meth:`for_sensor` for the parameters that go with each sensor.
    joint_set: str = "kinect_v1"
    #: Extra white shake (per axis, m) of the kinect_v2 hand tips and thumbs on top of the hand's:
    #: *measured* on REAL KERAAL, whose hand tips' median acceleration is 1.5x the hands' and
    #: thumbs' 2.7x (``scripts/sim_realism.py``). Unused for other joint sets.
    hand_tip_jitter: float = 0.0
    thumb_jitter: float = 0.0
    #: Where the virtual sensor stands (distance, height, yaw, pitch, field of view, range).
    camera: CameraConfig = field(default_factory=CameraConfig)
    #: Frame rate of the simulated skeleton stream: Kinect v1 delivers skeletons at 30 Hz.
    #: ``simulate_paths`` resamples mocap to it (CMU is 120 fps).
    fps: float = 30.0

    # ---- body model (capsules) ---------------------------------------------------------------
    #: Stature the radii below are given for (a mid-sized adult).
    reference_height: float = 1.70
    #: Capsule radii: about half the segment's depth or breadth for a 1.70 m adult
    #: (anthropometric tables such as NASA-STD-3000): trunk depth ~0.22 m, pelvis ~0.20 m,
    #: neck 0.11 m, head 0.20 m, upper arm 0.10 m, forearm 0.08 m, hand 0.09 m, thigh 0.15 m,
    #: shank 0.11 m, foot 0.08 m.
    radius_torso: float = 0.11
    #: The flanks (chest and waist sides) are thinner than the trunk is deep: with them the trunk
    #: is ~0.36 m wide at the chest and ~0.30 m at the waist, so hanging arms stay beside it.
    radius_flank: float = 0.065
    radius_pelvis: float = 0.10
    radius_neck: float = 0.055
    radius_head: float = 0.10
    radius_upper_arm: float = 0.05
    radius_forearm: float = 0.04
    radius_hand: float = 0.045
    radius_thigh: float = 0.075
    radius_shin: float = 0.055
    radius_foot: float = 0.04
    #: Depth of a joint centre below the skin the camera sees, for joints not centred in one of
    #: the capsules above (shoulder: deltoid; hip: gluteal and trochanter soft tissue; elbow,
    #: wrist, knee, ankle: half the joint's breadth).
    radius_shoulder: float = 0.06
    radius_elbow: float = 0.04
    radius_wrist: float = 0.03
    radius_hip: float = 0.09
    radius_knee: float = 0.05
    radius_ankle: float = 0.04
    #: How far inside another part's silhouette edge a joint's ray must pass to be blocked.
    #: 0 is the geometric test (blocked when the ray through the joint centre enters the other
    #: capsule, i.e. at least half of the joint's blob is covered); a positive margin lets rays
    #: graze silhouette edges.
    occlusion_margin: float = 0.0
    #: Occlusions shorter than this many frames do not change the state (the tracker's temporal
    #: hysteresis keeps a joint tracked through a one-frame graze).
    min_occlusion_frames: int = 2

    # ---- systematic bias (Kinect's joint centres vs the mocap joint centres) ----------------
    #: Shotton et al. (2011) place a joint at its body part's surface pixels pushed back along
    #: the ray by a learned 0.039 m; joints deeper than that below the skin (torso, hips) are
    #: therefore reported toward the camera, thin ones (wrists) slightly behind.
    surface_push: float = 0.039
    #: Typical offset of Kinect's joint from the mocap joint, per joint kind, in the body frame as
    #: (outward, up, forward). Kinect-vs-mocap comparisons (e.g. Obdrzalek et al. 2012) find
    #: offsets of several centimetres, largest at the hips and feet: Kinect's hips sit higher and
    #: wider than the anatomical hip centres, its shoulders on top of the shoulder rather than in
    #: the glenohumeral joint, its HipCenter higher in the pelvis, its ankles and feet above the
    #: mocap's.
    joint_bias: tuple[tuple[str, float, float, float], ...] = (
        ("HipCenter", 0.0, 0.06, 0.0),
        ("Spine", 0.0, 0.04, 0.0),
        ("ShoulderCenter", 0.0, 0.03, 0.0),
        ("Head", 0.0, 0.04, 0.01),
        ("Shoulder", -0.02, 0.05, 0.0),
        ("Elbow", 0.0, 0.0, 0.0),
        ("Wrist", 0.0, 0.0, 0.0),
        ("Hand", 0.0, 0.0, 0.0),
        ("Hip", 0.05, 0.08, 0.02),
        ("Knee", 0.0, 0.02, 0.0),
        ("Ankle", 0.0, 0.03, 0.03),
        ("Foot", 0.0, 0.04, 0.0),
    )
    #: Per-subject variation of those offsets (body shape, clothing), drawn from the seed once per
    #: joint kind and mirrored left/right; standard deviation per axis.
    bias_subject_sd: float = 0.03
    #: Independent per-joint part of the variation.
    bias_joint_sd: float = 0.005
    #: Offset along each bone (the tracker's limb lengths differ from the rig's), per joint kind.
    bias_bone_sd: float = 0.015

    # ---- jitter --------------------------------------------------------------------------------
    #: Depth-noise growth, quadratic in distance as Khoshelham & Elberink (2012) find Kinect v1's
    #: per-pixel depth error (1.5 mm at 1 m, 4 cm at 5 m); a joint averages many pixels, so its
    #: jitter is far below a pixel's: sigma_z += coef * z^2. *Measured* together with
    #: ``jitter_floor``: REAL MSR Action3D's median joint acceleration is 3.7 m/s^2 at 15 fps
    #: (the SIMULATED stream, taken at every second frame, 4.1; was 9.7 with coef 0.0015 and
    #: floor 0.004), ``scripts/sim_realism.py``.
    jitter_depth_coef: float = 0.0008
    #: Distance-independent tracker jitter (per-frame body-part classification noise): a still
    #: subject at 2.5 m jitters ~0.4 cm along z. *Measured* with ``jitter_depth_coef``.
    jitter_floor: float = 0.0025
    #: Jitter across the image relative to along z: image-plane position comes from many pixels,
    #: depth from the disparity the quadratic law describes.
    jitter_lateral_ratio: float = 0.5
    #: Correlation times of the fast (frame-to-frame shake, AR(1)) and slow ("swimming", smooth:
    #: ``noise.smooth_unit``) jitter parts.
    jitter_tau_fast: float = 0.05
    jitter_tau_slow: float = 0.5
    #: Share of the jitter variance in the slow part.
    jitter_slow_share: float = 0.3
    #: Jitter multipliers per joint group: extremities have few pixels and jitter most.
    jitter_factor_torso: float = 0.6
    jitter_factor_head: float = 0.8
    jitter_factor_arm: float = 1.0
    jitter_factor_hand: float = 1.6
    jitter_factor_leg: float = 1.0
    jitter_factor_foot: float = 1.6

    # ---- feet near the floor -------------------------------------------------------------------
    #: Ankles and feet within this height of the floor blend into the floor's depth pixels
    #: (Kinect v1's feet are its least reliable joints near the ground).
    floor_band: float = 0.15
    #: Upward shift of a foot or ankle joint on the floor (floor removal takes the sole's pixels,
    #: leaving the upper part of the foot).
    floor_lift: float = 0.03
    #: Extra jitter on the floor: the multiplier rises to 1 + gain.
    floor_jitter_gain: float = 1.0
    #: Fraction of the time a foot on the floor at ``floor_lost_depth`` is lost (inferred),
    #: growing with depth squared (fewer pixels per foot); ankles half as often. Kinect v1 reports
    #: its feet inferred more than any other joint, because floor removal takes their pixels.
    #: *Measured*: REAL MSR Action3D reports its ankles and feet untracked in 10% of frames (0.47
    #: with the former 0.5), ``scripts/sim_realism.py``.
    floor_lost_fraction: float = 0.15
    #: Depth at which ``floor_lost_fraction`` applies.
    floor_lost_depth: float = 2.5
    #: Correlation time of the lost-foot episodes (REAL MSR Action3D's untracked runs average
    #: 0.30 s).
    floor_lost_tau: float = 0.25
    #: How far above its true place a lost foot is guessed (at the bottom of the visible shin).
    floor_lost_lift: float = 0.10

    # ---- the classifier's pose error and the stream's lag -----------------------------------
    #: Size (standard deviation per axis) of the slow pose error on visible joints, per joint
    #: group (see ``noise.tracker_error``). Shotton et al. (2011) report a mean average precision
    #: of about 0.73 for joint proposals within 0.1 m on real data, i.e. a quarter of proposals
    #: further off, mostly on the limbs. *Calibrated* in scale, limbs about twice the torso.
    pose_error_torso: float = 0.02
    pose_error_head: float = 0.02
    pose_error_arm: float = 0.045
    pose_error_hand: float = 0.05
    pose_error_leg: float = 0.035
    pose_error_foot: float = 0.045
    #: Correlation time of the pose error's random part (it persists while the pose does). A
    #: smooth process (``noise.smooth_unit``), not AR(1): an AR(1) error of this size gave the
    #: SIMULATED stream 7x the mocap's median acceleration, REAL Kinect v1 has 2.7x.
    pose_error_tau: float = 0.3
    #: Fraction of the pose error's variance that is a fixed function of the pose (the tracker's
    #: decision forest is deterministic given the depth image; Shen et al. 2012 learn this
    #: systematic, pose-dependent bias). The rest varies per recording. Modelling choice.
    pose_error_systematic: float = 0.7
    #: Length scale (body-frame metres, scaled to a ``reference_height`` subject) over which the
    #: systematic pose error changes with the pose.
    pose_field_length_scale: float = 0.3
    #: Random Fourier features of the systematic field.
    pose_field_features: int = 64
    #: Seed of the systematic field: fixed, the same tracker for every subject and recording.
    tracker_seed: int = 2011
    #: A limb joint within this distance of another body part's surface is ambiguous ...
    pose_error_near_distance: float = 0.12
    #: ... and its pose error grows to (1 + gain) times at contact.
    pose_error_near_gain: float = 1.5
    #: Growth of the pose error when the joint's bone points at the camera (1 + gain at 0 deg,
    #: none beyond 60 deg).
    pose_error_foreshort_gain: float = 1.0
    #: Growth of the pose error per m/s of joint speed ...
    pose_error_speed_gain: float = 0.4
    #: ... up to this speed (m/s).
    pose_error_speed_cap: float = 2.5
    #: Time constant of the skeleton stream's lag behind the true motion: about one frame from
    #: the SDK's temporal smoothing (``NUI_TRANSFORM_SMOOTH_PARAMETERS`` defaults, the Holt
    #: double-exponential filter of NOTES.md, which most applications enable) and one frame of
    #: residual synchronisation error in a recorded pair.
    tracker_lag: float = 0.067

    # ---- pose prior ------------------------------------------------------------------------------
    #: Trunk flexion (degrees from vertical) the tracker follows faithfully.
    upright_free_deg: float = 25.0
    #: Fraction of the flexion beyond that which the tracker fails to report (pull to upright).
    upright_pull: float = 0.3

    # ---- contact ---------------------------------------------------------------------------------
    #: A limb joint this close to another body part's surface is dragged toward it ...
    contact_distance: float = 0.06
    #: ... by up to this fraction of the way onto the surface.
    contact_pull: float = 0.5
    #: A limb joint whose centre is this far inside another part's capsule (negative: inside) is
    #: pressed into it and reported inferred.
    contact_inferred_gap: float = -0.01

    # ---- hidden joints: inferred, then not tracked -------------------------------------------
    #: Fraction of the way an occluded joint's guess moves from its true position to the depth
    #: the sensor measures on its ray (the occluder's front surface): the pixels at the joint's
    #: image position belong to the occluder.
    inferred_pull_surface: float = 0.8
    #: Fraction of the way toward the occluding limb's axis (its pixels are labelled as it).
    inferred_pull_limb: float = 0.25
    #: Fraction of the way toward the neutral pose (the limb hanging down), the pose prior's
    #: default for a limb the classifier cannot see.
    inferred_pull_rest: float = 0.5
    #: Time constant of the inferred report's lag behind the guess (the tracker carries the last
    #: pose forward and follows the prior only gradually).
    inferred_tau: float = 0.2
    #: Standard deviation (per axis) and correlation time of the guess's own error: the SDK's
    #: inferred joints wander (its smoothing filter doubles its jitter radius for them).
    #: *Calibrated*.
    inferred_noise_sd: float = 0.10
    inferred_noise_tau: float = 0.5
    #: After this long hidden a joint is reported not tracked and its position freezes.
    #: *Measured*: REAL MSR Action3D has 1.6% of joint-frames not tracked (3.3% with 1.0 s; 1.5%
    #: with 3.0 s), ``scripts/sim_realism.py``.
    not_tracked_after: float = 3.0
    #: Random-walk drift of a frozen joint (metres per square-root second).
    not_tracked_drift: float = 0.02
    #: Time constant with which a reappearing joint's report converges back to the measurement.
    recover_tau: float = 0.07

    # ---- the tracker's skeleton fit ---------------------------------------------------------------
    #: How strongly reported limb lengths are held at the subject's median length (1: rigid, 0:
    #: independent joints), see ``noise.fit_bone_lengths``. *Measured*: REAL MSR Action3D bones
    #: vary by 0.35 cm (coefficient of variation 0.012) over a recording, 13x less than
    #: independent per-joint errors of the calibrated size give; ``scripts/sim_realism.py``.
    bone_fit: float = 0.93

    # ---- low confidence on joints the tracker sees -----------------------------------------------
    #: Fraction of the time a visible joint of each kind is reported inferred anyway (its
    #: position unchanged), see ``noise.low_confidence``. *Measured*: the fraction of REAL MSR
    #: Action3D joint-frames not tracked per joint kind (hip centre 0.52, hips 0.21-0.44, hands
    #: 0.29-0.37, spine and shoulder centre 0.15, head 0.08; ``scripts/sim_realism.py``) less the
    #: fraction the simulator's occlusion model already hides.
    low_confidence: tuple[tuple[str, float], ...] = (
        ("HipCenter", 0.48), ("Hip", 0.28), ("Hand", 0.2), ("Spine", 0.07),
        ("ShoulderCenter", 0.06), ("Head", 0.06), ("Shoulder", 0.01), ("Elbow", 0.0),
    )
    #: Correlation time of the low-confidence episodes: REAL MSR Action3D runs of untracked
    #: frames last 0.30 s on average.
    low_confidence_tau: float = 0.15

    # ---- tracker glitches ------------------------------------------------------------------------
    #: Image-plane distance below which crossing wrists (ankles) can swap labels ...
    swap_distance: float = 0.15
    #: ... with these probabilities per crossing ... *Measured*: REAL MSR Action3D shows 0.29
    #: wrist or ankle swaps per minute by ``realism.stream_stats``' detector (the SIMULATED
    #: stream 1.4 with the former 0.5 / 0.2, 0.31 now).
    swap_probability_arms: float = 0.3
    swap_probability_legs: float = 0.12
    #: ... for this many frames.
    swap_min_frames: int = 3
    swap_max_frames: int = 8
    #: Beyond this body yaw away from the sensor the tracker reports a mirrored skeleton (it
    #: assumes a user who faces it) ...
    facing_away_deg: float = 110.0
    #: ... once the subject has stayed turned away this long (the tracker's temporal coherence).
    facing_away_min: float = 0.5
    #: Jumps per joint per second, and their multiplier for inferred joints. *Measured*: REAL MSR
    #: Action3D has 0.69 spikes per joint and minute (``realism.stream_stats``; SIMULATED 1.4
    #: with the former 0.03, 0.61 now).
    twitch_rate: float = 0.008
    twitch_inferred_gain: float = 4.0
    #: Size range and longest duration of a jump.
    twitch_min: float = 0.05
    twitch_max: float = 0.15
    twitch_max_frames: int = 3

    # ---- dropped frames --------------------------------------------------------------------------
    #: Probability that a drop starts at a frame, and the mean length of a drop in frames: Kinect
    #: v1 on a busy USB 2 bus or host delivers most but not all of its 30 frames a second.
    drop_probability: float = 0.01
    drop_burst_mean: float = 1.5

    def __post_init__(self) -> None:
        if not isinstance(self.camera, CameraConfig):
            raise ValueError(f"camera must be a CameraConfig, got {type(self.camera).__name__}")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isfinite(v):
                raise ValueError(f"simulator {f.name}={v!r} must be finite")
        positive = ["fps", "reference_height", "jitter_tau_fast", "jitter_tau_slow", "inferred_tau",
                    "inferred_noise_tau", "recover_tau", "not_tracked_after", "floor_band",
                    "contact_distance", "drop_burst_mean", "floor_lost_tau", "floor_lost_depth",
                    "pose_error_tau", "pose_error_near_distance", "pose_error_speed_cap",
                    "low_confidence_tau"]
        positive += [f"radius_{p}" for p in PARTS]
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"simulator {name}={getattr(self, name)!r} must be positive")
        fractions = ["jitter_slow_share", "swap_probability_arms", "swap_probability_legs",
                     "drop_probability", "upright_pull", "contact_pull", "floor_lost_fraction",
                     "bone_fit"]
        for name in fractions:
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"simulator {name}={getattr(self, name)!r} must be in [0, 1]")
        if not 1 <= self.swap_min_frames <= self.swap_max_frames:
            raise ValueError("simulator swap_min_frames must be >= 1 and <= swap_max_frames")
        if self.twitch_max_frames < 1 or self.twitch_min > self.twitch_max:
            raise ValueError("simulator twitch_max_frames must be >= 1 and twitch_min <= twitch_max")
        if self.joint_set not in ("kinect_v1", "kinect_v2", "nite2"):
            raise ValueError(f"simulator joint_set={self.joint_set!r} must be kinect_v1, kinect_v2 or nite2")
        if any(not 0.0 <= f <= 1.0 for _, f in self.low_confidence):
            raise ValueError("simulator low_confidence fractions must be in [0, 1]")
        kinds = [k for k, *_ in self.joint_bias]
        if len(set(kinds)) != len(kinds):
            raise ValueError("simulator joint_bias names a joint kind twice")

    @classmethod
    def for_sensor(cls, sensor: str, **changes: object) -> "SimulatorConfig":
        """The calibrated parameters of ``sensor`` (``kinect_v1``, ``kinect_v2`` or ``nite2``).

        ``kinect_v1`` is the defaults (calibrated against REAL MSR Action3D). ``nite2`` is the
        same structured-light sensor (PrimeSense) with NiTE2's joints. ``kinect_v2``
        (time-of-flight) is :data:`KINECT_V2_CHANGES`, calibrated against the REAL KERAAL
        Kinect v2 streams. ``changes`` override fields on top.
        """
        if sensor == "kinect_v1":
            return cls(**changes)  # type: ignore[arg-type]
        if sensor == "nite2":
            return cls(**{"joint_set": "nite2", **changes})  # type: ignore[arg-type]
        if sensor == "kinect_v2":
            return cls(**{**KINECT_V2_CHANGES, **changes})  # type: ignore[arg-type]
        raise ValueError(f"unknown sensor {sensor!r} (known: kinect_v1, kinect_v2, nite2)")

    def radii(self) -> dict[str, float]:
        return {p: float(getattr(self, f"radius_{p}")) for p in PARTS}


#: What :meth:`SimulatorConfig.for_sensor` changes for ``kinect_v2`` (a time-of-flight sensor),
#: each *measured* on the REAL KERAAL Kinect v2 streams (group 3, 9 recordings, 30 fps) with
#: ``scripts/sim_realism.py --sensor kinect_v2``:
KINECT_V2_CHANGES: dict[str, object] = {
    "joint_set": "kinect_v2",
    # Time-of-flight depth noise is nearly distance-independent over the working range; the
    # per-group factors follow KERAAL's per-joint median accelerations (torso and legs ~1 m/s^2,
    # the mocap's own; elbows 6; wrists and hands 17-21).
    "jitter_depth_coef": 0.0, "jitter_floor": 0.004,
    "jitter_factor_torso": 0.15, "jitter_factor_head": 0.4, "jitter_factor_arm": 1.2,
    "jitter_factor_hand": 1.5, "jitter_factor_leg": 0.15, "jitter_factor_foot": 0.4,
    # KERAAL's bones vary 1.6 cm (coefficient of variation 0.12), far more than MSR's.
    "bone_fit": 0.5,
    # Hand tips' bones vary 1.7 cm and thumbs' 3.2-3.6 cm in KERAAL (the hands' 2.5-3.0).
    "hand_tip_jitter": 0.012, "thumb_jitter": 0.02,
    # KERAAL: 7.2 spikes per joint and minute (mostly hands, hand tips, thumbs and feet).
    "twitch_rate": 0.3,
    # KERAAL has no tracking states, so nothing sets a low-confidence rate: none is added.
    "low_confidence": (),
    # No wrist or ankle swap is seen in KERAAL's 9 recordings.
    "swap_probability_arms": 0.05, "swap_probability_legs": 0.02,
}
