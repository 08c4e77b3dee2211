//! The trained model as the core needs it (built once from the Python `Model`'s arrays) and the
//! energy options (`kinect_recon.options.EnergyConfig`).

use crate::normalize::reference_directions;
use crate::reliability::ReliabilityConfig;
use crate::skeleton::Skeleton;
use crate::solver::Coupling;
use crate::sparse_gp::SparseGp;
use crate::vec3::{load, Vec3};
use crate::CoreError;

/// Where the vertical comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpMode {
    /// Camera y: a level sensor.
    Camera,
    /// The mean spine direction of the first `UP_FRAMES` tracked frames: a tilted sensor.
    Auto,
}

/// The units of the energy terms (see `kinect_recon.options`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Form {
    Calibrated,
    Paper,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolverKind {
    Closed,
    GaussNewton,
}

/// The per-frame energy and its solver; defaults and checks are `EnergyConfig`'s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnergyConfig {
    pub w_spatial: f64,
    pub w_temporal: f64,
    pub w_reliability: f64,
    /// Continuity of the correction: `E_C = |Y - D|^2 / (2 var_offset)` (calibrated form), `D`
    /// the previous frame's correction in this frame's body frame.
    pub w_continuity: f64,
    pub w_bone: f64,
    pub form: Form,
    pub paper_unit: f64,
    pub solver: SolverKind,
    pub coupled_inputs: bool,
    pub gn_iterations: usize,
    pub gn_tol: f64,
    pub bone_sd: f64,
    pub max_gap: f64,
    /// m/s: a root that moves faster than this (beyond `teleport_min`) between two frames is a
    /// different person (a user id handed over by the tracker): the state is reset.
    pub teleport_speed: f64,
    /// m: the root jump always allowed between two frames (tracker jitter and glitches).
    pub teleport_min: f64,
    pub frame_dt: f64,
    pub scale_offsets: bool,
    pub reliability: ReliabilityConfig,
}

impl Default for EnergyConfig {
    fn default() -> Self {
        Self {
            w_spatial: 0.6,
            w_temporal: 0.2,
            w_reliability: 0.2,
            w_continuity: 0.0,
            w_bone: 0.0,
            form: Form::Calibrated,
            paper_unit: 0.01,
            solver: SolverKind::Closed,
            coupled_inputs: false,
            gn_iterations: 5,
            gn_tol: 1e-6,
            bone_sd: 0.01,
            max_gap: 0.5,
            teleport_speed: 5.0,
            teleport_min: 0.3,
            frame_dt: 1.0 / 30.0,
            scale_offsets: true,
            reliability: ReliabilityConfig::default(),
        }
    }
}

impl EnergyConfig {
    pub fn validate(&self) -> Result<(), CoreError> {
        let weight = |v: f64| v >= 0.0 && v.is_finite();
        if ![self.w_spatial, self.w_temporal, self.w_reliability, self.w_continuity, self.w_bone].into_iter().all(weight) {
            return Err(CoreError::InvalidParameter { what: "weights w_spatial, w_temporal, w_reliability, w_continuity, w_bone must be finite and >= 0" });
        }
        if self.w_spatial + self.w_temporal + self.w_reliability <= 0.0 {
            return Err(CoreError::InvalidParameter { what: "at least one of w_spatial, w_temporal, w_reliability must be > 0" });
        }
        let positive = |v: f64| v > 0.0 && v.is_finite();
        // max_gap may be infinite (never reset); the others are scales and must be finite.
        if self.gn_iterations < 1
            || !positive(self.paper_unit)
            || !positive(self.bone_sd)
            || !positive(self.frame_dt)
            || self.max_gap.is_nan()
            || self.max_gap <= 0.0
            || self.gn_tol.is_nan()
        {
            return Err(CoreError::InvalidParameter { what: "gn_iterations >= 1; paper_unit, bone_sd, max_gap, frame_dt > 0; gn_tol not NaN" });
        }
        // Either may be infinite (never a teleport).
        if self.teleport_speed.is_nan() || self.teleport_speed <= 0.0 || self.teleport_min.is_nan() || self.teleport_min < 0.0 {
            return Err(CoreError::InvalidParameter { what: "teleport_speed > 0 and teleport_min >= 0 (either may be infinite)" });
        }
        self.reliability.validate()
    }
}

/// Added to the diagonal of the carried corrections' Laplacian block
/// ([`Model::carried_corrections`]): it makes the block definite where a chain reaches no GP.
pub const CARRY_REGULARISATION: f64 = 1e-9;
/// Carried-correction weights at or below this are dropped (a chain that reaches no GP).
pub const CARRY_MIN_WEIGHT: f64 = 1e-6;

/// A trained model: skeleton, per-joint GP (or none), reference skeleton and energy scales.
#[derive(Debug, Clone)]
pub struct Model {
    skeleton: Skeleton,
    inputs: Vec<Vec<usize>>,
    gps: Vec<Option<SparseGp>>,
    ref_lengths: Vec<f64>,
    ref_pose: Vec<Vec3>,
    ref_dirs: Vec<Vec3>,
    var_temporal: Vec<f64>,
    var_offset: Vec<f64>,
    up: UpMode,
    coupling: Coupling,
    /// Per joint, per input joint: its slot in `coupling` (None for the root).
    input_slots: Vec<Vec<Option<usize>>>,
    max_inducing: usize,
    max_input_dim: usize,
    /// Per joint: the training sensor never gave it ([`Model::with_absent`]).
    absent: Vec<bool>,
    /// Per joint: left uncorrected, its output the sensor's ([`Model::with_passthrough`]).
    passthrough: Vec<bool>,
}

/// The model's per-joint arrays, all of length J (`ref_pose` row-major (J, 3)).
#[derive(Debug, Clone, Copy)]
pub struct ModelArrays<'a> {
    pub ref_lengths: &'a [f64],
    pub ref_pose: &'a [f64],
    pub var_temporal: &'a [f64],
    pub var_offset: &'a [f64],
}

impl Model {
    /// `inputs[j]`: the joints whose retargeted positions, concatenated, are GP `j`'s input
    /// (the reference's `Model.input_joints(j)`: `j` then its neighbours).
    pub fn new(
        skeleton: Skeleton,
        inputs: Vec<Vec<usize>>,
        gps: Vec<Option<SparseGp>>,
        arrays: ModelArrays<'_>,
        up: UpMode,
    ) -> Result<Self, CoreError> {
        let n = skeleton.n_joints();
        let shape = |what, got| if got == n { Ok(()) } else { Err(CoreError::ShapeMismatch { what, expected: n, got }) };
        shape("number of GP input lists (inputs)", inputs.len())?;
        shape("number of joint GPs", gps.len())?;
        shape("length of ref_lengths", arrays.ref_lengths.len())?;
        shape("length of var_temporal", arrays.var_temporal.len())?;
        shape("length of var_offset", arrays.var_offset.len())?;
        if arrays.ref_pose.len() != 3 * n {
            return Err(CoreError::ShapeMismatch { what: "size of ref_pose (J x 3)", expected: 3 * n, got: arrays.ref_pose.len() });
        }
        for j in 0..n {
            let bad = |what| Err(CoreError::InvalidModel { joint: j, what });
            if inputs[j].iter().any(|&q| q >= n) {
                return bad("GP input joint index out of range");
            }
            if let Some(gp) = &gps[j] {
                if gp.input_dim() != 3 * inputs[j].len() {
                    return bad("GP input dimension is not 3 x the number of its input joints");
                }
            }
            if !(arrays.ref_lengths[j].is_finite() && arrays.ref_lengths[j] >= 0.0) {
                return bad("reference bone length must be finite and >= 0");
            }
            if !arrays.ref_pose[3 * j..3 * j + 3].iter().all(|v| v.is_finite()) {
                return bad("reference pose must be finite");
            }
            if !(arrays.var_temporal[j].is_finite() && arrays.var_temporal[j] >= 0.0) {
                return bad("var_temporal must be finite and >= 0");
            }
            if !(arrays.var_offset[j].is_finite() && arrays.var_offset[j] > 0.0) {
                return bad("var_offset must be finite and > 0");
            }
        }
        let ref_pose: Vec<Vec3> = (0..n).map(|j| load(arrays.ref_pose, j)).collect();
        let ref_dirs = reference_directions(&skeleton, &ref_pose);
        let coupling = Coupling::from_inputs(&inputs, skeleton.root());
        let input_slots = inputs
            .iter()
            .enumerate()
            .map(|(j, inp)| inp.iter().map(|&q| if q == skeleton.root() { None } else { coupling.slot_of(j, q) }).collect())
            .collect();
        let max_inducing = gps.iter().flatten().map(SparseGp::n_inducing).max().unwrap_or(0);
        let max_input_dim = inputs.iter().map(|i| 3 * i.len()).max().unwrap_or(0);
        Ok(Self {
            skeleton,
            inputs,
            gps,
            ref_lengths: arrays.ref_lengths.to_vec(),
            ref_pose,
            ref_dirs,
            var_temporal: arrays.var_temporal.to_vec(),
            var_offset: arrays.var_offset.to_vec(),
            up,
            coupling,
            input_slots,
            max_inducing,
            max_input_dim,
            absent: vec![false; n],
            passthrough: vec![false; n],
        })
    }

    /// The model with `absent` marked as joints its training sensor never gave (a data set whose
    /// sensor lacks them): a reconstructor treats them as not tracked in everything it computes
    /// (so what a sensor that does give them reports moves no other joint) and passes the
    /// input through as their output wherever the sensor tracks or infers them (elsewhere the
    /// output is their imputed position). Such a joint may have no GP and be in no other
    /// joint's input.
    pub fn with_absent(mut self, absent: &[usize]) -> Result<Self, CoreError> {
        let n = self.n_joints();
        for &j in absent {
            let bad = |what| Err(CoreError::InvalidModel { joint: j, what });
            if j >= n {
                return Err(CoreError::ShapeMismatch { what: "absent joint index", expected: n, got: j });
            }
            if self.gps[j].is_some() {
                return bad("a joint absent from the training sensor has a GP");
            }
            if self.inputs.iter().enumerate().any(|(k, inp)| k != j && inp.contains(&j)) {
                return bad("a joint absent from the training sensor is in another joint's GP input");
            }
            self.absent[j] = true;
        }
        Ok(self)
    }

    /// The model with every GP's fallback set: exponent `shrink`, `reach` and `knee`
    /// ([`SparseGp::with_refinements`], [`SparseGp::with_reach`]; the input scales kept).
    pub fn with_gates(mut self, shrink: f64, reach: f64, knee: f64) -> Result<Self, CoreError> {
        for slot in &mut self.gps {
            if let Some(gp) = slot.take() {
                *slot = Some(gp.with_refinements(None, shrink)?.with_reach(reach, knee)?);
            }
        }
        Ok(self)
    }

    /// Whether this model's reconstructions follow from what `base` computes before the gates
    /// (body frame, retargeting, the GPs' raw predictions): `base` but for its GPs' fallbacks
    /// ([`SparseGp::can_gate_from`]) and the joints it leaves uncorrected.
    #[allow(clippy::float_cmp)] // the same bits: one model gated two ways
    pub fn can_gate_from(&self, base: &Model) -> bool {
        std::ptr::eq(self, base)
            || (self.skeleton == base.skeleton
                && self.inputs == base.inputs
                && self.up == base.up
                && self.absent == base.absent
                && self.ref_lengths == base.ref_lengths
                && self.ref_pose == base.ref_pose
                && self.var_temporal == base.var_temporal
                && self.var_offset == base.var_offset
                && self.gps.len() == base.gps.len()
                && self.gps.iter().zip(&base.gps).all(|(a, b)| match (a, b) {
                    (None, None) => true,
                    (Some(a), Some(b)) => a.can_gate_from(b),
                    _ => false,
                }))
    }

    /// Whether joint `j` is absent from the training sensor ([`Model::with_absent`]).
    pub fn is_absent(&self, j: usize) -> bool {
        self.absent[j]
    }

    /// The model with `joints` left uncorrected: a reconstructor computes everything as usual
    /// (the joint is tracked, in the body frame, the reliability and other joints' GP inputs)
    /// and then outputs the sensor's own position for it wherever the sensor tracks or infers
    /// it. What training chooses where, on held-out people, even a constant offset did worse
    /// than the sensor.
    pub fn with_passthrough(mut self, joints: &[usize]) -> Result<Self, CoreError> {
        let n = self.n_joints();
        for &j in joints {
            if j >= n {
                return Err(CoreError::ShapeMismatch { what: "pass-through joint index", expected: n, got: j });
            }
            self.passthrough[j] = true;
        }
        Ok(self)
    }

    /// Whether joint `j` is left uncorrected ([`Model::with_passthrough`]).
    pub fn passes_through(&self, j: usize) -> bool {
        self.passthrough[j]
    }

    /// Whether any joint's output is the input: absent ones and those left uncorrected.
    pub fn has_passed_joints(&self) -> bool {
        self.absent.iter().chain(&self.passthrough).any(|&a| a)
    }

    /// Whether any joint is absent from the training sensor.
    pub fn has_absent(&self) -> bool {
        self.absent.iter().any(|&a| a)
    }

    /// The carried corrections: per joint the model has no GP for (its ground truth was never
    /// given, as 16 of KERAAL's 25 Kinect joints, or the training sensor never gave it: absent),
    /// the weights `(g, a)` of the corrections of the joints `g` with a GP whose sum is its own
    /// correction. They are the harmonic interpolation along the bones: the corrections of the
    /// joints without a GP minimise the summed squared difference of correction across every
    /// bone, those with a GP held at theirs; a joint between two corrected ones takes a mix of
    /// both by how many bones away each is, an end joint (a foot, a hand tip) its neighbour's.
    /// So the bones between corrected and uncorrected joints do not stretch by the correction.
    /// Joints in no chain that reaches a GP, and every joint of a model with a GP for each,
    /// get none. An absent joint's carried correction moves it from where the pass-through put
    /// it (the sensor's position, or the imputed one); it reads only the corrected joints, so
    /// what the sensor reports for it still moves no other joint.
    pub fn carried_corrections(&self) -> Vec<(usize, Vec<(usize, f64)>)> {
        let n = self.n_joints();
        let free: Vec<usize> = (0..n).filter(|&j| self.gps[j].is_none()).collect();
        let fixed: Vec<usize> = (0..n).filter(|&j| self.gps[j].is_some()).collect();
        if free.is_empty() || fixed.is_empty() {
            return Vec::new();
        }
        // The graph Laplacian of the bones; the free joints' block (regularised, so a chain that
        // touches no GP solves to zero) against the fixed joints' columns.
        let mut lap = vec![0.0; n * n];
        for &(p, c) in self.skeleton.bones() {
            lap[p * n + p] += 1.0;
            lap[c * n + c] += 1.0;
            lap[p * n + c] -= 1.0;
            lap[c * n + p] -= 1.0;
        }
        let a = faer::Mat::<f64>::from_fn(free.len(), free.len(), |r, k| {
            lap[free[r] * n + free[k]] + if r == k { CARRY_REGULARISATION } else { 0.0 }
        });
        let rhs = faer::Mat::<f64>::from_fn(free.len(), fixed.len(), |r, k| -lap[free[r] * n + fixed[k]]);
        // A Laplacian block plus a positive diagonal is positive definite, so this holds; were it
        // to fail, nothing is carried (the joints keep the solve's output, as before carrying).
        let Ok(llt) = a.llt(faer::Side::Lower) else {
            return Vec::new();
        };
        let w = faer::linalg::solvers::Solve::solve(&llt, &rhs);
        free.iter()
            .enumerate()
            .map(|(r, &j)| (j, fixed.iter().enumerate().map(|(k, &g)| (g, w[(r, k)])).filter(|&(_, v)| v.abs() > CARRY_MIN_WEIGHT).collect::<Vec<_>>()))
            .filter(|(_, ws)| !ws.is_empty())
            .collect()
    }

    /// GP inputs `j` then its neighbours, as the reference's `Model.input_joints`.
    pub fn neighbour_inputs(skeleton: &Skeleton) -> Vec<Vec<usize>> {
        (0..skeleton.n_joints()).map(|j| std::iter::once(j).chain(skeleton.neighbours(j)).collect()).collect()
    }

    pub fn skeleton(&self) -> &Skeleton {
        &self.skeleton
    }

    pub fn n_joints(&self) -> usize {
        self.skeleton.n_joints()
    }

    pub fn inputs(&self, j: usize) -> &[usize] {
        &self.inputs[j]
    }

    pub fn gp(&self, j: usize) -> Option<&SparseGp> {
        self.gps[j].as_ref()
    }

    pub fn ref_lengths(&self) -> &[f64] {
        &self.ref_lengths
    }

    pub fn ref_pose(&self) -> &[Vec3] {
        &self.ref_pose
    }

    pub fn ref_dirs(&self) -> &[Vec3] {
        &self.ref_dirs
    }

    pub fn var_temporal(&self) -> &[f64] {
        &self.var_temporal
    }

    pub fn var_offset(&self) -> &[f64] {
        &self.var_offset
    }

    pub fn up(&self) -> UpMode {
        self.up
    }

    pub fn coupling(&self) -> &Coupling {
        &self.coupling
    }

    pub(crate) fn input_slots(&self, j: usize) -> &[Option<usize>] {
        &self.input_slots[j]
    }

    pub fn max_inducing(&self) -> usize {
        self.max_inducing
    }

    pub fn max_input_dim(&self) -> usize {
        self.max_input_dim
    }

    /// GP `j`'s input: the positions of its input joints in `posture`, concatenated, times the
    /// GP's input scale.
    #[inline]
    pub(crate) fn features(&self, posture: &[Vec3], j: usize, out: &mut [f64]) {
        for (k, &q) in self.inputs[j].iter().enumerate() {
            out[3 * k..3 * k + 3].copy_from_slice(&posture[q]);
        }
        if let Some(gp) = &self.gps[j] {
            gp.scale_input(&mut out[..3 * self.inputs[j].len()]);
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::synthetic::{kinect_v1_model, kinect_v1_model_untargeted};
    use crate::UpMode;

    fn weights(carry: &[(usize, Vec<(usize, f64)>)], j: usize) -> Vec<(usize, f64)> {
        carry.iter().find(|(k, _)| *k == j).map(|(_, w)| w.clone()).unwrap_or_default()
    }

    fn close(got: &[(usize, f64)], want: &[(usize, f64)]) -> bool {
        got.len() == want.len() && got.iter().zip(want).all(|(a, b)| a.0 == b.0 && (a.1 - b.1).abs() < 1e-7)
    }

    #[test]
    fn carried_corrections_interpolate_along_the_bones() {
        // Kinect v1: 4 ShoulderLeft - 5 ElbowLeft - 6 WristLeft - 7 HandLeft; 13 KneeLeft - 14
        // AnkleLeft - 15 FootLeft. No GP for the elbow, the wrist, the left foot; HandRight
        // (11) absent.
        let model = kinect_v1_model_untargeted(8, 1, UpMode::Camera, &[11], &[5, 6, 15]);
        let carry = model.carried_corrections();
        assert_eq!(carry.iter().map(|(j, _)| *j).collect::<Vec<_>>(), vec![5, 6, 11, 15]);
        // Between two corrected joints: a mix by how many bones away each is.
        assert!(close(&weights(&carry, 5), &[(4, 2.0 / 3.0), (7, 1.0 / 3.0)]), "{:?}", weights(&carry, 5));
        assert!(close(&weights(&carry, 6), &[(4, 1.0 / 3.0), (7, 2.0 / 3.0)]), "{:?}", weights(&carry, 6));
        // An end joint, absent or not: its neighbour's correction.
        assert!(close(&weights(&carry, 15), &[(14, 1.0)]), "{:?}", weights(&carry, 15));
        assert!(close(&weights(&carry, 11), &[(10, 1.0)]), "{:?}", weights(&carry, 11));
        // A GP for every joint: nothing to carry.
        assert!(kinect_v1_model(8, 1, UpMode::Camera).carried_corrections().is_empty());
    }
}
