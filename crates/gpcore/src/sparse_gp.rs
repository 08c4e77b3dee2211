//! Prediction of one fitted per-joint sparse GP, as `SparseGPModel.predict_one` of
//! `kinect_recon.reference.sparse_gp` (formulas there): with `k = k(x, Z)`,
//!
//! ```text
//! mean(x)       = prior + k alpha                                    O(M D + M P)
//! var_latent(x) = max(t0 + t2 - k W k^T, VARIANCE_FLOOR (t0 + t2))   O(M^2)
//! var_noisy(x)  = var_latent(x) + 1/beta
//! d mean / d x  = -t1 sum_m alpha_m^T t0 exp(-t1/2 |x - z_m|^2) (x - z_m)
//! ```
//!
//! Two refinements of the reference's `SparseGPModel`, both off by default (the paper's GP):
//! an input scale `s` (D) that the input is multiplied by where it is gathered
//! ([`Self::scale_input`]; an ARD kernel, `Z` stored in the scaled space), and a fallback of
//! the mean to the prior far from the data: `mean = prior + g (k alpha)`,
//! `g = max(0, 1 - (r / reach)^knee)^shrink`, `r = clamp(var_latent / var_far, 0, 1)`,
//! `var_far = t0 + t2 - t2^2 1' W 1` (the latent variance where `k(x, Z) = t2`); `reach` in
//! (0, 1] is the relative variance at which the mean is the prior (1: only far from the data),
//! `knee` >= 1 how flat the gate stays near the data (1: it falls from the start).
//!
//! Training stays in Python; this is the per-frame path, so nothing here allocates: the caller
//! passes scratch slices of length `M`. The arrays are stored for the loops of [`crate::simd`]:
//! `Z` and `alpha` dimension-major (each loop runs over the M inducing inputs), and `W`, which is
//! symmetric, as its upper triangle in blocks of eight rows ([`simd::pack_upper`]). `W` is the
//! largest array (M^2 per joint, 2.6 MB for 20 joints at M = 128), and for a whole frame reading
//! it is what bounds the time: the packed half is read at the cache's bandwidth instead of
//! memory's.

use faer::MatRef;

use crate::simd;
use crate::vec3::Vec3;
use crate::CoreError;

/// Floor of the latent predictive variance, relative to the prior variance `t0 + t2`.
pub const VARIANCE_FLOOR: f64 = 1e-12;
/// Output dimension: the GPs predict 3-D offsets.
pub const OUTPUTS: usize = 3;

#[derive(Debug, Clone)]
pub struct SparseGp {
    t0: f64,
    t1: f64,
    t2: f64,
    beta: f64,
    /// Inducing inputs, dimension-major: `zt[d * M + i] = Z[i, d]`.
    zt: Vec<f64>,
    /// `alpha_t[p * M + i] = alpha[i, p]`.
    alpha_t: Vec<f64>,
    /// Upper triangle of `(W + W^T) / 2` in the blocked layout of [`simd::pack_upper`].
    w_packed: Vec<f64>,
    prior: Vec3,
    m: usize,
    d: usize,
    /// Per-dimension input scale (ARD); `None`: all ones, the isotropic kernel.
    scale: Option<Vec<f64>>,
    /// Exponent of the fallback to the prior; 0: none.
    shrink: f64,
    /// The relative variance at which the fallback reaches the prior, in (0, 1].
    reach: f64,
    /// The power of `r / reach` in the gate (>= 1; 1: the gate falls from the start).
    knee: f64,
    /// Latent variance far from the data (floored), what `r` is relative to.
    far_var: f64,
}

impl SparseGp {
    /// A GP from its stored arrays (`to_arrays` of the reference). Every array must be finite
    /// and the hyper-parameters finite and strictly positive.
    pub fn new(
        params: [f64; 4],
        z: MatRef<'_, f64>,
        alpha: MatRef<'_, f64>,
        w: MatRef<'_, f64>,
        prior: &[f64],
    ) -> Result<Self, CoreError> {
        let [t0, t1, t2, beta] = params;
        if !params.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(CoreError::InvalidParameter { what: "GP hyper-parameters t0, t1, t2, beta must be finite and > 0" });
        }
        let (m, d) = (z.nrows(), z.ncols());
        if m == 0 || d == 0 {
            return Err(CoreError::InvalidParameter { what: "GP inducing inputs Z must be a non-empty (M, D) array" });
        }
        if alpha.nrows() != m {
            return Err(CoreError::ShapeMismatch { what: "rows of GP alpha", expected: m, got: alpha.nrows() });
        }
        if alpha.ncols() != OUTPUTS {
            return Err(CoreError::ShapeMismatch { what: "columns of GP alpha", expected: OUTPUTS, got: alpha.ncols() });
        }
        if w.nrows() != m || w.ncols() != m {
            return Err(CoreError::ShapeMismatch { what: "rows and columns of GP W", expected: m, got: if w.nrows() == m { w.ncols() } else { w.nrows() } });
        }
        if prior.len() != OUTPUTS {
            return Err(CoreError::ShapeMismatch { what: "length of GP prior", expected: OUTPUTS, got: prior.len() });
        }
        let finite = |a: MatRef<'_, f64>| (0..a.nrows()).all(|i| (0..a.ncols()).all(|j| a[(i, j)].is_finite()));
        if !(finite(z) && finite(alpha) && finite(w) && prior.iter().all(|v| v.is_finite())) {
            return Err(CoreError::InvalidParameter { what: "GP arrays must be finite" });
        }
        let dim_major = |a: MatRef<'_, f64>| (0..a.ncols()).flat_map(|j| (0..a.nrows()).map(move |i| a[(i, j)])).collect::<Vec<_>>();
        // The reference stores W symmetrised; averaging again is exact for it and makes any
        // other W the symmetric matrix with the same quadratic form.
        let w_packed = simd::pack_upper(m, |i, j| if i == j { w[(i, i)] } else { 0.5 * (w[(i, j)] + w[(j, i)]) });
        // The reference's sum(W) of the symmetrised matrix, in row-major order.
        let w_sum: f64 = (0..m).map(|i| (0..m).map(|j| if i == j { w[(i, i)] } else { 0.5 * (w[(i, j)] + w[(j, i)]) }).sum::<f64>()).sum();
        let far_var = ((t0 + t2) - t2 * t2 * w_sum).max(VARIANCE_FLOOR * (t0 + t2));
        Ok(Self { t0, t1, t2, beta, zt: dim_major(z), alpha_t: dim_major(alpha), w_packed, prior: [prior[0], prior[1], prior[2]], m, d, scale: None, shrink: 0.0, reach: 1.0, knee: 1.0, far_var })
    }

    /// This GP with the input scale `scale` (D values, finite and > 0; all ones is the
    /// isotropic kernel) and the fallback exponent `shrink` (>= 0; 0: none; infinite: the mean
    /// is the prior, since the latent variance is floored above 0 and so `1 - r < 1`).
    pub fn with_refinements(mut self, scale: Option<&[f64]>, shrink: f64) -> Result<Self, CoreError> {
        if let Some(sc) = scale {
            if sc.len() != self.d {
                return Err(CoreError::ShapeMismatch { what: "length of GP input_scale", expected: self.d, got: sc.len() });
            }
            if !sc.iter().all(|v| v.is_finite() && *v > 0.0) {
                return Err(CoreError::InvalidParameter { what: "GP input_scale must be finite and > 0" });
            }
            // Exactly 1 everywhere is the isotropic kernel: skip the scaling (same results).
            #[allow(clippy::float_cmp)]
            let identity = sc.iter().all(|&v| v == 1.0);
            self.scale = if identity { None } else { Some(sc.to_vec()) };
        }
        if shrink.is_nan() || shrink < 0.0 {
            return Err(CoreError::InvalidParameter { what: "GP shrink must be >= 0 (inf: the mean is the prior)" });
        }
        self.shrink = shrink;
        Ok(self)
    }

    /// This GP with the fallback's reach: the relative variance `r` at which the mean is the
    /// prior (in (0, 1]; 1, the default: only far from every training input).
    pub fn with_reach(mut self, reach: f64, knee: f64) -> Result<Self, CoreError> {
        if !(reach > 0.0 && reach <= 1.0) {
            return Err(CoreError::InvalidParameter { what: "GP reach must be in (0, 1]" });
        }
        if !(knee >= 1.0 && knee.is_finite()) {
            return Err(CoreError::InvalidParameter { what: "GP knee must be finite and >= 1" });
        }
        self.reach = reach;
        self.knee = knee;
        Ok(self)
    }

    /// Multiplies a gathered input by the input scale (nothing for the isotropic kernel).
    #[inline]
    pub fn scale_input(&self, x: &mut [f64]) {
        if let Some(sc) = &self.scale {
            for (v, s) in x.iter_mut().zip(sc) {
                *v *= s;
            }
        }
    }

    /// The fallback weight `max(0, 1 - (r / reach)^knee)^shrink` for a latent variance
    /// (floored), 1 without shrink.
    #[inline]
    #[allow(clippy::float_cmp)] // knee exactly 1: the plain ratio (the same bits as before knees)
    pub fn gate(&self, latent: f64) -> f64 {
        if self.shrink == 0.0 {
            return 1.0;
        }
        let r = (latent / self.far_var).clamp(0.0, 1.0);
        let x = r / self.reach;
        let x = if self.knee == 1.0 { x } else { x.powf(self.knee) };
        (1.0 - x).max(0.0).powf(self.shrink)
    }

    /// `r = latent / var_far` in [0, 1]: how far an input lies from the training data.
    #[inline]
    pub fn relative_variance(&self, latent: f64) -> f64 {
        (latent / self.far_var).clamp(0.0, 1.0)
    }

    /// The noise variance `1 / beta` (what `predict_into` adds with `include_noise`).
    #[inline]
    pub fn noise_variance(&self) -> f64 {
        1.0 / self.beta
    }

    /// Whether the mean falls back to the prior (shrink > 0).
    pub fn shrinks(&self) -> bool {
        self.shrink > 0.0
    }

    #[allow(clippy::float_cmp)] // exactly 1: no fallback at all, the mean unchanged
    fn gated(&self, mean: Vec3, g: f64) -> Vec3 {
        if g == 1.0 {
            return mean;
        }
        let p = self.prior;
        [p[0] + g * (mean[0] - p[0]), p[1] + g * (mean[1] - p[1]), p[2] + g * (mean[2] - p[2])]
    }

    /// The mean with the fallback applied, and its gate (the variance is computed only when the
    /// GP shrinks); `k` as for [`Self::mean_into`].
    pub fn gated_mean_into(&self, x: &[f64], k: &mut [f64]) -> (Vec3, f64) {
        let mean = self.mean_into(x, k);
        if !self.shrinks() {
            return (mean, 1.0);
        }
        let g = self.gate(self.latent(&k[..self.m]));
        (self.gated(mean, g), g)
    }

    fn latent(&self, k: &[f64]) -> f64 {
        let quad = simd::packed_quadratic_form(&self.w_packed, k);
        let prior_var = self.t0 + self.t2;
        (prior_var - quad).max(VARIANCE_FLOOR * prior_var)
    }

    pub fn n_inducing(&self) -> usize {
        self.m
    }

    pub fn input_dim(&self) -> usize {
        self.d
    }

    /// `[t0, t1, t2, beta]`.
    pub fn params(&self) -> [f64; 4] {
        [self.t0, self.t1, self.t2, self.beta]
    }

    /// `k = k(x, Z) = t0 exp(-t1/2 |x - z_m|^2) + t2` into `k` (M), and the mean
    /// `prior + k alpha` (without the fallback; `x` already scaled).
    ///
    /// The squared distance is summed in dimension order and the exponent is
    /// `(-0.5 t1) * d2`, as the reference's `kernel_matrix`.
    #[inline]
    pub fn mean_into(&self, x: &[f64], k: &mut [f64]) -> Vec3 {
        let m = self.m;
        let k = &mut k[..m];
        simd::kernel_row(&x[..self.d], &self.zt, -0.5 * self.t1, self.t0, self.t2, k);
        let dots = simd::dot3(k, &self.alpha_t);
        [self.prior[0] + dots[0], self.prior[1] + dots[1], self.prior[2] + dots[2]]
    }

    /// The mean without the fallback and the latent variance (floored) at one input `x`; `k` is
    /// scratch of length M. [`Self::gated_prediction`] of the two is [`Self::predict_into`]
    /// (the same bits), for this GP or any whose predictions follow from its raw ones
    /// ([`Self::can_gate_from`]).
    pub fn raw_predict_into(&self, x: &[f64], k: &mut [f64]) -> (Vec3, f64) {
        let mean = self.mean_into(x, k);
        (mean, self.latent(&k[..self.m]))
    }

    /// [`Self::raw_predict_into`] at four inputs at once (as [`Self::predict4_into`]).
    pub fn raw_predict4_into(&self, xs: [&[f64]; 4], k: &mut [f64]) -> [(Vec3, f64); 4] {
        let m = self.m;
        let (k01, k23) = k[..4 * m].split_at_mut(2 * m);
        let (k0, k1) = k01.split_at_mut(m);
        let (k2, k3) = k23.split_at_mut(m);
        let means = [self.mean_into(xs[0], k0), self.mean_into(xs[1], k1), self.mean_into(xs[2], k2), self.mean_into(xs[3], k3)];
        let quads = simd::packed_quadratic_form4(&self.w_packed, [k0, k1, k2, k3]);
        let prior_var = self.t0 + self.t2;
        let mut out = [([0.0; 3], 0.0); 4];
        for f in 0..4 {
            out[f] = (means[f], (prior_var - quads[f]).max(VARIANCE_FLOOR * prior_var));
        }
        out
    }

    /// The prediction of [`Self::predict_into`] from the raw mean and latent variance of
    /// [`Self::raw_predict_into`]: this GP's fallback applied, the noise added with `include_noise`.
    #[inline]
    pub fn gated_prediction(&self, (mean, latent): (Vec3, f64), include_noise: bool) -> (Vec3, f64) {
        (self.gated(mean, self.gate(latent)), if include_noise { latent + 1.0 / self.beta } else { latent })
    }

    /// Whether this GP's predictions follow from the raw ones of `base` ([`Self::raw_predict_into`]
    /// then [`Self::gated_prediction`], the same bits as its own): `base` but for the fallback
    /// (shrink, reach, knee), with the same hyper-parameters, inducing inputs, posterior and
    /// input scale, and the same prior unless this GP's fallback is complete (shrink infinite:
    /// its mean is its prior whatever the raw mean, as the pass-through's zeroed prior).
    #[allow(clippy::float_cmp)] // the same bits: one GP gated two ways
    pub fn can_gate_from(&self, base: &SparseGp) -> bool {
        std::ptr::eq(self, base)
            || ([self.t0, self.t1, self.t2, self.beta, self.far_var] == [base.t0, base.t1, base.t2, base.beta, base.far_var]
                && (self.m, self.d) == (base.m, base.d)
                && (self.prior == base.prior || self.shrink.is_infinite())
                && self.scale == base.scale
                && self.zt == base.zt
                && self.alpha_t == base.alpha_t
                && self.w_packed == base.w_packed)
    }

    /// Mean and variance at one input `x` (D); `k` is scratch of length M.
    /// The variance is the latent one, floored, plus the noise `1/beta` with `include_noise`.
    /// The mean falls back to the prior by [`Self::gate`].
    pub fn predict_into(&self, x: &[f64], k: &mut [f64], include_noise: bool) -> (Vec3, f64) {
        self.gated_prediction(self.raw_predict_into(x, k), include_noise)
    }

    /// [`Self::predict_into`] at four inputs at once, with the same bits for each: `W` is read
    /// once for the four variances. `k` is scratch of length 4 M.
    pub fn predict4_into(&self, xs: [&[f64]; 4], k: &mut [f64], include_noise: bool) -> [(Vec3, f64); 4] {
        self.raw_predict4_into(xs, k).map(|raw| self.gated_prediction(raw, include_noise))
    }

    /// `d mean / d x` (3 x D, row-major into `grad`) from `k` as left by [`Self::mean_into`]
    /// at the same (scaled) `x`, times `gate` (held constant), with respect to the unscaled
    /// input; `w` is scratch of length 3 M.
    pub fn mean_gradient_into(&self, x: &[f64], k: &[f64], gate: f64, w: &mut [f64], grad: &mut [f64]) {
        let (m, d) = (self.m, self.d);
        let c = -self.t1 * gate;
        // w_p[i] = -t1 alpha[i, p] t0 exp(...): the kernel row without its bias t2.
        simd::scaled_offsets(&self.alpha_t, &k[..m], c, self.t2, w);
        // Three dimensions (one input joint) per sweep over the inducing inputs.
        let w = &w[..OUTPUTS * m];
        let whole = d / 3 * 3;
        for d0 in (0..whole).step_by(3) {
            let sums = simd::weighted_diff_sum3x3(w, [x[d0], x[d0 + 1], x[d0 + 2]], &self.zt[d0 * m..(d0 + 3) * m]);
            for (q, sq) in sums.into_iter().enumerate() {
                for (p, v) in sq.into_iter().enumerate() {
                    grad[p * d + d0 + q] = v;
                }
            }
        }
        for (dd, &xd) in x[..d].iter().enumerate().skip(whole) {
            let sums = simd::weighted_diff_sum3(w, xd, &self.zt[dd * m..(dd + 1) * m]);
            for (p, v) in sums.into_iter().enumerate() {
                grad[p * d + dd] = v;
            }
        }
        if let Some(sc) = &self.scale {
            for row in grad[..OUTPUTS * d].chunks_exact_mut(d) {
                for (v, s) in row.iter_mut().zip(sc) {
                    *v *= s;
                }
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // the tests check exact equalities (fast paths that change nothing)
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use faer::Mat;

    fn random_gp(rng: &mut ChaCha8Rng, m: usize, d: usize) -> (SparseGp, Mat<f64>, Mat<f64>, Mat<f64>) {
        let z = Mat::from_fn(m, d, |_, _| rng.random_range(-1.0..1.0));
        let alpha = Mat::from_fn(m, 3, |_, _| rng.random_range(-0.5..0.5));
        let b = Mat::from_fn(m, m, |_, _| rng.random_range(-0.1..0.1));
        let w = Mat::from_fn(m, m, |i, j| (0..m).map(|k| b[(i, k)] * b[(j, k)]).sum::<f64>());
        let gp = SparseGp::new([0.8, 1.7, 0.05, 50.0], z.as_ref(), alpha.as_ref(), w.as_ref(), &[0.1, -0.2, 0.3]).unwrap();
        (gp, z, alpha, w)
    }

    #[test]
    fn predict_matches_direct_formulas() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        for &(m, d) in &[(1, 3), (7, 6), (24, 15), (64, 9)] {
            let (gp, z, alpha, w) = random_gp(&mut rng, m, d);
            let mut k = vec![0.0; m];
            for _ in 0..5 {
                let x: Vec<f64> = (0..d).map(|_| rng.random_range(-1.2..1.2)).collect();
                let kd: Vec<f64> = (0..m)
                    .map(|i| {
                        let d2: f64 = (0..d).map(|c| (x[c] - z[(i, c)]).powi(2)).sum();
                        0.8 * (-0.5 * 1.7 * d2).exp() + 0.05
                    })
                    .collect();
                let (mean, var) = gp.predict_into(&x, &mut k, true);
                for p in 0..3 {
                    let want = [0.1, -0.2, 0.3][p] + (0..m).map(|i| kd[i] * alpha[(i, p)]).sum::<f64>();
                    assert!((mean[p] - want).abs() < 1e-12 * (1.0 + want.abs()));
                }
                let quad: f64 = (0..m).map(|i| (0..m).map(|j| kd[i] * w[(i, j)] * kd[j]).sum::<f64>()).sum();
                let want = (0.85 - quad).max(1e-12 * 0.85) + 1.0 / 50.0;
                assert!((var - want).abs() < 1e-12 * want, "var {var} want {want}");
                let mut k4 = vec![0.0; 4 * m];
                let xs: Vec<Vec<f64>> = (0..4u8).map(|f| x.iter().map(|v| v + 0.1 * f64::from(f)).collect()).collect();
                let four = gp.predict4_into([&xs[0], &xs[1], &xs[2], &xs[3]], &mut k4, true);
                for f in 0..4 {
                    let one = gp.predict_into(&xs[f], &mut k, true);
                    assert_eq!(format!("{:?}", four[f]), format!("{one:?}"));
                    assert_eq!(four[f].1.to_bits(), one.1.to_bits());
                }
                let (_, latent) = gp.predict_into(&x, &mut k, false);
                assert!((var - latent - 0.02).abs() < 1e-15);
            }
        }
    }

    /// The gate `max(0, 1 - (r / reach)^knee)^shrink`: reach 1 and knee 1 are the plain
    /// `(1 - r)^shrink` (the same bits); beyond the reach the mean is the prior exactly.
    #[test]
    fn gate_reach_and_knee() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (gp, ..) = random_gp(&mut rng, 12, 6);
        let plain = gp.clone().with_refinements(None, 2.0).unwrap();
        let same = plain.clone().with_reach(1.0, 1.0).unwrap();
        let short = plain.clone().with_reach(0.4, 1.0).unwrap();
        let kneed = plain.clone().with_reach(0.4, 2.0).unwrap();
        for i in 0..=20 {
            let latent = plain.far_var * f64::from(i) / 20.0;
            let r = f64::from(i) / 20.0;
            assert_eq!(same.gate(latent).to_bits(), plain.gate(latent).to_bits());
            assert!((plain.gate(latent) - (1.0 - r).powi(2)).abs() < 1e-12);
            assert!((short.gate(latent) - (1.0 - r / 0.4).max(0.0).powi(2)).abs() < 1e-12);
            assert!((kneed.gate(latent) - (1.0 - (r / 0.4).powi(2)).max(0.0).powi(2)).abs() < 1e-12);
            assert!(kneed.gate(latent) >= short.gate(latent));
            if r > 0.41 {
                assert_eq!(short.gate(latent), 0.0);
            }
        }
        assert!(plain.clone().with_reach(0.0, 1.0).is_err());
        assert!(plain.clone().with_reach(1.5, 1.0).is_err());
        assert!(plain.with_reach(0.5, 0.5).is_err());
    }

    #[test]
    fn variance_floor_applies_before_noise() {
        // W = Kmm^-1-like huge values push the latent variance negative: the floor catches it.
        let z = Mat::from_fn(2, 3, |i, j| (i + j) as f64 * 0.1);
        let alpha = Mat::<f64>::zeros(2, 3);
        let w = Mat::from_fn(2, 2, |i, j| if i == j { 1e6 } else { 0.0 });
        let gp = SparseGp::new([1.0, 1.0, 0.5, 10.0], z.as_ref(), alpha.as_ref(), w.as_ref(), &[0.0; 3]).unwrap();
        let mut k = [0.0; 2];
        let (_, var) = gp.predict_into(&[0.0; 3], &mut k, true);
        assert!((var - (1e-12 * 1.5 + 0.1)).abs() < 1e-16);
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (gp, _, _, _) = random_gp(&mut rng, 20, 9);
        let mut e = vec![0.0; 20];
        let x: Vec<f64> = (0..9).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut grad = vec![0.0; 27];
        gp.mean_into(&x, &mut e);
        gp.mean_gradient_into(&x, &e, 1.0, &mut vec![0.0; 60], &mut grad);
        let h = 1e-6;
        for c in 0..9 {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[c] += h;
            xm[c] -= h;
            let (mp, mm) = (gp.mean_into(&xp, &mut e), gp.mean_into(&xm, &mut e));
            for p in 0..3 {
                let fd = (mp[p] - mm[p]) / (2.0 * h);
                assert!((grad[p * 9 + c] - fd).abs() < 1e-7, "grad {} fd {fd}", grad[p * 9 + c]);
            }
        }
    }

    #[test]
    fn input_scale_is_the_isotropic_kernel_on_scaled_inputs() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (gp, z, alpha, w) = random_gp(&mut rng, 12, 6);
        let sc = [0.5, 2.0, 1.0, 3.0, 0.25, 1.5];
        let scaled = gp.clone().with_refinements(Some(&sc), 0.0).unwrap();
        let (mut k1, mut k2) = (vec![0.0; 12], vec![0.0; 12]);
        let x: Vec<f64> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut xs = x.clone();
        scaled.scale_input(&mut xs);
        let plain = SparseGp::new([0.8, 1.7, 0.05, 50.0], z.as_ref(), alpha.as_ref(), w.as_ref(), &[0.1, -0.2, 0.3]).unwrap();
        let want: Vec<f64> = x.iter().zip(sc).map(|(a, b)| a * b).collect();
        assert_eq!(xs, want);
        assert_eq!(format!("{:?}", scaled.predict_into(&xs, &mut k1, true)), format!("{:?}", plain.predict_into(&want, &mut k2, true)));
        // the gradient is with respect to the unscaled input: finite differences through the scale
        let (mut e, mut grad) = (vec![0.0; 12], vec![0.0; 18]);
        scaled.mean_into(&xs, &mut e);
        scaled.mean_gradient_into(&xs, &e, 1.0, &mut vec![0.0; 36], &mut grad);
        let h = 1e-6;
        for c in 0..6 {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[c] += h;
            xm[c] -= h;
            scaled.scale_input(&mut xp);
            scaled.scale_input(&mut xm);
            let (mp, mm) = (scaled.mean_into(&xp, &mut e), scaled.mean_into(&xm, &mut e));
            for p in 0..3 {
                assert!((grad[p * 6 + c] - (mp[p] - mm[p]) / (2.0 * h)).abs() < 1e-6);
            }
        }
        assert!(gp.clone().with_refinements(Some(&[1.0; 5]), 0.0).is_err());
        assert!(gp.clone().with_refinements(Some(&[1.0, 1.0, 1.0, 1.0, 1.0, 0.0]), 0.0).is_err());
        assert!(gp.clone().with_refinements(None, -1.0).is_err());
        assert!(gp.clone().with_refinements(None, f64::NAN).is_err());
        let floor = gp.with_refinements(None, f64::INFINITY).unwrap();
        let (m, _) = floor.predict_into(&xs, &mut k1, false);
        assert_eq!(m, [0.1, -0.2, 0.3]);
    }

    #[test]
    fn the_fallback_reaches_the_prior_far_from_the_data() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (gp, _, _, _) = random_gp(&mut rng, 10, 3);
        let shrunk = gp.clone().with_refinements(None, 2.0).unwrap();
        let mut k = vec![0.0; 10];
        let far = [1e3, -1e3, 1e3];
        let (m, v) = shrunk.predict_into(&far, &mut k, false);
        assert_eq!(m, [0.1, -0.2, 0.3]);
        assert!((shrunk.relative_variance(v) - 1.0).abs() < 1e-12);
        let (m0, _) = gp.predict_into(&far, &mut k, false);
        assert!(m0 != m, "without the fallback the mean is prior + t2 sum(alpha)");
        // near the data the gate is (1 - r)^2 of the departure from the prior
        let x = [0.1, 0.2, -0.1];
        let (mp, vp) = gp.predict_into(&x, &mut k, false);
        let (ms, _) = shrunk.predict_into(&x, &mut k, false);
        let g = shrunk.gate(vp);
        assert!(g > 0.0 && g < 1.0);
        for p in 0..3 {
            let prior = [0.1, -0.2, 0.3][p];
            assert!((ms[p] - (prior + g * (mp[p] - prior))).abs() < 1e-14);
        }
        let (gm, gg) = shrunk.gated_mean_into(&x, &mut k);
        assert_eq!(gm, ms);
        assert_eq!(gg.to_bits(), g.to_bits());
    }

    #[test]
    fn rejects_bad_arrays() {
        let z = Mat::<f64>::zeros(4, 3);
        let a = Mat::<f64>::zeros(4, 3);
        let w = Mat::<f64>::zeros(4, 4);
        let ok = |p: [f64; 4]| SparseGp::new(p, z.as_ref(), a.as_ref(), w.as_ref(), &[0.0; 3]);
        assert!(ok([1.0, 1.0, 1.0, 1.0]).is_ok());
        assert!(ok([0.0, 1.0, 1.0, 1.0]).is_err());
        assert!(ok([1.0, f64::NAN, 1.0, 1.0]).is_err());
        let w3 = Mat::<f64>::zeros(3, 4);
        assert!(SparseGp::new([1.0; 4], z.as_ref(), a.as_ref(), w3.as_ref(), &[0.0; 3]).is_err());
        let a2 = Mat::<f64>::zeros(4, 2);
        assert!(SparseGp::new([1.0; 4], z.as_ref(), a2.as_ref(), w.as_ref(), &[0.0; 3]).is_err());
        assert!(SparseGp::new([1.0; 4], z.as_ref(), a.as_ref(), w.as_ref(), &[0.0; 2]).is_err());
        let mut bad = Mat::<f64>::zeros(4, 3);
        bad[(1, 1)] = f64::INFINITY;
        assert!(SparseGp::new([1.0; 4], bad.as_ref(), a.as_ref(), w.as_ref(), &[0.0; 3]).is_err());
    }
}
