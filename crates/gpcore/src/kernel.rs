//! The paper's covariance function `k(a,b) = t0 * exp(-t1/2 * |a-b|^2) + t2` (an RBF plus a bias;
//! the noise term `beta^-1 * delta_ab` is added by the GP, not here, since it only touches the
//! training diagonal).

use faer::{MatMut, MatRef};

use crate::CoreError;

/// Kernel hyper-parameters: `t0` signal variance, `t1` inverse squared length scale, `t2` bias.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KernelParams {
    pub t0: f64,
    pub t1: f64,
    pub t2: f64,
}

impl KernelParams {
    pub fn new(t0: f64, t1: f64, t2: f64) -> Result<Self, CoreError> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !ok(t0) {
            return Err(CoreError::InvalidParameter { what: "t0 must be finite and >= 0" });
        }
        if !ok(t1) {
            return Err(CoreError::InvalidParameter { what: "t1 must be finite and >= 0" });
        }
        if !ok(t2) {
            return Err(CoreError::InvalidParameter { what: "t2 must be finite and >= 0" });
        }
        Ok(Self { t0, t1, t2 })
    }

    /// `k(a, b)` for two points given as slices of equal length.
    #[inline]
    pub fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        let d2: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
        self.t0 * (-0.5 * self.t1 * d2).exp() + self.t2
    }
}

/// Fill `out` (`n x m`) with `k(a_i, b_j)` for the rows of `a` (`n x d`) and `b` (`m x d`).
pub fn kernel_matrix(
    params: &KernelParams,
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    mut out: MatMut<'_, f64>,
) -> Result<(), CoreError> {
    if a.ncols() != b.ncols() {
        return Err(CoreError::ShapeMismatch { what: "input dimension of b", expected: a.ncols(), got: b.ncols() });
    }
    if out.nrows() != a.nrows() {
        return Err(CoreError::ShapeMismatch { what: "rows of out", expected: a.nrows(), got: out.nrows() });
    }
    if out.ncols() != b.nrows() {
        return Err(CoreError::ShapeMismatch { what: "columns of out", expected: b.nrows(), got: out.ncols() });
    }
    let d = a.ncols();
    for i in 0..a.nrows() {
        for j in 0..b.nrows() {
            let mut d2 = 0.0;
            for k in 0..d {
                let diff = a[(i, k)] - b[(j, k)];
                d2 += diff * diff;
            }
            out[(i, j)] = params.t0 * (-0.5 * params.t1 * d2).exp() + params.t2;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn matches_hand_computed_values() {
        let p = KernelParams::new(2.0, 0.5, 0.1).unwrap();
        // |a-b|^2 = 1 + 4 = 5 -> 2*exp(-1.25) + 0.1
        let v = p.eval(&[0.0, 0.0], &[1.0, 2.0]);
        assert!((v - (2.0 * (-1.25f64).exp() + 0.1)).abs() < 1e-15);
        assert!((p.eval(&[3.0, 4.0], &[3.0, 4.0]) - 2.1).abs() < 1e-15);
    }

    #[test]
    fn matrix_is_symmetric_and_matches_eval() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let a = Mat::from_fn(9, 4, |_, _| rng.random_range(-1.0..1.0));
        let p = KernelParams::new(1.3, 2.0, 0.2).unwrap();
        let mut k = Mat::zeros(9, 9);
        kernel_matrix(&p, a.as_ref(), a.as_ref(), k.as_mut()).unwrap();
        for i in 0..9 {
            for j in 0..9 {
                assert!((k[(i, j)] - k[(j, i)]).abs() < 1e-15);
                let ai: Vec<f64> = (0..4).map(|c| a[(i, c)]).collect();
                let aj: Vec<f64> = (0..4).map(|c| a[(j, c)]).collect();
                assert!((k[(i, j)] - p.eval(&ai, &aj)).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn rejects_bad_shapes_and_parameters() {
        let p = KernelParams::new(1.0, 1.0, 0.0).unwrap();
        let a = Mat::<f64>::zeros(3, 2);
        let b = Mat::<f64>::zeros(4, 3);
        let mut out = Mat::<f64>::zeros(3, 4);
        assert!(matches!(
            kernel_matrix(&p, a.as_ref(), b.as_ref(), out.as_mut()),
            Err(CoreError::ShapeMismatch { .. })
        ));
        assert!(KernelParams::new(f64::NAN, 1.0, 0.0).is_err());
        assert!(KernelParams::new(1.0, -1.0, 0.0).is_err());
    }
}
