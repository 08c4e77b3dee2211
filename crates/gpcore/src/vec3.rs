//! Plain `[f64; 3]` geometry for per-joint work (faer is for the M x M algebra, not for 3-vectors).
//!
//! Sums are written out left to right, in the order NumPy's reference evaluates them, so the
//! two implementations round the same way wherever the order is NumPy's own choice.

pub type Vec3 = [f64; 3];
pub type Mat3 = [[f64; 3]; 3];

pub const ZERO: Vec3 = [0.0; 3];
pub const MAT3_ZERO: Mat3 = [[0.0; 3]; 3];

#[inline]
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline]
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub fn scale(s: f64, a: Vec3) -> Vec3 {
    [s * a[0], s * a[1], s * a[2]]
}

#[inline]
pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

#[inline]
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

#[inline]
pub fn is_finite(a: Vec3) -> bool {
    a.iter().all(|v| v.is_finite())
}

/// Joint `j` of a row-major `(J, 3)` slice.
#[inline]
pub fn load(s: &[f64], j: usize) -> Vec3 {
    [s[3 * j], s[3 * j + 1], s[3 * j + 2]]
}

/// Store `v` as joint `j` of a row-major `(J, 3)` slice.
#[inline]
pub fn store(s: &mut [f64], j: usize, v: Vec3) {
    s[3 * j..3 * j + 3].copy_from_slice(&v);
}
