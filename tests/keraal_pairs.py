"""KERAAL (real Kinect v2 + Vicon) pairs in memory for tests, through the project's importer."""

from __future__ import annotations

from pathlib import Path

from kinect_recon.io import Pair
from kinect_recon.io.keraal import TARGET_TO_JOINT, convert_recordings, find_keraal_pairs, name_tags

TARGETS = TARGET_TO_JOINT


def keraal_pairs(shared_data: Path) -> list[Pair]:
    """Every KERAAL pair under ``shared_data/keraal``, converted as ``import-keraal`` does."""
    found = find_keraal_pairs(shared_data / "keraal")
    out = []
    for kinect, mocap, r in convert_recordings(found):
        subject, motion = name_tags(r.name)
        tags = {k: v for k, v in (("subject", subject), ("motion", motion)) if v}
        out.append(Pair(r.name, kinect, mocap, tags))
    return out
