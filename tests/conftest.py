"""Shared fixtures: the path of ../shared/data and small synthetic sequences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinect_recon.sequence import Sequence
from kinect_recon.skeletons import KINECT_V1

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    """The shared data folder beside the checkout; skip (with the reason) where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA} (it lives beside the checkout in CI)")
    return SHARED_DATA


@pytest.fixture
def random_sequence() -> Sequence:
    rng = np.random.default_rng(3)
    T, J = 12, KINECT_V1.n_joints
    pos = rng.normal(size=(T, J, 3))
    states = rng.integers(0, 3, size=(T, J)).astype(np.uint8)
    pos[states == 0] = np.nan
    pos[0, 0] = (0.0, 0.0, 0.0)
    states[0, 0] = 0
    time = np.cumsum(rng.uniform(0.02, 0.07, size=T))
    return Sequence(time, pos, states, KINECT_V1)
