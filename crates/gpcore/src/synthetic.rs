//! Deterministic synthetic models and sequences for tests and benchmarks (SIMULATED: a moving
//! stick figure and GPs conditioned on made-up targets, not trained on data).
//!
//! The GPs have the shapes and magnitudes of trained ones: `Z` near the retargeted posture,
//! `W = 0.9 Kmm^-1` (so the latent variance stays positive) and `alpha = Kmm^-1 y`.

use std::sync::Arc;

use faer::linalg::solvers::DenseSolveCore;
use faer::{Mat, Side};

use crate::model::{Model, ModelArrays, UpMode};
use crate::normalize::{reference_directions, retarget, TRACKED};
use crate::skeleton::Skeleton;
use crate::sparse_gp::SparseGp;
use crate::vec3::{norm, sub, Vec3, ZERO};

/// A standing Kinect v1 figure facing the sensor (its left side at -x, Kinect camera space),
/// metres, root at the origin.
pub const BASE_POSE: [Vec3; 20] = [
    [0.0, 0.0, 0.0], [0.0, 0.25, 0.0], [0.0, 0.5, 0.0], [0.0, 0.68, 0.0],
    [-0.18, 0.45, 0.0], [-0.2, 0.18, 0.0], [-0.21, -0.06, 0.0], [-0.22, -0.14, 0.0],
    [0.18, 0.45, 0.0], [0.2, 0.18, 0.0], [0.21, -0.06, 0.0], [0.22, -0.14, 0.0],
    [-0.09, -0.05, 0.0], [-0.1, -0.48, 0.0], [-0.1, -0.9, 0.0], [-0.1, -0.95, -0.1],
    [0.09, -0.05, 0.0], [0.1, -0.48, 0.0], [0.1, -0.9, 0.0], [0.1, -0.95, -0.1],
];

/// SplitMix64: a few lines, no dependency, the same numbers everywhere.
#[derive(Debug, Clone)]
pub struct SplitMix(u64);

impl SplitMix {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// A Kinect v1 model with one GP of `m` inducing inputs per joint (inputs: the joint and its
/// neighbours), reference skeleton [`BASE_POSE`].
///
/// # Panics
/// Never for `m >= 1` (the arrays are consistent by construction); `m == 0` panics.
pub fn kinect_v1_model(m: usize, seed: u64, up: UpMode) -> Arc<Model> {
    kinect_v1_model_without(m, seed, up, &[])
}

/// [`kinect_v1_model`] trained as if its sensor never gave the joints `absent`: no GP for them,
/// in no other joint's input, marked with [`Model::with_absent`].
///
/// # Panics
/// For `m == 0` or an `absent` index out of range.
pub fn kinect_v1_model_without(m: usize, seed: u64, up: UpMode, absent: &[usize]) -> Arc<Model> {
    kinect_v1_model_untargeted(m, seed, up, absent, &[])
}

/// [`kinect_v1_model_without`] whose joints `untargeted` also have no GP, as if the ground truth
/// never gave them, though the sensor does: they stay in the other joints' inputs and are not
/// absent (a KERAAL-like model: [`Model::carried_corrections`] moves them).
///
/// # Panics
/// For `m == 0` or an index out of range.
pub fn kinect_v1_model_untargeted(m: usize, seed: u64, up: UpMode, absent: &[usize], untargeted: &[usize]) -> Arc<Model> {
    let sk = Skeleton::kinect_v1();
    let n = sk.n_joints();
    let mut rng = SplitMix::new(seed);
    let ref_lengths: Vec<f64> = (0..n).map(|j| sk.parent(j).map_or(0.0, |p| norm(sub(BASE_POSE[j], BASE_POSE[p])))).collect();
    let dirs = reference_directions(&sk, &BASE_POSE);
    let mut ref_pose = vec![ZERO; n];
    retarget(&BASE_POSE, &sk, &ref_lengths, &dirs, &mut ref_pose);
    let inputs: Vec<Vec<usize>> = Model::neighbour_inputs(&sk)
        .into_iter()
        .enumerate()
        .map(|(j, inp)| inp.into_iter().filter(|&q| q == j || !absent.contains(&q)).collect())
        .collect();
    let (t0, t1, t2, beta) = (1e-3, 20.0, 1e-4, 1.0 / 4e-5);
    let gps = (0..n)
        .map(|j| {
            let d = 3 * inputs[j].len();
            let z = Mat::from_fn(m, d, |_, c| ref_pose[inputs[j][c / 3]][c % 3] + rng.uniform(-0.15, 0.15));
            let kmm = Mat::from_fn(m, m, |a, b| {
                let d2: f64 = (0..d).map(|c| (z[(a, c)] - z[(b, c)]).powi(2)).sum();
                t0 * (-0.5 * t1 * d2).exp() + t2 + if a == b { 1e-6 * (t0 + t2) } else { 0.0 }
            });
            let inv = kmm.llt(Side::Lower).map_or_else(|_| Mat::identity(m, m), |l| l.inverse());
            let y = Mat::from_fn(m, 3, |_, _| rng.uniform(-0.03, 0.03));
            let alpha = &inv * &y;
            let w = Mat::from_fn(m, m, |a, b| 0.45 * (inv[(a, b)] + inv[(b, a)]));
            let prior = [rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02)];
            let gp = SparseGp::new([t0, t1, t2, beta], z.as_ref(), alpha.as_ref(), w.as_ref(), &prior).ok();
            gp.filter(|_| !absent.contains(&j) && !untargeted.contains(&j))
        })
        .collect();
    let flat: Vec<f64> = ref_pose.iter().flatten().copied().collect();
    let arrays = ModelArrays { ref_lengths: &ref_lengths, ref_pose: &flat, var_temporal: &vec![2e-6; n], var_offset: &vec![4e-4; n] };
    // The arrays above are consistent by construction; an error here is a bug in this module.
    Arc::new(
        Model::new(sk, inputs, gps, arrays, up)
            .and_then(|m| m.with_absent(absent))
            .unwrap_or_else(|e| panic!("synthetic model: {e}")),
    )
}

/// A sequence (positions (T, J, 3), states (T, J), times (T)) of the figure swinging its arms,
/// 2.5 m in front of the sensor, with noise, inferred joints, and a few dropped joints.
pub fn kinect_v1_sequence(frames: usize, seed: u64) -> (Vec<f64>, Vec<u8>, Vec<f64>) {
    let mut rng = SplitMix::new(seed);
    let n = BASE_POSE.len();
    let (mut pos, mut states, mut times) = (Vec::with_capacity(frames * n * 3), Vec::with_capacity(frames * n), Vec::with_capacity(frames));
    for t in 0..frames {
        let time = t as f64 / 30.0;
        times.push(time);
        let swing = (2.0 * std::f64::consts::PI * 0.7 * time).sin();
        for (j, b) in BASE_POSE.iter().enumerate() {
            let arm = match j {
                5..=7 => 0.25 * (j - 4) as f64 / 3.0 * (1.0 + swing),
                9..=11 => 0.25 * (j - 8) as f64 / 3.0 * (1.0 - swing),
                _ => 0.0,
            };
            let p = [b[0] + rng.uniform(-0.008, 0.008), b[1] + 0.9 + 0.5 * arm + rng.uniform(-0.008, 0.008), b[2] + 2.5 - arm + rng.uniform(-0.008, 0.008)];
            pos.extend_from_slice(&p);
            let u = rng.uniform(0.0, 1.0);
            states.push(if u < 0.02 { 0 } else if u < 0.07 { 1 } else { TRACKED });
        }
    }
    (pos, states, times)
}
