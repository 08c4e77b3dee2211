//! The per-frame energy minimisation, as `kinect_recon.reference.solver` (the energy, its
//! residuals and the two solvers are documented there). Per joint `j`, in body-frame metres,
//!
//! ```text
//! E = a/var_j |M_j - X_j - mu_j|^2 + b_j |M_j - P_j|^2 + c_j r_j^2 |M_j - X_j|^2
//!     + e_j |M_j - X_j - D_j|^2 (+ w_B sum_bones (|M_c - M_p| - L_c)^2)
//! ```
//!
//! [`solve_closed`] is the separable quadratic's minimiser; [`GaussNewton`] the
//! Levenberg-Marquardt damped Gauss-Newton of the coupled energy (GP mean re-evaluated at the
//! estimate, bone-length term), with the reference's schedule: `lambda = 1e-6`, times 10 on a
//! rejected step ([`MAX_TRIES`] tries), divided by 10 on an accepted one (floored at 1e-9), stop when no step
//! is accepted or the largest accepted update is below `tol`.
//!
//! The normal equations `(H + lambda diag(diag H + 1e-12)) delta = -g` are assembled from the
//! Jacobian's block structure (each joint's GP depends on a handful of joints) rather than as a
//! dense `Jᵀ J`, and solved by faer's sparse Cholesky: `H` couples only joints that share a GP
//! or a bone (96 of the 400 joint pairs of `kinect_v1`). A fill-reducing order of the joints
//! (faer's AMD on the joint graph) and the symbolic factorisation are computed once per model;
//! `H` is assembled straight into that order's upper triangle (462 stored entries for
//! `kinect_v1`, no fill; a dense factor has 1830), so each iteration factorises it in place in
//! preallocated scratch, with no permutation.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{factorize_symbolic_cholesky, CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, Mat, Par, Side, Spec};

use crate::error::CoreError;

use crate::skeleton::Skeleton;
use crate::vec3::{add, norm, sub, Mat3, Vec3, MAT3_ZERO};

/// Everything the solvers need for one frame, in body-frame metres (see the module docs).
#[derive(Debug, Clone, Copy)]
pub struct FrameProblem<'a> {
    /// Observed posture (not-tracked joints imputed).
    pub x: &'a [Vec3],
    /// GP mean offset at the observed posture.
    pub mu: &'a [Vec3],
    /// GP predictive variance (m^2).
    pub var: &'a [f64],
    /// Constant-velocity prediction, None without history.
    pub p: Option<&'a [Vec3]>,
    /// Spatial weight `w_S / 2`.
    pub a: f64,
    /// Temporal weights (zeros without history).
    pub b: &'a [f64],
    /// Reliability weights.
    pub c: &'a [f64],
    /// Reliability in [0, 1].
    pub r: &'a [f64],
    /// Continuity weights (zeros without history).
    pub e: &'a [f64],
    /// The previous frame's correction (its output minus its imputed observation), in this
    /// frame's body frame; unused where `e` is zero.
    pub d: &'a [Vec3],
}

/// The offset `Y` minimising the separable quadratic energy, into `y`.
pub fn solve_closed(pb: &FrameProblem<'_>, y: &mut [Vec3]) {
    for (j, yj) in y.iter_mut().enumerate() {
        let ws = pb.a / pb.var[j];
        let mut num = [ws * pb.mu[j][0], ws * pb.mu[j][1], ws * pb.mu[j][2]];
        let mut den = ws + pb.c[j] * (pb.r[j] * pb.r[j]) + pb.e[j];
        for k in 0..3 {
            num[k] += pb.e[j] * pb.d[j][k];
        }
        if let Some(p) = pb.p {
            let d = sub(p[j], pb.x[j]);
            for k in 0..3 {
                num[k] += pb.b[j] * d[k];
            }
            den += pb.b[j];
        }
        *yj = if den > 0.0 { [num[0] / den, num[1] / den, num[2] / den] } else { [0.0; 3] };
    }
}

/// The bone-length term: `weight (|M_c - M_p| - lengths[c])^2` over the skeleton's bones.
#[derive(Debug, Clone, Copy)]
pub struct BoneTerm<'a> {
    pub weight: f64,
    pub lengths: &'a [f64],
}

/// Which joints' positions each joint's GP mean depends on: for joint `j` the columns
/// (joint indices) of its Jacobian row block, `j` first. The root never appears except as its
/// own column: the reference treats the retargeted input as independent of the root.
#[derive(Debug, Clone)]
pub struct Coupling {
    offsets: Vec<usize>,
    cols: Vec<usize>,
}

impl Coupling {
    /// No coupling: each residual block depends on its own joint only.
    pub fn diagonal(n_joints: usize) -> Self {
        Self { offsets: (0..=n_joints).collect(), cols: (0..n_joints).collect() }
    }

    /// From each joint's GP input joints (`inputs[j]`, indices checked by the caller).
    pub fn from_inputs(inputs: &[Vec<usize>], root: usize) -> Self {
        let mut offsets = vec![0];
        let mut cols = Vec::new();
        for (j, inp) in inputs.iter().enumerate() {
            let start = cols.len();
            cols.push(j);
            for &q in inp {
                if q != root && !cols[start..].contains(&q) {
                    cols.push(q);
                }
            }
            offsets.push(cols.len());
        }
        Self { offsets, cols }
    }

    pub fn n_joints(&self) -> usize {
        self.offsets.len() - 1
    }

    pub fn n_slots(&self) -> usize {
        self.cols.len()
    }

    /// The global slot indices of joint `j`'s row block.
    pub fn slots(&self, j: usize) -> std::ops::Range<usize> {
        self.offsets[j]..self.offsets[j + 1]
    }

    /// The joint of slot `s`.
    pub fn col(&self, s: usize) -> usize {
        self.cols[s]
    }

    /// The slot of column `q` in joint `j`'s row block, if any.
    pub fn slot_of(&self, j: usize, q: usize) -> Option<usize> {
        self.slots(j).find(|&s| self.cols[s] == q)
    }

    fn max_slots(&self) -> usize {
        (0..self.n_joints()).map(|j| self.slots(j).len()).max().unwrap_or(0)
    }
}

/// The GP mean as a function of the posture, for the coupled solve. `mean` evaluates a trial
/// posture; `accept` makes the last trial the current point; `gradient` gives `d mu / d M` at
/// the current point as 3x3 blocks (rows: the components of `mu_j`, columns: those of `M_q`), one per slot of
/// the [`Coupling`]. Separating the three lets the solver skip gradients of rejected trials.
pub trait MeanModel {
    fn mean(&mut self, posture: &[Vec3], mu: &mut [Vec3]);
    fn accept(&mut self);
    fn gradient(&mut self, dmu: &mut [Mat3]);
}

/// Damped steps tried per iteration before the solve stops. With the approximate Jacobian a
/// rejected step is a sign that the model's direction does not lower the true energy there:
/// on the benchmark sequence 98% of accepted steps were accepted at the first try, and 87% of
/// first rejections were followed by seven more (8 tries cost 8.96 factorisations a frame for
/// 4.64 iterations; 3 tries keep 99.5% of the accepted steps).
pub const MAX_TRIES: usize = 3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnResult {
    pub iterations: usize,
    pub energy: f64,
}

/// The sparsity of the normal equations and their symbolic Cholesky factorisation.
struct SparseNormal {
    /// Upper triangle (with the diagonal) of the pattern, column by column, in the joint
    /// order of `position`.
    pattern: SymbolicSparseColMat<usize>,
    symbolic: SymbolicCholesky<usize>,
    /// For coupled joints `qr`, `qc` with `qr` not after `qc` in the order, and each column
    /// `c` of `qc`'s three: the index of the stored entry of `qr`'s first component in that
    /// column (its rows follow; on a diagonal block only those up to `c`). `usize::MAX` where
    /// not coupled.
    block_base: Vec<[usize; 3]>,
    /// Each joint's place in the factorisation order.
    position: Vec<usize>,
    n_joints: usize,
    /// Index in the stored entries of each diagonal element (by unknown `3 j + c`).
    diagonal: Vec<usize>,
    /// The upper triangle of `H` as assembled, and its damped copy that is factorised.
    assembled: Vec<f64>,
    values: Vec<f64>,
    factor: Vec<f64>,
    /// The right-hand side and solution in the factorisation's order.
    rhs: Mat<f64>,
}

impl SparseNormal {
    /// The pattern of `H` for `coupling` and the skeleton's `bones`: joints `q1`, `q2` are
    /// coupled when both are columns of one joint's residual block or they share a bone.
    fn new(coupling: &Coupling, bones: &[(usize, usize)]) -> Result<Self, CoreError> {
        let nj = coupling.n_joints();
        let mut linked = vec![false; nj * nj];
        for j in 0..nj {
            linked[j * nj + j] = true;
            for s1 in coupling.slots(j) {
                for s2 in coupling.slots(j) {
                    linked[coupling.col(s1) * nj + coupling.col(s2)] = true;
                }
            }
        }
        for &(p, c) in bones {
            if p < nj && c < nj {
                linked[p * nj + c] = true;
                linked[c * nj + p] = true;
            }
        }
        let oom = |_| CoreError::OutOfMemory { what: "the symbolic Cholesky factorisation of the normal equations" };
        // A fill-reducing order of the joints (faer's AMD on the joint graph), so that each
        // joint's three unknowns stay together; the pattern is then stored in that order and
        // factorised as it is (no permutation per factorisation).
        let (mut col_ptr, mut row_idx) = (vec![0], Vec::new());
        for qc in 0..nj {
            row_idx.extend((0..=qc).filter(|&qr| linked[qr * nj + qc]));
            col_ptr.push(row_idx.len());
        }
        let joints = SymbolicSparseColMat::new_checked(nj, nj, col_ptr, None, row_idx);
        let amd = factorize_symbolic_cholesky(joints.as_ref(), Side::Upper, SymmetricOrdering::Amd, CholeskySymbolicParams::default()).map_err(oom)?;
        let order: Vec<usize> = amd.perm().map_or_else(|| (0..nj).collect(), |p| p.arrays().0.to_vec());
        let mut position = vec![0; nj];
        for (k, &q) in order.iter().enumerate() {
            position[q] = k;
        }
        let n = 3 * nj;
        let (mut col_ptr, mut row_idx, mut diagonal) = (vec![0], Vec::new(), vec![0; n]);
        let mut block_base = vec![[usize::MAX; 3]; nj * nj];
        // Upper triangle in the new order: column (k, c) holds the rows (k', c') <= (k, c) of
        // coupled joints; the block of a pair (qr, qc) with position[qr] < position[qc] (or the
        // diagonal block) has its three rows consecutive in each column.
        for (k, &qc) in order.iter().enumerate() {
            for c in 0..3 {
                for (k2, &qr) in order.iter().enumerate().take(k + 1) {
                    if !linked[qr * nj + qc] {
                        continue;
                    }
                    let rows = if k2 == k { 0..=c } else { 0..=2 };
                    block_base[qr * nj + qc][c] = row_idx.len();
                    for r in rows {
                        if k2 == k && r == c {
                            diagonal[3 * qc + c] = row_idx.len();
                        }
                        row_idx.push(3 * k2 + r);
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        let nnz = row_idx.len();
        let pattern = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
        let symbolic = factorize_symbolic_cholesky(pattern.as_ref(), Side::Upper, SymmetricOrdering::Identity, CholeskySymbolicParams::default()).map_err(oom)?;
        let factor = vec![0.0; symbolic.len_val()];
        Ok(Self { pattern, symbolic, block_base, position, n_joints: nj, diagonal, assembled: vec![0.0; nnz], values: vec![0.0; nnz], factor, rhs: Mat::zeros(n, 1) })
    }

    /// `H[3 qa + r, 3 qb + c] += v[r][c]` (and its mirror) for coupled joints `qa != qb`.
    #[inline]
    fn add_pair(&mut self, qa: usize, qb: usize, v: &Mat3) {
        if self.position[qa] < self.position[qb] {
            let base = self.block_base[qa * self.n_joints + qb];
            for (c, &b) in base.iter().enumerate() {
                for (r, row) in v.iter().enumerate() {
                    self.assembled[b + r] += row[c];
                }
            }
        } else {
            let base = self.block_base[qb * self.n_joints + qa];
            for (c, &b) in base.iter().enumerate() {
                for (r, x) in v[c].iter().enumerate() {
                    self.assembled[b + r] += x;
                }
            }
        }
    }

    /// `H[3 q + r, 3 q + c] += v[r][c]` for a symmetric `v` (a diagonal block: the entries
    /// `r <= c` are stored).
    #[inline]
    fn add_diagonal_block(&mut self, q: usize, v: &Mat3) {
        let base = self.block_base[q * self.n_joints + q];
        for (c, &b) in base.iter().enumerate() {
            for (r, row) in v.iter().enumerate().take(c + 1) {
                self.assembled[b + r] += row[c];
            }
        }
    }

    /// `H[i, i] += v`.
    #[inline]
    fn add_diagonal(&mut self, i: usize, v: f64) {
        self.assembled[self.diagonal[i]] += v;
    }

    fn scratch(&self) -> StackReq {
        StackReq::any_of(&[self.symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Spec::default()), self.symbolic.solve_in_place_scratch::<f64>(1, Par::Seq)])
    }
}

/// Workspace of the damped Gauss-Newton solve, sized once for a skeleton and a coupling.
pub struct GaussNewton {
    coupling: Coupling,
    normal: SparseNormal,
    g: Vec<f64>,
    delta: Mat<f64>,
    m: Vec<Vec3>,
    m_new: Vec<Vec3>,
    mu: Vec<Vec3>,
    mu_new: Vec<Vec3>,
    dmu: Vec<Mat3>,
    blocks: Vec<Mat3>,
    stack: MemBuffer,
}

impl GaussNewton {
    /// The workspace for `coupling` and the skeleton's `bones` (the bone term's pattern);
    /// fails only when the symbolic factorisation cannot allocate.
    pub fn new(coupling: Coupling, bones: &[(usize, usize)]) -> Result<Self, CoreError> {
        let n_joints = coupling.n_joints();
        let n = 3 * n_joints;
        let normal = SparseNormal::new(&coupling, bones)?;
        Ok(Self {
            stack: MemBuffer::new(normal.scratch()),
            normal,
            g: vec![0.0; n],
            delta: Mat::zeros(n, 1),
            m: vec![[0.0; 3]; n_joints],
            m_new: vec![[0.0; 3]; n_joints],
            mu: vec![[0.0; 3]; n_joints],
            mu_new: vec![[0.0; 3]; n_joints],
            dmu: vec![MAT3_ZERO; coupling.n_slots()],
            blocks: vec![MAT3_ZERO; coupling.max_slots()],
            coupling,
        })
    }

    pub fn coupling(&self) -> &Coupling {
        &self.coupling
    }

    /// The posture of the last solve.
    pub fn solution(&self) -> &[Vec3] {
        &self.m
    }

    /// Minimise the energy from the warm start `m0`. `mean` None keeps the GP inputs fixed
    /// (`mu = pb.mu`): the closed form's quadratic plus the bone term. The result is in
    /// [`Self::solution`].
    #[allow(clippy::too_many_arguments)] // the reference's signature, one argument per concept
    pub fn solve(
        &mut self,
        pb: &FrameProblem<'_>,
        m0: &[Vec3],
        skeleton: &Skeleton,
        mut mean: Option<&mut dyn MeanModel>,
        bone: Option<BoneTerm<'_>>,
        iterations: usize,
        tol: f64,
    ) -> GnResult {
        let bone = bone.filter(|b| b.weight > 0.0);
        self.m.copy_from_slice(m0);
        match mean.as_deref_mut() {
            Some(f) => {
                f.mean(&self.m, &mut self.mu);
                f.accept();
            }
            None => self.mu.copy_from_slice(pb.mu),
        }
        self.dmu.fill(MAT3_ZERO);
        let mut dmu_current = mean.is_none();
        let mut e = energy(pb, &self.m, &self.mu, skeleton, bone);
        let mut lam = 1e-6;
        let mut done = 0;
        for it in 0..iterations {
            done = it + 1;
            if !dmu_current {
                if let Some(f) = mean.as_deref_mut() {
                    f.gradient(&mut self.dmu);
                }
                dmu_current = true;
            }
            self.assemble(pb, skeleton, bone);
            let mut accepted_max = None;
            for _ in 0..MAX_TRIES {
                if !self.damped_step(lam) {
                    lam *= 10.0;
                    continue;
                }
                for (j, mj) in self.m_new.iter_mut().enumerate() {
                    *mj = add(self.m[j], [self.delta[(3 * j, 0)], self.delta[(3 * j + 1, 0)], self.delta[(3 * j + 2, 0)]]);
                }
                match mean.as_deref_mut() {
                    Some(f) => f.mean(&self.m_new, &mut self.mu_new),
                    None => self.mu_new.copy_from_slice(pb.mu),
                }
                let e_new = energy(pb, &self.m_new, &self.mu_new, skeleton, bone);
                if e_new <= e {
                    std::mem::swap(&mut self.m, &mut self.m_new);
                    std::mem::swap(&mut self.mu, &mut self.mu_new);
                    if let Some(f) = mean.as_deref_mut() {
                        f.accept();
                        dmu_current = false;
                    }
                    e = e_new;
                    lam = (lam / 10.0).max(1e-9);
                    accepted_max = Some(max_abs(self.delta.col_as_slice(0)));
                    break;
                }
                lam *= 10.0;
            }
            match accepted_max {
                Some(step) if step >= tol => {}
                _ => break,
            }
        }
        GnResult { iterations: done, energy: e }
    }

    /// `H = Jᵀ J` (each joint pair once, into the sparse pattern's upper triangle) and
    /// `g = Jᵀ res` at the current point, from the residuals' block structure.
    fn assemble(&mut self, pb: &FrameProblem<'_>, skeleton: &Skeleton, bone: Option<BoneTerm<'_>>) {
        let Self { coupling, normal, g, m, mu, dmu, blocks, .. } = self;
        normal.assembled.fill(0.0);
        g.fill(0.0);
        for j in 0..coupling.n_joints() {
            let ws = (pb.a / pb.var[j]).sqrt();
            let d = sub(sub(m[j], pb.x[j]), mu[j]);
            let res = [ws * d[0], ws * d[1], ws * d[2]];
            let slots = coupling.slots(j);
            // B_s = ws (delta_{q=j} I - dmu_s): the spatial residual's Jacobian blocks.
            for (b, s) in blocks.iter_mut().zip(slots.clone()) {
                let own = coupling.col(s) == j;
                for r in 0..3 {
                    for c in 0..3 {
                        let eye = if own && r == c { 1.0 } else { 0.0 };
                        b[r][c] = ws * (eye - dmu[s][r][c]);
                    }
                }
            }
            for (i1, s1) in slots.clone().enumerate() {
                let q1 = coupling.col(s1);
                let b1 = &blocks[i1];
                for c in 0..3 {
                    g[3 * q1 + c] += b1[0][c] * res[0] + b1[1][c] * res[1] + b1[2][c] * res[2];
                }
                // Each pair of joints once (q1 >= q2; a joint's columns differ): `H` is symmetric.
                for (i2, s2) in slots.clone().enumerate() {
                    let q2 = coupling.col(s2);
                    if q1 < q2 {
                        continue;
                    }
                    let b2 = &blocks[i2];
                    let mut v = MAT3_ZERO;
                    for (c1, row) in v.iter_mut().enumerate() {
                        for (c2, x) in row.iter_mut().enumerate() {
                            *x = b1[0][c1] * b2[0][c2] + b1[1][c1] * b2[1][c2] + b1[2][c1] * b2[2][c2];
                        }
                    }
                    if q1 == q2 {
                        normal.add_diagonal_block(q1, &v);
                    } else {
                        normal.add_pair(q1, q2, &v);
                    }
                }
            }
            let sr = pb.c[j].sqrt() * pb.r[j];
            let se = pb.e[j].sqrt();
            let sb = if pb.p.is_some() { pb.b[j].sqrt() } else { 0.0 };
            let dx = sub(m[j], pb.x[j]);
            let dd = sub(dx, pb.d[j]);
            let dp = pb.p.map_or([0.0; 3], |p| sub(m[j], p[j]));
            for k in 0..3 {
                let i = 3 * j + k;
                g[i] += sr * (sr * dx[k]) + se * (se * dd[k]);
                normal.add_diagonal(i, sr * sr + se * se);
                if pb.p.is_some() {
                    g[i] += sb * (sb * dp[k]);
                    normal.add_diagonal(i, sb * sb);
                }
            }
        }
        if let Some(bone) = bone {
            let sw = bone.weight.sqrt();
            for &(p, c) in skeleton.bones() {
                let d = sub(m[c], m[p]);
                let n = norm(d);
                let u = if n > 1e-12 { [sw * (d[0] / n), sw * (d[1] / n), sw * (d[2] / n)] } else { [0.0; 3] };
                let res = sw * (n - bone.lengths[c]);
                let mut v = MAT3_ZERO;
                for k1 in 0..3 {
                    g[3 * c + k1] += u[k1] * res;
                    g[3 * p + k1] -= u[k1] * res;
                    for k2 in 0..3 {
                        v[k1][k2] = u[k1] * u[k2];
                    }
                }
                normal.add_diagonal_block(c, &v);
                normal.add_diagonal_block(p, &v);
                let neg = v.map(|row| row.map(|x| -x));
                normal.add_pair(c, p, &neg);
            }
        }
    }

    /// `delta = -(H + lam diag(diag H + 1e-12))^-1 g`; false when the Cholesky fails (the
    /// reference's `LinAlgError`, on which it raises lambda).
    fn damped_step(&mut self, lam: f64) -> bool {
        let Self { normal, g, delta, stack, .. } = self;
        normal.values.copy_from_slice(&normal.assembled);
        for &t in &normal.diagonal {
            let hii = normal.assembled[t];
            normal.values[t] = hii + lam * (hii + 1e-12);
        }
        let a = SparseColMatRef::new(normal.pattern.as_ref(), &normal.values);
        let factor = normal.symbolic.factorize_numeric_llt(&mut normal.factor, a, Side::Upper, LltRegularization::default(), Par::Seq, MemStack::new(stack), Spec::default());
        let Ok(llt) = factor else { return false };
        let rhs = &mut normal.rhs;
        for (q, &k) in normal.position.iter().enumerate() {
            for c in 0..3 {
                rhs[(3 * k + c, 0)] = -g[3 * q + c];
            }
        }
        llt.solve_in_place_with_conj(Conj::No, rhs.as_mut(), Par::Seq, MemStack::new(stack));
        for (q, &k) in normal.position.iter().enumerate() {
            for c in 0..3 {
                delta[(3 * q + c, 0)] = rhs[(3 * k + c, 0)];
            }
        }
        true
    }
}

/// `max |v|`. An accepted step is finite (a NaN step gives a NaN energy, never accepted).
fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |acc: f64, x| acc.max(x.abs()))
}

/// The energy `sum(residual^2)`, residuals in the reference's order.
pub fn energy(pb: &FrameProblem<'_>, m: &[Vec3], mu: &[Vec3], skeleton: &Skeleton, bone: Option<BoneTerm<'_>>) -> f64 {
    let mut e = 0.0;
    for (j, &mj) in m.iter().enumerate() {
        let ws = (pb.a / pb.var[j]).sqrt();
        let d = sub(sub(mj, pb.x[j]), mu[j]);
        for v in d {
            let r = ws * v;
            e += r * r;
        }
    }
    for j in 0..m.len() {
        let sr = pb.c[j].sqrt() * pb.r[j];
        for v in sub(m[j], pb.x[j]) {
            let r = sr * v;
            e += r * r;
        }
    }
    for j in 0..m.len() {
        let se = pb.e[j].sqrt();
        for v in sub(sub(m[j], pb.x[j]), pb.d[j]) {
            let r = se * v;
            e += r * r;
        }
    }
    if let Some(p) = pb.p {
        for j in 0..m.len() {
            let sb = pb.b[j].sqrt();
            for v in sub(m[j], p[j]) {
                let r = sb * v;
                e += r * r;
            }
        }
    }
    if let Some(bone) = bone.filter(|b| b.weight > 0.0) {
        let sw = bone.weight.sqrt();
        for &(p, c) in skeleton.bones() {
            let r = sw * (norm(sub(m[c], m[p])) - bone.lengths[c]);
            e += r * r;
        }
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    struct Problem {
        x: Vec<Vec3>,
        mu: Vec<Vec3>,
        var: Vec<f64>,
        p: Vec<Vec3>,
        b: Vec<f64>,
        c: Vec<f64>,
        r: Vec<f64>,
        e: Vec<f64>,
        d: Vec<Vec3>,
    }

    fn random_problem(rng: &mut ChaCha8Rng, j: usize) -> Problem {
        let mut v3 = |s: f64| -> Vec<Vec3> { (0..j).map(|_| [rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s)]).collect() };
        let x = v3(1.0);
        let mu = v3(0.05);
        let dp = v3(0.02);
        let d = v3(0.05);
        let p = x.iter().zip(&dp).map(|(a, b)| add(*a, *b)).collect();
        Problem {
            x,
            mu,
            p,
            d,
            e: (0..j).map(|_| rng.random_range(0.0..80.0)).collect(),
            var: (0..j).map(|_| rng.random_range(1e-4..1e-3)).collect(),
            b: (0..j).map(|_| rng.random_range(0.0..50.0)).collect(),
            c: (0..j).map(|_| rng.random_range(0.0..100.0)).collect(),
            r: (0..j).map(|_| rng.random_range(0.0..1.0)).collect(),
        }
    }

    #[test]
    fn closed_form_equals_gauss_newton_on_the_quadratic_case() {
        let sk = Skeleton::kinect_v1();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut gn = GaussNewton::new(Coupling::diagonal(20), sk.bones()).unwrap();
        for _ in 0..10 {
            let pr = random_problem(&mut rng, 20);
            for with_p in [true, false] {
                let pb = FrameProblem { x: &pr.x, mu: &pr.mu, var: &pr.var, p: with_p.then_some(&pr.p[..]), a: 0.3, b: &pr.b, c: &pr.c, r: &pr.r, e: &pr.e, d: &pr.d };
                let mut y = vec![[0.0; 3]; 20];
                solve_closed(&pb, &mut y);
                let m0: Vec<Vec3> = pr.x.iter().map(|v| add(*v, [0.3; 3])).collect();
                let res = gn.solve(&pb, &m0, &sk, None, None, 5, 1e-12);
                assert!(res.iterations >= 2);
                for j in 0..20 {
                    let closed = add(pr.x[j], y[j]);
                    for k in 0..3 {
                        assert!((gn.solution()[j][k] - closed[k]).abs() < 1e-9);
                    }
                }
                // The closed form is the minimiser: its gradient vanishes.
                for j in 0..20 {
                    for k in 0..3 {
                        let mut grad = 2.0 * pb.a / pb.var[j] * (y[j][k] - pb.mu[j][k]) + 2.0 * pb.c[j] * pb.r[j] * pb.r[j] * y[j][k] + 2.0 * pb.e[j] * (y[j][k] - pb.d[j][k]);
                        if with_p {
                            grad += 2.0 * pb.b[j] * (pr.x[j][k] + y[j][k] - pr.p[j][k]);
                        }
                        assert!(grad.abs() < 1e-7 * (1.0 + pb.a / pb.var[j]), "grad {grad}");
                    }
                }
            }
        }
    }

    #[test]
    fn bone_term_pulls_towards_the_target_lengths_and_lowers_the_energy() {
        let sk = Skeleton::kinect_v1();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let pr = random_problem(&mut rng, 20);
        let lengths: Vec<f64> = (0..20).map(|j| sk.parent(j).map_or(0.0, |p| norm(sub(pr.x[j], pr.x[p])) * 0.9)).collect();
        let pb = FrameProblem { x: &pr.x, mu: &pr.mu, var: &pr.var, p: Some(&pr.p), a: 0.3, b: &pr.b, c: &pr.c, r: &pr.r, e: &pr.e, d: &pr.d };
        let bone = BoneTerm { weight: 5000.0, lengths: &lengths };
        let mut gn = GaussNewton::new(Coupling::diagonal(20), sk.bones()).unwrap();
        let e0 = energy(&pb, &pr.x, &pr.mu, &sk, Some(bone));
        let res = gn.solve(&pb, &pr.x, &sk, None, Some(bone), 20, 1e-10);
        assert!(res.energy < e0);
        assert!((energy(&pb, gn.solution(), &pr.mu, &sk, Some(bone)) - res.energy).abs() < 1e-12 * res.energy);
        let m = gn.solution().to_vec();
        let err = |post: &[Vec3]| sk.bones().iter().map(|&(p, c)| (norm(sub(post[c], post[p])) - lengths[c]).abs()).sum::<f64>();
        assert!(err(&m) < err(&pr.x));
    }

    /// The joint order leaves no fill on `kinect_v1`'s neighbour coupling (the factor has the
    /// pattern's entries), and the sparse solve equals a dense one.
    #[test]
    fn sparse_normal_equations_have_no_fill_and_solve_exactly() {
        let sk = Skeleton::kinect_v1();
        let coupling = Coupling::from_inputs(&crate::Model::neighbour_inputs(&sk), sk.root());
        let mut gn = GaussNewton::new(coupling, sk.bones()).unwrap();
        assert_eq!(gn.normal.symbolic.len_val(), gn.normal.assembled.len());
        assert_eq!(gn.normal.assembled.len(), 462);
        // A random symmetric positive definite H on the pattern: assemble it, solve, compare.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut dense = Mat::<f64>::zeros(60, 60);
        gn.normal.assembled.fill(0.0);
        for j in 0..20 {
            let slots: Vec<usize> = gn.coupling.slots(j).map(|s| gn.coupling.col(s)).collect();
            let b: Vec<Mat3> = slots.iter().map(|_| std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))).collect();
            for (i1, &q1) in slots.iter().enumerate() {
                for (i2, &q2) in slots.iter().enumerate() {
                    let v: Mat3 = std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| b[i1][k][r] * b[i2][k][c]).sum()));
                    for r in 0..3 {
                        for c in 0..3 {
                            dense[(3 * q1 + r, 3 * q2 + c)] += v[r][c];
                        }
                    }
                    if q1 == q2 {
                        gn.normal.add_diagonal_block(q1, &v);
                    } else if q1 > q2 {
                        gn.normal.add_pair(q1, q2, &v);
                    }
                }
            }
            for i in 3 * j..3 * j + 3 {
                dense[(i, i)] += 1.0;
                gn.normal.add_diagonal(i, 1.0);
            }
        }
        for (i, g) in gn.g.iter_mut().enumerate() {
            *g = (i as f64 * 0.37).sin();
        }
        assert!(gn.damped_step(0.0));
        let rhs = Mat::<f64>::from_fn(60, 1, |i, _| -(i as f64 * 0.37).sin());
        let want = faer::linalg::solvers::Solve::solve(&dense.llt(faer::Side::Lower).unwrap(), &rhs);
        for i in 0..60 {
            assert!((gn.delta[(i, 0)] - want[(i, 0)]).abs() < 1e-10, "{i}: {} vs {}", gn.delta[(i, 0)], want[(i, 0)]);
        }
    }

    #[test]
    fn coupling_slots() {
        let inputs = vec![vec![0, 1, 2], vec![1, 0], vec![2, 1, 1]];
        let c = Coupling::from_inputs(&inputs, 0);
        assert_eq!(c.slots(0).map(|s| c.col(s)).collect::<Vec<_>>(), vec![0, 1, 2]);
        assert_eq!(c.slots(1).map(|s| c.col(s)).collect::<Vec<_>>(), vec![1]);
        assert_eq!(c.slots(2).map(|s| c.col(s)).collect::<Vec<_>>(), vec![2, 1]);
        assert_eq!(c.slot_of(2, 1), Some(c.slots(2).start + 1));
        assert_eq!(c.slot_of(1, 0), None);
    }
}
