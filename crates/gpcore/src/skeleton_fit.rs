//! A constant-bone skeleton fitted to reconstructed joint positions: the user's rest skeleton
//! (bone offsets, estimated once from the first frames or given) and, per frame, the rotation
//! of every joint, so that forward kinematics reproduces the fitted positions exactly and bone
//! lengths never change. The NumPy reference is `kinect_recon.reference.skeleton_fit`.
//!
//! **Rest skeleton.** Every joint with children carries a rigid set of child offsets in its own
//! frame (rest pose: every rotation the identity). A joint with several children (the pelvis,
//! the shoulder girdle, a Kinect v2 wrist) is a rigid cluster; its data frame at a frame is
//! `frame(a, b)` with `a` the offset of its first child (index order) and `b` the offset of its
//! last child minus that of its second (its second child's where it has two): the y axis along
//! `a`, x along the part of `b` orthogonal to it, z = x × y. Its rest child offsets are the
//! component-wise medians, over the calibration frames, of the child offsets expressed in that
//! frame. A joint with one child gets the median bone length along the median direction of the
//! bone in the root's data frame (the identity where the root has one child). So the rest pose is
//! the user upright, limbs as they typically were during calibration.
//!
//! **Calibration.** Until `calib_frames` frames have been seen, the rest skeleton is re-estimated
//! from the frames so far at the 1st, 2nd, 4th, 8th, ... frame and at the `calib_frames`-th (the
//! output's bone lengths move at those frames only, each time towards the median of twice the
//! frames: a handful of steps, not a wobble every frame).
//! With [`SkeletonFit::set_refine_frames`] it is then *refined while the user is tracked*: frames
//! that [`SkeletonFit::step_observed`] marks tracked keep being collected, up to `refine_frames`,
//! and the rest skeleton is re-estimated from all of them when their count reaches
//! `calib_frames * 2^k` and `refine_frames` (a handful of small, rarer and rarer updates, each
//! from twice the frames of the last); then it is frozen until [`SkeletonFit::reset`]. Frames
//! not marked tracked (the sensor lost joints) are fitted but not collected, except the very
//! first frame, so that there is always a skeleton. Without refinement (`refine_frames` =
//! `calib_frames`, the default) it is frozen after the first window. [`SkeletonFit::calibrate`]
//! estimates it from given frames up front (the offline path: constant from the first frame),
//! and [`SkeletonFit::set_offsets`] takes a known skeleton.
//!
//! **Per-frame fit.** World rotations `G_j` (independent per joint; a child's position is
//! `p_j + G_j o_c`), warm-started at the previous frame's. A follow-the-leader pass top-down
//! (each joint's children aimed at their targets from the fitted parent), then `sweeps` exact
//! block-coordinate-descent sweeps of `sum_k w_k |p̂_k - p_k|^2` (joint weights, 1 unless
//! [`SkeletonFit::set_weights`]): the root translation (weighted mean residual), then each joint's rotation with its subtrees moving rigidly, in closed form:
//! for one child the minimal rotation aiming the bone at the mean target of its subtree (the
//! twist is kept from the previous frame), for a cluster Horn's quaternion (the top eigenvector
//! of a symmetric 4x4, by QCP).
//!
//! **Knee limit** ([`SkeletonFit::set_knee_limit`]): a knee bends one way. Its shin may point
//! ahead of the thigh line by at most `margin`: with `u` the fitted thigh direction and `x` the
//! body's left-to-right axis (the root cluster's x, from its fitted rotation), the hinge axis is
//! `n = x ⟂ u` and "ahead of the thigh" is `g = n × u` (forward for a hanging thigh, up for a
//! thigh raised forward); the shin's aim `d` is kept to `d · g <= sin(margin)`, by moving it to
//! the nearest direction on that cap (exact for the aim step). Elbows get no limit: which way an
//! elbow bends depends on the upper arm's twist, which positions do not show.
//! Allocation-free after construction.

use crate::vec3::{add, cross, dot, load, norm, scale, store, sub, Mat3, Vec3, ZERO};
use crate::{CoreError, Skeleton};

const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
/// Shorter than this (metres), a vector has no direction.
const TINY: f64 = 1e-12;
/// Weight, relative to a cluster's targets, of staying at its current rotation.
const PROXIMAL: f64 = 1e-4;

#[derive(Debug, Clone)]
pub struct SkeletonFit {
    n: usize,
    parents: Vec<Option<usize>>,
    root: usize,
    /// Preorder (parents first, a subtree contiguous): `order[first[j]..first[j] + size[j]]`.
    order: Vec<usize>,
    first: Vec<usize>,
    size: Vec<usize>,
    /// Children of each joint in index order, flattened: `kids[kid_start[j]..kid_start[j + 1]]`.
    kids: Vec<usize>,
    kid_start: Vec<usize>,
    calib_frames: usize,
    /// Capacity of the collection buffer: the tracked frames the refinement may use (>= `calib_frames`).
    refine_frames: usize,
    sweeps: usize,
    /// Rest offset of each joint from its parent (J, 3), in the parent's rest frame; root zero.
    rest: Vec<f64>,
    calibrated: bool,
    /// No more frames are collected (buffer full, calibrated or given).
    frozen: bool,
    buf: Vec<f64>,
    n_buf: usize,
    scratch: Vec<f64>,
    rot: Vec<Mat3>,
    has_prev: bool,
    fitted: Vec<f64>,
    resid: Vec<f64>,
    targets: Vec<(Vec3, f64)>,
    /// Weight of each joint's squared error (1 by default).
    weights: Vec<f64>,
    /// Summed weights of each joint's subtree.
    sub_weight: Vec<f64>,
    /// Per joint: whether it is a knee under the limit (see the module docs).
    knee: Vec<bool>,
    /// sin of the knee limit's margin.
    knee_sin: f64,
}

impl SkeletonFit {
    /// A fit for the tree `parents` (-1 for the root). `calib_frames` >= 1 frames estimate the
    /// rest skeleton; `sweeps` descent sweeps follow the follow-the-leader pass each frame.
    pub fn new(parents: &[i64], calib_frames: usize, sweeps: usize) -> Result<Self, CoreError> {
        let root = parents.iter().position(|&p| p == -1).ok_or(CoreError::InvalidSkeleton { what: "no root (parent -1)" })?;
        let sk = Skeleton::new(parents, root, (root, root), root, None)?;
        if calib_frames == 0 {
            return Err(CoreError::InvalidParameter { what: "calib_frames must be at least 1" });
        }
        let n = sk.n_joints();
        let par: Vec<Option<usize>> = (0..n).map(|j| sk.parent(j)).collect();
        let order = sk.topological_order().to_vec();
        let mut first = vec![0; n];
        for (i, &j) in order.iter().enumerate() {
            first[j] = i;
        }
        let mut size = vec![1; n];
        for &j in order.iter().rev() {
            if let Some(p) = par[j] {
                size[p] += size[j];
            }
        }
        let mut kids = Vec::with_capacity(n);
        let mut kid_start = Vec::with_capacity(n + 1);
        for j in 0..n {
            kid_start.push(kids.len());
            kids.extend((0..n).filter(|&c| par[c] == Some(j)));
        }
        kid_start.push(kids.len());
        let alloc = |len: usize| -> Result<Vec<f64>, CoreError> {
            let mut v = Vec::new();
            v.try_reserve_exact(len).map_err(|_| CoreError::OutOfMemory { what: "skeleton-fit buffers" })?;
            v.resize(len, 0.0);
            Ok(v)
        };
        let buf_len = calib_frames.checked_mul(3 * n).ok_or(CoreError::OutOfMemory { what: "calibration buffer" })?;
        let sub_weight: Vec<f64> = size.iter().map(|&s| s as f64).collect();
        Ok(Self {
            n,
            parents: par,
            root,
            order,
            first,
            size,
            kids,
            kid_start,
            calib_frames,
            refine_frames: calib_frames,
            sweeps,
            rest: alloc(3 * n)?,
            calibrated: false,
            frozen: false,
            buf: alloc(buf_len)?,
            n_buf: 0,
            scratch: alloc(calib_frames)?,
            rot: vec![IDENTITY; n],
            has_prev: false,
            fitted: alloc(3 * n)?,
            resid: alloc(3 * n)?,
            targets: vec![(ZERO, 0.0); n],
            weights: vec![1.0; n],
            sub_weight,
            knee: vec![false; n],
            knee_sin: 0.0,
        })
    }

    /// Keep the knees `knees` (joints with a parent and exactly one child) from bending the
    /// wrong way by more than `margin` radians (in [0, pi/2)); an empty list removes the limit.
    /// Needs a root with at least three children (the left-to-right axis comes from them).
    pub fn set_knee_limit(&mut self, knees: &[usize], margin: f64) -> Result<(), CoreError> {
        if !(margin.is_finite() && (0.0..std::f64::consts::FRAC_PI_2).contains(&margin)) {
            return Err(CoreError::InvalidParameter { what: "knee limit margin must be in [0, pi/2) radians" });
        }
        let root_kids = self.kid_start[self.root + 1] - self.kid_start[self.root];
        for &k in knees {
            if k >= self.n || self.parents[k].is_none() || self.kid_start[k + 1] - self.kid_start[k] != 1 {
                return Err(CoreError::InvalidParameter { what: "a knee must be a joint with a parent and one child" });
            }
        }
        if !knees.is_empty() && root_kids < 3 {
            return Err(CoreError::InvalidParameter { what: "the knee limit needs a root with at least three children" });
        }
        self.knee.fill(false);
        for &k in knees {
            self.knee[k] = true;
        }
        self.knee_sin = margin.sin();
        Ok(())
    }

    /// The knee limit applied to the aim `target` of knee `j`'s child (see the module docs).
    fn limit_knee(&self, j: usize, target: Vec3) -> Vec3 {
        let Some(p) = self.parents[j] else { return target };
        let thigh = sub(load(&self.fitted, j), load(&self.fitted, p));
        let r = self.rot[self.root];
        let x = [r[0][0], r[1][0], r[2][0]];
        let (lt, l) = (norm(thigh), norm(target));
        if lt <= TINY || l <= TINY {
            return target;
        }
        let u = scale(1.0 / lt, thigh);
        let nx = sub(x, scale(dot(x, u), u));
        let ln = norm(nx);
        if ln <= 1e-6 {
            return target; // thigh along the hip line: no hinge axis
        }
        let g = cross(scale(1.0 / ln, nx), u);
        let d = scale(1.0 / l, target);
        let s = dot(d, g);
        if s <= self.knee_sin {
            return target;
        }
        let rest = sub(d, scale(s, g));
        let lr = norm(rest);
        let c = (1.0 - self.knee_sin * self.knee_sin).sqrt();
        let on_cap = if lr <= TINY { add(scale(self.knee_sin, g), scale(c, u)) } else { add(scale(self.knee_sin, g), scale(c / lr, rest)) };
        scale(l, on_cap)
    }

    pub fn n_joints(&self) -> usize {
        self.n
    }

    /// Whether the first calibration window is full (or the skeleton was calibrated or given);
    /// with refinement it may still change until [`Self::frozen`].
    pub fn calibrated(&self) -> bool {
        self.calibrated
    }

    /// Frames collected towards the calibration (and its refinement) so far.
    pub fn calib_count(&self) -> usize {
        self.n_buf
    }

    /// Whether the rest skeleton will change no more (until [`Self::reset`]).
    pub fn frozen(&self) -> bool {
        self.frozen
    }

    /// The number of tracked frames the refinement collects (`calib_frames` by default).
    pub fn refine_frames(&self) -> usize {
        self.refine_frames
    }

    /// Keep refining the rest skeleton from tracked frames until `refine_frames` (>=
    /// `calib_frames`) have been collected (module docs). Allocates the buffer; call it before
    /// streaming (it forgets the frames collected so far, as [`Self::reset`] does).
    pub fn set_refine_frames(&mut self, refine_frames: usize) -> Result<(), CoreError> {
        if refine_frames < self.calib_frames {
            return Err(CoreError::InvalidParameter { what: "refine_frames must be at least calib_frames" });
        }
        let len = refine_frames.checked_mul(3 * self.n).ok_or(CoreError::OutOfMemory { what: "calibration buffer" })?;
        let mut buf = Vec::new();
        buf.try_reserve_exact(len).map_err(|_| CoreError::OutOfMemory { what: "calibration buffer" })?;
        buf.resize(len, 0.0);
        let mut scratch = Vec::new();
        scratch.try_reserve_exact(refine_frames).map_err(|_| CoreError::OutOfMemory { what: "calibration buffer" })?;
        scratch.resize(refine_frames, 0.0);
        self.buf = buf;
        self.scratch = scratch;
        self.refine_frames = refine_frames;
        if self.n_buf > 0 {
            self.reset();
        }
        Ok(())
    }

    /// Rest offsets (J, 3) row-major: each joint's from its parent in the parent's rest frame.
    pub fn offsets(&self) -> &[f64] {
        &self.rest
    }

    /// Forget the user: the rest skeleton (unless it was given, see [`Self::set_offsets`]
    /// with `keep`) and the previous frame.
    pub fn reset(&mut self) {
        self.calibrated = false;
        self.frozen = false;
        self.n_buf = 0;
        self.has_prev = false;
        self.rot.fill(IDENTITY);
        self.rest.fill(0.0);
    }

    /// Weigh each joint's squared position error by `weights` (J, finite, >= 0, not all 0);
    /// the default is 1 for every joint. A joint of weight 0 follows its neighbours.
    pub fn set_weights(&mut self, weights: &[f64]) -> Result<(), CoreError> {
        if weights.len() != self.n {
            return Err(CoreError::ShapeMismatch { what: "weights", expected: self.n, got: weights.len() });
        }
        if weights.iter().any(|w| !w.is_finite() || *w < 0.0) || weights.iter().all(|w| *w == 0.0) {
            return Err(CoreError::InvalidParameter { what: "weights must be finite, >= 0 and not all 0" });
        }
        self.weights.copy_from_slice(weights);
        for &j in self.order.iter().rev() {
            let mut w = self.weights[j];
            for ci in self.kid_start[j]..self.kid_start[j + 1] {
                w += self.sub_weight[self.kids[ci]];
            }
            self.sub_weight[j] = w;
        }
        Ok(())
    }

    /// Use the given rest offsets (J, 3) (each joint's from its parent, parent rest frame; the
    /// root's is ignored) and stop calibrating.
    pub fn set_offsets(&mut self, offsets: &[f64]) -> Result<(), CoreError> {
        self.check_frames(offsets, 1, "offsets")?;
        self.rest.copy_from_slice(offsets);
        store(&mut self.rest, self.root, ZERO);
        self.calibrated = true;
        self.frozen = true;
        self.has_prev = false;
        Ok(())
    }

    /// Estimate the rest skeleton from `frames` (F >= 1 frames of (J, 3), row-major; only the
    /// first `refine_frames` are used, `calib_frames` unless refined) and freeze it.
    pub fn calibrate(&mut self, frames: &[f64]) -> Result<(), CoreError> {
        let per = 3 * self.n;
        if frames.is_empty() || !frames.len().is_multiple_of(per) {
            return Err(CoreError::ShapeMismatch { what: "calibration frames (F * J * 3 values)", expected: per, got: frames.len() });
        }
        let f = (frames.len() / per).min(self.refine_frames);
        self.check_frames(&frames[..f * per], f, "calibration frames")?;
        self.buf[..f * per].copy_from_slice(&frames[..f * per]);
        self.n_buf = f;
        self.estimate_rest();
        self.calibrated = true;
        self.frozen = true;
        self.has_prev = false;
        Ok(())
    }

    fn check_frames(&self, values: &[f64], frames: usize, what: &'static str) -> Result<(), CoreError> {
        if values.len() != frames * 3 * self.n {
            return Err(CoreError::ShapeMismatch { what, expected: frames * 3 * self.n, got: values.len() });
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(CoreError::InvalidParameter { what: "positions must be finite" });
        }
        Ok(())
    }

    fn children(&self, j: usize) -> &[usize] {
        &self.kids[self.kid_start[j]..self.kid_start[j + 1]]
    }

    /// The (a, b) pair of a cluster joint's data frame from child offsets `off(c)`.
    fn cluster_axes(kids: &[usize], off: impl Fn(usize) -> Vec3) -> (Vec3, Vec3) {
        let a = off(kids[0]);
        let b = if kids.len() >= 3 { sub(off(kids[kids.len() - 1]), off(kids[1])) } else { off(kids[1]) };
        (a, b)
    }

    /// Median of `self.scratch[..m]` (sorted in place), as NumPy's `median`.
    fn median(scratch: &mut [f64]) -> f64 {
        scratch.sort_unstable_by(f64::total_cmp);
        let m = scratch.len();
        if m % 2 == 1 {
            scratch[m / 2]
        } else {
            f64::midpoint(scratch[m / 2 - 1], scratch[m / 2])
        }
    }

    fn estimate_rest(&mut self) {
        let (n, f) = (self.n, self.n_buf);
        let per = 3 * n;
        let root_kids = self.kid_start[self.root + 1] - self.kid_start[self.root];
        for j in 0..n {
            let ks = self.kid_start[j];
            let nk = self.kid_start[j + 1] - ks;
            for ci in 0..nk {
                let c = self.kids[ks + ci];
                if nk >= 2 {
                    for axis in 0..3 {
                        for t in 0..f {
                            let x = &self.buf[t * per..(t + 1) * per];
                            let kids = &self.kids[ks..ks + nk];
                            let (a, b) = Self::cluster_axes(kids, |k| sub(load(x, k), load(x, j)));
                            let fr = frame(a, b).unwrap_or(IDENTITY);
                            self.scratch[t] = dot(fr[axis], sub(load(x, c), load(x, j)));
                        }
                        self.rest[3 * c + axis] = Self::median(&mut self.scratch[..f]);
                    }
                } else {
                    for t in 0..f {
                        let x = &self.buf[t * per..(t + 1) * per];
                        self.scratch[t] = norm(sub(load(x, c), load(x, j)));
                    }
                    let length = Self::median(&mut self.scratch[..f]);
                    let mut u = ZERO;
                    for axis in 0..3 {
                        for t in 0..f {
                            let x = &self.buf[t * per..(t + 1) * per];
                            let fr = if root_kids >= 2 {
                                let kids = self.children(self.root);
                                let (a, b) = Self::cluster_axes(kids, |k| sub(load(x, k), load(x, self.root)));
                                frame(a, b).unwrap_or(IDENTITY)
                            } else {
                                IDENTITY
                            };
                            let v = sub(load(x, c), load(x, j));
                            let l = norm(v);
                            self.scratch[t] = if l > TINY { dot(fr[axis], v) / l } else { 0.0 };
                        }
                        u[axis] = Self::median(&mut self.scratch[..f]);
                    }
                    let lu = norm(u);
                    let dir = if lu > TINY { scale(1.0 / lu, u) } else { [0.0, 1.0, 0.0] };
                    store(&mut self.rest, c, scale(length, dir));
                }
            }
        }
        store(&mut self.rest, self.root, ZERO);
    }

    /// Fit one frame: `positions` (J, 3) row-major metres. Writes the fitted positions (J, 3)
    /// and each joint's local rotation (J, 4) as unit quaternions `(w, x, y, z)`, `w >= 0`: the
    /// root's relative to the camera axes, every other joint's relative to its parent's frame
    /// (leaves: the identity).
    pub fn step(&mut self, positions: &[f64], out_positions: &mut [f64], out_quats: &mut [f64]) -> Result<(), CoreError> {
        self.step_observed(positions, true, out_positions, out_quats)
    }

    /// Whether the rest skeleton is re-estimated when the `count`-th frame has been collected.
    /// Doubling from the first frame: counts 1, 2, 4, ... up to `calib_frames`, `calib_frames`
    /// itself, then `calib_frames * 2^k` and `refine_frames`, so that the bones move about
    /// `log2(refine_frames)` times in all, each time towards the median of twice the frames.
    fn estimate_due(&self, count: usize) -> bool {
        (count <= self.calib_frames && count.is_power_of_two())
            || count == self.calib_frames
            || count == self.refine_frames
            || (count.is_multiple_of(self.calib_frames) && (count / self.calib_frames).is_power_of_two())
    }

    /// [`Self::step`], saying whether the user is tracked in this frame: only tracked frames
    /// (and the first) are collected towards the rest skeleton.
    pub fn step_observed(&mut self, positions: &[f64], tracked: bool, out_positions: &mut [f64], out_quats: &mut [f64]) -> Result<(), CoreError> {
        let n = self.n;
        self.check_frames(positions, 1, "positions")?;
        if out_positions.len() != 3 * n {
            return Err(CoreError::ShapeMismatch { what: "fitted positions", expected: 3 * n, got: out_positions.len() });
        }
        if out_quats.len() != 4 * n {
            return Err(CoreError::ShapeMismatch { what: "rotations", expected: 4 * n, got: out_quats.len() });
        }
        if !self.frozen && (tracked || self.n_buf == 0) {
            let per = 3 * n;
            self.buf[self.n_buf * per..(self.n_buf + 1) * per].copy_from_slice(positions);
            self.n_buf += 1;
            if self.estimate_due(self.n_buf) {
                self.estimate_rest();
            }
            self.calibrated = self.n_buf >= self.calib_frames;
            self.frozen = self.n_buf == self.refine_frames;
        }
        if !self.has_prev {
            self.rot.fill(IDENTITY);
        }
        self.fit(positions);
        self.has_prev = true;
        out_positions.copy_from_slice(&self.fitted);
        for j in 0..n {
            let q = match self.parents[j] {
                None => quat_from_mat(self.rot[j]),
                Some(p) if self.kid_start[j + 1] > self.kid_start[j] => quat_from_mat(mat_tmul(self.rot[p], self.rot[j])),
                Some(_) => [1.0, 0.0, 0.0, 0.0],
            };
            out_quats[4 * j..4 * j + 4].copy_from_slice(&q);
        }
        Ok(())
    }

    /// Fitted position of every joint from the root position and the current rotations.
    fn forward(&mut self, root_pos: Vec3) {
        store(&mut self.fitted, self.root, root_pos);
        for i in 1..self.n {
            let c = self.order[i];
            if let Some(p) = self.parents[c] {
                let v = add(load(&self.fitted, p), mat_vec(self.rot[p], load(&self.rest, c)));
                store(&mut self.fitted, c, v);
            }
        }
    }

    fn fit(&mut self, x: &[f64]) {
        let n = self.n;
        // Follow the leader: aim each joint's children at their targets from the fitted joint.
        store(&mut self.fitted, self.root, load(x, self.root));
        for i in 0..n {
            let j = self.order[i];
            let (ks, ke) = (self.kid_start[j], self.kid_start[j + 1]);
            if ks == ke {
                continue;
            }
            let pj = load(&self.fitted, j);
            for ci in ks..ke {
                let c = self.kids[ci];
                self.targets[ci - ks] = (sub(load(x, c), pj), 1.0);
            }
            if self.knee[j] {
                self.targets[0].0 = self.limit_knee(j, self.targets[0].0);
            }
            solve_joint(&mut self.rot[j], &self.rest, &self.kids[ks..ke], &self.targets[..ke - ks]);
            for ci in ks..ke {
                let c = self.kids[ci];
                store(&mut self.fitted, c, add(pj, mat_vec(self.rot[j], load(&self.rest, c))));
            }
        }
        for _ in 0..self.sweeps {
            for k in 0..n {
                store(&mut self.resid, k, sub(load(x, k), load(&self.fitted, k)));
            }
            let mut mean = ZERO;
            for k in 0..n {
                mean = add(mean, scale(self.weights[k], load(&self.resid, k)));
            }
            let mean = scale(1.0 / self.sub_weight[self.root], mean);
            for k in 0..n {
                add_at(&mut self.fitted, k, mean);
                add_at(&mut self.resid, k, scale(-1.0, mean));
            }
            for i in 0..n {
                let j = self.order[i];
                let (ks, ke) = (self.kid_start[j], self.kid_start[j + 1]);
                if ks == ke {
                    continue;
                }
                let pj = load(&self.fitted, j);
                for ci in ks..ke {
                    let c = self.kids[ci];
                    let mut s = ZERO;
                    for &k in &self.order[self.first[c]..self.first[c] + self.size[c]] {
                        s = add(s, scale(self.weights[k], load(&self.resid, k)));
                    }
                    let w = self.sub_weight[c];
                    let bone = sub(load(&self.fitted, c), pj);
                    self.targets[ci - ks] = if w > 0.0 { (add(bone, scale(1.0 / w, s)), w) } else { (bone, 0.0) };
                }
                if self.knee[j] {
                    self.targets[0].0 = self.limit_knee(j, self.targets[0].0);
                }
                solve_joint(&mut self.rot[j], &self.rest, &self.kids[ks..ke], &self.targets[..ke - ks]);
                for ci in ks..ke {
                    let c = self.kids[ci];
                    let delta = sub(add(pj, mat_vec(self.rot[j], load(&self.rest, c))), load(&self.fitted, c));
                    let (a, b) = (self.first[c], self.first[c] + self.size[c]);
                    for &k in &self.order[a..b] {
                        add_at(&mut self.fitted, k, delta);
                        add_at(&mut self.resid, k, scale(-1.0, delta));
                    }
                }
            }
        }
        let root_pos = load(&self.fitted, self.root);
        self.forward(root_pos);
    }
}

/// The rotation `rot` of a joint with children `kids` maximising `sum_c w_c (G o_c) . m_c`, with
/// `(m_c, w_c) = targets[i]`; kept where the targets give no direction.
fn solve_joint(rot: &mut Mat3, rest: &[f64], kids: &[usize], targets: &[(Vec3, f64)]) {
    if kids.len() == 1 {
        let cur = mat_vec(*rot, load(rest, kids[0]));
        if let Some(r) = min_rotation(cur, targets[0].0) {
            *rot = mat_mul(r, *rot);
        }
        return;
    }
    // Horn (1987): S = sum w o m^T; the rotation o -> m is the top eigenvector of N(S). A
    // proximal term (weight PROXIMAL of the total) towards the current rotation decides where
    // the targets leave a turn free (one weighted child, collinear targets); it does not move
    // a fixed point.
    let total: f64 = targets.iter().map(|t| t.1).sum();
    if total <= 0.0 {
        return;
    }
    let mut s = [[0.0; 3]; 3];
    for (&c, &(m, w)) in kids.iter().zip(targets) {
        let o = load(rest, c);
        let here = mat_vec(*rot, o);
        for a in 0..3 {
            for b in 0..3 {
                s[a][b] += w * o[a] * m[b] + PROXIMAL * total * o[a] * here[b];
            }
        }
    }
    let nm = horn_matrix(s);
    if nm.iter().flatten().all(|v| v.abs() < TINY) {
        return;
    }
    *rot = mat_from_quat(top_eigenvector(nm));
}

/// `s[j] += v` for joint `j` of a row-major (J, 3) slice.
fn add_at(s: &mut [f64], j: usize, v: Vec3) {
    let cur = load(s, j);
    store(s, j, add(cur, v));
}

/// Columns-as-rows frame: `frame[0]` x, `[1]` y (along `a`), `[2]` z = x × y; None when `a`
/// or the part of `b` orthogonal to it has no direction.
pub fn frame(a: Vec3, b: Vec3) -> Option<Mat3> {
    let la = norm(a);
    if la <= TINY {
        return None;
    }
    let y = scale(1.0 / la, a);
    let bo = sub(b, scale(dot(b, y), y));
    let lb = norm(bo);
    if lb <= TINY {
        return None;
    }
    let x = scale(1.0 / lb, bo);
    Some([x, y, cross(x, y)])
}

fn mat_vec(m: Mat3, v: Vec3) -> Vec3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

fn mat_mul(a: Mat3, b: Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for k in 0..3 {
            out[i][k] = a[i][0] * b[0][k] + a[i][1] * b[1][k] + a[i][2] * b[2][k];
        }
    }
    out
}

/// `a^T b`.
fn mat_tmul(a: Mat3, b: Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for k in 0..3 {
            out[i][k] = a[0][i] * b[0][k] + a[1][i] * b[1][k] + a[2][i] * b[2][k];
        }
    }
    out
}

/// The smallest rotation turning the direction of `u` into that of `v` (Rodrigues), or None
/// where either has no direction. Antiparallel: a half turn about an axis orthogonal to `u`.
fn min_rotation(u: Vec3, v: Vec3) -> Option<Mat3> {
    let (lu, lv) = (norm(u), norm(v));
    if lu <= TINY || lv <= TINY {
        return None;
    }
    let a = scale(1.0 / lu, u);
    let b = scale(1.0 / lv, v);
    let c = dot(a, b);
    let k = cross(a, b);
    if c < -1.0 + 1e-12 {
        // Any axis orthogonal to a: cross with the least aligned basis vector.
        let e = if a[0].abs() <= a[1].abs() && a[0].abs() <= a[2].abs() {
            [1.0, 0.0, 0.0]
        } else if a[1].abs() <= a[2].abs() {
            [0.0, 1.0, 0.0]
        } else {
            [0.0, 0.0, 1.0]
        };
        let ax = cross(a, e);
        let ax = scale(1.0 / norm(ax), ax);
        return Some(mat_from_quat([0.0, ax[0], ax[1], ax[2]]));
    }
    // R = I + [k]x + [k]x^2 / (1 + c)
    let f = 1.0 / (1.0 + c);
    let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
    let mut r = IDENTITY;
    for i in 0..3 {
        for j in 0..3 {
            let kk = kx[i][0] * kx[0][j] + kx[i][1] * kx[1][j] + kx[i][2] * kx[2][j];
            r[i][j] += kx[i][j] + f * kk;
        }
    }
    Some(r)
}

fn horn_matrix(s: Mat3) -> [[f64; 4]; 4] {
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ]
}

/// Unit eigenvector of the largest eigenvalue of Horn's (traceless, symmetric) 4x4: the largest
/// root of the characteristic polynomial `l^4 - tr(N^2)/2 l^2 - tr(N^3)/3 l + det N` by Newton
/// from `|N|_F` (above it), then the largest column of the adjugate of `N - l I` (Theobald's
/// QCP). Falls back to Jacobi where that column vanishes (a repeated top eigenvalue).
fn top_eigenvector(a: [[f64; 4]; 4]) -> [f64; 4] {
    let mut a2 = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            a2[i][j] = a[i][0] * a[0][j] + a[i][1] * a[1][j] + a[i][2] * a[2][j] + a[i][3] * a[3][j];
        }
    }
    let tr2 = a2[0][0] + a2[1][1] + a2[2][2] + a2[3][3];
    let mut tr3 = 0.0;
    for i in 0..4 {
        for j in 0..4 {
            tr3 += a2[i][j] * a[j][i];
        }
    }
    let (c2, c1, c0) = (-0.5 * tr2, -tr3 / 3.0, det4(&a));
    let mut l = tr2.sqrt();
    for _ in 0..100 {
        let f = ((l * l + c2) * l + c1) * l + c0;
        let df = (4.0 * l * l + 2.0 * c2) * l + c1;
        if df == 0.0 {
            break;
        }
        let step = f / df;
        l -= step;
        if step.abs() <= 1e-15 * tr2.sqrt() {
            break;
        }
    }
    let mut m = a;
    for i in 0..4 {
        m[i][i] -= l;
    }
    let mut best = [0.0; 4];
    let mut best_n = 0.0;
    for j in 0..4 {
        let mut col = [0.0; 4];
        for (i, c) in col.iter_mut().enumerate() {
            let sign = if (i + j) % 2 == 0 { 1.0 } else { -1.0 };
            *c = sign * minor3(&m, j, i);
        }
        let n2 = col.iter().map(|v| v * v).sum::<f64>();
        if n2 > best_n {
            best_n = n2;
            best = col;
        }
    }
    let scale = tr2.sqrt().max(TINY);
    if best_n.is_nan() || best_n.sqrt() <= 1e-9 * scale * scale * scale {
        return jacobi_top_eigenvector(a);
    }
    let n = best_n.sqrt();
    [best[0] / n, best[1] / n, best[2] / n, best[3] / n]
}

/// Determinant of the 3x3 left when row `r` and column `c` are struck from `m`.
fn minor3(m: &[[f64; 4]; 4], r: usize, c: usize) -> f64 {
    let mut k = [[0.0; 3]; 3];
    for (ii, i) in (0..4).filter(|&i| i != r).enumerate() {
        for (jj, j) in (0..4).filter(|&j| j != c).enumerate() {
            k[ii][jj] = m[i][j];
        }
    }
    k[0][0] * (k[1][1] * k[2][2] - k[1][2] * k[2][1]) - k[0][1] * (k[1][0] * k[2][2] - k[1][2] * k[2][0])
        + k[0][2] * (k[1][0] * k[2][1] - k[1][1] * k[2][0])
}

fn det4(m: &[[f64; 4]; 4]) -> f64 {
    (0..4).map(|j| if j % 2 == 0 { 1.0 } else { -1.0 } * m[0][j] * minor3(m, 0, j)).sum()
}

/// Unit eigenvector of the largest eigenvalue of a symmetric 4x4 (cyclic Jacobi).
fn jacobi_top_eigenvector(mut a: [[f64; 4]; 4]) -> [f64; 4] {
    let mut v = [[0.0; 4]; 4];
    for i in 0..4 {
        v[i][i] = 1.0;
    }
    let scale_a: f64 = a.iter().flatten().map(|x| x * x).sum::<f64>().sqrt();
    for _ in 0..50 {
        let off: f64 = (0..4).flat_map(|p| (p + 1..4).map(move |q| (p, q))).map(|(p, q)| a[p][q] * a[p][q]).sum();
        if off.sqrt() <= 1e-15 * scale_a {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..4 {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for k in 0..4 {
                    let (vkp, vkq) = (v[k][p], v[k][q]);
                    v[k][p] = c * vkp - s * vkq;
                    v[k][q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut best = 0;
    for i in 1..4 {
        if a[i][i] > a[best][best] {
            best = i;
        }
    }
    let q = [v[0][best], v[1][best], v[2][best], v[3][best]];
    let l = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] / l, q[1] / l, q[2] / l, q[3] / l]
}

/// Rotation matrix of a unit quaternion `(w, x, y, z)`.
pub fn mat_from_quat(q: [f64; 4]) -> Mat3 {
    let [w, x, y, z] = q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Unit quaternion `(w, x, y, z)` with `w >= 0` of a rotation matrix (Shepperd).
pub fn quat_from_mat(m: Mat3) -> [f64; 4] {
    let tr = m[0][0] + m[1][1] + m[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        [(m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s]
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        [(m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s]
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        [(m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s]
    };
    let l = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let sgn = if q[0] < 0.0 { -1.0 / l } else { 1.0 / l };
    [q[0] * sgn, q[1] * sgn, q[2] * sgn, q[3] * sgn]
}

#[cfg(test)]
mod tests {
    use super::*;

    const V1: [i64; 20] = [-1, 0, 1, 2, 2, 4, 5, 6, 2, 8, 9, 10, 0, 12, 13, 14, 0, 16, 17, 18];

    /// A standing figure with bent limbs, rotated by `yaw` and moved by `t`, bones scaled by
    /// `1 + noise * sin(...)` per frame to mimic varying bone lengths.
    fn figure(yaw: f64, t: Vec3, wobble: f64) -> Vec<f64> {
        let rest: [Vec3; 20] = [
            [0.0, 0.9, 0.0], [0.0, 1.1, 0.02], [0.0, 1.4, 0.0], [0.0, 1.6, 0.0],
            [-0.18, 1.38, 0.0], [-0.25, 1.12, 0.05], [-0.28, 0.9, 0.12], [-0.29, 0.83, 0.14],
            [0.18, 1.38, 0.0], [0.27, 1.13, -0.03], [0.35, 0.92, 0.05], [0.37, 0.85, 0.06],
            [-0.1, 0.85, 0.0], [-0.12, 0.47, 0.06], [-0.12, 0.08, 0.0], [-0.12, 0.03, 0.1],
            [0.1, 0.85, 0.0], [0.13, 0.47, 0.04], [0.14, 0.08, -0.01], [0.14, 0.03, 0.09],
        ];
        let (s, c) = yaw.sin_cos();
        let mut out = vec![0.0; 60];
        for (j, r) in rest.iter().enumerate() {
            let k = 1.0 + wobble * ((j as f64) * 1.7 + yaw * 5.0).sin();
            let d = scale(k, sub(*r, rest[0]));
            let p = [c * d[0] + s * d[2] + t[0], d[1] + t[1], -s * d[0] + c * d[2] + t[2]];
            store(&mut out, j, p);
        }
        out
    }

    fn bone_lengths(p: &[f64]) -> Vec<f64> {
        (1..20).map(|c| norm(sub(load(p, c), load(p, V1[c] as usize)))).collect()
    }

    /// How far (sin) knee `k`'s shin points ahead of its thigh line, with the body's x from
    /// `HipLeft` (12) to `HipRight` (16) (module docs).
    fn knee_ahead(p: &[f64], k: usize) -> f64 {
        let u = sub(load(p, k), load(p, V1[k] as usize));
        let u = scale(1.0 / norm(u), u);
        let x = sub(load(p, 16), load(p, 12));
        let n = sub(x, scale(dot(x, u), u));
        let g = cross(scale(1.0 / norm(n), n), u);
        let d = sub(load(p, k + 1), load(p, k));
        dot(scale(1.0 / norm(d), d), g)
    }

    #[test]
    fn knee_limit_clamps_a_backward_knee_and_leaves_a_bent_one() {
        let margin = 10f64.to_radians();
        let mut pos = vec![0.0; 60];
        let mut quat = vec![0.0; 80];
        for mirror in [1.0, -1.0] {
            // figure() has its knees about 13 degrees ahead of the thigh line; mirrored in z
            // (a right-handed body) they bend the anatomical way.
            let mut x = figure(0.3, [0.0, 0.0, 2.0], 0.0);
            for j in 0..20 {
                x[3 * j + 2] = 2.0 + mirror * (x[3 * j + 2] - 2.0);
            }
            let mut free = SkeletonFit::new(&V1, 1, 4).unwrap();
            let mut lim = SkeletonFit::new(&V1, 1, 4).unwrap();
            lim.set_knee_limit(&[13, 17], margin).unwrap();
            free.calibrate(&x).unwrap();
            lim.calibrate(&x).unwrap();
            let mut pf = vec![0.0; 60];
            free.step(&x, &mut pf, &mut quat).unwrap();
            lim.step(&x, &mut pos, &mut quat).unwrap();
            for k in [13, 17] {
                if mirror > 0.0 {
                    assert!(knee_ahead(&pf, k) > 0.2, "{}", knee_ahead(&pf, k));
                    assert!(knee_ahead(&pos, k) <= margin.sin() + 1e-9, "{}", knee_ahead(&pos, k));
                } else {
                    assert!(knee_ahead(&pf, k) < 0.0);
                }
            }
            if mirror < 0.0 {
                for (a, b) in pos.iter().zip(&pf) {
                    assert!((a - b).abs() < 1e-12);
                }
            }
            // Constant bones either way.
            for (a, b) in bone_lengths(&pos).iter().zip(bone_lengths(&pf)) {
                assert!((a - b).abs() < 1e-9);
            }
        }
        let mut fit = SkeletonFit::new(&V1, 1, 4).unwrap();
        assert!(fit.set_knee_limit(&[20], margin).is_err()); // no such joint
        assert!(fit.set_knee_limit(&[15], margin).is_err()); // a leaf
        assert!(fit.set_knee_limit(&[13], 2.0).is_err());
        assert!(fit.set_knee_limit(&[], 0.0).is_ok());
    }

    #[test]
    fn reproduces_a_rigid_figure_and_keeps_lengths() {
        let mut fit = SkeletonFit::new(&V1, 10, 4).unwrap();
        let mut pos = vec![0.0; 60];
        let mut quat = vec![0.0; 80];
        let mut lengths: Option<Vec<f64>> = None;
        for f in 0..40 {
            let x = figure(0.05 * f64::from(f), [0.01 * f64::from(f), 0.0, 2.5], 0.0);
            fit.step(&x, &mut pos, &mut quat).unwrap();
            let err = (0..20).map(|j| norm(sub(load(&pos, j), load(&x, j)))).fold(0.0, f64::max);
            // The figure bends its clusters the same way at every frame: an exact fit, up to
            // the descent's convergence (the first frame starts from the rest pose).
            assert!(err < if f == 0 { 1e-5 } else { 1e-6 }, "frame {f}: max error {err}");
            if f >= 10 {
                let l = bone_lengths(&pos);
                if let Some(l0) = &lengths {
                    for (a, b) in l.iter().zip(l0) {
                        assert!((a - b).abs() < 1e-12);
                    }
                }
                lengths = Some(l);
            }
            for j in 0..20 {
                let q = &quat[4 * j..4 * j + 4];
                assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-12 && q[0] >= 0.0);
            }
        }
        assert!(fit.calibrated());
    }

    #[test]
    fn lengths_are_constant_under_noise_and_error_is_small() {
        let mut fit = SkeletonFit::new(&V1, 30, 4).unwrap();
        let frames: Vec<Vec<f64>> = (0..60).map(|f| figure(0.03 * f64::from(f), [0.0, 0.0, 2.0], 0.05)).collect();
        let flat: Vec<f64> = frames.iter().flatten().copied().collect();
        fit.calibrate(&flat).unwrap();
        let mut pos = vec![0.0; 60];
        let mut quat = vec![0.0; 80];
        let mut first: Option<Vec<f64>> = None;
        for x in &frames {
            fit.step(x, &mut pos, &mut quat).unwrap();
            let l = bone_lengths(&pos);
            if let Some(l0) = &first {
                assert!(l.iter().zip(l0).all(|(a, b)| (a - b).abs() < 1e-12));
            }
            first = Some(l);
            let mean: f64 = (0..20).map(|j| norm(sub(load(&pos, j), load(x, j)))).sum::<f64>() / 20.0;
            assert!(mean < 0.03, "mean error {mean}");
        }
    }

    #[test]
    fn rotations_rebuild_the_positions() {
        let mut fit = SkeletonFit::new(&V1, 5, 3).unwrap();
        let mut pos = vec![0.0; 60];
        let mut quat = vec![0.0; 80];
        for f in 0..8 {
            let x = figure(0.4 * f64::from(f), [0.0, 0.1, 2.0], 0.04);
            fit.step(&x, &mut pos, &mut quat).unwrap();
        }
        // Forward kinematics from the local rotations and the rest offsets.
        let mut world = [IDENTITY; 20];
        let mut p = vec![0.0; 60];
        store(&mut p, 0, load(&pos, 0));
        for j in 0..20 {
            let q = [quat[4 * j], quat[4 * j + 1], quat[4 * j + 2], quat[4 * j + 3]];
            world[j] = match V1[j] {
                -1 => mat_from_quat(q),
                par => {
                    let par = par as usize;
                    let pj = add(load(&p, par), mat_vec(world[par], load(fit.offsets(), j)));
                    store(&mut p, j, pj);
                    mat_mul(world[par], mat_from_quat(q))
                }
            };
        }
        for j in 0..20 {
            assert!(norm(sub(load(&p, j), load(&pos, j))) < 1e-9);
        }
    }

    #[test]
    fn refinement_updates_on_schedule_from_tracked_frames_only() {
        let mut fit = SkeletonFit::new(&V1, 4, 2).unwrap();
        assert!(fit.set_refine_frames(3).is_err());
        fit.set_refine_frames(16).unwrap();
        let mut pos = vec![0.0; 60];
        let mut quat = vec![0.0; 80];
        let mut changed = Vec::new();
        let mut last: Option<Vec<f64>> = None;
        for f in 0..40 {
            // Bones grow over the first frames, then stay: every re-estimate moves the lengths.
            let x = figure(0.02 * f64::from(f), [0.0, 0.0, 2.0], 0.01 * f64::from(f.min(30)));
            // Every third frame is not tracked: fitted, not collected.
            let tracked = f % 3 != 2;
            fit.step_observed(&x, tracked, &mut pos, &mut quat).unwrap();
            let l = bone_lengths(&pos);
            if let Some(l0) = &last {
                if l.iter().zip(l0).any(|(a, b)| (a - b).abs() > 1e-12) {
                    changed.push(fit.calib_count());
                }
            }
            last = Some(l);
            assert_eq!(fit.calibrated(), fit.calib_count() >= 4);
        }
        // Collected counts at which the skeleton moved: doubling (2, 4 = the window), then 8, 16.
        assert_eq!(changed, vec![2, 4, 8, 16]);
        assert!(fit.frozen() && fit.calib_count() == 16);
        // Untracked first frame is still collected, so that a skeleton exists.
        fit.reset();
        fit.step_observed(&figure(0.0, ZERO, 0.0), false, &mut pos, &mut quat).unwrap();
        assert_eq!(fit.calib_count(), 1);
        fit.step_observed(&figure(0.0, ZERO, 0.0), false, &mut pos, &mut quat).unwrap();
        assert_eq!(fit.calib_count(), 1);
    }

    #[test]
    fn rejects_bad_input() {
        assert!(SkeletonFit::new(&[0, 0], 5, 3).is_err());
        assert!(SkeletonFit::new(&V1, 0, 3).is_err());
        let mut fit = SkeletonFit::new(&V1, 5, 3).unwrap();
        let mut pos = vec![0.0; 60];
        let mut quat = vec![0.0; 80];
        assert!(fit.step(&[0.0; 59], &mut pos, &mut quat).is_err());
        let mut bad = figure(0.0, ZERO, 0.0);
        bad[7] = f64::NAN;
        assert!(fit.step(&bad, &mut pos, &mut quat).is_err());
        assert!(fit.calibrate(&[]).is_err());
    }

    #[test]
    fn qcp_matches_jacobi() {
        let mut seed = 1u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        for _ in 0..200 {
            let s = [[rnd(), rnd(), rnd()], [rnd(), rnd(), rnd()], [rnd(), rnd(), rnd()]];
            let n = horn_matrix(s);
            let (a, b) = (top_eigenvector(n), jacobi_top_eigenvector(n));
            let d: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!((d.abs() - 1.0).abs() < 1e-10, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn quaternion_round_trip() {
        for q in [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.5, 0.5, -0.5, 0.5], [0.1, -0.7, 0.3, 0.6]] {
            let l = (q.iter().map(|v: &f64| v * v).sum::<f64>()).sqrt();
            let q = q.map(|v| v / l);
            let back = quat_from_mat(mat_from_quat(q));
            let sgn = if q[0] < 0.0 || (q[0] == 0.0 && back[1] * q[1] < 0.0) { -1.0 } else { 1.0 };
            for i in 0..4 {
                assert!((back[i] - sgn * q[i]).abs() < 1e-12, "{q:?} -> {back:?}");
            }
        }
    }
}
