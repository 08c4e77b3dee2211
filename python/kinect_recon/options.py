"""Options of the online reconstruction, shared by the NumPy reference and the Rust engine.

Built once, frozen, and stored in the model file (``energy`` section), so that ``train --tune``
can choose them and ``reconstruct`` reuses them; keyword arguments of a Reconstructor override.

Units. Lengths are metres. In the ``calibrated`` form (default) every term is a negative
log-Gaussian and the weights are unit-free: ``E_S = |Y - mu|^2 / (2 var_GP)``,
``E_T = g^2 |M - P|^2 / (2 var_T[j])`` with ``var_T`` the per-axis variance of mocap's second
difference of joint j in training, ``E_R = r^2 |Y|^2 / (2 var_R[j])`` with ``var_R`` the per-axis
variance of the training offsets, ``E_C = q^2 |Y - D|^2 / (2 var_R[j])`` (the continuity of the
correction: ``D`` is the previous frame's correction, its output minus its imputed observation,
rotated into this frame's body frame, and ``q`` rescales a longer step to the nominal one; the
sensor's error is slow, so the correction that undoes it should be too) and
``E_B = (|M_c - M_p| - L)^2 / (2 bone_sd^2)``.
In the ``paper`` form the terms are the paper's, ``E_S = |Y - mu|^2 / (2 var_GP)``,
``E_T = g^2 |M - P|^2``, ``E_R = r^2 |Y|^2`` (and ``E_C = q^2 |Y - D|^2``), with lengths measured in ``paper_unit`` metres (the
weights only mean something for a stated unit; ``paper_unit = 0.01`` measures in centimetres).
``P`` is the constant-velocity prediction from the last two reconstructions and ``g`` rescales
the second difference to the nominal frame step when frames were dropped.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

FORMS = ("calibrated", "paper")
SOLVERS = ("closed", "gauss-newton")
COMBINATIONS = ("product", "min")


@dataclass(frozen=True)
class ReliabilityConfig:
    """Reliability measures (see :mod:`kinect_recon.reference.reliability` for the formulas)."""

    dead_zone: float = 0.005      # m per frame: 15 cm/s at 30 fps, above Kinect v1 jitter
    length_tol: float = 0.15      # relative bone-length change at which r_k = exp(-1/2)
    inferred: float = 0.3         # tracking reliability of an inferred joint
    combine: str = "product"

    def __post_init__(self) -> None:
        if self.combine not in COMBINATIONS:
            raise ValueError(f"reliability combine must be one of {COMBINATIONS}, got {self.combine!r}")
        if not (self.dead_zone > 0 and self.length_tol > 0 and 0 <= self.inferred <= 1):
            raise ValueError("reliability: dead_zone and length_tol must be > 0, inferred in [0, 1]")


@dataclass(frozen=True)
class EnergyConfig:
    """The per-frame energy ``wS*E_S + wT*E_T + wR*E_R + wC*E_C (+ wB*E_B)`` and its solver."""

    w_spatial: float = 0.6
    w_temporal: float = 0.2
    w_reliability: float = 0.2
    w_continuity: float = 0.0     # continuity of the correction (not in the paper; 0: off)
    w_bone: float = 0.0           # bone-length term (Gauss-Newton only)
    form: str = "calibrated"
    paper_unit: float = 0.01      # metres per length unit in the paper form
    solver: str = "closed"
    # Gauss-Newton: the GP inputs from the current estimate (the paper's coupling) instead of the
    # observation the GP was trained on; off by default (docs/method.md: it shrinks the correction).
    coupled_inputs: bool = False
    gn_iterations: int = 5
    gn_tol: float = 1e-6          # m: stop when the largest update is below this
    bone_sd: float = 0.01         # m: bone-length deviation scale of E_B (calibrated form)
    max_gap: float = 0.5          # s: a longer gap between frames resets the temporal history
    teleport_speed: float = 5.0   # m/s: a faster root jump (beyond teleport_min) is another person
    teleport_min: float = 0.3     # m: root jump always allowed between frames (inf: never reset)
    frame_dt: float = 1.0 / 30.0  # s: nominal frame step the temporal term is scaled to
    scale_offsets: bool = True    # rescale offsets by the user's size against the reference
    # Output stage: the constant-bone skeleton fit (kinect_recon.skeleton_fit.OutputFit), its
    # rest skeleton from the first fit_calib_frames frames, refined from tracked frames up to
    # fit_refine_frames (about 1 s and 10 s at 30 fps). fit_blend: the share of the free
    # positions mixed back into the fitted ones, output = fit + fit_blend (free - fit): 0 is the
    # fit alone (constant bones), 1 the free positions; the rotations stay the fit's.
    skeleton_fit: bool = False
    fit_calib_frames: int = 30
    fit_refine_frames: int = 300
    fit_blend: float = 0.0
    reliability: ReliabilityConfig = field(default_factory=ReliabilityConfig)

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise ValueError(f"energy form must be one of {FORMS}, got {self.form!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        for name in ("w_spatial", "w_temporal", "w_reliability", "w_continuity", "w_bone"):
            v = getattr(self, name)
            if not (v >= 0 and v < float("inf")):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if self.w_spatial + self.w_temporal + self.w_reliability <= 0:
            raise ValueError("at least one of w_spatial, w_temporal, w_reliability must be > 0")
        if not (self.gn_iterations >= 1 and self.paper_unit > 0 and self.bone_sd > 0
                and self.max_gap > 0 and self.frame_dt > 0):
            raise ValueError("gn_iterations >= 1; paper_unit, bone_sd, max_gap, frame_dt > 0")
        if not (isinstance(self.fit_calib_frames, int) and isinstance(self.fit_refine_frames, int)
                and 1 <= self.fit_calib_frames <= self.fit_refine_frames):
            raise ValueError(f"fit_calib_frames and fit_refine_frames must be integers with 1 <= "
                             f"fit_calib_frames <= fit_refine_frames, got {self.fit_calib_frames!r} "
                             f"and {self.fit_refine_frames!r}")
        if not (0.0 <= self.fit_blend <= 1.0):
            raise ValueError(f"fit_blend must be in [0, 1] (0: the skeleton fit alone, 1: the free positions), "
                             f"got {self.fit_blend!r}")
        if not (self.teleport_speed > 0 and self.teleport_min >= 0):
            raise ValueError("teleport_speed > 0 and teleport_min >= 0 (either may be inf)")

    def replace(self, **changes: Any) -> "EnergyConfig":
        """A copy with some options changed; reliability options may be given flat."""
        rel_fields = {f.name for f in dataclasses.fields(ReliabilityConfig)}
        rel = {k: changes.pop(k) for k in list(changes) if k in rel_fields}
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(f"unknown reconstruction options: {sorted(unknown)}")
        if rel:
            changes["reliability"] = dataclasses.replace(self.reliability, **rel)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EnergyConfig":
        d = dict(d)
        rel = ReliabilityConfig(**d.pop("reliability", {}))
        return cls(reliability=rel, **d)


#: The energy-term ablation (the paper's Table 3): label -> options overriding the model's energy.
#: ``E_B`` is the bone-length term, which only the Gauss-Newton solver has; its weight 0.1 is a
#: fixed choice (the one the real-pairs test uses), not tuned on any evaluation data.
ABLATION: dict[str, dict[str, Any]] = {
    "E_S": {"w_temporal": 0.0, "w_reliability": 0.0},
    "E_S+E_T": {"w_reliability": 0.0},
    "E_S+E_R": {"w_temporal": 0.0},
    "all": {},
    "all (gauss-newton)": {"solver": "gauss-newton", "coupled_inputs": True},
    "all+E_B (gauss-newton)": {"solver": "gauss-newton", "coupled_inputs": True, "w_bone": 0.1},
}
