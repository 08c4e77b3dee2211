//! Normalisation, as `kinect_recon.reference.normalize`: the body frame (root translation and
//! rotation about the vertical), camera <-> body-frame maps, retargeting to the reference
//! skeleton, and the subject's size against it.
//!
//! A body frame is a rotation `R` whose rows are the frame's axes in camera coordinates
//! (x: left hip -> right hip, horizontal, so a subject facing the sensor, right side at +x in
//! Kinect camera space, gets `R = I`; y: up; z = x cross y) and an origin `o` (the root, or the
//! midpoint of the hips when the root is not tracked): `local = R (p - o)`, `p = R^T local + o`.

use crate::skeleton::Skeleton;
use crate::vec3::{add, cross, dot, norm, scale, sub, Vec3, ZERO};

pub const CAMERA_UP: Vec3 = [0.0, 1.0, 0.0];
pub const NOT_TRACKED: u8 = 0;
pub const INFERRED: u8 = 1;
pub const TRACKED: u8 = 2;
/// m: a coordinate beyond this is a glitch; the joint counts as not tracked.
pub const MAX_COORD: f64 = 100.0;
/// m: a shorter bone sample is a glitch (joints collapsed onto one point) and is not kept.
pub const MIN_BONE: f64 = 0.005;
/// The user's size against the reference skeleton is clamped to this range.
pub const SCALE_RANGE: (f64, f64) = (0.25, 4.0);

/// Whether a joint's coordinates are finite and within [`MAX_COORD`].
pub fn usable(p: Vec3) -> bool {
    p.iter().all(|v| v.is_finite() && v.abs() <= MAX_COORD)
}

/// Hips (or shoulders) closer than this horizontally give no direction.
const MIN_ACROSS: f64 = 0.02;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyFrame {
    /// Rows: the frame's x, y (up) and z axes in camera coordinates.
    pub r: [Vec3; 3],
    pub origin: Vec3,
}

impl BodyFrame {
    /// Camera -> body frame.
    #[inline]
    pub fn to_local(&self, p: Vec3) -> Vec3 {
        let d = sub(p, self.origin);
        [dot(d, self.r[0]), dot(d, self.r[1]), dot(d, self.r[2])]
    }

    /// Body frame -> camera.
    #[inline]
    pub fn to_camera(&self, l: Vec3) -> Vec3 {
        let r = &self.r;
        let mut p = [0.0; 3];
        for (k, pk) in p.iter_mut().enumerate() {
            *pk = l[0] * r[0][k] + l[1] * r[1][k] + l[2] * r[2][k] + self.origin[k];
        }
        p
    }
}

fn unit(v: Vec3) -> (Vec3, f64) {
    let n = norm(v);
    if n > 1e-12 {
        ([v[0] / n, v[1] / n, v[2] / n], n)
    } else {
        (scale(0.0, v), n)
    }
}

/// The body frame of one posture, or None when neither the hips nor the shoulders give a
/// horizontal direction (a joint not tracked, or the pair closer than 2 cm horizontally), or
/// there is no origin: the root, or the midpoint of the hips when the root is not tracked.
pub fn body_frame(positions: &[Vec3], states: &[u8], skeleton: &Skeleton, up: Vec3) -> Option<BodyFrame> {
    let root = skeleton.root();
    let (hl, hr) = skeleton.hips();
    let origin = if states[root] != NOT_TRACKED {
        positions[root]
    } else if states[hl] != NOT_TRACKED && states[hr] != NOT_TRACKED {
        scale(0.5, add(positions[hl], positions[hr]))
    } else {
        return None;
    };
    for (left, right) in std::iter::once((hl, hr)).chain(skeleton.shoulders()) {
        if states[left] == NOT_TRACKED || states[right] == NOT_TRACKED {
            continue;
        }
        let across = sub(positions[right], positions[left]);
        let across = sub(across, scale(dot(across, up), up));
        let (x, n) = unit(across);
        // A NaN length (positions so large their difference overflowed) is no direction either.
        if n.is_nan() || n < MIN_ACROSS {
            continue;
        }
        let z = cross(x, up);
        return Some(BodyFrame { r: [x, up, z], origin });
    }
    None
}

/// The unit direction of each bone in the reference pose (the fallback of a zero-length bone).
pub fn reference_directions(skeleton: &Skeleton, ref_pose: &[Vec3]) -> Vec<Vec3> {
    (0..skeleton.n_joints())
        .map(|j| match skeleton.parent(j) {
            None => ZERO,
            Some(p) => {
                let d = sub(ref_pose[j], ref_pose[p]);
                let n = norm(d).max(1e-12);
                [d[0] / n, d[1] / n, d[2] / n]
            }
        })
        .collect()
}

/// Retarget a body-frame posture onto the reference skeleton: each bone keeps its direction
/// (the reference pose's where it has none) and takes its reference length; root at the origin.
pub fn retarget(local: &[Vec3], skeleton: &Skeleton, ref_lengths: &[f64], ref_dirs: &[Vec3], out: &mut [Vec3]) {
    for &j in skeleton.topological_order() {
        let Some(p) = skeleton.parent(j) else {
            out[j] = ZERO;
            continue;
        };
        let d = sub(local[j], local[p]);
        let n = norm(d);
        let u = if n > 1e-9 {
            let m = n.max(1e-12);
            [d[0] / m, d[1] / m, d[2] / m]
        } else {
            ref_dirs[j]
        };
        out[j] = add(out[p], scale(ref_lengths[j], u));
    }
}

/// The median of `values` (NumPy's: the mean of the two middle values for an even count),
/// reordering them. NaN sorts last, as in a total order; empty input gives NaN.
pub fn median_in_place(values: &mut [f64]) -> f64 {
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    values.sort_unstable_by(f64::total_cmp);
    median_of_sorted(values)
}

/// The median of an already sorted slice.
// `(a + b) / 2` on purpose, not `f64::midpoint`: it is what NumPy's median computes, and bone
// lengths are far from overflow.
#[allow(clippy::manual_midpoint)]
pub fn median_of_sorted(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0,
    }
}

/// The user's size against the reference: the median over bones of user / reference length,
/// over bones with a finite user length and a reference length above 1e-6; 1 if none.
/// `scratch` needs one slot per joint.
pub fn subject_scale(user_lengths: &[f64], ref_lengths: &[f64], scratch: &mut [f64]) -> f64 {
    let mut n = 0;
    for (&u, &r) in user_lengths.iter().zip(ref_lengths) {
        if u.is_finite() && r > 1e-6 {
            scratch[n] = u / r;
            n += 1;
        }
    }
    if n == 0 {
        return 1.0;
    }
    median_in_place(&mut scratch[..n]).clamp(SCALE_RANGE.0, SCALE_RANGE.1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub(crate) const BASE: [Vec3; 20] = [
        [0.0, 0.0, 0.0], [0.0, 0.25, 0.0], [0.0, 0.5, 0.0], [0.0, 0.68, 0.0],
        [-0.18, 0.45, 0.0], [-0.2, 0.18, 0.0], [-0.21, -0.06, 0.0], [-0.22, -0.14, 0.0],
        [0.18, 0.45, 0.0], [0.2, 0.18, 0.0], [0.21, -0.06, 0.0], [0.22, -0.14, 0.0],
        [-0.09, -0.05, 0.0], [-0.1, -0.48, 0.0], [-0.1, -0.9, 0.0], [-0.1, -0.95, -0.1],
        [0.09, -0.05, 0.0], [0.1, -0.48, 0.0], [0.1, -0.9, 0.0], [0.1, -0.95, -0.1],
    ];

    fn rot_y(deg: f64) -> [Vec3; 3] {
        let a = deg.to_radians();
        [[a.cos(), 0.0, a.sin()], [0.0, 1.0, 0.0], [-a.sin(), 0.0, a.cos()]]
    }

    fn apply(r: &[Vec3; 3], p: Vec3) -> Vec3 {
        [dot(r[0], p), dot(r[1], p), dot(r[2], p)]
    }

    #[test]
    fn body_frame_round_trip_removes_translation_and_yaw() {
        let sk = Skeleton::kinect_v1();
        let states = [TRACKED; 20];
        let f0 = body_frame(&BASE, &states, &sk, CAMERA_UP).unwrap();
        for (i, row) in f0.r.iter().enumerate() {
            for (k, &v) in row.iter().enumerate() {
                assert!((v - f64::from(u8::from(i == k))).abs() < 1e-12);
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20 {
            let rot = rot_y(rng.random_range(-180.0..180.0));
            let shift = [rng.random_range(-1.0..1.0), rng.random_range(0.0..1.5), rng.random_range(1.0..4.0)];
            let turned: Vec<Vec3> = BASE.iter().map(|&p| add(apply(&rot, p), shift)).collect();
            let f = body_frame(&turned, &states, &sk, CAMERA_UP).unwrap();
            for (j, &p) in turned.iter().enumerate() {
                let l = f.to_local(p);
                for k in 0..3 {
                    assert!((l[k] - BASE[j][k]).abs() < 1e-12, "local");
                }
                let back = f.to_camera(l);
                for k in 0..3 {
                    assert!((back[k] - p[k]).abs() < 1e-12, "round trip");
                }
            }
        }
    }

    #[test]
    fn body_frame_falls_back_to_shoulders_then_none() {
        let sk = Skeleton::kinect_v1();
        let mut states = [TRACKED; 20];
        states[12] = NOT_TRACKED;
        let f = body_frame(&BASE, &states, &sk, CAMERA_UP).unwrap();
        assert!((f.r[0][0] - 1.0).abs() < 1e-12);
        states[4] = NOT_TRACKED;
        assert!(body_frame(&BASE, &states, &sk, CAMERA_UP).is_none());
        // Without the root the origin is the midpoint of the hips; without those, no frame.
        let mut st = [TRACKED; 20];
        st[0] = NOT_TRACKED;
        let f = body_frame(&BASE, &st, &sk, CAMERA_UP).unwrap();
        let mid = scale(0.5, add(BASE[12], BASE[16]));
        assert!((0..3).all(|k| (f.origin[k] - mid[k]).abs() < 1e-15));
        st[16] = NOT_TRACKED;
        assert!(body_frame(&BASE, &st, &sk, CAMERA_UP).is_none());
    }

    #[test]
    fn retarget_sets_reference_lengths_and_keeps_directions() {
        let sk = Skeleton::kinect_v1();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let ref_len: Vec<f64> = (0..20).map(|j| sk.parent(j).map_or(0.0, |p| norm(sub(BASE[j], BASE[p])))).collect();
        let dirs = reference_directions(&sk, &BASE);
        let noisy: Vec<Vec3> =
            BASE.iter().map(|&p| add(scale(1.2, p), [rng.random_range(-0.01..0.01), rng.random_range(-0.01..0.01), 0.0])).collect();
        let mut out = vec![ZERO; 20];
        retarget(&noisy, &sk, &ref_len, &dirs, &mut out);
        assert!(out[0].iter().all(|&v| v == 0.0));
        for &(p, c) in sk.bones() {
            let d_out = sub(out[c], out[p]);
            let d_in = sub(noisy[c], noisy[p]);
            assert!((norm(d_out) - ref_len[c]).abs() < 1e-12);
            for k in 0..3 {
                assert!((d_out[k] / norm(d_out) - d_in[k] / norm(d_in)).abs() < 1e-12);
            }
        }
        // A zero-length bone takes the reference direction.
        let mut collapsed = noisy.clone();
        collapsed[7] = collapsed[6];
        retarget(&collapsed, &sk, &ref_len, &dirs, &mut out);
        let d = sub(out[7], out[6]);
        for k in 0..3 {
            assert!((d[k] - ref_len[7] * dirs[7][k]).abs() < 1e-15);
        }
    }

    #[test]
    fn median_and_scale() {
        assert!((median_in_place(&mut [3.0, 1.0, 2.0]) - 2.0).abs() < 1e-15);
        assert!((median_in_place(&mut [4.0, 1.0, 2.0, 3.0]) - 2.5).abs() < 1e-15);
        assert!(median_in_place(&mut []).is_nan());
        let mut scratch = [0.0; 4];
        let s = subject_scale(&[0.0, 1.1, f64::NAN, 2.4], &[0.0, 1.0, 1.0, 2.0], &mut scratch);
        assert!((s - 1.15).abs() < 1e-15);
        assert!((subject_scale(&[0.0, f64::NAN], &[0.0, 1.0], &mut scratch) - 1.0).abs() < 1e-15);
    }
}
