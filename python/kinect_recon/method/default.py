"""The bundled default models and SIMULATED sample recordings (``kinect_recon/data/``), one per
joint set.

Each model was made by ``scripts/train_default_model.py`` from REAL pairs: UI-PRMD's seven
people (Kinect v2 + Vicon, public domain; mapped onto the Kinect v1 and NiTE2 joints for those
joint sets), after a check on REAL people held out of that check's training (the script refuses a
model worse than raw on any joint there; the figures are in
``summary["default_model"]["held_out_check"]``). The samples are SIMULATED from the
Bandai-Namco-Research-Motiondataset and carry its licence, CC BY-NC 4.0 (non-commercial), and
its attribution (``data/ATTRIBUTION.md``). Every command that
takes ``--model`` uses the default model of the input's joint set when none is given.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from ..errors import ModelError
from .model import Model, load_model
from ..skeletons import DEFAULT_SKELETON, SKELETONS

__all__ = ["MODEL_FILES", "SAMPLE_FILES", "default_model_path", "load_default_model", "sample_paths"]

#: The bundled model of each joint set (kinect_v1 keeps its original file name).
MODEL_FILES = {"kinect_v1": "default_model.npz", "kinect_v2": "default_model_kinect_v2.npz",
               "nite2": "default_model_nite2.npz"}
#: ``(kinect, mocap)`` files of each joint set's bundled SIMULATED sample, relative to the data
#: folder (one pair per folder, so that ``evaluate`` on a folder sees one joint set).
SAMPLE_FILES = {"kinect_v1": ("simulated_sample.kinect.npz", "simulated_sample.mocap.npz"),
                "kinect_v2": ("kinect_v2/simulated_sample.kinect.npz", "kinect_v2/simulated_sample.mocap.npz"),
                "nite2": ("nite2/simulated_sample.kinect.npz", "nite2/simulated_sample.mocap.npz")}
MODEL_NAME = MODEL_FILES[DEFAULT_SKELETON]
SAMPLE_CLIP = "dataset-1_byebye_tired_001"


def data_dir() -> Path:
    """The package's data folder."""
    return Path(str(resources.files("kinect_recon") / "data"))


def _joint_set(skeleton: str | None) -> str:
    name = DEFAULT_SKELETON if skeleton is None else skeleton
    if name not in MODEL_FILES:
        known = ", ".join(sorted(SKELETONS))
        raise ModelError(f"no bundled default model for joint set {name!r} (known: {known})")
    return name


def default_model_path(skeleton: str | None = None) -> Path:
    """The bundled default model of joint set ``skeleton`` (``None``: kinect_v1); M = 64 (module
    docstring: what each was trained on)."""
    name = _joint_set(skeleton)
    path = data_dir() / MODEL_FILES[name]
    if not path.is_file():
        raise ModelError(f"{path}: the bundled default model is missing from this installation ({name}: "
                         f"rebuild it with scripts/train_default_model.py --skeleton {name}, or pass --model)")
    return path


def load_default_model(skeleton: str | None = None) -> Model:
    """Load the bundled default model of joint set ``skeleton`` (``None``: kinect_v1)."""
    return load_model(default_model_path(skeleton), skeleton=_joint_set(skeleton))


def sample_paths(skeleton: str | None = None) -> tuple[Path, Path]:
    """``(kinect, mocap)``: joint set ``skeleton``'s bundled SIMULATED sample and its ground truth
    (held out from the default models' training: style ``tired``, clip ``SAMPLE_CLIP``)."""
    d = data_dir()
    pair = tuple(d / f for f in SAMPLE_FILES[_joint_set(skeleton)])
    for p in pair:
        if not p.is_file():
            raise ModelError(f"{p}: the bundled sample is missing from this installation")
    return pair  # type: ignore[return-value]
