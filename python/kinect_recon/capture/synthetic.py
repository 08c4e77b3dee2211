"""A synthetic live source: the project's Kinect simulator run over a BVH motion-capture clip.

The frames are SIMULATED (``kinect_recon.simulator``), not a sensor's; the ground truth is kept
(:attr:`SyntheticSource.truth`) so demos and tests can score what the loop produced.
"""

from __future__ import annotations

import os
import time as _time
from pathlib import Path
from typing import Callable, Iterator

from ..sequence import Sequence
from ..simulator import SimulatorConfig, file_seed, simulate
from .base import Frame, Source
from .replay import ReplaySource

__all__ = ["SyntheticSource"]


class SyntheticSource(Source):
    """Frames of a SIMULATED Kinect v1 tracking the motion of ``bvh`` (one user, id 1).

    Args:
        bvh: a BVH clip (Bandai-Namco or CMU rig, see :func:`kinect_recon.mocap.load_mocap`).
        seed: the run's seed; the clip is simulated with :func:`~kinect_recon.simulator.file_seed`
            ``(seed, name)`` as ``kinect-recon simulate`` does, so both give the same frames.
        config: the simulator's settings (default :class:`~kinect_recon.simulator.SimulatorConfig`).
        realtime, speed, clock, sleep: as for :class:`~.replay.ReplaySource`.
    """

    def __init__(self, bvh: str | os.PathLike[str], seed: int = 0, config: SimulatorConfig | None = None,
                 realtime: bool = True, speed: float = 1.0,
                 clock: Callable[[], float] = _time.perf_counter,
                 sleep: Callable[[float], None] = _time.sleep) -> None:
        from ..io.mocap import load_mocap

        path = Path(bvh)
        config = config or SimulatorConfig()
        gt = load_mocap(path, fps=config.fps)
        kinect, mocap, self.report = simulate(gt, config, seed=file_seed(seed, path.name), name=path.stem)
        self.kinect: Sequence = kinect
        self.truth: Sequence = mocap
        self.name = f"sim:{path.name} (SIMULATED)"
        self.skeleton = kinect.skeleton
        self._replay = ReplaySource(kinect, realtime=realtime, speed=speed, name=self.name,
                                    clock=clock, sleep=sleep)

    def frames(self) -> Iterator[Frame]:
        return self._replay.frames()

    def close(self) -> None:
        self._replay.close()
