//! Thin pyo3 bindings of `gpcore`: build views of the numpy arrays, run the core with the GIL
//! released, map the error. All numerics live in the core crate.

use faer::{MatMut, MatRef};
use gpcore::{CoreError, KernelParams};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

create_exception!(_gpcore, CoreValueError, PyValueError, "Invalid input to the Rust core.");

fn map_err(e: CoreError) -> PyErr {
    CoreValueError::new_err(e.to_string())
}

/// A C-contiguous 2-D float64 array as a faer view, or a `ValueError` naming the argument.
fn mat_view<'a>(a: &'a PyReadonlyArray2<'_, f64>, name: &str) -> PyResult<MatRef<'a, f64>> {
    let shape = a.shape();
    let slice = a
        .as_slice()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a C-contiguous float64 array")))?;
    Ok(MatRef::from_row_major_slice(slice, shape[0], shape[1]))
}

/// kernel_matrix(a, b, t0, t1, t2) -> K
///
/// The paper's covariance `K[i, j] = t0 * exp(-t1/2 * |a_i - b_j|^2) + t2` for the rows of
/// `a` (n, d) and `b` (m, d), both C-contiguous float64. Returns a new (n, m) array.
#[pyfunction]
#[pyo3(signature = (a, b, t0, t1, t2))]
fn kernel_matrix<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    t0: f64,
    t1: f64,
    t2: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let params = KernelParams::new(t0, t1, t2).map_err(map_err)?;
    let av = mat_view(&a, "a")?;
    let bv = mat_view(&b, "b")?;
    let (n, m) = (av.nrows(), bv.nrows());
    let out = py.detach(|| -> Result<Vec<f64>, CoreError> {
        let mut buf = vec![0.0; n * m];
        gpcore::kernel_matrix(&params, av, bv, MatMut::from_row_major_slice_mut(&mut buf, n, m))?;
        Ok(buf)
    });
    let buf = out.map_err(map_err)?;
    let arr = Array2::from_shape_vec((n, m), buf).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

#[pymodule]
fn _gpcore(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(kernel_matrix, m)?)?;
    m.add("CoreValueError", m.py().get_type::<CoreValueError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
