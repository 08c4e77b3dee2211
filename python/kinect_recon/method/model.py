"""The model file: one self-describing, versioned, checksummed NPZ (no pickle, no code on load).

Layout: a NumPy ``.npz`` holding plain numeric arrays plus one JSON document ``meta`` with the
format name and version, the skeleton, the energy options, the training summary and a SHA-256
over every array (so a truncated or tampered file is refused, not half-read). Per joint ``j`` the
GP's arrays (:meth:`SparseGPModel.to_arrays`) are stored as ``gp/{j}/{name}``. An ensemble's further
members (:attr:`Model.members`) are stored the same way under ``member/{k}/``, their metadata in
``meta["members"]``.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from ..errors import KinectReconError, ModelError
from ..io.csv_npz import NPZ_ERRORS, npz_member, npz_problem
from ..options import EnergyConfig
from ..reference.sparse_gp import SparseGPModel
from ..skeletons import Skeleton, get_skeleton

FORMAT_NAME = "kinect_recon.model"
FORMAT_VERSION = 1


INPUT_MODES = ("neighbours", "extended", "posture")


def gp_input_joints(skeleton: Skeleton, j: int, mode: str = "neighbours",
                    absent: frozenset[int] | tuple[int, ...] = ()) -> tuple[int, ...]:
    """Joint j's GP input joints: ``neighbours`` (the paper's: j, its parent, its children),
    ``extended`` (also the neighbours of those, two bones away) or ``posture`` (every joint, j
    first: the whole normalised posture, as the exemplar methods use), in a fixed order.
    ``absent``: joints the training sensor never gave (:attr:`Model.absent`); they are left out
    of every other joint's input (what a sensor that does give them reports must not move a
    GP that never saw them)."""
    if mode not in INPUT_MODES:
        raise ModelError(f"unknown GP input mode {mode!r} (known: {', '.join(INPUT_MODES)})")
    if mode == "posture":
        out = [j, *(q for q in range(skeleton.n_joints) if q != j)]
    else:
        out = [j, *skeleton.neighbours[j]]
        if mode == "extended":
            for k in skeleton.neighbours[j]:
                out.extend(q for q in skeleton.neighbours[k] if q not in out)
    return tuple(q for q in out if q == j or q not in absent)


@dataclass
class Model:
    """A trained reconstruction model for one joint set."""

    skeleton: Skeleton
    ref_lengths: np.ndarray            # (J,) reference bone length to the parent (0 for root)
    ref_pose: np.ndarray               # (J,3) mean retargeted body-frame posture
    gps: list[SparseGPModel | None]          # per joint; None: no training target (prior only, zero)
    var_temporal: np.ndarray           # (J,) per-axis variance of mocap second differences (m^2)
    var_offset: np.ndarray             # (J,) per-axis variance of training offsets (m^2)
    energy: EnergyConfig = field(default_factory=EnergyConfig)
    up: str = "camera"                 # "camera" (level sensor) or "auto" (estimated online)
    inputs: str = "neighbours"         # GP input joints, see gp_input_joints
    summary: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, np.ndarray] = field(default_factory=dict)   # baselines' arrays, by name
    extras_meta: dict[str, Any] = field(default_factory=dict)
    #: Joints the training sensor never gave (a data set whose sensor lacks them, e.g. UI-PRMD's
    #: Kinect has no hands): no GP, left out of the other joints' inputs, passed through.
    absent: tuple[str, ...] = ()
    #: Joints left uncorrected (the selection's pass-through, ``train.PASS_THROUGH``): computed
    #: as usual, then output as the sensor gave them wherever it tracks or infers them.
    passthrough: tuple[str, ...] = ()
    #: The further members of an ensemble (the selection's ``ensemble`` candidate): models of the
    #: same joint set and training data with other GP inputs or kernels. A model with members
    #: reconstructs as the mean of its own reconstruction and each member's, every one with this
    #: model's energy settings (:attr:`ensemble`; both engines). Members have no members.
    members: tuple["Model", ...] = ()

    def __post_init__(self) -> None:
        J = self.skeleton.n_joints
        self.absent = tuple(self.absent)
        self.passthrough = tuple(self.passthrough)
        self.members = tuple(self.members)
        for k, m in enumerate(self.members):
            if not isinstance(m, Model) or m.skeleton.name != self.skeleton.name:
                raise ModelError(f"ensemble member {k + 1} must be a model of {self.skeleton.name}")
            if m.members:
                raise ModelError(f"ensemble member {k + 1} has members of its own")
            if set(m.absent) != set(self.absent) or set(m.passthrough) != set(self.passthrough):
                raise ModelError(f"ensemble member {k + 1} passes other joints through than the ensemble "
                                 f"(absent {list(m.absent)}, uncorrected {list(m.passthrough)})")
        for what, names in (("absent", self.absent), ("pass-through", self.passthrough)):
            unknown = [n for n in names if n not in self.skeleton.joints]
            if unknown:
                raise ModelError(f"model lists {what} joints {unknown} that {self.skeleton.name} does not have")
        if len(self.gps) == J:
            with_gp = [n for n in self.absent if self.gps[self.skeleton.index(n)] is not None]
            if with_gp:
                raise ModelError(f"joints {with_gp} are listed as absent from the training sensor but have a GP")
        for name, arr, shape in (("ref_lengths", self.ref_lengths, (J,)), ("ref_pose", self.ref_pose, (J, 3)),
                                 ("var_temporal", self.var_temporal, (J,)), ("var_offset", self.var_offset, (J,))):
            if np.shape(arr) != shape:
                raise ModelError(f"model {name} must have shape {shape}, got {np.shape(arr)}")
        if len(self.gps) != J:
            raise ModelError(f"model has {len(self.gps)} joint GPs for {J} joints")
        for j, gp in enumerate(self.gps):
            if gp is not None and gp.input_dim != 3 * len(self.input_joints(j)):
                raise ModelError(f"GP of {self.skeleton.joints[j]} takes {gp.input_dim} inputs, "
                                 f"expected {3 * len(self.input_joints(j))}")

    def __repr__(self) -> str:
        return f"<kinect_recon.Model {self.describe(short=True)}>"

    @property
    def ensemble(self) -> tuple["Model", ...]:
        """Every model whose reconstructions are averaged: this one, then :attr:`members`."""
        return (self, *self.members)

    @property
    def predictor(self) -> str:
        """``inputs/kernel`` of each model of :attr:`ensemble`, joined by ``+``."""
        def one(m: Model) -> str:
            train = m.summary.get("train", {}) if isinstance(m.summary, dict) else {}
            return f"{m.inputs}/{train.get('kernel', 'iso')}"
        return " + ".join(one(m) for m in self.ensemble)

    def describe(self, short: bool = False) -> str:
        """A few lines a person reads (``print(model)``, ``kinect-recon info``): joint set, joints
        with a GP, inducing inputs, inputs and kernel chosen, what it was trained on, energy."""
        with_gp = [self.skeleton.joints[j] for j, gp in enumerate(self.gps) if gp is not None]
        ms = sorted({gp.n_inducing for gp in self.gps if gp is not None})
        train = self.summary.get("train", {}) if isinstance(self.summary, dict) else {}
        kernel = train.get("kernel", "iso")
        shrinks = sorted({gp.shrink for gp in self.gps if gp is not None})
        reaches = sorted({gp.reach for gp in self.gps if gp is not None and not np.isinf(gp.shrink)})
        pairs = self.summary.get("pairs", []) if isinstance(self.summary, dict) else []
        e = self.energy
        predictor = (f"inputs {self.inputs}, kernel {kernel}" if not self.members else
                     f"ensemble of {len(self.ensemble)} (mean of {self.predictor})")
        copies = train.get("smooth_copies") or []
        if copies:
            fitted = len(self.ensemble) // (1 + len(copies))
            predictor += ", the last {} smooth copies of the first {} (t1 x {}, noise x {})".format(
                len(self.ensemble) - fitted, fitted,
                "/".join(f"{a:g}" for a, _ in copies), "/".join(f"{b:g}" for _, b in copies))
        head = (f"{self.skeleton.name}, GPs on {len(with_gp)}/{self.skeleton.n_joints} joints, "
                f"M={'/'.join(map(str, ms)) or '-'}, {predictor}, "
                f"shrink {'/'.join(f'{v:g}' for v in shrinks) or '-'}"
                + (f" (reach {'/'.join(f'{v:g}' for v in reaches)})" if reaches and reaches != [1.0] else "")
                + f", solver {e.solver}")
        if short:
            return head
        sel = self.summary.get("selection") if isinstance(self.summary, dict) else None
        lines = [f"kinect_recon model: {head}",
                 f"  trained on {len(pairs)} pairs, {self.summary.get('frames', '?')} frames"
                 + (f" ({', '.join(pairs[:3])}{', ...' if len(pairs) > 3 else ''})" if pairs else ""),
                 f"  energy: {e.form} form, w_spatial {e.w_spatial:g}, w_temporal {e.w_temporal:g}, "
                 f"w_reliability {e.w_reliability:g}, w_continuity {e.w_continuity:g}, w_bone {e.w_bone:g}; output "
                 + ((f"skeleton fit (constant bones; rest skeleton from {e.fit_calib_frames} frames, refined "
                     f"up to {e.fit_refine_frames} tracked)" if not e.fit_blend else
                     f"skeleton fit with {e.fit_blend:g} of the free positions mixed back in (rest skeleton from "
                     f"{e.fit_calib_frames} frames, refined up to {e.fit_refine_frames} tracked; the bones vary "
                     f"by that share of the free output's variation)") if e.skeleton_fit else "free positions")]
        if isinstance(sel, dict) and "chosen" in sel:
            best = min(sel.get("table", []), key=lambda r: r["mean_cm"], default=None)
            floor = sel.get("floors", {}).get("mean-offset", {}).get("mean_cm")
            lines.append(f"  selected by {len(sel.get('folds', []))}-fold cross-validation over "
                         f"{sel.get('groups')} {sel.get('group_by')} groups: "
                         + (f"{best['mean_cm']:.2f} cm (floor mean-offset {floor:.2f} cm)" if best and floor else ""))
        if self.absent:
            lines.append(f"  passed through (the training sensor never gave them), moved by their corrected "
                         f"neighbours' corrections: {', '.join(self.absent)}")
        if self.passthrough:
            lines.append(f"  left uncorrected, the sensor's position (on held-out data even a constant offset did "
                         f"worse than the sensor): {', '.join(self.passthrough)}")
        without = [n for n in self.skeleton.joints if n not in with_gp and n not in self.absent]
        if without:
            lines.append(f"  no GP (no ground truth), moved by their corrected neighbours' corrections "
                         f"(carried along the bones): {', '.join(without)}")
        extras = sorted({k.split('/')[0] for k in self.extras} | set(self.extras_meta))
        if extras:
            lines.append(f"  baselines and extras: {', '.join(extras)}")
        return "\n".join(lines)

    def energy_with(self, **options: Any) -> EnergyConfig:
        """The model's energy settings with ``options`` overriding them (a Reconstructor's)."""
        return self.energy.replace(**options) if options else self.energy

    def output_fit(self, config: EnergyConfig, engine: str = "rust") -> Any:
        """The skeleton fit as the output stage of a reconstructor of this model
        (:class:`~kinect_recon.method.skeleton_fit.OutputFit`). The reference reconstructor gets
        it here, so that ``reference/`` imports nothing from the layers above it."""
        from .skeleton_fit import OutputFit
        return OutputFit(self, config, engine=engine)

    def input_joints(self, j: int) -> tuple[int, ...]:
        """The joints whose normalised positions form joint j's GP input (see :func:`gp_input_joints`)."""
        return gp_input_joints(self.skeleton, j, self.inputs, self.absent_indices)

    @property
    def absent_indices(self) -> frozenset[int]:
        """Indices of :attr:`absent`."""
        return frozenset(self.skeleton.index(n) for n in self.absent)

    @property
    def passthrough_indices(self) -> frozenset[int]:
        """Indices of :attr:`passthrough`."""
        return frozenset(self.skeleton.index(n) for n in self.passthrough)


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.asarray(arrays[k]).copy(order="C")
        h.update(k.encode())
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _gp_arrays(model: Model, prefix: str = "") -> tuple[dict[str, np.ndarray], list[bool]]:
    """The arrays of ``model``'s reference skeleton, energy scales and GPs (names after ``prefix``)."""
    arrays: dict[str, np.ndarray] = {
        f"{prefix}ref_lengths": model.ref_lengths, f"{prefix}ref_pose": model.ref_pose,
        f"{prefix}var_temporal": model.var_temporal, f"{prefix}var_offset": model.var_offset,
    }
    has_gp = []
    for j, gp in enumerate(model.gps):
        has_gp.append(gp is not None)
        if gp is not None:
            arrays.update({f"{prefix}gp/{j}/{k}": v for k, v in gp.to_arrays().items()})
    return arrays, has_gp


def save_model(model: Model, path: str | os.PathLike[str]) -> None:
    """Write ``model`` to ``path`` (through a temporary name, renamed when complete)."""
    path = Path(path)
    arrays, has_gp = _gp_arrays(model)
    members = []
    for k, m in enumerate(model.members):
        more, m_has = _gp_arrays(m, f"member/{k}/")
        arrays.update(more)
        members.append({"has_gp": m_has, "up": m.up, "inputs": m.inputs, "summary": m.summary})
    for key, v in model.extras.items():
        arrays[f"extra/{key}"] = np.asarray(v)
    arrays = {k: np.asarray(v).copy(order="C") for k, v in arrays.items()}
    meta = {
        "format": FORMAT_NAME, "version": FORMAT_VERSION, "skeleton": model.skeleton.name,
        "joints": list(model.skeleton.joints), "has_gp": has_gp, "up": model.up, "inputs": model.inputs,
        "absent": list(model.absent), "passthrough": list(model.passthrough), "energy": model.energy.to_dict(),
        "summary": model.summary, "extras": model.extras_meta, "members": members,
        "sha256": _digest(arrays),
    }
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        # (cast: mypy matches **dict[str, ndarray] against savez_compressed's allow_pickle: bool too)
        np.savez_compressed(fh, meta=np.array(json.dumps(meta)), **cast("dict[str, Any]", arrays))
    os.replace(tmp, path)


def load_model(path: str | os.PathLike[str], skeleton: str | None = None) -> Model:
    """Read a model file, checking format, version, checksum and (if given) the skeleton."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: no such model file")
    try:
        with open(path, "rb") as fh:
            loaded = np.load(fh, allow_pickle=False)
            if not isinstance(loaded, np.lib.npyio.NpzFile):
                raise ModelError(f"{path}: not a kinect_recon model (a single .npy array, not an .npz archive)")
            with loaded as z:
                data = {k: npz_member(path, z, k, ModelError) for k in z.files}
    except ModelError:
        raise
    except NPZ_ERRORS as exc:
        raise ModelError(f"{path}: {npz_problem(path, exc, 'model file')}") from None
    try:
        meta = json.loads(str(data.pop("meta")))
    except (KeyError, ValueError, TypeError):   # no meta, or not JSON text
        raise ModelError(f"{path}: not a kinect_recon model (no metadata)") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise ModelError(f"{path}: not a kinect_recon model file")
    if meta.get("version") != FORMAT_VERSION:
        raise ModelError(f"{path}: model format version {meta.get('version')} is not supported "
                         f"(this kinect_recon reads version {FORMAT_VERSION}); retrain the model")
    if _digest(data) != meta.get("sha256"):
        raise ModelError(f"{path}: checksum mismatch: the file is corrupt or was modified")
    try:
        skel = get_skeleton(meta["skeleton"])
        if skeleton is not None and skeleton != skel.name:
            raise ModelError(f"{path}: model is for skeleton {skel.name!r}, the input is {skeleton!r}")
        energy = EnergyConfig.from_dict(meta["energy"])
        absent, passthrough = tuple(meta.get("absent", ())), tuple(meta.get("passthrough", ()))

        def part(doc: dict[str, Any], prefix: str = "") -> dict[str, Any]:
            if len(doc["has_gp"]) != skel.n_joints:
                raise ModelError(f"has_gp lists {len(doc['has_gp'])} joints, skeleton {skel.name!r} has "
                                 f"{skel.n_joints}")
            return dict(skeleton=skel, ref_lengths=data[f"{prefix}ref_lengths"], ref_pose=data[f"{prefix}ref_pose"],
                        gps=[_joint_gp(skel, j, data, prefix) if has else None for j, has in enumerate(doc["has_gp"])],
                        var_temporal=data[f"{prefix}var_temporal"], var_offset=data[f"{prefix}var_offset"],
                        energy=energy, up=doc.get("up", "camera"), inputs=doc.get("inputs", "neighbours"),
                        absent=absent, passthrough=passthrough, summary=doc.get("summary", {}))

        members = tuple(Model(**part(doc, f"member/{k}/")) for k, doc in enumerate(meta.get("members", ())))
        extras = {k[len("extra/"):]: v for k, v in data.items() if k.startswith("extra/")}
        model = Model(**part(meta), extras=extras, extras_meta=meta.get("extras", {}), members=members)
        for m in model.ensemble:
            _check_values(m)
        return model
    except KinectReconError as exc:
        msg = str(exc)
        raise ModelError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ModelError(f"{path}: malformed model file ({exc})") from None


def _joint_gp(skel: Skeleton, j: int, data: dict[str, np.ndarray], prefix: str = "") -> SparseGPModel:
    head = f"{prefix}gp/{j}/"
    try:
        return SparseGPModel.from_arrays({k[len(head):]: v for k, v in data.items() if k.startswith(head)})
    except (ModelError, ValueError, TypeError) as exc:
        raise ModelError(f"GP of joint {skel.joints[j]}: {exc}") from None


def _check_values(model: Model) -> None:
    """The value checks the Rust core makes when it builds the model, made here on load so a bad
    file is a :class:`ModelError` naming it (not an error from inside a Reconstructor)."""
    joints = model.skeleton.joints
    for name, arr, minimum, strict in (("ref_lengths", model.ref_lengths, 0.0, False),
                                       ("ref_pose", model.ref_pose, None, False),
                                       ("var_temporal", model.var_temporal, 0.0, False),
                                       ("var_offset", model.var_offset, 0.0, True)):
        a = np.asarray(arr)
        if a.dtype.kind not in "iuf":
            raise ModelError(f"model {name} must be real numbers, got dtype {a.dtype}")
        rows = a.reshape(len(joints), -1)
        bad = np.flatnonzero(~np.all(np.isfinite(rows), axis=1))
        if bad.size:
            raise ModelError(f"model {name} holds NaN or infinite values (joint {joints[bad[0]]})")
        if minimum is not None:
            low = np.flatnonzero(rows[:, 0] <= minimum if strict else rows[:, 0] < minimum)
            if low.size:
                raise ModelError(f"model {name} must be {'>' if strict else '>='} {minimum:g} "
                                 f"(joint {joints[low[0]]} has {float(rows[low[0], 0])!r})")
