//! Thin pyo3 bindings of `gpcore`: build views of the numpy arrays, run the core with the GIL
//! released, map the error. All numerics live in the core crate.

// The `///` comments below are the Python docstrings (pyo3 copies them), written for `help()`
// with the Python signature first, not for rustdoc's markdown.
#![allow(clippy::doc_markdown)]
// pyo3 extracts every argument by value; borrowing them would not compile.
#![allow(clippy::needless_pass_by_value)]

mod csv_io;

use std::sync::Arc;

use faer::{MatMut, MatRef};
use gpcore::{
    Combine, CoreError, EnergyConfig, Form, KernelParams, Model, ModelArrays, Reconstructor, ReliabilityConfig, RunError,
    SequenceRef, Skeleton, SolverKind, SparseGp, UpMode,
};
use numpy::ndarray::Array2;
use numpy::{
    Element, IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArrayDyn, PyReadwriteArrayDyn, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

mod skeleton_fit_py;

create_exception!(_gpcore, CoreValueError, PyValueError, "Invalid input to the Rust core.");

fn map_err(e: CoreError) -> PyErr {
    CoreValueError::new_err(e.to_string())
}

fn map_run_err(e: RunError) -> PyErr {
    CoreValueError::new_err(e.to_string())
}

/// A C-contiguous 2-D float64 array as a faer view, or a `ValueError` naming the argument.
fn mat_view<'a>(a: &'a PyReadonlyArray2<'_, f64>, name: &str) -> PyResult<MatRef<'a, f64>> {
    let shape = a.shape();
    // `as_slice` also accepts Fortran order, which read as rows would be the transpose.
    let slice = a
        .as_slice()
        .ok()
        .filter(|_| a.is_c_contiguous())
        .ok_or_else(|| PyValueError::new_err(format!("{name} must be a C-contiguous float64 array")))?;
    Ok(MatRef::from_row_major_slice(slice, shape[0], shape[1]))
}

fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")),
    }
}

/// An optional per-frame output array of `run` (`name`, shape (t,)), borrowed writeable; a
/// `ValueError` naming it if it is not writeable or not of that shape.
fn frame_output<'py, T: Element>(a: Option<&Bound<'py, PyArrayDyn<T>>>, name: &str, t: usize) -> PyResult<Option<PyReadwriteArrayDyn<'py, T>>> {
    let Some(a) = a else { return Ok(None) };
    let rw = a.try_readwrite().map_err(|e| PyValueError::new_err(format!("{name} must be a writeable array ({e})")))?;
    if rw.shape() != [t] {
        return Err(PyValueError::new_err(format!("{name} must have shape ({t},), got {}", shape_str(rw.shape()))));
    }
    Ok(Some(rw))
}

/// The data of a [`frame_output`], or a `ValueError` naming it if it is not C-contiguous.
fn output_slice<'a, T: Element>(rw: Option<&'a mut PyReadwriteArrayDyn<'_, T>>, name: &str) -> PyResult<Option<&'a mut [T]>> {
    rw.map(|rw| rw.as_slice_mut().map_err(|_| PyValueError::new_err(format!("{name} must be a C-contiguous array")))).transpose()
}

/// The data of a C-contiguous array whose shape is `want` (`None`: any extent), or a
/// `ValueError` naming the argument and both shapes.
fn c_slice<'a, T: Element>(a: &'a PyReadonlyArrayDyn<'_, T>, name: &str, want: &[Option<usize>]) -> PyResult<&'a [T]> {
    let shape = a.shape();
    let fits = shape.len() == want.len() && shape.iter().zip(want).all(|(s, w)| w.is_none_or(|w| w == *s));
    if !fits {
        let expected: Vec<String> = want.iter().map(|w| w.map_or_else(|| "N".to_string(), |w| w.to_string())).collect();
        let expected = if expected.len() == 1 { format!("({},)", expected[0]) } else { format!("({})", expected.join(", ")) };
        return Err(PyValueError::new_err(format!("{name} must have shape {expected}, got {}", shape_str(shape))));
    }
    // `as_slice` also accepts Fortran order, which read as rows would be the transpose.
    a.as_slice()
        .ok()
        .filter(|_| a.is_c_contiguous())
        .ok_or_else(|| PyValueError::new_err(format!("{name} must be a C-contiguous array")))
}

/// Means (n, 3) and variances (n,).
type MeanVar<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>);

fn in_use() -> PyErr {
    PyRuntimeError::new_err("RustReconstructor is in use by another thread")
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

/// SparseGP(t0, t1, t2, beta, Z, alpha, W, prior)
///
/// One fitted per-joint sparse GP (the arrays of `SparseGPModel.to_arrays`): `Z` (M, D),
/// `alpha` (M, 3), `W` (M, M), `prior` (3,), all C-contiguous float64.
#[pyclass(name = "SparseGP", module = "kinect_recon._gpcore", frozen)]
struct PySparseGp {
    inner: Arc<SparseGp>,
}

#[pymethods]
impl PySparseGp {
    #[new]
    #[pyo3(signature = (t0, t1, t2, beta, z, alpha, w, prior, input_scale = None, shrink = 0.0, reach = 1.0, knee = 1.0))]
    #[allow(clippy::too_many_arguments)] // the stored arrays, one argument each
    fn new(
        t0: f64,
        t1: f64,
        t2: f64,
        beta: f64,
        z: PyReadonlyArray2<'_, f64>,
        alpha: PyReadonlyArray2<'_, f64>,
        w: PyReadonlyArray2<'_, f64>,
        prior: PyReadonlyArray1<'_, f64>,
        input_scale: Option<PyReadonlyArray1<'_, f64>>,
        shrink: f64,
        reach: f64,
        knee: f64,
    ) -> PyResult<Self> {
        let prior = prior.as_slice().map_err(|_| PyValueError::new_err("prior must be a contiguous float64 array"))?;
        let scale = match &input_scale {
            Some(a) => Some(a.as_slice().map_err(|_| PyValueError::new_err("input_scale must be a contiguous float64 array"))?),
            None => None,
        };
        let gp = SparseGp::new([t0, t1, t2, beta], mat_view(&z, "Z")?, mat_view(&alpha, "alpha")?, mat_view(&w, "W")?, prior)
            .and_then(|gp| gp.with_refinements(scale, shrink))
            .and_then(|gp| gp.with_reach(reach, knee))
            .map_err(map_err)?;
        Ok(Self { inner: Arc::new(gp) })
    }

    /// Number of inducing inputs M.
    #[getter]
    fn n_inducing(&self) -> usize {
        self.inner.n_inducing()
    }

    /// Input dimension D.
    #[getter]
    fn input_dim(&self) -> usize {
        self.inner.input_dim()
    }

    /// predict(x, include_noise=False) -> (mean (n, 3), var (n,))
    ///
    /// `SparseGPModel.predict_one` for each row of `x` (n, D): the mean and the latent
    /// variance (floored), plus the noise 1/beta with `include_noise`.
    #[pyo3(signature = (x, include_noise = false))]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArrayDyn<'py, f64>,
        include_noise: bool,
    ) -> PyResult<MeanVar<'py>> {
        let d = self.inner.input_dim();
        let xs = c_slice(&x, "x", &[None, Some(d)])?;
        let n = xs.len() / d;
        let gp = &*self.inner;
        let (mean, var) = py.detach(|| {
            let m = gp.n_inducing();
            let (mut k, mut row_s) = (vec![0.0; m], vec![0.0; d]);
            let (mut mean, mut var) = (vec![0.0; 3 * n], vec![0.0; n]);
            for (i, row) in xs.chunks_exact(d).enumerate() {
                row_s.copy_from_slice(row);
                gp.scale_input(&mut row_s);
                let (mu, v) = gp.predict_into(&row_s, &mut k, include_noise);
                mean[3 * i..3 * i + 3].copy_from_slice(&mu);
                var[i] = v;
            }
            (mean, var)
        });
        let mean = Array2::from_shape_vec((n, 3), mean).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok((mean.into_pyarray(py), var.into_pyarray(py)))
    }

    /// mean_gradient(x) -> (3, D): d mean / d x at one input `x` (D,).
    fn mean_gradient<'py>(&self, py: Python<'py>, x: PyReadonlyArrayDyn<'py, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let d = self.inner.input_dim();
        let xs = c_slice(&x, "x", &[Some(d)])?;
        let m = self.inner.n_inducing();
        let (mut k, mut w, mut grad) = (vec![0.0; m], vec![0.0; 3 * m], vec![0.0; 3 * d]);
        let mut x_s = xs.to_vec();
        self.inner.scale_input(&mut x_s);
        let (_, gate) = self.inner.gated_mean_into(&x_s, &mut k);
        self.inner.mean_gradient_into(&x_s, &k, gate, &mut w, &mut grad);
        let grad = Array2::from_shape_vec((3, d), grad).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(grad.into_pyarray(py))
    }
}

fn parse_up(up: &str) -> PyResult<UpMode> {
    match up {
        "camera" => Ok(UpMode::Camera),
        "auto" => Ok(UpMode::Auto),
        _ => Err(CoreValueError::new_err(format!("up must be 'camera' or 'auto', got {up:?}"))),
    }
}

fn parse_form(form: &str) -> PyResult<Form> {
    match form {
        "calibrated" => Ok(Form::Calibrated),
        "paper" => Ok(Form::Paper),
        _ => Err(CoreValueError::new_err(format!("energy form must be 'calibrated' or 'paper', got {form:?}"))),
    }
}

fn parse_solver(solver: &str) -> PyResult<SolverKind> {
    match solver {
        "closed" => Ok(SolverKind::Closed),
        "gauss-newton" => Ok(SolverKind::GaussNewton),
        _ => Err(CoreValueError::new_err(format!("solver must be 'closed' or 'gauss-newton', got {solver:?}"))),
    }
}

fn parse_combine(combine: &str) -> PyResult<Combine> {
    match combine {
        "product" => Ok(Combine::Product),
        "min" => Ok(Combine::Min),
        _ => Err(CoreValueError::new_err(format!("reliability combine must be 'product' or 'min', got {combine:?}"))),
    }
}

/// RustReconstructor(*, parents, inputs, root, hip_left, hip_right, spine_top, shoulders,
/// ref_lengths, ref_pose, gps, var_temporal, var_offset, up="camera", **energy)
///
/// The online reconstruction of one user's stream (the NumPy reference `Reconstructor`), built
/// once from a model's arrays: skeleton indices (`parents` with -1 for the root; `inputs[j]` the
/// joints whose retargeted positions form GP j's input, in order: `Model.input_joints(j)`;
/// `shoulders` the (left, right) pair tried when the hips give no direction, or None),
/// `ref_lengths` (J,), `ref_pose` (J, 3), `gps` a list of
/// `SparseGP` or None per joint, `var_temporal` and `var_offset` (J,), and the energy options of
/// `EnergyConfig` as plain numbers and strings (reliability options flat). Use it from one thread
/// at a time: a second thread gets a RuntimeError while a call is running.
#[pyclass(name = "RustReconstructor", module = "kinect_recon._gpcore")]
struct PyReconstructor {
    core: Reconstructor,
}

impl PyReconstructor {
    fn borrow_mut<'py>(slf: &Bound<'py, Self>) -> PyResult<PyRefMut<'py, Self>> {
        slf.try_borrow_mut().map_err(|_| in_use())
    }

    fn borrow<'py>(slf: &Bound<'py, Self>) -> PyResult<PyRef<'py, Self>> {
        slf.try_borrow().map_err(|_| in_use())
    }
}

#[pymethods]
impl PyReconstructor {
    #[new]
    #[pyo3(signature = (
        *, parents, inputs, root, hip_left, hip_right, spine_top, shoulders, ref_lengths, ref_pose, gps,
        var_temporal, var_offset, up = "camera", w_spatial = 0.6, w_temporal = 0.2, w_reliability = 0.2,
        w_continuity = 0.0, w_bone = 0.0, form = "calibrated", paper_unit = 0.01, solver = "closed", coupled_inputs = false,
        gn_iterations = 5, gn_tol = 1e-6, bone_sd = 0.01, max_gap = 0.5, teleport_speed = 5.0,
        teleport_min = 0.3, frame_dt = 1.0 / 30.0,
        scale_offsets = true, dead_zone = 0.005, length_tol = 0.15, inferred = 0.3, combine = "product",
        absent = Vec::new(), passthrough = Vec::new()
    ))]
    #[allow(clippy::too_many_arguments, clippy::fn_params_excessive_bools)] // one keyword per option
    fn new(
        parents: Vec<i64>,
        inputs: Vec<Vec<usize>>,
        root: usize,
        hip_left: usize,
        hip_right: usize,
        spine_top: usize,
        shoulders: Option<(usize, usize)>,
        ref_lengths: PyReadonlyArrayDyn<'_, f64>,
        ref_pose: PyReadonlyArrayDyn<'_, f64>,
        gps: Vec<Option<PyRef<'_, PySparseGp>>>,
        var_temporal: PyReadonlyArrayDyn<'_, f64>,
        var_offset: PyReadonlyArrayDyn<'_, f64>,
        up: &str,
        w_spatial: f64,
        w_temporal: f64,
        w_reliability: f64,
        w_continuity: f64,
        w_bone: f64,
        form: &str,
        paper_unit: f64,
        solver: &str,
        coupled_inputs: bool,
        gn_iterations: usize,
        gn_tol: f64,
        bone_sd: f64,
        max_gap: f64,
        teleport_speed: f64,
        teleport_min: f64,
        frame_dt: f64,
        scale_offsets: bool,
        dead_zone: f64,
        length_tol: f64,
        inferred: f64,
        combine: &str,
        absent: Vec<usize>,
        passthrough: Vec<usize>,
    ) -> PyResult<Self> {
        let skeleton = Skeleton::new(&parents, root, (hip_left, hip_right), spine_top, shoulders).map_err(map_err)?;
        let n = skeleton.n_joints();
        let gps: Vec<Option<SparseGp>> = gps.iter().map(|g| g.as_ref().map(|g| (*g.inner).clone())).collect();
        let arrays = ModelArrays {
            ref_lengths: c_slice(&ref_lengths, "ref_lengths", &[Some(n)])?,
            ref_pose: c_slice(&ref_pose, "ref_pose", &[Some(n), Some(3)])?,
            var_temporal: c_slice(&var_temporal, "var_temporal", &[Some(n)])?,
            var_offset: c_slice(&var_offset, "var_offset", &[Some(n)])?,
        };
        let model = Model::new(skeleton, inputs, gps, arrays, parse_up(up)?)
            .and_then(|m| m.with_absent(&absent))
            .and_then(|m| m.with_passthrough(&passthrough))
            .map_err(map_err)?;
        let config = EnergyConfig {
            w_spatial,
            w_temporal,
            w_reliability,
            w_continuity,
            w_bone,
            form: parse_form(form)?,
            paper_unit,
            solver: parse_solver(solver)?,
            coupled_inputs,
            gn_iterations,
            gn_tol,
            bone_sd,
            max_gap,
            teleport_speed,
            teleport_min,
            frame_dt,
            scale_offsets,
            reliability: ReliabilityConfig { dead_zone, length_tol, inferred, combine: parse_combine(combine)? },
        };
        let core = Reconstructor::new(Arc::new(model), config).map_err(map_err)?;
        Ok(Self { core })
    }

    /// Number of joints J.
    #[getter]
    fn n_joints(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(Self::borrow(slf)?.core.n_joints())
    }

    /// Solver iterations of the last frame (1 for the closed form, 0 when passed through).
    #[getter]
    fn iterations(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(Self::borrow(slf)?.core.info().iterations)
    }

    /// Whether the last frame was passed through (no body frame yet).
    #[getter]
    fn passthrough(slf: &Bound<'_, Self>) -> PyResult<bool> {
        Ok(Self::borrow(slf)?.core.info().passthrough)
    }

    /// Whether the state was reset before the last frame (a long gap or a teleport).
    #[getter]
    fn was_reset(slf: &Bound<'_, Self>) -> PyResult<bool> {
        Ok(Self::borrow(slf)?.core.info().reset)
    }

    /// Whether the root teleported before the last frame (another person: everything reset).
    #[getter]
    fn teleported(slf: &Bound<'_, Self>) -> PyResult<bool> {
        Ok(Self::borrow(slf)?.core.info().teleport)
    }

    /// Whether the last frame had nothing tracked and held the previous output.
    #[getter]
    fn held(slf: &Bound<'_, Self>) -> PyResult<bool> {
        Ok(Self::borrow(slf)?.core.info().held)
    }

    /// The last frame's status code: 0 ok, 1 held, 2 reset.
    #[getter]
    fn status(slf: &Bound<'_, Self>) -> PyResult<u8> {
        Ok(Self::borrow(slf)?.core.info().status() as u8)
    }

    /// The user's size against the reference skeleton used in the last frame.
    #[getter]
    fn scale(slf: &Bound<'_, Self>) -> PyResult<f64> {
        Ok(Self::borrow(slf)?.core.info().scale)
    }

    /// The last frame's novelty: the mean over the joints with a GP of var_latent / var_far at
    /// its GP inputs (0 on the training data, 1 where the GPs know nothing); NaN for a frame
    /// without a body frame.
    #[getter]
    fn novelty(slf: &Bound<'_, Self>) -> PyResult<f64> {
        Ok(Self::borrow(slf)?.core.novelty())
    }

    /// Per-joint reliability (J,) of the last frame that was not passed through.
    #[getter]
    fn reliability<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let this = Self::borrow(slf)?;
        Ok(PyArray1::from_slice(slf.py(), this.core.reliability()))
    }

    /// user_lengths() -> (J,): the user's bone lengths so far (reference lengths where unseen).
    fn user_lengths<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let this = Self::borrow(slf)?;
        let mut out = vec![0.0; this.core.n_joints()];
        this.core.user_lengths(&mut out).map_err(map_err)?;
        Ok(out.into_pyarray(slf.py()))
    }

    /// reset(): forget the user (history, body frame, bone lengths, vertical estimate).
    fn reset(slf: &Bound<'_, Self>) -> PyResult<()> {
        Self::borrow_mut(slf)?.core.reset();
        Ok(())
    }

    /// step(positions, states, time, out=None) -> (J, 3)
    ///
    /// Reconstruct one frame: `positions` (J, 3) C-contiguous float64 (metres, camera space),
    /// `states` (J,) uint8 (0/1/2), `time` seconds. Writes into `out` (J, 3) float64 when given
    /// (it must not be `positions`) and returns it, else a new array.
    #[pyo3(signature = (positions, states, time, out = None))]
    fn step<'py>(
        slf: &Bound<'py, Self>,
        positions: PyReadonlyArrayDyn<'py, f64>,
        states: PyReadonlyArrayDyn<'py, u8>,
        time: f64,
        out: Option<Bound<'py, PyArrayDyn<f64>>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let py = slf.py();
        let mut this = Self::borrow_mut(slf)?;
        let n = this.core.n_joints();
        let pos = c_slice(&positions, "positions", &[Some(n), Some(3)])?;
        let st = c_slice(&states, "states", &[Some(n)])?;
        let out = match out {
            Some(o) => o,
            None => PyArrayDyn::zeros(py, &[n, 3][..], false),
        };
        {
            let mut rw = out
                .try_readwrite()
                .map_err(|e| PyValueError::new_err(format!("out must be a writeable array that is not an input ({e})")))?;
            if rw.shape() != [n, 3] {
                return Err(PyValueError::new_err(format!("out must have shape ({n}, 3), got {}", shape_str(rw.shape()))));
            }
            if !rw.is_c_contiguous() {
                return Err(PyValueError::new_err("out must be a C-contiguous array"));
            }
            let out_s = rw.as_slice_mut().map_err(|_| PyValueError::new_err("out must be a C-contiguous array"))?;
            let core = &mut this.core;
            py.detach(|| core.step(pos, st, time, out_s)).map_err(map_err)?;
        }
        Ok(out)
    }

    /// run(positions, states, times, status=None, novelty=None) -> (T, J, 3)
    ///
    /// Reconstruct a whole sequence frame by frame, continuing the current state: `positions`
    /// (T, J, 3) float64, `states` (T, J) uint8, `times` (T,) float64, all C-contiguous. With
    /// `status` (a writeable C-contiguous (T,) uint8 array) each frame's status code goes there;
    /// with `novelty` (a writeable C-contiguous (T,) float64 array) each frame's novelty.
    #[pyo3(signature = (positions, states, times, status = None, novelty = None))]
    fn run<'py>(
        slf: &Bound<'py, Self>,
        positions: PyReadonlyArrayDyn<'py, f64>,
        states: PyReadonlyArrayDyn<'py, u8>,
        times: PyReadonlyArrayDyn<'py, f64>,
        status: Option<Bound<'py, PyArrayDyn<u8>>>,
        novelty: Option<Bound<'py, PyArrayDyn<f64>>>,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let py = slf.py();
        let mut this = Self::borrow_mut(slf)?;
        let n = this.core.n_joints();
        let tm = c_slice(&times, "times", &[None])?;
        let t = tm.len();
        let pos = c_slice(&positions, "positions", &[Some(t), Some(n), Some(3)])?;
        let st = c_slice(&states, "states", &[Some(t), Some(n)])?;
        let out = PyArray3::<f64>::zeros(py, [t, n, 3], false);
        {
            let mut rw = out.try_readwrite().map_err(|e| PyValueError::new_err(e.to_string()))?;
            let out_s = rw.as_slice_mut().map_err(|e| PyValueError::new_err(e.to_string()))?;
            let mut status_rw = frame_output(status.as_ref(), "status", t)?;
            let status_s = output_slice(status_rw.as_mut(), "status")?;
            let mut novelty_rw = frame_output(novelty.as_ref(), "novelty", t)?;
            let novelty_s = output_slice(novelty_rw.as_mut(), "novelty")?;
            let core = &mut this.core;
            py.detach(|| core.run_with_outputs(pos, st, tm, out_s, status_s, novelty_s)).map_err(map_run_err)?;
        }
        Ok(out)
    }

    /// predict(features) -> (mean (J, 3), var (J,))
    ///
    /// Every joint's GP at a retargeted body-frame posture `features` (J, 3), unscaled: mean
    /// offsets and noisy variances (joints without a GP: 0 and 1).
    fn predict<'py>(
        slf: &Bound<'py, Self>,
        features: PyReadonlyArrayDyn<'py, f64>,
    ) -> PyResult<MeanVar<'py>> {
        let py = slf.py();
        let mut this = Self::borrow_mut(slf)?;
        let n = this.core.n_joints();
        let f = c_slice(&features, "features", &[Some(n), Some(3)])?;
        let (mut mu, mut var) = (vec![0.0; 3 * n], vec![0.0; n]);
        let core = &mut this.core;
        py.detach(|| core.predict(f, &mut mu, &mut var)).map_err(map_err)?;
        let mu = Array2::from_shape_vec((n, 3), mu).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok((mu.into_pyarray(py), var.into_pyarray(py)))
    }
}

/// run_many(reconstructor, positions, states, times, threads=0) -> list of (T_i, J, 3)
///
/// Reconstruct many sequences in parallel (`threads` workers; 0: one per core), each with a
/// fresh reconstructor of `reconstructor`'s model and options (its own state is not touched).
/// `positions`, `states`, `times`: lists of (T_i, J, 3) float64, (T_i, J) uint8, (T_i,) float64.
#[pyfunction]
#[pyo3(signature = (reconstructor, positions, states, times, threads = 0))]
fn run_many<'py>(
    py: Python<'py>,
    reconstructor: &Bound<'py, PyReconstructor>,
    positions: Vec<PyReadonlyArrayDyn<'py, f64>>,
    states: Vec<PyReadonlyArrayDyn<'py, u8>>,
    times: Vec<PyReadonlyArrayDyn<'py, f64>>,
    threads: usize,
) -> PyResult<Vec<Bound<'py, PyArray3<f64>>>> {
    let (model, config) = {
        let this = PyReconstructor::borrow(reconstructor)?;
        (Arc::clone(this.core.model()), *this.core.config())
    };
    let seqs = sequence_refs(model.n_joints(), &positions, &states, &times, "run_many")?;
    let outs = zeros_like(py, &seqs, model.n_joints());
    with_slices(&outs, |slices| py.detach(|| gpcore::run_many(&model, &config, &seqs, slices, threads)).map_err(map_run_err))?;
    Ok(outs)
}

/// run_many_variants(reconstructors, positions, states, times, threads=0) -> list of lists of (T_i, J, 3)
///
/// `run_many` with each reconstructor's model and options at once (one list of outputs per
/// reconstructor, the same bits as `run_many` of each): every sequence's body frames and raw GP
/// predictions are made once for all. The models must be one model but for their GPs'
/// fallbacks and the joints left uncorrected, the options must agree on `max_gap`,
/// `teleport_speed`, `teleport_min` and `scale_offsets`, none with coupled GP inputs.
#[pyfunction]
#[pyo3(signature = (reconstructors, positions, states, times, threads = 0))]
fn run_many_variants<'py>(
    py: Python<'py>,
    reconstructors: Vec<Bound<'py, PyReconstructor>>,
    positions: Vec<PyReadonlyArrayDyn<'py, f64>>,
    states: Vec<PyReadonlyArrayDyn<'py, u8>>,
    times: Vec<PyReadonlyArrayDyn<'py, f64>>,
    threads: usize,
) -> PyResult<Vec<Vec<Bound<'py, PyArray3<f64>>>>> {
    let mut variants = Vec::with_capacity(reconstructors.len());
    for r in &reconstructors {
        let this = PyReconstructor::borrow(r)?;
        variants.push((Arc::clone(this.core.model()), *this.core.config()));
    }
    let Some((first, _)) = variants.first() else {
        return Ok(Vec::new());
    };
    let n = first.n_joints();
    let seqs = sequence_refs(n, &positions, &states, &times, "run_many_variants")?;
    // Variant-major, flat: output k * S + i is sequence i of variant k.
    let flat: Vec<Bound<'py, PyArray3<f64>>> = variants.iter().flat_map(|_| zeros_like(py, &seqs, n)).collect();
    with_slices(&flat, |slices| {
        // (sequence, variant) as the core takes them
        let mut by_seq: Vec<Vec<&mut [f64]>> = (0..seqs.len()).map(|_| Vec::with_capacity(variants.len())).collect();
        for (idx, slot) in slices.iter_mut().enumerate() {
            by_seq[idx % seqs.len()].push(std::mem::take(slot));
        }
        py.detach(|| gpcore::run_many_variants(&variants, &seqs, &mut by_seq, threads)).map_err(map_run_err)
    })?;
    let mut flat = flat.into_iter();
    Ok(variants.iter().map(|_| flat.by_ref().take(seqs.len()).collect()).collect())
}

/// The sequences of `run_many` and `run_many_variants`, their shapes checked.
fn sequence_refs<'a, 'py>(
    n: usize,
    positions: &'a [PyReadonlyArrayDyn<'py, f64>],
    states: &'a [PyReadonlyArrayDyn<'py, u8>],
    times: &'a [PyReadonlyArrayDyn<'py, f64>],
    what: &str,
) -> PyResult<Vec<SequenceRef<'a>>> {
    if states.len() != positions.len() || times.len() != positions.len() {
        return Err(PyValueError::new_err(format!(
            "{what} needs as many states and times arrays as positions arrays, got {}, {} and {}",
            positions.len(),
            states.len(),
            times.len()
        )));
    }
    let mut seqs = Vec::with_capacity(positions.len());
    for (i, ((p, s), t)) in positions.iter().zip(states).zip(times).enumerate() {
        let tm = c_slice(t, &format!("times[{i}]"), &[None])?;
        let k = tm.len();
        seqs.push(SequenceRef {
            positions: c_slice(p, &format!("positions[{i}]"), &[Some(k), Some(n), Some(3)])?,
            states: c_slice(s, &format!("states[{i}]"), &[Some(k), Some(n)])?,
            times: tm,
        });
    }
    Ok(seqs)
}

/// One zero (T_i, J, 3) output array per sequence.
fn zeros_like<'py>(py: Python<'py>, seqs: &[SequenceRef<'_>], n: usize) -> Vec<Bound<'py, PyArray3<f64>>> {
    seqs.iter().map(|s| PyArray3::<f64>::zeros(py, [s.times.len(), n, 3], false)).collect()
}

/// `f` on the writable data of `outs`.
fn with_slices(outs: &[Bound<'_, PyArray3<f64>>], f: impl FnOnce(&mut [&mut [f64]]) -> PyResult<()>) -> PyResult<()> {
    let mut guards = Vec::with_capacity(outs.len());
    for o in outs {
        guards.push(o.try_readwrite().map_err(|e| PyValueError::new_err(e.to_string()))?);
    }
    let mut slices = Vec::with_capacity(guards.len());
    for g in &mut guards {
        slices.push(g.as_slice_mut().map_err(|e| PyValueError::new_err(e.to_string()))?);
    }
    f(&mut slices)
}

#[pymodule]
fn _gpcore(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(kernel_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(run_many, m)?)?;
    m.add_function(wrap_pyfunction!(run_many_variants, m)?)?;
    m.add_class::<PySparseGp>()?;
    m.add_class::<PyReconstructor>()?;
    m.add_class::<skeleton_fit_py::PySkeletonFit>()?;
    m.add("CoreValueError", m.py().get_type::<CoreValueError>())?;
    m.add_function(wrap_pyfunction!(csv_io::csv_prefix, m)?)?;
    m.add_function(wrap_pyfunction!(csv_io::csv_rows, m)?)?;
    m.add_function(wrap_pyfunction!(csv_io::csv_format_rows, m)?)?;
    m.add("CsvRowError", m.py().get_type::<csv_io::CsvRowError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
