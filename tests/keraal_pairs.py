"""KERAAL (real Kinect v2 + Vicon) pairs in memory for tests, through the project's importer."""

from __future__ import annotations

from pathlib import Path

from kinect_recon.io import Pair
from kinect_recon.keraal import TARGET_TO_JOINT, convert_recordings, find_keraal_pairs

TARGETS = TARGET_TO_JOINT


def keraal_pairs(shared_data: Path) -> list[Pair]:
    """Every KERAAL pair under ``shared_data/keraal``, converted as ``import-keraal`` does."""
    found = find_keraal_pairs(shared_data / "keraal")
    return [Pair(r.name, kinect, mocap) for kinect, mocap, r in convert_recordings(found)]
