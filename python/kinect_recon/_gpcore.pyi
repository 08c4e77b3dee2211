"""Type stub of the compiled Rust extension (crates/gpcore-py)."""

from collections.abc import Sequence
from typing import final

import numpy as np
import numpy.typing as npt

__all__ = ["CoreValueError", "RustReconstructor", "SparseGP", "__version__", "kernel_matrix",
           "run_many", "run_many_variants"]
__all__ += ["RustSkeletonFit"]
__version__: str

class CoreValueError(ValueError): ...

def kernel_matrix(
    a: npt.NDArray[np.float64], b: npt.NDArray[np.float64], t0: float, t1: float, t2: float
) -> npt.NDArray[np.float64]: ...

@final
class SparseGP:
    """One fitted per-joint sparse GP (the arrays of ``SparseGPModel.to_arrays``)."""

    def __new__(
        cls,
        t0: float,
        t1: float,
        t2: float,
        beta: float,
        z: npt.NDArray[np.float64],
        alpha: npt.NDArray[np.float64],
        w: npt.NDArray[np.float64],
        prior: npt.NDArray[np.float64],
        input_scale: npt.NDArray[np.float64] | None = None,
        shrink: float = 0.0,
        reach: float = 1.0,
        knee: float = 1.0,
    ) -> SparseGP: ...
    @property
    def n_inducing(self) -> int: ...
    @property
    def input_dim(self) -> int: ...
    def predict(
        self, x: npt.NDArray[np.float64], include_noise: bool = False
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
    def mean_gradient(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]: ...

@final
class RustReconstructor:
    """The online reconstruction of one user's stream, built once from a model's arrays."""

    def __new__(
        cls,
        *,
        parents: Sequence[int],
        inputs: Sequence[Sequence[int]],
        root: int,
        hip_left: int,
        hip_right: int,
        spine_top: int,
        shoulders: tuple[int, int] | None,
        ref_lengths: npt.NDArray[np.float64],
        ref_pose: npt.NDArray[np.float64],
        gps: Sequence[SparseGP | None],
        var_temporal: npt.NDArray[np.float64],
        var_offset: npt.NDArray[np.float64],
        up: str = "camera",
        w_spatial: float = 0.6,
        w_temporal: float = 0.2,
        w_reliability: float = 0.2,
        w_continuity: float = 0.0,
        w_bone: float = 0.0,
        form: str = "calibrated",
        paper_unit: float = 0.01,
        solver: str = "closed",
        coupled_inputs: bool = False,
        gn_iterations: int = 5,
        gn_tol: float = 1e-6,
        bone_sd: float = 0.01,
        max_gap: float = 0.5,
        teleport_speed: float = 5.0,
        teleport_min: float = 0.3,
        frame_dt: float = ...,
        scale_offsets: bool = True,
        dead_zone: float = 0.005,
        length_tol: float = 0.15,
        inferred: float = 0.3,
        combine: str = "product",
        absent: Sequence[int] = ...,
        passthrough: Sequence[int] = ...,
    ) -> RustReconstructor: ...
    @property
    def n_joints(self) -> int: ...
    @property
    def iterations(self) -> int: ...
    @property
    def passthrough(self) -> bool: ...
    @property
    def was_reset(self) -> bool: ...
    @property
    def teleported(self) -> bool: ...
    @property
    def held(self) -> bool: ...
    @property
    def status(self) -> int: ...
    @property
    def scale(self) -> float: ...
    @property
    def novelty(self) -> float: ...
    @property
    def reliability(self) -> npt.NDArray[np.float64]: ...
    def user_lengths(self) -> npt.NDArray[np.float64]: ...
    def reset(self) -> None: ...
    def step(
        self,
        positions: npt.NDArray[np.float64],
        states: npt.NDArray[np.uint8],
        time: float,
        out: npt.NDArray[np.float64] | None = None,
    ) -> npt.NDArray[np.float64]: ...
    def run(
        self,
        positions: npt.NDArray[np.float64],
        states: npt.NDArray[np.uint8],
        times: npt.NDArray[np.float64],
        status: npt.NDArray[np.uint8] | None = None,
        novelty: npt.NDArray[np.float64] | None = None,
    ) -> npt.NDArray[np.float64]: ...
    def predict(
        self, features: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...

def run_many(
    reconstructor: RustReconstructor,
    positions: Sequence[npt.NDArray[np.float64]],
    states: Sequence[npt.NDArray[np.uint8]],
    times: Sequence[npt.NDArray[np.float64]],
    threads: int = 0,
) -> list[npt.NDArray[np.float64]]: ...

def run_many_variants(
    reconstructors: Sequence[RustReconstructor],
    positions: Sequence[npt.NDArray[np.float64]],
    states: Sequence[npt.NDArray[np.uint8]],
    times: Sequence[npt.NDArray[np.float64]],
    threads: int = 0,
) -> list[list[npt.NDArray[np.float64]]]: ...

@final
class RustSkeletonFit:
    """The constant-bone skeleton fit of one user's stream (``kinect_recon.skeleton_fit``)."""

    def __new__(cls, parents: list[int], calib_frames: int = 30, sweeps: int = 4) -> RustSkeletonFit: ...
    @property
    def n_joints(self) -> int: ...
    @property
    def calibrated(self) -> bool: ...
    @property
    def calib_count(self) -> int: ...
    @property
    def frozen(self) -> bool: ...
    @property
    def refine_frames(self) -> int: ...
    def set_refine_frames(self, refine_frames: int) -> None: ...
    def offsets(self) -> npt.NDArray[np.float64]: ...
    def reset(self) -> None: ...
    def set_offsets(self, offsets: npt.NDArray[np.float64]) -> None: ...
    def set_weights(self, weights: npt.NDArray[np.float64]) -> None: ...
    def set_knee_limit(self, knees: list[int], margin: float) -> None: ...
    def calibrate(self, frames: npt.NDArray[np.float64]) -> None: ...
    def step(
        self,
        positions: npt.NDArray[np.float64],
        out: npt.NDArray[np.float64] | None = None,
        out_quats: npt.NDArray[np.float64] | None = None,
        tracked: bool = True,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
    def run(
        self, positions: npt.NDArray[np.float64], tracked: npt.NDArray[np.bool_] | None = None
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...

# The interchange CSV (src/csv_io.rs; kinect_recon.io words the errors).
__all__ += ["CsvRowError", "csv_format_rows", "csv_prefix", "csv_rows"]

class CsvRowError(Exception): ...

def csv_prefix(raw: bytes) -> tuple[str | None, int, str | None]: ...
def csv_rows(
    raw: bytes, header_line: int, ncol: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.uint8]]: ...
def csv_format_rows(
    time: npt.NDArray[np.float64], positions: npt.NDArray[np.float64], states: npt.NDArray[np.uint8]
) -> bytes: ...
