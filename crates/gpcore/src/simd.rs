//! The GP's inner loops, written so the compiler vectorises them (independent lanes, no
//! reassociation of a single sum), and compiled twice on x86-64: for the baseline and for
//! AVX2, picked at run time (`is_x86_feature_detected!` caches its answer: no allocation).
//!
//! `#[inline(always)]` is deliberate throughout: a body must be inlined into its
//! `#[target_feature]` caller to be compiled for that feature set.
//!
//! The exponential is a branch-free Cody-Waite reduction with a degree-13 Taylor polynomial
//! (error about 1 ulp, like libm's and NumPy's own SIMD `exp`), so that it vectorises too.

#![allow(clippy::inline_always)]

macro_rules! dispatch {
    ($fast:ident, $plain:ident($($arg:expr),*)) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked just above).
                return unsafe { avx2::$fast($($arg),*) };
            }
        }
        generic::$plain($($arg),*)
    }};
}

/// `t0 * exp(c * |x - z_m|^2) + t2` into `k` for the inducing inputs stored dimension-major in
/// `zt` (`zt[d * m + i]`); the squared distance is summed over dimensions in order, from 0,
/// exactly as the reference's `squared_distances`.
pub fn kernel_row(x: &[f64], zt: &[f64], c: f64, t0: f64, t2: f64, k: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        // Elementwise work, mostly the exponential's polynomial: 8 lanes where the CPU has
        // them, lane for lane the same operations (the same bits).
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F (checked just above).
            unsafe { avx512::kernel_row_impl(x, zt, c, t0, t2, k) };
            return;
        }
    }
    dispatch!(kernel_row_impl, kernel_row_impl_body(x, zt, c, t0, t2, k));
}

/// `sum_i a_i b_i` with independent lanes.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    dispatch!(dot_impl, dot_body(a, b))
}

/// `k^T W k` for a symmetric `W` stored as its packed upper triangle, row by row
/// (`W[i][i..]` at offset `i m - i (i - 1) / 2`): half the memory traffic of the full matrix.
pub fn packed_quadratic_form(w: &[f64], k: &[f64]) -> f64 {
    dispatch!(packed_quadratic_form_impl, packed_quadratic_form_body(w, k))
}

/// [`packed_quadratic_form`] of four vectors in one sweep over `W` (read once for the four):
/// each result has exactly the bits of its own [`packed_quadratic_form`].
pub fn packed_quadratic_form4(w: &[f64], ks: [&[f64]; 4]) -> [f64; 4] {
    dispatch!(packed_quadratic_form4_impl, packed_quadratic_form4_body(w, ks))
}

/// [`weighted_diff_sum`] of the three rows of `w` (3 x `z.len()`, row-major) in one pass over
/// `z`: each result has exactly the bits of its own [`weighted_diff_sum`].
pub fn weighted_diff_sum3(w: &[f64], x: f64, z: &[f64]) -> [f64; 3] {
    dispatch!(weighted_diff_sum3_impl, weighted_diff_sum3_body(w, x, z))
}

/// `sum_i w_i (x - z_i)`: one entry of the mean gradient.
pub fn weighted_diff_sum(w: &[f64], x: f64, z: &[f64]) -> f64 {
    dispatch!(weighted_diff_sum_impl, weighted_diff_sum_body(w, x, z))
}


const LANES: usize = 8;

#[inline(always)]
fn reduce(lo: [f64; 4], hi: [f64; 4]) -> f64 {
    let s = [lo[0] + hi[0], lo[1] + hi[1], lo[2] + hi[2], lo[3] + hi[3]];
    (s[0] + s[1]) + (s[2] + s[3])
}

#[inline(always)]
fn exp_lane(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    const SHIFTER: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer
    // Below this the result is subnormal or zero; a kernel value that small is zero here.
    const MIN_ARG: f64 = -708.0;
    const MAX_ARG: f64 = 709.0;
    let xc = x.clamp(MIN_ARG, MAX_ARG);
    let t = xc * LOG2E + SHIFTER;
    let kf = t - SHIFTER;
    let r = (xc - kf * LN2_HI) - kf * LN2_LO;
    // exp(r) for |r| <= ln2/2: Taylor to r^13 (truncation below 1e-17 relative).
    let mut p = 1.0 / 6_227_020_800.0;
    p = p * r + 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // 2^k from the integer sitting in the low bits of `t`.
    #[allow(clippy::cast_possible_wrap)] // two's complement is the point: k may be negative
    let k = t.to_bits().wrapping_sub(SHIFTER.to_bits()) as i64;
    let scale = f64::from_bits(((k + 1023) as u64) << 52);
    let y = p * scale;
    if x < MIN_ARG {
        0.0
    } else if x > MAX_ARG {
        f64::INFINITY
    } else if x.is_nan() {
        x
    } else {
        y
    }
}

/// The kernel row is elementwise work (no reduction across lanes): the compiler vectorises its
/// body for whatever the module is compiled for, so one body serves both.
macro_rules! kernel_row_body {
    () => {
        #[inline(always)]
        pub fn kernel_row_impl_body(x: &[f64], zt: &[f64], c: f64, t0: f64, t2: f64, k: &mut [f64]) {
            // Blocks of inducing inputs with their squared distances held in registers across
            // the dimensions: each lane still sums `0 + diff_0^2 + diff_1^2 + ...` in order.
            const BLOCK: usize = 16;
            let m = k.len();
            let blocks = m / BLOCK;
            for bl in 0..blocks {
                let o = bl * BLOCK;
                let mut acc = [0.0f64; BLOCK];
                for (d, &xd) in x.iter().enumerate() {
                    let zd = &zt[d * m + o..d * m + o + BLOCK];
                    for (a, z) in acc.iter_mut().zip(zd) {
                        let diff = xd - z;
                        *a += diff * diff;
                    }
                }
                k[o..o + BLOCK].copy_from_slice(&acc);
            }
            for (i, ki) in k.iter_mut().enumerate().skip(blocks * BLOCK) {
                let mut acc = 0.0;
                for (d, &xd) in x.iter().enumerate() {
                    let diff = xd - zt[d * m + i];
                    acc += diff * diff;
                }
                *ki = acc;
            }
            for v in k.iter_mut() {
                *v = t0 * super::exp_lane(c * *v) + t2;
            }
        }

    };
}

mod generic {
    kernel_row_body!();

    #[inline(always)]
    pub fn dot_body(a: &[f64], b: &[f64]) -> f64 {
        // Two blocks of four lanes: the shape of two AVX registers.
        let (mut lo, mut hi) = ([0.0; 4], [0.0; 4]);
        let (ca, cb) = (a.chunks_exact(super::LANES), b.chunks_exact(super::LANES));
        let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
        for (x, y) in ca.zip(cb) {
            for l in 0..4 {
                lo[l] += x[l] * y[l];
                hi[l] += x[l + 4] * y[l + 4];
            }
        }
        super::reduce(lo, hi) + tail
    }

    #[inline(always)]
    pub fn packed_quadratic_form_body(w: &[f64], k: &[f64]) -> f64 {
        let m = k.len();
        let mut total = 0.0;
        let mut off = 0;
        for i in 0..m {
            let row = &w[off..off + (m - i)];
            let off_diag = dot_body(&row[1..], &k[i + 1..]);
            total += k[i] * (row[0] * k[i] + 2.0 * off_diag);
            off += m - i;
        }
        total
    }

    #[inline(always)]
    pub fn packed_quadratic_form4_body(w: &[f64], ks: [&[f64]; 4]) -> [f64; 4] {
        ks.map(|k| packed_quadratic_form_body(w, k))
    }

    #[inline(always)]
    pub fn weighted_diff_sum3_body(w: &[f64], x: f64, z: &[f64]) -> [f64; 3] {
        let m = z.len();
        [0, 1, 2].map(|p| weighted_diff_sum_body(&w[p * m..(p + 1) * m], x, z))
    }

    #[inline(always)]
    pub fn weighted_diff_sum_body(w: &[f64], x: f64, z: &[f64]) -> f64 {
        let (mut lo, mut hi) = ([0.0; 4], [0.0; 4]);
        let (cw, cz) = (w.chunks_exact(super::LANES), z.chunks_exact(super::LANES));
        let tail: f64 = cw.remainder().iter().zip(cz.remainder()).map(|(a, b)| a * (x - b)).sum();
        for (a, b) in cw.zip(cz) {
            for l in 0..4 {
                lo[l] += a[l] * (x - b[l]);
                hi[l] += a[l + 4] * (x - b[l + 4]);
            }
        }
        super::reduce(lo, hi) + tail
    }
}

/// The kernel row compiled for AVX-512F; callers check the CPU first.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    kernel_row_body!();

    #[target_feature(enable = "avx512f")]
    pub unsafe fn kernel_row_impl(x: &[f64], zt: &[f64], c: f64, t0: f64, t2: f64, k: &mut [f64]) {
        kernel_row_impl_body(x, zt, c, t0, t2, k);
    }
}

/// The same bodies compiled for AVX2; callers check the CPU first.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    kernel_row_body!();

    #[target_feature(enable = "avx2")]
    pub unsafe fn kernel_row_impl(x: &[f64], zt: &[f64], c: f64, t0: f64, t2: f64, k: &mut [f64]) {
        kernel_row_impl_body(x, zt, c, t0, t2, k);
    }

    // The two reductions with explicit AVX intrinsics (the compiler pairs the lanes into
    // 128-bit halves otherwise), lane for lane the generic bodies' arithmetic: both paths give
    // the same bits.
    #[target_feature(enable = "avx2")]
    pub unsafe fn dot_impl(a: &[f64], b: &[f64]) -> f64 {
        use std::arch::x86_64::{_mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_setzero_pd, _mm256_storeu_pd};
        let n = a.len().min(b.len());
        let chunks = n / super::LANES;
        let (mut lo, mut hi) = (_mm256_setzero_pd(), _mm256_setzero_pd());
        for i in 0..chunks {
            let o = i * super::LANES;
            // SAFETY: o + 8 <= n <= len of both slices; unaligned loads.
            let (x0, x1, y0, y1) = unsafe {
                (
                    _mm256_loadu_pd(a.as_ptr().add(o)),
                    _mm256_loadu_pd(a.as_ptr().add(o + 4)),
                    _mm256_loadu_pd(b.as_ptr().add(o)),
                    _mm256_loadu_pd(b.as_ptr().add(o + 4)),
                )
            };
            lo = _mm256_add_pd(lo, _mm256_mul_pd(x0, y0));
            hi = _mm256_add_pd(hi, _mm256_mul_pd(x1, y1));
        }
        let (mut l, mut h) = ([0.0; 4], [0.0; 4]);
        // SAFETY: four f64 each.
        unsafe {
            _mm256_storeu_pd(l.as_mut_ptr(), lo);
            _mm256_storeu_pd(h.as_mut_ptr(), hi);
        }
        let t = chunks * super::LANES;
        let tail: f64 = a[t..n].iter().zip(&b[t..n]).map(|(x, y)| x * y).sum();
        super::reduce(l, h) + tail
    }

    #[target_feature(enable = "avx2")]
    pub unsafe fn weighted_diff_sum_impl(w: &[f64], x: f64, z: &[f64]) -> f64 {
        use std::arch::x86_64::{_mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_set1_pd, _mm256_setzero_pd, _mm256_storeu_pd, _mm256_sub_pd};
        let n = w.len().min(z.len());
        let chunks = n / super::LANES;
        let xv = _mm256_set1_pd(x);
        let (mut lo, mut hi) = (_mm256_setzero_pd(), _mm256_setzero_pd());
        for i in 0..chunks {
            let o = i * super::LANES;
            // SAFETY: o + 8 <= n <= len of both slices; unaligned loads.
            let (a0, a1, b0, b1) = unsafe {
                (
                    _mm256_loadu_pd(w.as_ptr().add(o)),
                    _mm256_loadu_pd(w.as_ptr().add(o + 4)),
                    _mm256_loadu_pd(z.as_ptr().add(o)),
                    _mm256_loadu_pd(z.as_ptr().add(o + 4)),
                )
            };
            lo = _mm256_add_pd(lo, _mm256_mul_pd(a0, _mm256_sub_pd(xv, b0)));
            hi = _mm256_add_pd(hi, _mm256_mul_pd(a1, _mm256_sub_pd(xv, b1)));
        }
        let (mut l, mut h) = ([0.0; 4], [0.0; 4]);
        // SAFETY: four f64 each.
        unsafe {
            _mm256_storeu_pd(l.as_mut_ptr(), lo);
            _mm256_storeu_pd(h.as_mut_ptr(), hi);
        }
        let t = chunks * super::LANES;
        let tail: f64 = w[t..n].iter().zip(&z[t..n]).map(|(a, b)| a * (x - b)).sum();
        super::reduce(l, h) + tail
    }

    #[target_feature(enable = "avx2")]
    pub unsafe fn weighted_diff_sum3_impl(w: &[f64], x: f64, z: &[f64]) -> [f64; 3] {
        use std::arch::x86_64::{_mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_set1_pd, _mm256_setzero_pd, _mm256_storeu_pd, _mm256_sub_pd};
        let n = z.len();
        let w = &w[..3 * n];
        let chunks = n / super::LANES;
        let xv = _mm256_set1_pd(x);
        let mut lo = [_mm256_setzero_pd(); 3];
        let mut hi = [_mm256_setzero_pd(); 3];
        for i in 0..chunks {
            let o = i * super::LANES;
            // SAFETY: o + 8 <= n; row p of w is w[p n..(p + 1) n] (length checked above).
            unsafe {
                let d0 = _mm256_sub_pd(xv, _mm256_loadu_pd(z.as_ptr().add(o)));
                let d1 = _mm256_sub_pd(xv, _mm256_loadu_pd(z.as_ptr().add(o + 4)));
                for p in 0..3 {
                    let wp = w.as_ptr().add(p * n + o);
                    lo[p] = _mm256_add_pd(lo[p], _mm256_mul_pd(_mm256_loadu_pd(wp), d0));
                    hi[p] = _mm256_add_pd(hi[p], _mm256_mul_pd(_mm256_loadu_pd(wp.add(4)), d1));
                }
            }
        }
        let t = chunks * super::LANES;
        let mut out = [0.0; 3];
        for p in 0..3 {
            let (mut l, mut h) = ([0.0; 4], [0.0; 4]);
            // SAFETY: four f64 each.
            unsafe {
                _mm256_storeu_pd(l.as_mut_ptr(), lo[p]);
                _mm256_storeu_pd(h.as_mut_ptr(), hi[p]);
            }
            let tail: f64 = w[p * n + t..(p + 1) * n].iter().zip(&z[t..n]).map(|(a, b)| a * (x - b)).sum();
            out[p] = super::reduce(l, h) + tail;
        }
        out
    }

    #[target_feature(enable = "avx2")]
    pub unsafe fn packed_quadratic_form4_impl(w: &[f64], ks: [&[f64]; 4]) -> [f64; 4] {
        use std::arch::x86_64::{_mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_setzero_pd, _mm256_storeu_pd};
        let m = ks[0].len();
        let ks = ks.map(|k| &k[..m]);
        let w = &w[..m * (m + 1) / 2];
        let mut total = [0.0; 4];
        let mut off = 0;
        for i in 0..m {
            let n = m - i - 1;
            let row = &w[off + 1..off + 1 + n];
            let chunks = n / super::LANES;
            let mut lo = [_mm256_setzero_pd(); 4];
            let mut hi = [_mm256_setzero_pd(); 4];
            for c in 0..chunks {
                let o = c * super::LANES;
                // SAFETY: o + 8 <= n = len of `row` and of every `ks[f][i + 1..]`.
                unsafe {
                    let w0 = _mm256_loadu_pd(row.as_ptr().add(o));
                    let w1 = _mm256_loadu_pd(row.as_ptr().add(o + 4));
                    for f in 0..4 {
                        let kf = ks[f].as_ptr().add(i + 1 + o);
                        lo[f] = _mm256_add_pd(lo[f], _mm256_mul_pd(w0, _mm256_loadu_pd(kf)));
                        hi[f] = _mm256_add_pd(hi[f], _mm256_mul_pd(w1, _mm256_loadu_pd(kf.add(4))));
                    }
                }
            }
            let t = chunks * super::LANES;
            for f in 0..4 {
                let (mut l, mut h) = ([0.0; 4], [0.0; 4]);
                // SAFETY: four f64 each.
                unsafe {
                    _mm256_storeu_pd(l.as_mut_ptr(), lo[f]);
                    _mm256_storeu_pd(h.as_mut_ptr(), hi[f]);
                }
                let k = ks[f];
                let tail: f64 = row[t..n].iter().zip(&k[i + 1 + t..m]).map(|(x, y)| x * y).sum();
                let off_diag = super::reduce(l, h) + tail;
                total[f] += k[i] * (w[off] * k[i] + 2.0 * off_diag);
            }
            off += m - i;
        }
        total
    }

    #[target_feature(enable = "avx2")]
    pub unsafe fn packed_quadratic_form_impl(w: &[f64], k: &[f64]) -> f64 {
        let m = k.len();
        let mut total = 0.0;
        let mut off = 0;
        for i in 0..m {
            let row = &w[off..off + (m - i)];
            // SAFETY: this function runs only where AVX2 is available, as `dot_impl` needs.
            let off_diag = unsafe { dot_impl(&row[1..], &k[i + 1..]) };
            total += k[i] * (row[0] * k[i] + 2.0 * off_diag);
            off += m - i;
        }
        total
    }
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_within_two_ulp_of_libm() {
        let mut worst = 0.0f64;
        let mut x = -700.0;
        while x < 700.0 {
            let (a, b) = (exp_lane(x), x.exp());
            worst = worst.max(((a - b) / b).abs());
            x += 0.012_345;
        }
        assert!(worst < 4.5e-16, "worst relative error {worst}");
        assert_eq!(exp_lane(0.0).to_bits(), 1.0f64.to_bits());
        assert_eq!(exp_lane(-800.0).to_bits(), 0);
        assert_eq!(exp_lane(f64::NEG_INFINITY).to_bits(), 0);
        assert!(exp_lane(f64::NAN).is_nan());
    }

    #[test]
    fn generic_and_dispatched_paths_give_the_same_bits() {
        for m in [1usize, 7, 8, 9, 64, 129] {
            let a: Vec<f64> = (0..m).map(|i| (i as f64 * 0.731).sin()).collect();
            let b: Vec<f64> = (0..m).map(|i| (i as f64 * 1.37).cos()).collect();
            let packed: Vec<f64> = (0..m * (m + 1) / 2).map(|i| (i as f64 * 0.113).sin()).collect();
            assert_eq!(dot(&a, &b).to_bits(), generic::dot_body(&a, &b).to_bits());
            assert_eq!(weighted_diff_sum(&a, 0.2, &b).to_bits(), generic::weighted_diff_sum_body(&a, 0.2, &b).to_bits());
            assert_eq!(packed_quadratic_form(&packed, &a).to_bits(), generic::packed_quadratic_form_body(&packed, &a).to_bits());
            let ks: Vec<Vec<f64>> = (0..4).map(|f| (0..m).map(|i| ((i + 3 * f) as f64 * 0.41).cos()).collect()).collect();
            let q4 = packed_quadratic_form4(&packed, [&ks[0], &ks[1], &ks[2], &ks[3]]);
            for f in 0..4 {
                assert_eq!(q4[f].to_bits(), packed_quadratic_form(&packed, &ks[f]).to_bits());
            }
            let w3: Vec<f64> = (0..3 * m).map(|i| (i as f64 * 0.29).sin()).collect();
            let s3 = weighted_diff_sum3(&w3, 0.2, &b);
            for p in 0..3 {
                assert_eq!(s3[p].to_bits(), weighted_diff_sum(&w3[p * m..(p + 1) * m], 0.2, &b).to_bits());
            }
            let zt: Vec<f64> = (0..3 * m).map(|i| (i as f64 * 0.17).sin()).collect();
            let (mut k1, mut k2) = (vec![0.0; m], vec![0.0; m]);
            kernel_row(&[0.1, 0.2, -0.3], &zt, -1.3, 0.7, 0.01, &mut k1);
            generic::kernel_row_impl_body(&[0.1, 0.2, -0.3], &zt, -1.3, 0.7, 0.01, &mut k2);
            assert!(k1.iter().zip(&k2).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }

    #[test]
    fn kernels_match_plain_loops() {
        let m = 37;
        let k: Vec<f64> = (0..m).map(|i| ((i * 7 % 11) as f64 - 5.0) * 0.1).collect();
        let full: Vec<f64> = (0..m * m).map(|ij| ((ij / m + ij % m) as f64 * 0.37).sin()).collect();
        let mut packed = Vec::new();
        for i in 0..m {
            packed.extend_from_slice(&full[i * m + i..(i + 1) * m]);
        }
        let want: f64 = (0..m).map(|i| (0..m).map(|j| k[i] * full[i * m + j] * k[j]).sum::<f64>()).sum();
        assert!((packed_quadratic_form(&packed, &k) - want).abs() < 1e-12);
        let want: f64 = k.iter().zip(&full).map(|(a, b)| a * b).sum();
        assert!((dot(&k, &full[..m]) - want).abs() < 1e-13);
        let want: f64 = k.iter().zip(&full).map(|(a, b)| a * (0.3 - b)).sum();
        assert!((weighted_diff_sum(&k, 0.3, &full[..m]) - want).abs() < 1e-13);
        let (x, zt) = ([0.1, -0.2], vec![0.0; 2 * m]);
        let mut e = vec![0.0; m];
        kernel_row(&x, &zt, -0.5, 2.0, 0.25, &mut e);
        assert!(e.iter().all(|&v| (v - 2.0 * (-0.5f64 * 0.05).exp() - 0.25).abs() < 1e-15));
    }
}
