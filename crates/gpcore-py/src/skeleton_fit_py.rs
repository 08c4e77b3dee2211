//! Bindings of `gpcore::SkeletonFit` (the constant-bone skeleton fit): views of the numpy
//! arrays, the core run with the GIL released, errors mapped as in the rest of the module.

use gpcore::SkeletonFit;
use numpy::{PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use super::{c_slice, map_err, shape_str};

/// Fitted positions and rotations, as returned to Python.
type Fitted<'py, A> = (Bound<'py, A>, Bound<'py, A>);

fn in_use() -> PyErr {
    PyRuntimeError::new_err("RustSkeletonFit is in use by another thread")
}

/// A writeable C-contiguous float64 array of `shape` as a slice (given or new).
fn out_array<'py>(py: Python<'py>, out: Option<Bound<'py, PyArrayDyn<f64>>>, shape: &[usize], name: &str) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let Some(out) = out else {
        return Ok(PyArrayDyn::zeros(py, shape, false));
    };
    if out.shape() != shape {
        return Err(PyValueError::new_err(format!("{name} must have shape {}, got {}", shape_str(shape), shape_str(out.shape()))));
    }
    if !out.is_c_contiguous() {
        return Err(PyValueError::new_err(format!("{name} must be a C-contiguous array")));
    }
    Ok(out)
}

/// RustSkeletonFit(parents, calib_frames=30, sweeps=4)
///
/// The constant-bone skeleton fit of one user's stream (the NumPy reference
/// `kinect_recon.reference.skeleton_fit.SkeletonFit`): `parents` with -1 for the root. The rest
/// skeleton is estimated from the first `calib_frames` frames (or `calibrate` / `set_offsets`);
/// each `step` fits one frame, warm-started at the previous one. One thread at a time.
#[pyclass(name = "RustSkeletonFit", module = "kinect_recon._gpcore")]
pub struct PySkeletonFit {
    core: SkeletonFit,
}

#[pymethods]
impl PySkeletonFit {
    #[new]
    #[pyo3(signature = (parents, calib_frames = 30, sweeps = 4))]
    fn new(parents: Vec<i64>, calib_frames: usize, sweeps: usize) -> PyResult<Self> {
        Ok(Self { core: SkeletonFit::new(&parents, calib_frames, sweeps).map_err(map_err)? })
    }

    #[getter]
    fn n_joints(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(slf.try_borrow().map_err(|_| in_use())?.core.n_joints())
    }

    /// Whether the rest skeleton is fixed (calibration window full, or given).
    #[getter]
    fn calibrated(slf: &Bound<'_, Self>) -> PyResult<bool> {
        Ok(slf.try_borrow().map_err(|_| in_use())?.core.calibrated())
    }

    /// Frames collected towards the calibration (and its refinement).
    #[getter]
    fn calib_count(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(slf.try_borrow().map_err(|_| in_use())?.core.calib_count())
    }

    /// Whether the rest skeleton will change no more (until `reset`).
    #[getter]
    fn frozen(slf: &Bound<'_, Self>) -> PyResult<bool> {
        Ok(slf.try_borrow().map_err(|_| in_use())?.core.frozen())
    }

    /// Tracked frames the refinement collects (calib_frames unless set).
    #[getter]
    fn refine_frames(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(slf.try_borrow().map_err(|_| in_use())?.core.refine_frames())
    }

    /// set_refine_frames(n): refine the rest skeleton from tracked frames up to n (>= calib_frames).
    fn set_refine_frames(slf: &Bound<'_, Self>, refine_frames: usize) -> PyResult<()> {
        slf.try_borrow_mut().map_err(|_| in_use())?.core.set_refine_frames(refine_frames).map_err(map_err)
    }

    /// offsets() -> (J, 3): each joint's rest offset from its parent, in the parent's rest frame.
    fn offsets<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let this = slf.try_borrow().map_err(|_| in_use())?;
        let n = this.core.n_joints();
        PyArray1::from_slice(slf.py(), this.core.offsets()).reshape([n, 3])
    }

    /// Forget the user (rest skeleton and previous frame).
    fn reset(slf: &Bound<'_, Self>) -> PyResult<()> {
        slf.try_borrow_mut().map_err(|_| in_use())?.core.reset();
        Ok(())
    }

    /// set_offsets(offsets): use a known rest skeleton (J, 3) C-contiguous float64.
    fn set_offsets(slf: &Bound<'_, Self>, offsets: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        let mut this = slf.try_borrow_mut().map_err(|_| in_use())?;
        let n = this.core.n_joints();
        let o = c_slice(&offsets, "offsets", &[Some(n), Some(3)])?;
        this.core.set_offsets(o).map_err(map_err)
    }

    /// set_weights(weights): weight (J,) of each joint's squared error (default 1; >= 0).
    fn set_weights(slf: &Bound<'_, Self>, weights: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        let mut this = slf.try_borrow_mut().map_err(|_| in_use())?;
        let n = this.core.n_joints();
        let w = c_slice(&weights, "weights", &[Some(n)])?;
        this.core.set_weights(w).map_err(map_err)
    }

    /// set_knee_limit(knees, margin): keep the knees (joint indices) from bending the wrong way
    /// by more than margin radians ([] removes the limit).
    fn set_knee_limit(slf: &Bound<'_, Self>, knees: Vec<usize>, margin: f64) -> PyResult<()> {
        slf.try_borrow_mut().map_err(|_| in_use())?.core.set_knee_limit(&knees, margin).map_err(map_err)
    }

    /// calibrate(frames): estimate the rest skeleton from (F, J, 3) frames (the first
    /// calib_frames of them) and freeze it.
    fn calibrate(slf: &Bound<'_, Self>, frames: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        let py = slf.py();
        let mut this = slf.try_borrow_mut().map_err(|_| in_use())?;
        let n = this.core.n_joints();
        let f = c_slice(&frames, "frames", &[None, Some(n), Some(3)])?;
        let core = &mut this.core;
        py.detach(|| core.calibrate(f)).map_err(map_err)
    }

    /// step(positions, out=None, out_quats=None, tracked=True) -> (positions (J, 3), quats (J, 4))
    ///
    /// Fit one frame of positions (J, 3) float64: the fitted positions and each joint's local
    /// rotation (w, x, y, z). With `out` / `out_quats` (writeable C-contiguous) no array is
    /// allocated. `tracked`: whether the frame may refine the rest skeleton.
    #[pyo3(signature = (positions, out = None, out_quats = None, tracked = true))]
    fn step<'py>(
        slf: &Bound<'py, Self>,
        positions: PyReadonlyArrayDyn<'py, f64>,
        out: Option<Bound<'py, PyArrayDyn<f64>>>,
        out_quats: Option<Bound<'py, PyArrayDyn<f64>>>,
        tracked: bool,
    ) -> PyResult<Fitted<'py, PyArrayDyn<f64>>> {
        let py = slf.py();
        let mut this = slf.try_borrow_mut().map_err(|_| in_use())?;
        let n = this.core.n_joints();
        let pos = c_slice(&positions, "positions", &[Some(n), Some(3)])?;
        let out = out_array(py, out, &[n, 3], "out")?;
        let quats = out_array(py, out_quats, &[n, 4], "out_quats")?;
        {
            let mut rw = out.try_readwrite().map_err(|e| PyValueError::new_err(format!("out must be a writeable array that is not an input ({e})")))?;
            let mut rq = quats.try_readwrite().map_err(|e| PyValueError::new_err(format!("out_quats must be a writeable array that is not an input ({e})")))?;
            let o = rw.as_slice_mut().map_err(|_| PyValueError::new_err("out must be a C-contiguous array"))?;
            let q = rq.as_slice_mut().map_err(|_| PyValueError::new_err("out_quats must be a C-contiguous array"))?;
            let core = &mut this.core;
            py.detach(|| core.step_observed(pos, tracked, o, q)).map_err(map_err)?;
        }
        Ok((out, quats))
    }

    /// run(positions, tracked=None) -> (positions (T, J, 3), quats (T, J, 4)): `step` over a
    /// sequence; `tracked` (T,) bool, each frame's `tracked` (default all).
    #[pyo3(signature = (positions, tracked = None))]
    fn run<'py>(
        slf: &Bound<'py, Self>,
        positions: PyReadonlyArrayDyn<'py, f64>,
        tracked: Option<PyReadonlyArrayDyn<'py, bool>>,
    ) -> PyResult<Fitted<'py, PyArray3<f64>>> {
        let py = slf.py();
        let mut this = slf.try_borrow_mut().map_err(|_| in_use())?;
        let n = this.core.n_joints();
        let pos = c_slice(&positions, "positions", &[None, Some(n), Some(3)])?;
        let t = pos.len() / (3 * n).max(1);
        let tracked = match &tracked {
            Some(a) => Some(c_slice(a, "tracked", &[Some(t)])?),
            None => None,
        };
        let out = PyArray3::<f64>::zeros(py, [t, n, 3], false);
        let quats = PyArray3::<f64>::zeros(py, [t, n, 4], false);
        {
            let mut rw = out.try_readwrite().map_err(|e| PyValueError::new_err(e.to_string()))?;
            let mut rq = quats.try_readwrite().map_err(|e| PyValueError::new_err(e.to_string()))?;
            let o = rw.as_slice_mut().map_err(|e| PyValueError::new_err(e.to_string()))?;
            let q = rq.as_slice_mut().map_err(|e| PyValueError::new_err(e.to_string()))?;
            let core = &mut this.core;
            py.detach(|| -> Result<(), gpcore::CoreError> {
                for f in 0..t {
                    let tr = tracked.is_none_or(|m| m[f]);
                    core.step_observed(&pos[3 * n * f..3 * n * (f + 1)], tr, &mut o[3 * n * f..3 * n * (f + 1)], &mut q[4 * n * f..4 * n * (f + 1)])?;
                }
                Ok(())
            })
            .map_err(map_err)?;
        }
        Ok((out, quats))
    }
}
