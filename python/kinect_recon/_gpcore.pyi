"""Type stub of the compiled Rust extension (crates/gpcore-py)."""

import numpy as np
import numpy.typing as npt

__all__ = ["CoreValueError", "__version__", "kernel_matrix"]
__version__: str

class CoreValueError(ValueError): ...

def kernel_matrix(
    a: npt.NDArray[np.float64], b: npt.NDArray[np.float64], t0: float, t1: float, t2: float
) -> npt.NDArray[np.float64]: ...
