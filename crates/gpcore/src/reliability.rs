//! Per-joint reliability in [0, 1], as `kinect_recon.reference.reliability` (formulas there):
//! behaviour (jitter reverses motion), kinematics (tracked bones keep their length) and the
//! tracking state, combined by product or minimum.

use crate::normalize::{INFERRED, TRACKED};
use crate::skeleton::Skeleton;
use crate::vec3::{dot, norm, sub, Vec3};
use crate::CoreError;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Combine {
    Product,
    Min,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReliabilityConfig {
    /// Metres per frame below which a motion's direction means nothing.
    pub dead_zone: f64,
    /// Relative bone-length change at which `r_k = exp(-1/2)`.
    pub length_tol: f64,
    /// Tracking reliability of an inferred joint.
    pub inferred: f64,
    pub combine: Combine,
}

impl Default for ReliabilityConfig {
    fn default() -> Self {
        Self { dead_zone: 0.005, length_tol: 0.15, inferred: 0.3, combine: Combine::Product }
    }
}

impl ReliabilityConfig {
    pub fn validate(&self) -> Result<(), CoreError> {
        let ok = self.dead_zone > 0.0
            && self.dead_zone.is_finite()
            && self.length_tol > 0.0
            && self.length_tol.is_finite()
            && (0.0..=1.0).contains(&self.inferred);
        if ok {
            Ok(())
        } else {
            Err(CoreError::InvalidParameter { what: "reliability: dead_zone and length_tol must be > 0, inferred in [0, 1]" })
        }
    }
}

/// `r_b` of one joint from three consecutive raw positions.
#[inline]
pub fn behaviour(x_t: Vec3, x_t1: Vec3, x_t2: Vec3, dead_zone: f64) -> f64 {
    let d1 = sub(x_t, x_t1);
    let d0 = sub(x_t1, x_t2);
    let (n1, n0) = (norm(d1), norm(d0));
    let denom = n1 * n0;
    let c = if denom > 0.0 { dot(d1, d0) / denom } else { 1.0 };
    let w = ((n0.min(n1) - dead_zone) / dead_zone).clamp(0.0, 1.0);
    1.0 - w * (1.0 - c) / 2.0
}

/// `r_s` of one joint.
#[inline]
pub fn tracking(state: u8, inferred: f64) -> f64 {
    match state {
        TRACKED => 1.0,
        INFERRED => inferred,
        _ => 0.0,
    }
}

/// `r_k` per joint into `out`: Gaussian in the largest relative length change of its bones
/// (to its parent and to its children). `rel` is scratch of one slot per joint.
pub fn kinematics(x_t: &[Vec3], skeleton: &Skeleton, user_lengths: &[f64], length_tol: f64, rel: &mut [f64], out: &mut [f64]) {
    rel.fill(0.0); // relative change of the bone from each joint to its parent
    for &(p, c) in skeleton.bones() {
        let l = user_lengths[c];
        if l > 1e-6 {
            rel[c] = (norm(sub(x_t[c], x_t[p])) - l).abs() / l;
        }
    }
    out.copy_from_slice(rel);
    for &(p, c) in skeleton.bones() {
        out[p] = out[p].max(rel[c]);
    }
    for v in out.iter_mut() {
        let q = *v / length_tol;
        *v = (-0.5 * (q * q)).exp();
    }
}

/// The combined reliability into `out` (J; `rel` is scratch of the same size). `history` holds the raw positions of the two
/// previous frames (newest first), or None: then `r_b = 1`.
#[allow(clippy::too_many_arguments)] // the reference's signature plus two output buffers
pub fn reliability(
    x_t: &[Vec3],
    states: &[u8],
    history: Option<(&[Vec3], &[Vec3])>,
    skeleton: &Skeleton,
    user_lengths: &[f64],
    config: &ReliabilityConfig,
    rel: &mut [f64],
    out: &mut [f64],
) {
    kinematics(x_t, skeleton, user_lengths, config.length_tol, rel, out);
    for (j, r) in out.iter_mut().enumerate() {
        let rb = history.map_or(1.0, |(x1, x2)| behaviour(x_t[j], x1[j], x2[j], config.dead_zone));
        let rk = *r;
        let rs = tracking(states[j], config.inferred);
        *r = match config.combine {
            Combine::Min => rb.min(rk).min(rs),
            Combine::Product => rb * rk * rs,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::normalize::NOT_TRACKED;
    use crate::vec3::{add, scale};

    const BASE: [Vec3; 20] = [
        [0.0, 0.0, 0.0], [0.0, 0.25, 0.0], [0.0, 0.5, 0.0], [0.0, 0.68, 0.0],
        [-0.18, 0.45, 0.0], [-0.2, 0.18, 0.0], [-0.21, -0.06, 0.0], [-0.22, -0.14, 0.0],
        [0.18, 0.45, 0.0], [0.2, 0.18, 0.0], [0.21, -0.06, 0.0], [0.22, -0.14, 0.0],
        [-0.09, -0.05, 0.0], [-0.1, -0.48, 0.0], [-0.1, -0.9, 0.0], [-0.1, -0.95, -0.1],
        [0.09, -0.05, 0.0], [0.1, -0.48, 0.0], [0.1, -0.9, 0.0], [0.1, -0.95, -0.1],
    ];

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn behaviour_hand_cases() {
        let x2 = [0.0; 3];
        let x1 = [0.02, 0.0, 0.0];
        assert!(close(behaviour([0.04, 0.0, 0.0], x1, x2, 0.005), 1.0)); // straight on
        assert!(close(behaviour([0.0, 0.0, 0.0], x1, x2, 0.005), 0.0)); // full reversal
        assert!(close(behaviour([0.019, 0.0, 0.0], x1, x2, 0.005), 1.0)); // inside the dead zone
        assert!(close(behaviour([0.02, 0.02, 0.0], x1, x2, 0.005), 0.5)); // a right angle
        assert!(close(behaviour(x1, x1, x2, 0.005), 1.0)); // no motion: no direction
    }

    #[test]
    fn kinematics_and_tracking_hand_cases() {
        let sk = Skeleton::kinect_v1();
        let lengths: Vec<f64> = (0..20).map(|j| sk.parent(j).map_or(0.0, |p| norm(sub(BASE[j], BASE[p])))).collect();
        let mut rk = [0.0; 20];
        kinematics(&BASE, &sk, &lengths, 0.15, &mut [0.0; 20], &mut rk);
        assert!(rk.iter().all(|&v| close(v, 1.0)));
        let mut stretched = BASE;
        stretched[7] = add(BASE[6], scale(1.15, sub(BASE[7], BASE[6]))); // hand bone +15 %
        kinematics(&stretched, &sk, &lengths, 0.15, &mut [0.0; 20], &mut rk);
        assert!(close(rk[7], (-0.5f64).exp()) && close(rk[6], (-0.5f64).exp()));
        assert!(close(rk[5], 1.0) && close(rk[0], 1.0));
        assert!(close(tracking(TRACKED, 0.3), 1.0) && close(tracking(INFERRED, 0.3), 0.3));
        assert!(close(tracking(NOT_TRACKED, 0.3), 0.0));
    }

    #[test]
    fn combined_product_and_min() {
        let sk = Skeleton::kinect_v1();
        let lengths: Vec<f64> = (0..20).map(|j| sk.parent(j).map_or(0.0, |p| norm(sub(BASE[j], BASE[p])))).collect();
        let mut stretched = BASE;
        stretched[7] = add(BASE[6], scale(1.15, sub(BASE[7], BASE[6])));
        let mut states = [TRACKED; 20];
        states[3] = INFERRED;
        states[9] = NOT_TRACKED;
        let mut r = [0.0; 20];
        reliability(&stretched, &states, None, &sk, &lengths, &ReliabilityConfig::default(), &mut [0.0; 20], &mut r);
        assert!(close(r[3], 0.3) && close(r[7], (-0.5f64).exp()) && close(r[9], 0.0) && close(r[0], 1.0));
        let cfg = ReliabilityConfig { combine: Combine::Min, ..ReliabilityConfig::default() };
        let x1: Vec<Vec3> = stretched.iter().map(|&p| sub(p, [0.02, 0.0, 0.0])).collect();
        let x2: Vec<Vec3> = stretched.iter().map(|&p| sub(p, [0.04, 0.0, 0.0])).collect();
        let reversed: Vec<Vec3> = stretched.iter().map(|&p| sub(p, [0.04, 0.0, 0.0])).collect();
        reliability(&reversed, &states, Some((&x1, &x2)), &sk, &lengths, &cfg, &mut [0.0; 20], &mut r);
        assert!(r.iter().all(|&v| close(v, 0.0)));
        assert!(ReliabilityConfig { inferred: 1.5, ..cfg }.validate().is_err());
        assert!(ReliabilityConfig { dead_zone: 0.0, ..cfg }.validate().is_err());
    }
}
