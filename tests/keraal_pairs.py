"""KERAAL (real Kinect v2 + Vicon) pairs in memory for tests, through the project's importer."""

from __future__ import annotations

from pathlib import Path

from kinect_recon.io import Pair
from kinect_recon.keraal import TARGET_TO_JOINT, convert_pair, find_keraal_pairs

TARGETS = TARGET_TO_JOINT


def keraal_pairs(shared_data: Path) -> list[Pair]:
    """Every KERAAL pair under ``shared_data/keraal``, converted as ``import-keraal`` does."""
    out = []
    for name, kinect_file, vicon_file in find_keraal_pairs(shared_data / "keraal"):
        kinect, mocap, _ = convert_pair(name, kinect_file, vicon_file)
        out.append(Pair(name, kinect, mocap))
    return out
