//! The GP's inner loops, written so the compiler vectorises them (independent lanes, no
//! reassociation of a single sum), and compiled three times on x86-64: for the baseline, for
//! AVX2 + FMA and for AVX-512F + FMA, picked at run time (`is_x86_feature_detected!` caches its
//! answer: no allocation).
//!
//! Every path does the same operations lane for lane, with fused multiply-adds (`mul_add`,
//! correctly rounded in hardware and in the baseline's software fallback alike), so all three
//! give the same bits: the tests compare them. The parity with the NumPy reference is 1e-10
//! relative, not bitwise.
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
            if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX-512F and FMA (checked just above).
                return unsafe { avx512::$fast($($arg),*) };
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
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
    // Elementwise work, mostly the exponential's polynomial: 8 lanes where the CPU has them,
    // lane for lane the same operations (the same bits).
    dispatch!(kernel_row_impl, kernel_row_impl_body(x, zt, c, t0, t2, k));
}

/// `w[p m + i] = (c rows[p m + i]) (k[i] - t2)` for the three rows (`m = k.len()`): the mean
/// gradient's weights, elementwise.
pub fn scaled_offsets(rows: &[f64], k: &[f64], c: f64, t2: f64, w: &mut [f64]) {
    dispatch!(scaled_offsets_impl, scaled_offsets_impl_body(rows, k, c, t2, w));
}

/// [`dot`] of `k` with each of the three rows of `rows` (3 x `k.len()`) in one sweep over `k`:
/// each result has exactly the bits of its own [`dot`].
pub fn dot3(k: &[f64], rows: &[f64]) -> [f64; 3] {
    dispatch!(dot3_impl, dot3_body(k, rows))
}

/// `sum_i a_i b_i` with independent lanes.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    dispatch!(dot_impl, dot_body(a, b))
}

/// Length of [`pack_upper`]'s layout for an `m x m` matrix.
pub fn packed_len(m: usize) -> usize {
    (0..m).step_by(LANES).map(|b0| (m - b0).min(LANES) * (m - b0)).sum()
}

/// A symmetric `m x m` matrix (`w(i, j)`, read for `j >= i` only) in the layout of
/// [`packed_quadratic_form`]: the rows in blocks of [`LANES`], row `i` of the block starting at
/// `b0` stored from column `b0` to `m - 1`, as `0` left of the diagonal, `w(i, i)` on it and
/// `2 w(i, j)` right of it. Every row of a block starts on the same column, so a block's rows
/// are swept together (eight independent sums sharing each load of `k`); the zeros cost 5% of
/// the memory at M = 128. Doubling is exact, so the form has the bits of `sum_ij k_i w_ij k_j`
/// summed in this order.
pub fn pack_upper(m: usize, w: impl Fn(usize, usize) -> f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(packed_len(m));
    for b0 in (0..m).step_by(LANES) {
        for i in b0..(b0 + LANES).min(m) {
            out.extend((b0..m).map(|j| match j.cmp(&i) {
                std::cmp::Ordering::Less => 0.0,
                std::cmp::Ordering::Equal => w(i, i),
                std::cmp::Ordering::Greater => 2.0 * w(i, j),
            }));
        }
    }
    out
}

/// `k^T W k` for a symmetric `W` in [`pack_upper`]'s layout. Per row `i`, eight lane sums
/// `s_l = sum_t V[i, b0 + 8 t + l] k[b0 + 8 t + l]` (a partial last chunk padded with zeros);
/// per lane `acc_l = sum_i k_i s_l` over the rows in order; the result is [`reduce`] of the
/// lanes. Every path computes exactly these operations.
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

/// [`weighted_diff_sum3`] for three consecutive dimensions at once (`x` three values, `z` the
/// three dimensions' rows of `z.len() / 3` values): `out[q][p]` has exactly the bits of
/// `weighted_diff_sum(w_p, x[q], z_q)`. Nine independent sums per sweep instead of three.
pub fn weighted_diff_sum3x3(w: &[f64], x: [f64; 3], z: &[f64]) -> [[f64; 3]; 3] {
    dispatch!(weighted_diff_sum3x3_impl, weighted_diff_sum3x3_body(w, x, z))
}

/// `sum_i w_i (x - z_i)`: one entry of the mean gradient.
pub fn weighted_diff_sum(w: &[f64], x: f64, z: &[f64]) -> f64 {
    dispatch!(weighted_diff_sum_impl, weighted_diff_sum_body(w, x, z))
}


const LANES: usize = 8;

/// The sum of eight lanes `[lo, hi]` as a register does it with two halvings:
/// `s = lo + hi`, then `(s0 + s2) + (s1 + s3)`.
#[inline(always)]
fn reduce(lo: [f64; 4], hi: [f64; 4]) -> f64 {
    let s = [lo[0] + hi[0], lo[1] + hi[1], lo[2] + hi[2], lo[3] + hi[3]];
    (s[0] + s[2]) + (s[1] + s[3])
}

#[inline(always)]
fn reduce8(v: &[f64; LANES]) -> f64 {
    reduce([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6], v[7]])
}

/// Up to [`LANES`] values, zero-padded.
#[inline(always)]
fn pad(v: &[f64]) -> [f64; LANES] {
    let mut out = [0.0; LANES];
    out[..v.len()].copy_from_slice(v);
    out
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
    let r = (-kf).mul_add(LN2_LO, (-kf).mul_add(LN2_HI, xc));
    // exp(r) for |r| <= ln2/2: Taylor to r^13 (truncation below 1e-17 relative).
    let mut p: f64 = 1.0 / 6_227_020_800.0;
    p = p.mul_add(r, 1.0 / 479_001_600.0);
    p = p.mul_add(r, 1.0 / 39_916_800.0);
    p = p.mul_add(r, 1.0 / 3_628_800.0);
    p = p.mul_add(r, 1.0 / 362_880.0);
    p = p.mul_add(r, 1.0 / 40_320.0);
    p = p.mul_add(r, 1.0 / 5_040.0);
    p = p.mul_add(r, 1.0 / 720.0);
    p = p.mul_add(r, 1.0 / 120.0);
    p = p.mul_add(r, 1.0 / 24.0);
    p = p.mul_add(r, 1.0 / 6.0);
    p = p.mul_add(r, 0.5);
    p = p.mul_add(r, 1.0);
    p = p.mul_add(r, 1.0);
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
        pub fn scaled_offsets_impl_body(rows: &[f64], k: &[f64], c: f64, t2: f64, w: &mut [f64]) {
            let m = k.len();
            for (wp, rp) in w[..3 * m].chunks_exact_mut(m).zip(rows[..3 * m].chunks_exact(m)) {
                for ((wi, ri), ki) in wp.iter_mut().zip(rp).zip(k) {
                    *wi = (c * ri) * (ki - t2);
                }
            }
        }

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
                        *a = diff.mul_add(diff, *a);
                    }
                }
                k[o..o + BLOCK].copy_from_slice(&acc);
            }
            for (i, ki) in k.iter_mut().enumerate().skip(blocks * BLOCK) {
                let mut acc = 0.0;
                for (d, &xd) in x.iter().enumerate() {
                    let diff = xd - zt[d * m + i];
                    acc = diff.mul_add(diff, acc);
                }
                *ki = acc;
            }
            for v in k.iter_mut() {
                *v = t0.mul_add(super::exp_lane(c * *v), t2);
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
                lo[l] = x[l].mul_add(y[l], lo[l]);
                hi[l] = x[l + 4].mul_add(y[l + 4], hi[l]);
            }
        }
        super::reduce(lo, hi) + tail
    }

    #[inline(always)]
    pub fn dot3_body(k: &[f64], rows: &[f64]) -> [f64; 3] {
        let m = k.len();
        [0, 1, 2].map(|p| dot_body(k, &rows[p * m..(p + 1) * m]))
    }

    /// The eight lane sums of one stored row (`w`, from the block's first column) against
    /// `k` (from the same column), its partial last chunk padded with zeros.
    #[inline(always)]
    pub fn row_sums(w: &[f64], k: &[f64]) -> [f64; super::LANES] {
        let mut s = [0.0; super::LANES];
        let (cw, ck) = (w.chunks_exact(super::LANES), k.chunks_exact(super::LANES));
        let (rw, rk) = (cw.remainder(), ck.remainder());
        for (a, b) in cw.zip(ck) {
            for l in 0..super::LANES {
                s[l] = a[l].mul_add(b[l], s[l]);
            }
        }
        if !rw.is_empty() {
            let (a, b) = (super::pad(rw), super::pad(rk));
            for l in 0..super::LANES {
                s[l] = a[l].mul_add(b[l], s[l]);
            }
        }
        s
    }

    /// `acc_l += k_i s_l` for each row of the block starting at `b0` (row base offset `base`).
    #[inline(always)]
    pub fn block_rows(w: &[f64], base: usize, k: &[f64], b0: usize, rows: std::ops::Range<usize>, acc: &mut [f64; super::LANES]) {
        let n = k.len() - b0;
        for r in rows {
            let s = row_sums(&w[base + r * n..base + (r + 1) * n], &k[b0..]);
            for l in 0..super::LANES {
                acc[l] = k[b0 + r].mul_add(s[l], acc[l]);
            }
        }
    }

    #[inline(always)]
    pub fn packed_quadratic_form_body(w: &[f64], k: &[f64]) -> f64 {
        let m = k.len();
        let mut acc = [0.0; super::LANES];
        let mut base = 0;
        for b0 in (0..m).step_by(super::LANES) {
            let rows = (m - b0).min(super::LANES);
            block_rows(w, base, k, b0, 0..rows, &mut acc);
            base += rows * (m - b0);
        }
        super::reduce8(&acc)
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
    pub fn weighted_diff_sum3x3_body(w: &[f64], x: [f64; 3], z: &[f64]) -> [[f64; 3]; 3] {
        let m = z.len() / 3;
        [0, 1, 2].map(|q| weighted_diff_sum3_body(w, x[q], &z[q * m..(q + 1) * m]))
    }

    #[inline(always)]
    pub fn weighted_diff_sum_body(w: &[f64], x: f64, z: &[f64]) -> f64 {
        let (mut lo, mut hi) = ([0.0; 4], [0.0; 4]);
        let (cw, cz) = (w.chunks_exact(super::LANES), z.chunks_exact(super::LANES));
        let tail: f64 = cw.remainder().iter().zip(cz.remainder()).map(|(a, b)| a * (x - b)).sum();
        for (a, b) in cw.zip(cz) {
            for l in 0..4 {
                lo[l] = a[l].mul_add(x - b[l], lo[l]);
                hi[l] = a[l + 4].mul_add(x - b[l + 4], hi[l]);
            }
        }
        super::reduce(lo, hi) + tail
    }
}

/// The kernels compiled for AVX-512F + FMA; callers check the CPU first. One 8-lane register
/// holds exactly the lanes of the AVX2 code's `lo` and `hi` pair, and the same fused
/// multiply-adds run in each lane, so every result has the bits of the AVX2 and generic paths:
/// twice the lanes per instruction, the same sums.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::{__m512d, _mm512_castpd512_pd256, _mm512_extractf64x4_pd, _mm512_fmadd_pd, _mm512_loadu_pd, _mm512_set1_pd, _mm512_setzero_pd, _mm512_storeu_pd, _mm512_sub_pd};

    use super::LANES;

    kernel_row_body!();

    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn kernel_row_impl(x: &[f64], zt: &[f64], c: f64, t0: f64, t2: f64, k: &mut [f64]) {
        kernel_row_impl_body(x, zt, c, t0, t2, k);
    }

    /// [`super::reduce`] of one register's lanes, in registers (no round trip through memory).
    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    fn hsum(v: __m512d) -> f64 {
        super::avx2::hsum2(_mm512_castpd512_pd256(v), _mm512_extractf64x4_pd::<1>(v))
    }

    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn dot_impl(a: &[f64], b: &[f64]) -> f64 {
        let n = a.len().min(b.len());
        let chunks = n / LANES;
        let mut acc = _mm512_setzero_pd();
        for i in 0..chunks {
            // SAFETY: (i + 1) LANES <= n <= len of a and b.
            unsafe {
                let o = i * LANES;
                acc = _mm512_fmadd_pd(_mm512_loadu_pd(a.as_ptr().add(o)), _mm512_loadu_pd(b.as_ptr().add(o)), acc);
            }
        }
        let t = chunks * LANES;
        let tail: f64 = a[t..n].iter().zip(&b[t..n]).map(|(x, y)| x * y).sum();
        hsum(acc) + tail
    }

    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn scaled_offsets_impl(rows: &[f64], k: &[f64], c: f64, t2: f64, w: &mut [f64]) {
        scaled_offsets_impl_body(rows, k, c, t2, w);
    }

    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn dot3_impl(k: &[f64], rows: &[f64]) -> [f64; 3] {
        let n = k.len();
        let rows = &rows[..3 * n];
        let chunks = n / LANES;
        let mut acc = [_mm512_setzero_pd(); 3];
        for i in 0..chunks {
            let o = i * LANES;
            // SAFETY: o + 8 <= n; row p of `rows` is [p n..(p + 1) n] (length checked above).
            unsafe {
                let kv = _mm512_loadu_pd(k.as_ptr().add(o));
                for (p, a) in acc.iter_mut().enumerate() {
                    *a = _mm512_fmadd_pd(kv, _mm512_loadu_pd(rows.as_ptr().add(p * n + o)), *a);
                }
            }
        }
        let t = chunks * LANES;
        let mut out = [0.0; 3];
        for (p, o) in out.iter_mut().enumerate() {
            let tail: f64 = k[t..n].iter().zip(&rows[p * n + t..(p + 1) * n]).map(|(x, y)| x * y).sum();
            *o = hsum(acc[p]) + tail;
        }
        out
    }

    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn weighted_diff_sum_impl(w: &[f64], x: f64, z: &[f64]) -> f64 {
        let n = z.len();
        let w = &w[..n];
        let chunks = n / LANES;
        let xv = _mm512_set1_pd(x);
        let mut acc = _mm512_setzero_pd();
        for i in 0..chunks {
            // SAFETY: (i + 1) LANES <= n = len of w and z.
            unsafe {
                let o = i * LANES;
                let d = _mm512_sub_pd(xv, _mm512_loadu_pd(z.as_ptr().add(o)));
                acc = _mm512_fmadd_pd(_mm512_loadu_pd(w.as_ptr().add(o)), d, acc);
            }
        }
        let t = chunks * LANES;
        let tail: f64 = w[t..n].iter().zip(&z[t..n]).map(|(a, b)| a * (x - b)).sum();
        hsum(acc) + tail
    }

    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn weighted_diff_sum3x3_impl(w: &[f64], x: [f64; 3], z: &[f64]) -> [[f64; 3]; 3] {
        let n = z.len() / 3;
        let (w, z) = (&w[..3 * n], &z[..3 * n]);
        let chunks = n / LANES;
        let xv = x.map(|v| _mm512_set1_pd(v));
        let mut acc = [[_mm512_setzero_pd(); 3]; 3];
        for i in 0..chunks {
            let o = i * LANES;
            // SAFETY: o + 8 <= n; row q of z and row p of w are [q n..(q + 1) n] (lengths checked above).
            unsafe {
                let wv = [_mm512_loadu_pd(w.as_ptr().add(o)), _mm512_loadu_pd(w.as_ptr().add(n + o)), _mm512_loadu_pd(w.as_ptr().add(2 * n + o))];
                for (q, aq) in acc.iter_mut().enumerate() {
                    let d = _mm512_sub_pd(xv[q], _mm512_loadu_pd(z.as_ptr().add(q * n + o)));
                    for (a, wp) in aq.iter_mut().zip(&wv) {
                        *a = _mm512_fmadd_pd(*wp, d, *a);
                    }
                }
            }
        }
        let t = chunks * LANES;
        let mut out = [[0.0; 3]; 3];
        for (q, oq) in out.iter_mut().enumerate() {
            for (p, o) in oq.iter_mut().enumerate() {
                let tail: f64 = w[p * n + t..(p + 1) * n].iter().zip(&z[q * n + t..(q + 1) * n]).map(|(a, b)| a * (x[q] - b)).sum();
                *o = hsum(acc[q][p]) + tail;
            }
        }
        out
    }

    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn weighted_diff_sum3_impl(w: &[f64], x: f64, z: &[f64]) -> [f64; 3] {
        let n = z.len();
        let w = &w[..3 * n];
        let chunks = n / LANES;
        let xv = _mm512_set1_pd(x);
        let mut acc = [_mm512_setzero_pd(); 3];
        for i in 0..chunks {
            let o = i * LANES;
            // SAFETY: o + 8 <= n; row p of w is w[p n..(p + 1) n] (length checked above).
            unsafe {
                let d = _mm512_sub_pd(xv, _mm512_loadu_pd(z.as_ptr().add(o)));
                for (p, a) in acc.iter_mut().enumerate() {
                    *a = _mm512_fmadd_pd(_mm512_loadu_pd(w.as_ptr().add(p * n + o)), d, *a);
                }
            }
        }
        let t = chunks * LANES;
        let mut out = [0.0; 3];
        for (p, o) in out.iter_mut().enumerate() {
            let tail: f64 = w[p * n + t..(p + 1) * n].iter().zip(&z[t..n]).map(|(a, b)| a * (x - b)).sum();
            *o = hsum(acc[p]) + tail;
        }
        out
    }

    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    fn load8(v: &[f64; LANES]) -> __m512d {
        // SAFETY: eight f64.
        unsafe { _mm512_loadu_pd(v.as_ptr()) }
    }

    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    fn store8(v: __m512d) -> [f64; LANES] {
        let mut l = [0.0; LANES];
        // SAFETY: eight f64.
        unsafe { _mm512_storeu_pd(l.as_mut_ptr(), v) };
        l
    }

    /// The partial last chunk `[start, end)` of `v`, zero-padded.
    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    fn tail(v: &[f64], start: usize, end: usize) -> __m512d {
        load8(&super::pad(&v[start..end]))
    }

    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn packed_quadratic_form_impl(w: &[f64], k: &[f64]) -> f64 {
        let m = k.len();
        let w = &w[..super::packed_len(m)];
        let mut acc = _mm512_setzero_pd();
        let mut base = 0;
        for b0 in (0..m).step_by(LANES) {
            let n = m - b0;
            if n < LANES {
                let mut a = store8(acc);
                super::generic::block_rows(w, base, k, b0, 0..n, &mut a);
                acc = load8(&a);
                break;
            }
            // The block's eight rows at once: eight independent sums share each chunk of `k`.
            let full = n / LANES * LANES;
            let mut s = [_mm512_setzero_pd(); LANES];
            let wp = w[base..base + LANES * n].as_ptr();
            let kp = k[b0..].as_ptr();
            for o in (0..full).step_by(LANES) {
                // SAFETY: o + 8 <= full <= n: within row r of the block and within k[b0..].
                unsafe {
                    let kv = _mm512_loadu_pd(kp.add(o));
                    for (r, sr) in s.iter_mut().enumerate() {
                        *sr = _mm512_fmadd_pd(_mm512_loadu_pd(wp.add(r * n + o)), kv, *sr);
                    }
                }
            }
            if full < n {
                let kv = tail(k, b0 + full, m);
                for (r, sr) in s.iter_mut().enumerate() {
                    *sr = _mm512_fmadd_pd(tail(w, base + r * n + full, base + (r + 1) * n), kv, *sr);
                }
            }
            for (r, sr) in s.iter().enumerate() {
                acc = _mm512_fmadd_pd(_mm512_set1_pd(k[b0 + r]), *sr, acc);
            }
            base += LANES * n;
        }
        hsum(acc)
    }

    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn packed_quadratic_form4_impl(w: &[f64], ks: [&[f64]; 4]) -> [f64; 4] {
        let m = ks[0].len();
        let ks = ks.map(|k| &k[..m]);
        let w = &w[..super::packed_len(m)];
        let mut acc = [_mm512_setzero_pd(); 4];
        let mut base = 0;
        for b0 in (0..m).step_by(LANES) {
            let n = m - b0;
            if n < LANES {
                for (a, k) in acc.iter_mut().zip(&ks) {
                    let mut l = store8(*a);
                    super::generic::block_rows(w, base, k, b0, 0..n, &mut l);
                    *a = load8(&l);
                }
                break;
            }
            // Four rows by four frames per sweep (16 sums in registers), rows in order.
            let full = n / LANES * LANES;
            let kp = [ks[0][b0..].as_ptr(), ks[1][b0..].as_ptr(), ks[2][b0..].as_ptr(), ks[3][b0..].as_ptr()];
            for g in (0..LANES).step_by(4) {
                let mut s = [[_mm512_setzero_pd(); 4]; 4];
                let wp = w[base + g * n..base + (g + 4) * n].as_ptr();
                for o in (0..full).step_by(LANES) {
                    // SAFETY: o + 8 <= full <= n: within rows g..g + 4 of the block and each k[b0..].
                    unsafe {
                        let kv = [_mm512_loadu_pd(kp[0].add(o)), _mm512_loadu_pd(kp[1].add(o)), _mm512_loadu_pd(kp[2].add(o)), _mm512_loadu_pd(kp[3].add(o))];
                        for (r, sr) in s.iter_mut().enumerate() {
                            let wv = _mm512_loadu_pd(wp.add(r * n + o));
                            for (sf, kf) in sr.iter_mut().zip(&kv) {
                                *sf = _mm512_fmadd_pd(wv, *kf, *sf);
                            }
                        }
                    }
                }
                if full < n {
                    let kv = ks.map(|k| tail(k, b0 + full, m));
                    for (r, sr) in s.iter_mut().enumerate() {
                        let row = base + (g + r) * n;
                        let wv = tail(w, row + full, row + n);
                        for (sf, kf) in sr.iter_mut().zip(&kv) {
                            *sf = _mm512_fmadd_pd(wv, *kf, *sf);
                        }
                    }
                }
                for (r, sr) in s.iter().enumerate() {
                    for ((a, k), sf) in acc.iter_mut().zip(&ks).zip(sr) {
                        *a = _mm512_fmadd_pd(_mm512_set1_pd(k[b0 + g + r]), *sf, *a);
                    }
                }
            }
            base += LANES * n;
        }
        #[allow(clippy::redundant_closure)] // a target-feature fn is not an `FnMut`
        acc.map(|a| hsum(a))
    }
}

/// The same bodies compiled for AVX2 + FMA; callers check the CPU first.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::{
        __m256d, _mm256_add_pd, _mm256_castpd256_pd128, _mm256_extractf128_pd, _mm256_fmadd_pd, _mm256_loadu_pd, _mm256_set1_pd,
        _mm256_setzero_pd, _mm256_storeu_pd, _mm256_sub_pd, _mm_add_pd, _mm_add_sd, _mm_cvtsd_f64, _mm_unpackhi_pd,
    };

    /// [`super::reduce`] of the lanes `[lo, hi]`, in registers.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn hsum2(lo: __m256d, hi: __m256d) -> f64 {
        let s = _mm256_add_pd(lo, hi);
        let e = _mm_add_pd(_mm256_castpd256_pd128(s), _mm256_extractf128_pd::<1>(s));
        _mm_cvtsd_f64(_mm_add_sd(e, _mm_unpackhi_pd(e, e)))
    }

    kernel_row_body!();

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn kernel_row_impl(x: &[f64], zt: &[f64], c: f64, t0: f64, t2: f64, k: &mut [f64]) {
        kernel_row_impl_body(x, zt, c, t0, t2, k);
    }

    // The two reductions with explicit AVX intrinsics (the compiler pairs the lanes into
    // 128-bit halves otherwise), lane for lane the generic bodies' arithmetic: both paths give
    // the same bits.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn scaled_offsets_impl(rows: &[f64], k: &[f64], c: f64, t2: f64, w: &mut [f64]) {
        scaled_offsets_impl_body(rows, k, c, t2, w);
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot3_impl(k: &[f64], rows: &[f64]) -> [f64; 3] {
        let m = k.len();
        // SAFETY: this function runs only where AVX2 and FMA are available, as the callee needs.
        [0, 1, 2].map(|p| unsafe { dot_impl(k, &rows[p * m..(p + 1) * m]) })
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot_impl(a: &[f64], b: &[f64]) -> f64 {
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
            lo = _mm256_fmadd_pd(x0, y0, lo);
            hi = _mm256_fmadd_pd(x1, y1, hi);
        }
        let t = chunks * super::LANES;
        let tail: f64 = a[t..n].iter().zip(&b[t..n]).map(|(x, y)| x * y).sum();
        hsum2(lo, hi) + tail
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn weighted_diff_sum_impl(w: &[f64], x: f64, z: &[f64]) -> f64 {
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
            lo = _mm256_fmadd_pd(a0, _mm256_sub_pd(xv, b0), lo);
            hi = _mm256_fmadd_pd(a1, _mm256_sub_pd(xv, b1), hi);
        }
        let t = chunks * super::LANES;
        let tail: f64 = w[t..n].iter().zip(&z[t..n]).map(|(a, b)| a * (x - b)).sum();
        hsum2(lo, hi) + tail
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn weighted_diff_sum3x3_impl(w: &[f64], x: [f64; 3], z: &[f64]) -> [[f64; 3]; 3] {
        let m = z.len() / 3;
        // SAFETY: this function runs only where AVX2 is available, as the callee needs.
        [0, 1, 2].map(|q| unsafe { weighted_diff_sum3_impl(w, x[q], &z[q * m..(q + 1) * m]) })
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn weighted_diff_sum3_impl(w: &[f64], x: f64, z: &[f64]) -> [f64; 3] {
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
                    lo[p] = _mm256_fmadd_pd(_mm256_loadu_pd(wp), d0, lo[p]);
                    hi[p] = _mm256_fmadd_pd(_mm256_loadu_pd(wp.add(4)), d1, hi[p]);
                }
            }
        }
        let t = chunks * super::LANES;
        let mut out = [0.0; 3];
        for p in 0..3 {
            let tail: f64 = w[p * n + t..(p + 1) * n].iter().zip(&z[t..n]).map(|(a, b)| a * (x - b)).sum();
            out[p] = hsum2(lo[p], hi[p]) + tail;
        }
        out
    }

    /// Lanes `0..4` and `4..8` of chunk `[start, end)` of `v`, zero-padded when partial.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn chunk(v: &[f64], start: usize, end: usize) -> (__m256d, __m256d) {
        let p;
        let ptr = if end - start >= super::LANES {
            v[start..end].as_ptr()
        } else {
            p = super::pad(&v[start..end]);
            p.as_ptr()
        };
        // SAFETY: eight f64 from `ptr` (a full chunk of `v` or the padded copy).
        unsafe { (_mm256_loadu_pd(ptr), _mm256_loadu_pd(ptr.add(4))) }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn split(v: &[f64; super::LANES]) -> (__m256d, __m256d) {
        chunk(v, 0, super::LANES)
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn join(lo: __m256d, hi: __m256d) -> [f64; super::LANES] {
        let mut l = [0.0; super::LANES];
        // SAFETY: eight f64.
        unsafe {
            _mm256_storeu_pd(l.as_mut_ptr(), lo);
            _mm256_storeu_pd(l.as_mut_ptr().add(4), hi);
        }
        l
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn packed_quadratic_form_impl(w: &[f64], k: &[f64]) -> f64 {
        let m = k.len();
        let w = &w[..super::packed_len(m)];
        let (mut alo, mut ahi) = (_mm256_setzero_pd(), _mm256_setzero_pd());
        let mut base = 0;
        for b0 in (0..m).step_by(super::LANES) {
            let n = m - b0;
            if n < super::LANES {
                let mut a = join(alo, ahi);
                super::generic::block_rows(w, base, k, b0, 0..n, &mut a);
                (alo, ahi) = split(&a);
                break;
            }
            // Four rows at once (eight registers of sums), the block's two halves in order.
            for g in (0..super::LANES).step_by(4) {
                let mut s = [(_mm256_setzero_pd(), _mm256_setzero_pd()); 4];
                for o in (0..n).step_by(super::LANES) {
                    let e = (o + super::LANES).min(n);
                    let (klo, khi) = chunk(k, b0 + o, b0 + e);
                    for (r, (slo, shi)) in s.iter_mut().enumerate() {
                        let row = base + (g + r) * n;
                        let (wlo, whi) = chunk(w, row + o, row + e);
                        *slo = _mm256_fmadd_pd(wlo, klo, *slo);
                        *shi = _mm256_fmadd_pd(whi, khi, *shi);
                    }
                }
                for (r, (slo, shi)) in s.iter().enumerate() {
                    let kr = _mm256_set1_pd(k[b0 + g + r]);
                    alo = _mm256_fmadd_pd(kr, *slo, alo);
                    ahi = _mm256_fmadd_pd(kr, *shi, ahi);
                }
            }
            base += super::LANES * n;
        }
        hsum2(alo, ahi)
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn packed_quadratic_form4_impl(w: &[f64], ks: [&[f64]; 4]) -> [f64; 4] {
        let m = ks[0].len();
        let ks = ks.map(|k| &k[..m]);
        let w = &w[..super::packed_len(m)];
        let mut acc = [(_mm256_setzero_pd(), _mm256_setzero_pd()); 4];
        let mut base = 0;
        for b0 in (0..m).step_by(super::LANES) {
            let n = m - b0;
            if n < super::LANES {
                for ((alo, ahi), k) in acc.iter_mut().zip(&ks) {
                    let mut a = join(*alo, *ahi);
                    super::generic::block_rows(w, base, k, b0, 0..n, &mut a);
                    (*alo, *ahi) = split(&a);
                }
                break;
            }
            // Two rows by four frames per sweep, one half of the lanes at a time (eight sums,
            // four chunks of the frames' `k` and a chunk of `W` in the 16 registers): each `k`
            // load serves two rows, each `W` load four frames. Every (row, lane) sum runs over
            // the chunks in order and the rows enter `acc` in order, so the bits are those of
            // one frame at a time.
            let full = n / super::LANES * super::LANES;
            let kp = ks.map(|k| k[b0..].as_ptr());
            for g in (0..super::LANES).step_by(2) {
                let rows = [base + g * n, base + (g + 1) * n];
                let wp = w[rows[0]..rows[1] + n].as_ptr();
                let mut s = [[_mm256_setzero_pd(); 4]; 4]; // [row * 2 + half][frame]
                for half in 0..2 {
                    let h = 4 * half;
                    let mut t = [[_mm256_setzero_pd(); 4]; 2];
                    for o in (0..full).step_by(super::LANES) {
                        // SAFETY: o + h + 4 <= full <= n: within rows g, g + 1 of the block and each k[b0..].
                        unsafe {
                            let kv = kp.map(|p| _mm256_loadu_pd(p.add(o + h)));
                            for (r, tr) in t.iter_mut().enumerate() {
                                let wv = _mm256_loadu_pd(wp.add(r * n + o + h));
                                for (tf, kf) in tr.iter_mut().zip(&kv) {
                                    *tf = _mm256_fmadd_pd(wv, *kf, *tf);
                                }
                            }
                        }
                    }
                    if full < n {
                        let kv = ks.map(|k| {
                            let (lo, hi) = chunk(k, b0 + full, m);
                            if half == 0 { lo } else { hi }
                        });
                        for (r, tr) in t.iter_mut().enumerate() {
                            let (lo, hi) = chunk(w, rows[r] + full, rows[r] + n);
                            let wv = if half == 0 { lo } else { hi };
                            for (tf, kf) in tr.iter_mut().zip(&kv) {
                                *tf = _mm256_fmadd_pd(wv, *kf, *tf);
                            }
                        }
                    }
                    s[half] = t[0];
                    s[2 + half] = t[1];
                }
                for r in 0..2 {
                    for (f, ((alo, ahi), k)) in acc.iter_mut().zip(&ks).enumerate() {
                        let kr = _mm256_set1_pd(k[b0 + g + r]);
                        *alo = _mm256_fmadd_pd(kr, s[2 * r][f], *alo);
                        *ahi = _mm256_fmadd_pd(kr, s[2 * r + 1][f], *ahi);
                    }
                }
            }
            base += super::LANES * n;
        }
        acc.map(|(lo, hi)| hsum2(lo, hi))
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
        for m in [1usize, 7, 8, 9, 17, 64, 100, 129] {
            let a: Vec<f64> = (0..m).map(|i| (i as f64 * 0.731).sin()).collect();
            let b: Vec<f64> = (0..m).map(|i| (i as f64 * 1.37).cos()).collect();
            let packed = pack_upper(m, |i, j| ((i * m + j) as f64 * 0.113).sin());
            assert_eq!(packed.len(), packed_len(m));
            assert_eq!(dot(&a, &b).to_bits(), generic::dot_body(&a, &b).to_bits());
            let rows: Vec<f64> = (0..3 * m).map(|i| (i as f64 * 0.61).cos()).collect();
            let d3 = dot3(&a, &rows);
            for p in 0..3 {
                assert_eq!(d3[p].to_bits(), dot(&a, &rows[p * m..(p + 1) * m]).to_bits());
            }
            let (mut w1, mut w2) = (vec![0.0; 3 * m], vec![0.0; 3 * m]);
            scaled_offsets(&rows, &a, -1.7, 0.05, &mut w1);
            generic::scaled_offsets_impl_body(&rows, &a, -1.7, 0.05, &mut w2);
            assert!(w1.iter().zip(&w2).enumerate().all(|(i, (x, y))| x.to_bits() == y.to_bits() && x.to_bits() == ((-1.7 * rows[i]) * (a[i % m] - 0.05)).to_bits()));
            assert_eq!(weighted_diff_sum(&a, 0.2, &b).to_bits(), generic::weighted_diff_sum_body(&a, 0.2, &b).to_bits());
            assert_eq!(packed_quadratic_form(&packed, &a).to_bits(), generic::packed_quadratic_form_body(&packed, &a).to_bits());
            let ks: Vec<Vec<f64>> = (0..4).map(|f| (0..m).map(|i| ((i + 3 * f) as f64 * 0.41).cos()).collect()).collect();
            let q4 = packed_quadratic_form4(&packed, [&ks[0], &ks[1], &ks[2], &ks[3]]);
            for f in 0..4 {
                assert_eq!(q4[f].to_bits(), packed_quadratic_form(&packed, &ks[f]).to_bits());
            }
            let w3: Vec<f64> = (0..3 * m).map(|i| (i as f64 * 0.29).sin()).collect();
            let z3: Vec<f64> = (0..3 * m).map(|i| (i as f64 * 0.53).cos()).collect();
            let s33 = weighted_diff_sum3x3(&w3, [0.2, -0.4, 0.7], &z3);
            for (q, &xq) in [0.2, -0.4, 0.7].iter().enumerate() {
                let one = weighted_diff_sum3(&w3, xq, &z3[q * m..(q + 1) * m]);
                assert_eq!(s33[q].map(f64::to_bits), one.map(f64::to_bits));
            }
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

    /// The AVX2 bodies, called directly: on an AVX-512 machine the dispatch never picks them.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_path_gives_the_same_bits_as_the_generic_one() {
        if !(std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")) {
            return;
        }
        for m in [1usize, 5, 8, 9, 17, 64, 100, 129] {
            let a: Vec<f64> = (0..m).map(|i| (i as f64 * 0.731).sin()).collect();
            let b: Vec<f64> = (0..m).map(|i| (i as f64 * 1.37).cos()).collect();
            let packed = pack_upper(m, |i, j| ((i * m + j) as f64 * 0.113).sin());
            let ks: Vec<Vec<f64>> = (0..4).map(|f| (0..m).map(|i| ((i + 3 * f) as f64 * 0.41).cos()).collect()).collect();
            let w3: Vec<f64> = (0..3 * m).map(|i| (i as f64 * 0.29).sin()).collect();
            let zt: Vec<f64> = (0..3 * m).map(|i| (i as f64 * 0.17).sin()).collect();
            let (mut k1, mut k2) = (vec![0.0; m], vec![0.0; m]);
            // SAFETY: AVX2 is available (checked above).
            unsafe {
                assert_eq!(avx2::dot_impl(&a, &b).to_bits(), generic::dot_body(&a, &b).to_bits());
                assert_eq!(avx2::weighted_diff_sum_impl(&a, 0.2, &b).to_bits(), generic::weighted_diff_sum_body(&a, 0.2, &b).to_bits());
                assert_eq!(avx2::weighted_diff_sum3_impl(&w3, 0.2, &b).map(f64::to_bits), generic::weighted_diff_sum3_body(&w3, 0.2, &b).map(f64::to_bits));
                assert_eq!(avx2::packed_quadratic_form_impl(&packed, &a).to_bits(), generic::packed_quadratic_form_body(&packed, &a).to_bits());
                let q4 = avx2::packed_quadratic_form4_impl(&packed, [&ks[0], &ks[1], &ks[2], &ks[3]]);
                let g4 = generic::packed_quadratic_form4_body(&packed, [&ks[0], &ks[1], &ks[2], &ks[3]]);
                assert_eq!(q4.map(f64::to_bits), g4.map(f64::to_bits));
                avx2::kernel_row_impl(&[0.1, 0.2, -0.3], &zt, -1.3, 0.7, 0.01, &mut k1);
            }
            generic::kernel_row_impl_body(&[0.1, 0.2, -0.3], &zt, -1.3, 0.7, 0.01, &mut k2);
            assert!(k1.iter().zip(&k2).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }

    #[test]
    fn kernels_match_plain_loops() {
        let m = 37;
        let k: Vec<f64> = (0..m).map(|i| ((i * 7 % 11) as f64 - 5.0) * 0.1).collect();
        let full: Vec<f64> = (0..m * m).map(|ij| ((ij / m + ij % m) as f64 * 0.37).sin()).collect();
        let packed = pack_upper(m, |i, j| full[i * m + j]);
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
