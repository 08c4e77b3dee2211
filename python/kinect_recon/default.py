"""The bundled default model and SIMULATED sample recording (``kinect_recon/data/``).

Both were made by ``scripts/train_default_model.py`` from the Bandai-Namco-Research-Motiondataset
through the project's Kinect simulator; they carry that data set's licence, CC BY-NC 4.0
(non-commercial), and its attribution (``data/ATTRIBUTION.md``). Every command that takes
``--model`` uses this model when none is given.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .errors import ModelError
from .model import Model, load_model

__all__ = ["default_model_path", "load_default_model", "sample_paths"]

MODEL_NAME = "default_model.npz"
SAMPLE_NAME = "simulated_sample"


def data_dir() -> Path:
    """The package's data folder."""
    return Path(str(resources.files("kinect_recon") / "data"))


def default_model_path() -> Path:
    """The bundled default model (kinect_v1, M = 64, trained on SIMULATED Bandai pairs)."""
    path = data_dir() / MODEL_NAME
    if not path.is_file():
        raise ModelError(f"{path}: the bundled default model is missing from this installation "
                         "(rebuild it with scripts/train_default_model.py, or pass --model)")
    return path


def load_default_model(skeleton: str | None = None) -> Model:
    """Load the bundled default model, checked against ``skeleton`` if given."""
    return load_model(default_model_path(), skeleton=skeleton)


def sample_paths() -> tuple[Path, Path]:
    """``(kinect, mocap)``: the bundled SIMULATED sample and its ground truth (held out from the
    default model's training: style ``tired``, clip ``dataset-1_byebye_tired_001``)."""
    d = data_dir()
    pair = d / f"{SAMPLE_NAME}.kinect.npz", d / f"{SAMPLE_NAME}.mocap.npz"
    for p in pair:
        if not p.is_file():
            raise ModelError(f"{p}: the bundled sample is missing from this installation")
    return pair
