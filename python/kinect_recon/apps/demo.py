"""``kinect-recon demo``: the main job on the bundled data, with no arguments.

Reconstructs the bundled SIMULATED sample of a joint set (``kinect_recon.default.sample_paths``,
a clip whose style the default models never saw; ``--skeleton kinect_v1|kinect_v2|nite2``) with
that joint set's bundled default model and with the filter baselines, prints the mean joint error of each against the sample's mocap ground truth, and
writes into one folder: ``errors.txt`` (that table), ``errors.json`` (FORMATS.md's evaluate
JSON), ``joint_error.png`` (one joint's error over the frames, per method) and
``skeletons.gif`` (raw / reconstructed / fitted / ground truth side by side). ``gp+fit`` is gp's
output with the constant-bone skeleton fitted (:mod:`kinect_recon.skeleton_fit`); the table
gives every method's bone-length variation beside its error.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from ..method.default import default_model_path, load_default_model, sample_paths
from ..evaluation.evaluate import ErrorStats, joint_errors
from ..io.csv_npz import read_sequence
from ..evaluation.methods import make_method
from ..method.model import Model

__all__ = ["DEMO_METHODS", "DemoResult", "run_demo"]

DEMO_METHODS = ("raw", "gp", "holt", "one-euro", "kalman")
FIT = "gp+fit"
DEFAULT_DIR = "kinect_recon_demo"
DEFAULT_JOINTS = {"kinect_v1": "HandRight", "kinect_v2": "HandRight", "nite2": "RightHand"}
DEFAULT_JOINT = DEFAULT_JOINTS["kinect_v1"]   # the waving hand of the sample's motion (byebye)
SENSOR_NAMES = {"kinect_v1": "Kinect v1", "kinect_v2": "Kinect v2", "nite2": "NiTE2"}


def label(skeleton: str = "kinect_v1") -> str:
    """The demo's data label: what the sample and the model are."""
    return (f"SIMULATED {SENSOR_NAMES[skeleton]} sample ({skeleton}, held-out style 'tired'), "
            "bundled default model")


LABEL = label()


def source_note(model: Model) -> str | None:
    """What to know when the bundled model learned from REAL pairs: the SIMULATED sample's error
    is the simulator's, not that sensor's, and where the model's own REAL check is."""
    meta = model.summary.get("default_model") or {}
    check = meta.get("held_out_check") or {}
    if meta.get("source") != "uiprmd" or not check:
        return None
    mapped = "" if model.skeleton.name == "kinect_v2" else f", mapped onto the {model.skeleton.name} joints"
    return (f"note: this model learned from REAL Kinect v2 pairs (UI-PRMD, 7 people{mapped}); the sample's error "
            f"is the simulator's, so it shows the pipeline, not the accuracy. On REAL people it never saw "
            f"({check.get('held_out', 'held out')}): raw {check['raw_cm']:.2f}, mean-offset "
            f"{check['mean-offset_cm']:.2f}, gp {check['gp_cm']:.2f} cm (docs/results.md, 'Bundled models')")


@dataclass
class DemoResult:
    """The figures and files of one demo run."""

    stats: dict[str, ErrorStats]
    files: dict[str, Path]
    frames: int
    label: str = LABEL
    bone_sd_cm: dict[str, float] | None = None

    def table(self) -> str:
        sd = self.bone_sd_cm or {}
        lines = [f"{self.label}: {self.frames} frames",
                 f"{'method':<10}{'mean cm':>9}{'vs raw':>9}" + (f"{'bone sd cm':>12}" if sd else "")]
        raw = self.stats["raw"].mean_cm
        for name, st in self.stats.items():
            change = "" if name == "raw" else f"{100 * (st.mean_cm - raw) / raw:+.0f}%"
            lines.append(f"{name:<10}{st.mean_cm:>9.2f}{change:>9}" + (f"{sd[name]:>12.2f}" if sd else ""))
        return "\n".join(lines)


def run_demo(output: str | Path = DEFAULT_DIR, joint: str | None = None, gif: bool = True,
             engine: str = "rust", stream: TextIO | None = sys.stdout,
             skeleton: str = "kinect_v1") -> DemoResult:
    """Run the demo of joint set ``skeleton`` into ``output`` (created); print the table on
    ``stream`` (None: silent). ``joint`` (the error plot's) defaults to the right hand."""
    out = Path(output)
    kinect_path, mocap_path = sample_paths(skeleton)
    kinect, truth = read_sequence(kinect_path), read_sequence(mocap_path)
    model = load_default_model(kinect.skeleton.name)
    joint = joint or DEFAULT_JOINTS[kinect.skeleton.name]
    j = kinect.skeleton.index(joint)
    text = label(kinect.skeleton.name)
    out.mkdir(parents=True, exist_ok=True)

    results = {name: make_method(name, model, engine=engine)(kinect) for name in DEMO_METHODS}
    from ..method.skeleton_fit import fit_sequence, model_weights
    results[FIT] = fit_sequence(kinect.with_positions(results["gp"]), weights=model_weights(model)).positions
    stats: dict[str, ErrorStats] = {}
    per_frame: dict[str, np.ndarray] = {}
    for name, positions in results.items():
        err = joint_errors(positions, truth)
        stats[name] = ErrorStats(kinect.skeleton.joints)
        stats[name].add(err)
        per_frame[name] = 100.0 * err[:, j]
    from ..evaluation.metrics import bone_length_sd
    present = kinect.states > 0
    sd = {n: float(100 * np.nanmean(bone_length_sd(p, kinect.skeleton, present)[0])) for n, p in results.items()}
    result = DemoResult(stats=stats, files={}, frames=kinect.n_frames, label=text, bone_sd_cm=sd)

    files = result.files
    files["table"] = out / "errors.txt"
    files["table"].write_text(result.table() + "\n")
    files["json"] = out / "errors.json"
    files["json"].write_text(json.dumps({
        "data": text, "model": default_model_path(kinect.skeleton.name).name, "sample": kinect_path.name,
        "methods": {n: s.to_json() for n, s in stats.items() if n != FIT},
        "skeleton_fit": {FIT: stats[FIT].to_json()},
        "bone_length_sd_cm": sd}, indent=2))
    from ..viz.demo_plots import plot_joint_error, skeleton_gif
    files["plot"] = plot_joint_error(kinect.time, per_frame, joint, out / "joint_error.png",
                                     f"{joint} error per frame: {text}")
    if gif:
        files["gif"] = skeleton_gif(kinect.skeleton,
                                    {"raw (SIMULATED)": _drawable(kinect.positions, kinect.states),
                                     "gp": results["gp"], "gp + skeleton fit": results[FIT],
                                     "truth (mocap)": truth.positions},
                                    kinect.time, out / "skeletons.gif", text)
    note = source_note(model)
    if note:
        files["table"].write_text(result.table() + "\n" + note + "\n")
    if stream is not None:
        stream.write(result.table() + "\n" + (note + "\n" if note else ""))
        stream.write("wrote " + ", ".join(str(p) for p in files.values()) + "\n")
    return result


def _drawable(positions: np.ndarray, states: np.ndarray) -> np.ndarray:
    """The raw skeleton with not-tracked joints blanked (NaN), as the sensor reports them."""
    pos = positions.copy()
    pos[states == 0] = np.nan
    return pos

