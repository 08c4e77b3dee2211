"""The SIMULATED error budget's deterministic simulation (scripts/sim_error_budget.py)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from kinect_recon.sequence import TRACKED
from kinect_recon.simulator import SimulatorConfig, simulate
from test_simulator import make_sequence, standing

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from sim_error_budget import deterministic, no_smooth_noise  # noqa: E402


def _moving(frames: int = 150) -> np.ndarray:
    world = standing(frames)
    t = np.arange(frames) / 30.0
    world[:, 7:12, 0] += 0.25 * np.sin(2.0 * t)[:, None]        # an arm swings
    world[:, 7:12, 1] += 0.15 * np.cos(1.3 * t)[:, None]
    return world


def test_the_deterministic_sensor_does_not_depend_on_the_seed_where_both_runs_track() -> None:
    # No dropped frames, swaps or feet lost in the floor (random episodes the budget keeps as
    # drawn: they move the joint), so the two seeds' frames and labels line up; what a seed still
    # changes is which joints are reported inferred (the states).
    config = dataclasses.replace(SimulatorConfig(), drop_probability=0.0, swap_probability_arms=0.0,
                                 swap_probability_legs=0.0, floor_lost_fraction=0.0)
    gt = make_sequence(_moving())
    with no_smooth_noise():
        a, _, _ = simulate(gt, deterministic(config), seed=1)
        b, _, _ = simulate(gt, deterministic(config), seed=2)
    both = (a.states == TRACKED) & (b.states == TRACKED)
    assert both.mean() > 0.5
    assert np.abs(a.positions - b.positions)[both].max() < 1e-9
    # The random sources are what the default sensor adds on top: the seeds differ there.
    c, _, _ = simulate(gt, config, seed=1)
    d, _, _ = simulate(gt, config, seed=2)
    assert np.abs(c.positions - d.positions)[both].max() > 0.01


def test_the_deterministic_run_keeps_the_draws_of_the_sensor_it_explains() -> None:
    config = SimulatorConfig()
    gt = make_sequence(_moving())
    kinect, mocap, _ = simulate(gt, config, seed=3)
    with no_smooth_noise():
        det, _, _ = simulate(gt, deterministic(config), seed=3)
    assert np.array_equal(det.states, kinect.states) and np.array_equal(det.time, kinect.time)
    raw = np.linalg.norm(kinect.positions - mocap.positions, axis=2).mean()
    rest = np.linalg.norm(kinect.positions - det.positions, axis=2).mean()
    assert 0.0 < rest < raw
