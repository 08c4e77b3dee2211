//! The online reconstruction of one user's skeleton stream, as
//! `kinect_recon.reference.reconstructor.Reconstructor` (the per-frame steps are listed there).
//!
//! A [`Reconstructor`] owns its state (the last two raw postures, reconstructions and times, the
//! body frame, the bone-length window, the vertical estimate) and every buffer a frame needs,
//! sized at construction: [`Reconstructor::step`] does not allocate.

use std::sync::Arc;

use crate::model::{EnergyConfig, Form, Model, SolverKind, UpMode};
use crate::normalize::{body_frame, median_of_sorted, retarget, subject_scale, usable, BodyFrame, CAMERA_UP, MIN_BONE, NOT_TRACKED, TRACKED};
use crate::reliability::reliability;
use crate::solver::{solve_closed, BoneTerm, FrameProblem, GaussNewton, MeanModel};
use crate::sparse_gp::SparseGp;
use crate::vec3::{add, load, norm, scale, store, sub, Mat3, Vec3, MAT3_ZERO, ZERO};
use crate::{CoreError, RunError};

/// Variance of `2 M1 - M2` per unit variance of each estimate: `1^2 + 2^2`.
pub const PREDICTION_VARIANCE_FACTOR: f64 = 5.0;
/// s: the shortest frame step the temporal weights see (a shorter one, a clock glitch, weighs
/// as this), so that they stay finite.
pub const MIN_STEP: f64 = 1e-9;
/// Frames of tracked bone lengths kept for the user's length estimate.
pub const BONE_WINDOW: usize = 90;
/// Tracked frames averaged for the vertical in [`UpMode::Auto`].
pub const UP_FRAMES: usize = 30;

/// Diagnostics of the last frame (independent flags, as the reference's `FrameInfo`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[allow(clippy::struct_excessive_bools)]
pub struct FrameInfo {
    /// The state was dropped before this frame: the gap exceeded `max_gap` (temporal history)
    /// or the root teleported (everything, see `teleport`).
    pub reset: bool,
    /// The root jumped further than a person moves (`teleport_speed`, `teleport_min`): another
    /// person took over the stream and the user's state was forgotten.
    pub teleport: bool,
    /// No joint of the frame was tracked or inferred (or all were non-finite): the output holds
    /// the previous output (zeros before any).
    pub held: bool,
    /// No body frame yet: the input was returned (non-finite joints as zeros).
    pub passthrough: bool,
    pub iterations: usize,
    pub scale: f64,
}

/// What happened to a frame, as one code (the Python `last_status` and `run`'s status array).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum FrameStatus {
    /// Reconstructed (or passed through) normally.
    Ok = 0,
    /// Nothing tracked: the previous output was held.
    Held = 1,
    /// The state was reset before this frame (a long gap or a teleport).
    Reset = 2,
}

impl FrameInfo {
    pub fn status(&self) -> FrameStatus {
        if self.held {
            FrameStatus::Held
        } else if self.reset {
            FrameStatus::Reset
        } else {
            FrameStatus::Ok
        }
    }
}

/// The last [`BONE_WINDOW`] lengths of each bone, kept both in arrival order (to know which
/// one leaves) and sorted (so the median is a lookup, not a sort per frame).
#[derive(Debug, Clone)]
struct BoneWindow {
    ring: Vec<f64>,
    sorted: Vec<f64>,
    count: Vec<usize>,
}

impl BoneWindow {
    fn new(n_joints: usize) -> Self {
        Self { ring: vec![0.0; n_joints * BONE_WINDOW], sorted: vec![0.0; n_joints * BONE_WINDOW], count: vec![0; n_joints] }
    }

    fn clear(&mut self) {
        self.count.fill(0);
    }

    fn push(&mut self, j: usize, value: f64) {
        let n = self.count[j];
        let slot = n % BONE_WINDOW;
        let base = j * BONE_WINDOW;
        let mut fill = n.min(BONE_WINDOW);
        let sorted = &mut self.sorted[base..base + BONE_WINDOW];
        if n >= BONE_WINDOW {
            let old = self.ring[base + slot];
            // `old` is in the sorted window (the same bits went into both); `min` only keeps an
            // impossible miss from indexing past the end.
            let pos = sorted[..fill].partition_point(|v| v.total_cmp(&old).is_lt()).min(fill - 1);
            sorted.copy_within(pos + 1..fill, pos);
            fill -= 1;
        }
        let pos = sorted[..fill].partition_point(|v| v.total_cmp(&value).is_lt());
        sorted.copy_within(pos..fill, pos + 1);
        sorted[pos] = value;
        self.ring[base + slot] = value;
        self.count[j] = n + 1;
    }

    /// The median of bone `j`'s window (NumPy's median of the same values), None if empty.
    fn median(&self, j: usize) -> Option<f64> {
        let fill = self.count[j].min(BONE_WINDOW);
        (fill > 0).then(|| median_of_sorted(&self.sorted[j * BONE_WINDOW..j * BONE_WINDOW + fill]))
    }
}

/// Scratch of the coupled solve's GP mean: retargeted postures and kernel rows for the current
/// point and a trial point (`cur` says which is which), so a rejected trial costs no gradient.
#[derive(Debug, Clone)]
struct CoupledScratch {
    f: [Vec<Vec3>; 2],
    e: [Vec<f64>; 2],
    /// Each joint's fallback weight at the current and the trial point.
    g: [Vec<f64>; 2],
    cur: usize,
    feat: Vec<f64>,
    w: Vec<f64>,
    grad: Vec<f64>,
}

struct CoupledMean<'a> {
    model: &'a Model,
    scale: f64,
    s: &'a mut CoupledScratch,
}

impl MeanModel for CoupledMean<'_> {
    fn mean(&mut self, posture: &[Vec3], mu: &mut [Vec3]) {
        let (model, s) = (self.model, &mut *self.s);
        let t = 1 - s.cur;
        let stride = model.max_inducing();
        retarget(posture, model.skeleton(), model.ref_lengths(), model.ref_dirs(), &mut s.f[t]);
        for (j, mj) in mu.iter_mut().enumerate() {
            *mj = match model.gp(j) {
                Some(gp) => {
                    let feat = &mut s.feat[..gp.input_dim()];
                    model.features(&s.f[t], j, feat);
                    let (m, g) = gp.gated_mean_into(feat, &mut s.e[t][j * stride..(j + 1) * stride]);
                    s.g[t][j] = g;
                    scale(self.scale, m)
                }
                None => ZERO,
            };
        }
    }

    fn accept(&mut self) {
        self.s.cur = 1 - self.s.cur;
    }

    fn gradient(&mut self, dmu: &mut [Mat3]) {
        let (model, s) = (self.model, &mut *self.s);
        let (c, stride) = (s.cur, model.max_inducing());
        dmu.fill(MAT3_ZERO);
        for j in 0..model.n_joints() {
            let Some(gp) = model.gp(j) else { continue };
            let d = gp.input_dim();
            let feat = &mut s.feat[..d];
            model.features(&s.f[c], j, feat);
            gp.mean_gradient_into(feat, &s.e[c][j * stride..(j + 1) * stride], s.g[c][j], &mut s.w, &mut s.grad);
            // d x / d M_q ~ I / s and mu = s * mean: the blocks are the kernel gradient's.
            for (k, slot) in model.input_slots(j).iter().enumerate() {
                let Some(slot) = *slot else { continue };
                for (p, row) in dmu[slot].iter_mut().enumerate() {
                    for (q, v) in row.iter_mut().enumerate() {
                        *v += s.grad[p * d + 3 * k + q];
                    }
                }
            }
        }
    }
}

/// Two-slot history, newest last in the reference's lists.
#[derive(Debug, Clone)]
struct History {
    len: usize,
    newest: usize,
    times: [f64; 2],
    raw: [Vec<Vec3>; 2],
    rec: [Vec<Vec3>; 2],
}

impl History {
    fn new(n: usize) -> Self {
        Self { len: 0, newest: 0, times: [0.0; 2], raw: [vec![ZERO; n], vec![ZERO; n]], rec: [vec![ZERO; n], vec![ZERO; n]] }
    }

    fn older(&self) -> usize {
        1 - self.newest
    }

    fn push(&mut self, time: f64, raw: &[Vec3], rec: &[Vec3]) {
        let slot = if self.len == 0 { self.newest } else { self.older() };
        self.times[slot] = time;
        self.raw[slot].copy_from_slice(raw);
        self.rec[slot].copy_from_slice(rec);
        self.newest = slot;
        self.len = (self.len + 1).min(2);
    }
}

/// The per-frame buffers.
#[derive(Debug, Clone)]
struct Scratch {
    x: Vec<Vec3>,
    st: Vec<u8>,
    xl: Vec<Vec3>,
    xc: Vec<Vec3>,
    prev: [Vec<Vec3>; 2],
    p: Vec<Vec3>,
    f: Vec<Vec3>,
    mu: Vec<Vec3>,
    var: Vec<f64>,
    y: Vec<Vec3>,
    m: Vec<Vec3>,
    b: Vec<f64>,
    c: Vec<f64>,
    r: Vec<f64>,
    /// Continuity weights and the previous correction `D` (body frame).
    e: Vec<f64>,
    d: Vec<Vec3>,
    rel: Vec<f64>,
    /// Per joint the GP's relative latent variance `r` at this frame's input (NaN: no GP).
    nov: Vec<f64>,
    user_len: Vec<f64>,
    ratios: Vec<f64>,
    feat: Vec<f64>,
    /// Features of four frames (`max_input_dim` apart), for the blocked predictions.
    feat4: Vec<f64>,
    /// Kernel rows of up to four frames.
    k: Vec<f64>,
}

/// Online reconstruction of one user's stream with a trained [`Model`].
pub struct Reconstructor {
    model: Arc<Model>,
    config: EnergyConfig,
    hist: History,
    frame: Option<BodyFrame>,
    /// The last frame's imputed body-frame observation, once there is one: what a joint that is
    /// not tracked takes (held, not extrapolated, as the reference).
    held: Vec<Vec3>,
    has_held: bool,
    bones: BoneWindow,
    up_sum: Vec3,
    up_n: usize,
    /// The root's last non-missing position and its time, for the teleport test.
    last_root: Option<(Vec3, f64)>,
    /// The last output in camera space (what a held frame repeats), once there is one.
    last_out: Vec<Vec3>,
    has_last_out: bool,
    info: FrameInfo,
    /// The last frame's novelty (see [`Self::novelty`]).
    novelty: f64,
    s: Scratch,
    coupled: CoupledScratch,
    gn: GaussNewton,
    /// [`Model::carried_corrections`], once per reconstructor.
    carry: Vec<(usize, Vec<(usize, f64)>)>,
}

impl Reconstructor {
    pub fn new(model: Arc<Model>, config: EnergyConfig) -> Result<Self, CoreError> {
        config.validate()?;
        let n = model.n_joints();
        let (mm, md) = (model.max_inducing(), model.max_input_dim());
        let v3 = || vec![ZERO; n];
        let s = Scratch {
            x: v3(),
            st: vec![0; n],
            xl: v3(),
            xc: v3(),
            prev: [v3(), v3()],
            p: v3(),
            f: v3(),
            mu: v3(),
            var: vec![0.0; n],
            y: v3(),
            m: v3(),
            b: vec![0.0; n],
            c: vec![0.0; n],
            r: vec![0.0; n],
            e: vec![0.0; n],
            d: v3(),
            rel: vec![0.0; n],
            nov: vec![f64::NAN; n],
            user_len: vec![0.0; n],
            ratios: vec![0.0; n],
            feat: vec![0.0; md],
            feat4: vec![0.0; 4 * md],
            k: vec![0.0; 4 * mm],
        };
        let coupled = CoupledScratch { f: [v3(), v3()], e: [vec![0.0; n * mm], vec![0.0; n * mm]], g: [vec![1.0; n], vec![1.0; n]], cur: 0, feat: vec![0.0; md], w: vec![0.0; 3 * mm], grad: vec![0.0; 3 * md] };
        let gn = GaussNewton::new(model.coupling().clone(), model.skeleton().bones())?;
        Ok(Self {
            hist: History::new(n),
            frame: None,
            held: vec![ZERO; n],
            has_held: false,
            bones: BoneWindow::new(n),
            up_sum: ZERO,
            up_n: 0,
            last_root: None,
            last_out: vec![ZERO; n],
            has_last_out: false,
            info: FrameInfo { scale: 1.0, ..FrameInfo::default() },
            novelty: f64::NAN,
            s,
            coupled,
            gn,
            carry: model.carried_corrections(),
            model,
            config,
        })
    }

    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    pub fn config(&self) -> &EnergyConfig {
        &self.config
    }

    pub fn n_joints(&self) -> usize {
        self.model.n_joints()
    }

    /// Diagnostics of the last frame.
    pub fn info(&self) -> FrameInfo {
        self.info
    }

    /// How far the last frame lies from the training data: the mean over the joints with a GP
    /// of `r = var_latent / var_far` at the frame's GP inputs (0 on the data, 1 where the GPs
    /// know nothing; the reference's `kinect_recon.novelty`). NaN for a frame without a body
    /// frame (held or passed through) or a model without GPs.
    pub fn novelty(&self) -> f64 {
        self.novelty
    }

    /// The reliability of the last frame that was not passed through.
    pub fn reliability(&self) -> &[f64] {
        &self.s.r
    }

    /// Forget the user: history, body frame, bone lengths, vertical estimate, last output.
    pub fn reset(&mut self) {
        self.hist.len = 0;
        self.forget_user();
        self.has_last_out = false;
        self.info = FrameInfo { scale: 1.0, ..FrameInfo::default() };
        self.novelty = f64::NAN;
    }

    /// The per-user state `prepare` owns (all but the history and the last output).
    fn forget_user(&mut self) {
        self.frame = None;
        self.has_held = false;
        self.bones.clear();
        self.up_sum = ZERO;
        self.up_n = 0;
        self.last_root = None;
    }

    /// The output of a frame with no body frame: the previous output where `info.held`, else
    /// the input; non-finite joints as zeros. It becomes the last output.
    fn unanchored_output(&mut self, info: &FrameInfo, positions: &[f64], out: &mut [f64]) {
        self.novelty = f64::NAN;
        for j in 0..self.n_joints() {
            let p = load(positions, j);
            let v = if info.held && self.has_last_out {
                self.last_out[j]
            } else if !info.held && usable(p) {
                p
            } else {
                ZERO
            };
            store(out, j, v);
            self.last_out[j] = v;
        }
        self.has_last_out = true;
    }

    /// The user's bone lengths so far (the reference lengths where no bone was seen yet).
    pub fn user_lengths(&self, out: &mut [f64]) -> Result<(), CoreError> {
        check_len("user_lengths out", self.n_joints(), out.len())?;
        fill_user_lengths(&self.bones, &self.model, out);
        Ok(())
    }

    /// GP means and noisy variances of every joint at a retargeted body-frame posture
    /// (`features` (J, 3) row-major), unscaled: the reference's `_predict(F, 1.0)`.
    pub fn predict(&mut self, features: &[f64], mu: &mut [f64], var: &mut [f64]) -> Result<(), CoreError> {
        let n = self.n_joints();
        check_len("features (J x 3)", 3 * n, features.len())?;
        check_len("mean out (J x 3)", 3 * n, mu.len())?;
        check_len("variance out", n, var.len())?;
        for j in 0..n {
            self.s.f[j] = load(features, j);
        }
        self.predict_all(1.0);
        for j in 0..n {
            store(mu, j, self.s.mu[j]);
        }
        var.copy_from_slice(&self.s.var);
        Ok(())
    }

    /// `s.mu`, `s.var` from the retargeted posture in `s.f`.
    fn predict_all(&mut self, scale_: f64) {
        let (model, s) = (&*self.model, &mut self.s);
        for j in 0..model.n_joints() {
            let Some(gp) = model.gp(j) else {
                s.mu[j] = ZERO;
                s.var[j] = 1.0;
                continue;
            };
            let feat = &mut s.feat[..gp.input_dim()];
            model.features(&s.f, j, feat);
            let (m, v) = gp.predict_into(feat, &mut s.k, true);
            s.mu[j] = scale(scale_, m);
            s.var[j] = v * scale_ * scale_;
            s.nov[j] = gp.relative_variance(v - gp.noise_variance());
        }
    }

    fn up(&mut self) -> Vec3 {
        if self.model.up() == UpMode::Camera {
            return CAMERA_UP;
        }
        let sk = self.model.skeleton();
        let (r, t) = (sk.root(), sk.spine_top());
        if self.up_n < UP_FRAMES && self.s.st[r] == TRACKED && self.s.st[t] == TRACKED {
            let d = sub(self.s.x[t], self.s.x[r]);
            let n = norm(d);
            if n > 1e-6 {
                self.up_sum = add(self.up_sum, [d[0] / n, d[1] / n, d[2] / n]);
                self.up_n += 1;
            }
        }
        if self.up_n == 0 {
            return CAMERA_UP;
        }
        let n = norm(self.up_sum);
        [self.up_sum[0] / n, self.up_sum[1] / n, self.up_sum[2] / n]
    }

    /// Reconstruct one frame: `positions` (J, 3) row-major, metres, camera space; `states` (J)
    /// 0/1/2; `time` seconds. The result goes to `out` (J, 3). Non-finite joints count as not
    /// tracked. Errors leave the state untouched.
    pub fn step(&mut self, positions: &[f64], states: &[u8], time: f64, out: &mut [f64]) -> Result<FrameInfo, CoreError> {
        let n = self.n_joints();
        check_len("positions (J x 3)", 3 * n, positions.len())?;
        check_len("states", n, states.len())?;
        check_len("out (J x 3)", 3 * n, out.len())?;
        let last = (self.hist.len > 0).then(|| self.hist.times[self.hist.newest]);
        let (mut info, frame) = self.prepare(positions, states, time, last)?;
        if info.reset {
            self.hist.len = 0;
        }
        let Some(frame) = frame else {
            // Nothing tracked (hold), or nothing to anchor the body to yet (pass through).
            self.unanchored_output(&info, positions, out);
            self.info = info;
            return Ok(info);
        };
        self.predict_all(info.scale);
        info.iterations = self.finish(&frame, time, info.scale, out);
        self.pass_through(positions, states, out);
        self.carry_corrections(out);
        self.info = info;
        Ok(info)
    }

    /// The joints absent from the training sensor ([`Model::with_absent`]) and the joints left
    /// uncorrected ([`Model::with_passthrough`]) are passed through: their output is the input
    /// wherever the sensor tracks or infers them and the position is usable (elsewhere, as for
    /// any lost joint, the imputed position: the NumPy reference's rule).
    fn pass_through(&self, positions: &[f64], states: &[u8], out: &mut [f64]) {
        if !self.model.has_passed_joints() {
            return;
        }
        for j in 0..self.n_joints() {
            let p = load(positions, j);
            let passed = (self.model.is_absent(j) || self.model.passes_through(j)) && states[j] != NOT_TRACKED;
            if passed && usable(p) {
                store(out, j, p);
            }
        }
    }

    /// The joints the model has no GP for take the carried corrections
    /// ([`Model::carried_corrections`]) of the joints with one: their output moves by the
    /// weighted sum of those joints' final corrections (output minus the imputed observation,
    /// camera space), after the pass-through. Output only: the history keeps the solve's
    /// result, so the temporal and continuity terms never see a carried correction (it would
    /// be fed back and grow); a held frame repeats the carried output.
    fn carry_corrections(&mut self, out: &mut [f64]) {
        for (j, weights) in &self.carry {
            let mut d = ZERO;
            for &(g, w) in weights {
                d = add(d, scale(w, sub(load(out, g), self.s.xc[g])));
            }
            let m = add(load(out, *j), d);
            store(out, *j, m);
            self.last_out[*j] = m;
        }
    }

    /// Validation and steps 1-4 of the reference up to the retargeted posture: everything of
    /// a frame that does not depend on earlier solutions. `last` is the time of the newest
    /// frame in the history, if any. On success `s.st`, `s.xl` (imputed body-frame observation),
    /// `s.xc`, `s.f`, `s.user_len` hold the frame; None as the frame means pass-through. The
    /// history is not touched (the caller drops it where `reset` says so).
    fn prepare(&mut self, positions: &[f64], states: &[u8], time: f64, last: Option<f64>) -> Result<(FrameInfo, Option<BodyFrame>), CoreError> {
        if !time.is_finite() {
            return Err(CoreError::NonFiniteTime { time });
        }
        if let Some((joint, &value)) = states.iter().enumerate().find(|(_, &v)| v > TRACKED) {
            return Err(CoreError::InvalidState { joint, value });
        }
        let mut info = FrameInfo { scale: 1.0, ..FrameInfo::default() };
        if let Some(previous) = last {
            let dt = time - previous;
            if dt <= 0.0 {
                return Err(CoreError::TimeNotIncreasing { previous, time });
            }
            if dt > self.config.max_gap {
                info.reset = true;
            }
        }
        // --- validated: from here on the frame changes the state.
        for (j, &state) in states.iter().enumerate() {
            let p = load(positions, j);
            self.s.st[j] = if usable(p) && !self.model.is_absent(j) { state } else { NOT_TRACKED };
            self.s.x[j] = if self.s.st[j] == NOT_TRACKED { [f64::NAN; 3] } else { p };
        }
        if self.s.st.iter().all(|&v| v == NOT_TRACKED) {
            info.held = true;
            return Ok((info, None));
        }
        let root = self.model.skeleton().root();
        if self.s.st[root] != NOT_TRACKED {
            let x = self.s.x[root];
            if let Some((p, t)) = self.last_root {
                if norm(sub(x, p)) > self.config.teleport_min + self.config.teleport_speed * (time - t) {
                    self.forget_user();
                    info.reset = true;
                    info.teleport = true;
                }
            }
            self.last_root = Some((x, time));
        }
        for &(p, c) in self.model.skeleton().bones() {
            if self.s.st[c] == TRACKED && self.s.st[p] == TRACKED {
                let length = norm(sub(self.s.x[c], self.s.x[p]));
                if length >= MIN_BONE {
                    self.bones.push(c, length);
                }
            }
        }
        fill_user_lengths(&self.bones, &self.model, &mut self.s.user_len);
        let scale_ = if self.config.scale_offsets { subject_scale(&self.s.user_len, self.model.ref_lengths(), &mut self.s.ratios) } else { 1.0 };
        info.scale = scale_;
        let up = self.up();
        let Some(frame) = body_frame(&self.s.x, &self.s.st, self.model.skeleton(), up).or(self.frame) else {
            info.passthrough = true;
            return Ok((info, None));
        };
        self.frame = Some(frame);
        let model = &*self.model;
        for j in 0..model.n_joints() {
            self.s.xl[j] = frame.to_local(self.s.x[j]);
        }
        // Lost joints keep their last offset from their parent (the reference's `impute_lost`):
        // parents first, so a lost chain follows its nearest tracked ancestor.
        for &j in model.skeleton().topological_order() {
            if self.s.st[j] != NOT_TRACKED {
                continue;
            }
            let held = |q: usize| if self.has_held { self.held[q] } else { scale(scale_, model.ref_pose()[q]) };
            self.s.xl[j] = match model.skeleton().parent(j) {
                Some(p) => add(self.s.xl[p], sub(held(j), held(p))),
                None => held(j),
            };
        }
        for j in 0..model.n_joints() {
            self.s.xc[j] = frame.to_camera(self.s.xl[j]);
        }
        self.held.copy_from_slice(&self.s.xl);
        self.has_held = true;
        retarget(&self.s.xl, model.skeleton(), model.ref_lengths(), model.ref_dirs(), &mut self.s.f);
        Ok((info, Some(frame)))
    }

    /// Steps 5-7 of the reference from a prepared frame with `s.mu`, `s.var` predicted: the
    /// temporal prediction, reliability, the solve; the camera-space result goes to `out` and
    /// the history. Returns the solver's iterations.
    fn finish(&mut self, frame: &BodyFrame, time: f64, scale_: f64, out: &mut [f64]) -> usize {
        let n = self.n_joints();
        self.novelty = mean_finite(&self.s.nov);
        let iterations = self.solve_frame(frame, time, scale_);
        for j in 0..n {
            let m = frame.to_camera(self.s.m[j]);
            store(out, j, m);
            self.s.m[j] = m;
        }
        self.last_out.copy_from_slice(&self.s.m);
        self.has_last_out = true;
        self.hist.push(time, &self.s.xc, &self.s.m);
        iterations
    }

    /// The body-frame part of [`Self::finish`]: the result is left in `s.m`.
    fn solve_frame(&mut self, frame: &BodyFrame, time: f64, scale_: f64) -> usize {
        let n = self.n_joints();
        let cfg = self.config;
        let hist = &self.hist;
        let (newest, older) = (hist.newest, hist.older());
        for (k, slot) in [newest, older].into_iter().take(hist.len).enumerate() {
            for j in 0..n {
                self.s.prev[k][j] = frame.to_local(hist.rec[slot][j]);
            }
        }
        let has_p = hist.len > 0;
        self.s.b.fill(0.0);
        self.s.e.fill(0.0);
        if has_p {
            // Steps far below a frame (a clock glitch) weigh as MIN_STEP, so every weight is finite.
            let dt = (time - hist.times[newest]).max(MIN_STEP);
            // The previous correction, camera space rotated into this body frame; a correction
            // that drifts changes in proportion to the time since, so its weight scales as
            // (dt0/dt)^2. Without the term `d` stays as it is (unused: its weight is zero).
            if cfg.w_continuity > 0.0 {
                for j in 0..n {
                    self.s.d[j] = sub(self.s.prev[0][j], frame.to_local(hist.raw[newest][j]));
                }
                let q = cfg.frame_dt / dt;
                self.s.e.fill(cfg.w_continuity * q * q);
            }
            let g = if hist.len == 2 {
                let dt1 = (hist.times[newest] - hist.times[older]).max(MIN_STEP);
                let ratio = dt / dt1;
                for j in 0..n {
                    let (p1, p2) = (self.s.prev[0][j], self.s.prev[1][j]);
                    self.s.p[j] = add(p1, scale(ratio, sub(p1, p2)));
                }
                2.0 * (cfg.frame_dt * cfg.frame_dt) / (dt * (dt + dt1))
            } else {
                self.s.p.copy_from_slice(&self.s.prev[0]);
                let q = cfg.frame_dt / dt;
                q * q
            };
            self.s.b.fill(cfg.w_temporal * g * g);
        }
        let model = &*self.model;
        let s = &mut self.s;
        let history = (self.hist.len == 2).then(|| (&self.hist.raw[newest][..], &self.hist.raw[older][..]));
        reliability(&s.xc, &s.st, history, model.skeleton(), &s.user_len, &cfg.reliability, &mut s.rel, &mut s.r);
        let pu2 = cfg.paper_unit * cfg.paper_unit;
        for j in 0..n {
            // E_R and E_C measure the offset on one scale: the training offsets' spread.
            let kr = match cfg.form {
                Form::Calibrated => {
                    s.b[j] /= 2.0 * (model.var_temporal()[j] + PREDICTION_VARIANCE_FACTOR * s.var[j]);
                    1.0 / (2.0 * model.var_offset()[j])
                }
                Form::Paper => {
                    s.b[j] /= pu2;
                    1.0 / pu2
                }
            };
            s.c[j] = cfg.w_reliability * kr;
            s.e[j] *= kr;
        }
        let pb = FrameProblem { x: &s.xl, mu: &s.mu, var: &s.var, p: has_p.then_some(&s.p[..]), a: cfg.w_spatial / 2.0, b: &s.b, c: &s.c, r: &s.r, e: &s.e, d: &s.d };
        match cfg.solver {
            SolverKind::Closed => {
                solve_closed(&pb, &mut s.y);
                for j in 0..n {
                    s.m[j] = add(s.xl[j], s.y[j]);
                }
                1
            }
            SolverKind::GaussNewton => {
                let kb = match cfg.form {
                    Form::Calibrated => 1.0 / (2.0 * (cfg.bone_sd * cfg.bone_sd)),
                    Form::Paper => 1.0 / pu2,
                };
                let bone = (cfg.w_bone > 0.0).then_some(BoneTerm { weight: cfg.w_bone * kb, lengths: &s.user_len });
                // Started at this frame's closed-form solution (the exact minimiser with the GP
                // inputs at the observation): accepted steps only lower the coupled energy from there.
                solve_closed(&pb, &mut s.y);
                for j in 0..n {
                    s.m[j] = add(s.xl[j], s.y[j]);
                }
                let mut coupled = CoupledMean { model, scale: scale_, s: &mut self.coupled };
                let mean: Option<&mut dyn MeanModel> = if cfg.coupled_inputs { Some(&mut coupled) } else { None };
                let res = self.gn.solve(&pb, &s.m, model.skeleton(), mean, bone, cfg.gn_iterations, cfg.gn_tol);
                s.m.copy_from_slice(self.gn.solution());
                res.iterations
            }
        }
    }

    /// Reconstruct a sequence, continuing the current state: `positions` (T, J, 3), `states`
    /// (T, J), `times` (T), `out` (T, J, 3), all row-major. The outputs, the state left and the
    /// error (frames before the failing one are done) are those of calling [`Self::step`] frame
    /// by frame; where the GP inputs do not depend on the solution (the closed form, or
    /// Gauss-Newton without coupled inputs) the GP predictions of a block of frames are made
    /// joint by joint (see [`Self::run_blocked`]), which reads each joint's GP once per block
    /// instead of once per frame.
    pub fn run(&mut self, positions: &[f64], states: &[u8], times: &[f64], out: &mut [f64]) -> Result<(), RunError> {
        self.run_with_status(positions, states, times, out, None)
    }

    /// [`Self::run`], also writing each frame's [`FrameStatus`] code to `status` (T) if given.
    pub fn run_with_status(&mut self, positions: &[f64], states: &[u8], times: &[f64], out: &mut [f64], status: Option<&mut [u8]>) -> Result<(), RunError> {
        self.run_with_outputs(positions, states, times, out, status, None)
    }

    /// [`Self::run_with_status`], also writing each frame's [`Self::novelty`] to `novelty` (T)
    /// if given.
    pub fn run_with_outputs(&mut self, positions: &[f64], states: &[u8], times: &[f64], out: &mut [f64], status: Option<&mut [u8]>, novelty: Option<&mut [f64]>) -> Result<(), RunError> {
        let n = self.n_joints();
        let t = times.len();
        check_len("positions (T x J x 3)", 3 * n * t, positions.len())?;
        check_len("states (T x J)", n * t, states.len())?;
        check_len("out (T x J x 3)", 3 * n * t, out.len())?;
        if let Some(st) = status.as_deref() {
            check_len("status (T)", t, st.len())?;
        }
        if let Some(nv) = novelty.as_deref() {
            check_len("novelty (T)", t, nv.len())?;
        }
        let mut sink = FrameSink { status, novelty };
        if self.config.solver == SolverKind::Closed || !self.config.coupled_inputs {
            return self.run_blocked(positions, states, times, out, &mut sink);
        }
        self.run_frames(positions, states, times, out, &mut sink)
    }

    /// [`Self::run_with_status`] one [`Self::step`] at a time (shapes checked by the caller).
    pub fn run_frame_by_frame(&mut self, positions: &[f64], states: &[u8], times: &[f64], out: &mut [f64], status: Option<&mut [u8]>) -> Result<(), RunError> {
        self.run_frames(positions, states, times, out, &mut FrameSink { status, novelty: None })
    }

    fn run_frames(&mut self, positions: &[f64], states: &[u8], times: &[f64], out: &mut [f64], sink: &mut FrameSink<'_>) -> Result<(), RunError> {
        let n = self.n_joints();
        for (i, &time) in times.iter().enumerate() {
            let (pos, st) = (&positions[3 * n * i..3 * n * (i + 1)], &states[n * i..n * (i + 1)]);
            let info = self.step(pos, st, time, &mut out[3 * n * i..3 * n * (i + 1)]).map_err(|e| RunError::new(e).at_frame(i))?;
            sink.put(i, &info, self.novelty);
        }
        Ok(())
    }

    /// Pass 2 of [`Self::run_blocked`], first half: every frame's raw GP prediction (mean
    /// without the fallback, latent variance), joint by joint; [`gate_block`] applies a
    /// model's fallbacks to them.
    fn predict_block(&mut self, blk: &mut Block) {
        let n = self.n_joints();
        // As `predict_all` frame by frame; four frames share each sweep over the
        // joint's `W` (`raw_predict4_into` gives each frame the bits of `raw_predict_into`).
        let model = &*self.model;
        let md = model.max_input_dim();
        for j in 0..n {
            let Some(gp) = model.gp(j) else {
                continue;
            };
            let d = gp.input_dim();
            let mut pending = [0usize; 4];
            let mut np = 0;
            for b in 0..blk.frames.len() {
                if blk.frames[b].1.is_none() {
                    continue;
                }
                model.features(&blk.f[b * n..(b + 1) * n], j, &mut self.s.feat4[np * md..np * md + d]);
                pending[np] = b;
                np += 1;
                if np == 4 {
                    let fe = &self.s.feat4;
                    let res = gp.raw_predict4_into([&fe[..d], &fe[md..md + d], &fe[2 * md..2 * md + d], &fe[3 * md..3 * md + d]], &mut self.s.k);
                    for (&bb, r) in pending.iter().zip(res) {
                        blk.raw[bb * n + j] = r;
                    }
                    np = 0;
                }
            }
            for (f, &bb) in pending[..np].iter().enumerate() {
                blk.raw[bb * n + j] = gp.raw_predict_into(&self.s.feat4[f * md..f * md + d], &mut self.s.k);
            }
        }
    }

    /// [`Self::run`] by blocks of [`RUN_BLOCK`] frames, exact restructuring of the frame loop
    /// for GP inputs that do not depend on the solution: pass 1 runs the sequential part that
    /// precedes the GP (validation, bone lengths, body frame, imputation, retargeting) and keeps
    /// each frame's retargeted posture; pass 2 predicts every frame's GP means and variances
    /// joint by joint (one joint's arrays stay in cache across the block; the arithmetic per
    /// frame is that of [`Self::step`], so the bits are too); pass 3 runs the sequential
    /// rest (temporal prediction, reliability, solve).
    fn run_blocked(&mut self, positions: &[f64], states: &[u8], times: &[f64], out: &mut [f64], sink: &mut FrameSink<'_>) -> Result<(), RunError> {
        let total = times.len();
        let mut blk = Block::new(total.min(RUN_BLOCK), self.n_joints());
        // The history's newest time as pass 1 sees it (pass 3 pushes later).
        let mut last = (self.hist.len > 0).then(|| self.hist.times[self.hist.newest]);
        let mut start = 0;
        while start < total {
            let end = (start + RUN_BLOCK).min(total);
            let failed = self.prepare_block(positions, states, times, start..end, &mut last, &mut blk);
            self.finish_block(&blk, start, positions, states, times, out, sink);
            if let Some(e) = failed {
                // The last good frame's scratch is what `step` would have left.
                return Err(e);
            }
            start = end;
        }
        Ok(())
    }

    /// Passes 1 and 2 of [`Self::run_blocked`] for the frames `range` into `blk`; `last` is the
    /// history's newest time as pass 1 sees it. The error of the first failing frame, if any
    /// (`blk` then holds the frames before it).
    fn prepare_block(&mut self, positions: &[f64], states: &[u8], times: &[f64], range: std::ops::Range<usize>, last: &mut Option<f64>, blk: &mut Block) -> Option<RunError> {
        let n = self.n_joints();
        blk.frames.clear();
        let mut failed = None;
        for i in range {
            let (pos, st) = (&positions[3 * n * i..3 * n * (i + 1)], &states[n * i..n * (i + 1)]);
            match self.prepare(pos, st, times[i], *last) {
                Err(e) => {
                    failed = Some(RunError::new(e).at_frame(i));
                    break;
                }
                Ok((info, frame)) => {
                    let b = blk.frames.len();
                    if info.reset {
                        *last = None;
                    }
                    if frame.is_some() {
                        *last = Some(times[i]);
                        let r = b * n..(b + 1) * n;
                        blk.xl[r.clone()].copy_from_slice(&self.s.xl);
                        blk.xc[r.clone()].copy_from_slice(&self.s.xc);
                        blk.f[r.clone()].copy_from_slice(&self.s.f);
                        blk.st[r.clone()].copy_from_slice(&self.s.st);
                        blk.user_len[r].copy_from_slice(&self.s.user_len);
                    }
                    blk.frames.push((info, frame));
                }
            }
        }
        self.predict_block(blk);
        gate_block(&self.model, blk);
        failed
    }

    /// Pass 3 of [`Self::run_blocked`]: the block's frames, the first of which is frame `start`.
    #[allow(clippy::too_many_arguments)]
    fn finish_block(&mut self, blk: &Block, start: usize, positions: &[f64], states: &[u8], times: &[f64], out: &mut [f64], sink: &mut FrameSink<'_>) {
        let n = self.n_joints();
        for (b, &(mut info, frame)) in blk.frames.iter().enumerate() {
            let i = start + b;
            let o = &mut out[3 * n * i..3 * n * (i + 1)];
            if info.reset {
                self.hist.len = 0;
            }
            let Some(frame) = frame else {
                self.unanchored_output(&info, &positions[3 * n * i..3 * n * (i + 1)], o);
                self.info = info;
                sink.put(i, &info, self.novelty);
                continue;
            };
            let r = b * n..(b + 1) * n;
            self.s.xl.copy_from_slice(&blk.xl[r.clone()]);
            self.s.xc.copy_from_slice(&blk.xc[r.clone()]);
            self.s.st.copy_from_slice(&blk.st[r.clone()]);
            self.s.user_len.copy_from_slice(&blk.user_len[r.clone()]);
            self.s.mu.copy_from_slice(&blk.mu[r.clone()]);
            self.s.var.copy_from_slice(&blk.var[r.clone()]);
            self.s.nov.copy_from_slice(&blk.nov[r]);
            info.iterations = self.finish(&frame, times[i], info.scale, o);
            self.pass_through(&positions[3 * n * i..3 * n * (i + 1)], &states[n * i..n * (i + 1)], o);
            self.carry_corrections(o);
            self.info = info;
            sink.put(i, &info, self.novelty);
        }
    }

    /// One sequence reconstructed with each of `variants` (a model and its options; fresh
    /// states) into `outs` (one (T, J, 3) array per variant): the outputs of [`Self::run`] of a
    /// fresh reconstructor per variant, bit for bit, with the part that precedes the gates and
    /// the solve (body frame, retargeting, the GPs' raw predictions: most of the cost) done
    /// once, by the first variant. So every model must be the first one but for its GPs'
    /// fallbacks and the joints it leaves uncorrected ([`Model::can_gate_from`] the first),
    /// and the options must agree on what that part reads (`max_gap`, `teleport_speed`,
    /// `teleport_min`, `scale_offsets`) and keep the GP inputs at the observation (the closed form, or Gauss-Newton without coupled inputs); they
    /// may differ in the weights, the solver and the reliability settings. The error of the
    /// first failing frame (every output holds the frames before it).
    pub fn run_variants(variants: &[(Arc<Model>, EnergyConfig)], positions: &[f64], states: &[u8], times: &[f64], outs: &mut [&mut [f64]]) -> Result<(), RunError> {
        if outs.len() != variants.len() {
            return Err(CoreError::ShapeMismatch { what: "number of output arrays", expected: variants.len(), got: outs.len() }.into());
        }
        let Some((first_model, first)) = variants.first() else {
            return Ok(());
        };
        for (m, c) in variants {
            if c.solver == SolverKind::GaussNewton && c.coupled_inputs {
                return Err(CoreError::InvalidParameter { what: "run_variants needs GP inputs at the observation (no coupled inputs)" }.into());
            }
            if (c.max_gap, c.teleport_speed, c.teleport_min, c.scale_offsets) != (first.max_gap, first.teleport_speed, first.teleport_min, first.scale_offsets) {
                return Err(CoreError::InvalidParameter { what: "run_variants needs the same max_gap, teleport_speed, teleport_min and scale_offsets in every variant" }.into());
            }
            if !m.can_gate_from(first_model) {
                return Err(CoreError::InvalidParameter { what: "run_variants needs one model, differing only in its GPs' fallbacks and the joints left uncorrected" }.into());
            }
        }
        let mut recs = variants.iter().map(|(m, c)| Reconstructor::new(Arc::clone(m), *c)).collect::<Result<Vec<_>, _>>()?;
        let n = recs[0].n_joints();
        let t = times.len();
        check_len("positions (T x J x 3)", 3 * n * t, positions.len())?;
        check_len("states (T x J)", n * t, states.len())?;
        for o in outs.iter() {
            check_len("out (T x J x 3)", 3 * n * t, o.len())?;
        }
        let mut blk = Block::new(t.min(RUN_BLOCK), n);
        let mut last = None;
        let mut start = 0;
        while start < t {
            let end = (start + RUN_BLOCK).min(t);
            let failed = recs[0].prepare_block(positions, states, times, start..end, &mut last, &mut blk);
            let mut gated_with = 0;        // the variant whose gates the block's predictions have
            for (k, (rec, out)) in recs.iter_mut().zip(outs.iter_mut()).enumerate() {
                if !Arc::ptr_eq(&rec.model, &variants[gated_with].0) {
                    gate_block(&rec.model, &mut blk);
                    gated_with = k;
                }
                rec.finish_block(&blk, start, positions, states, times, out, &mut FrameSink { status: None, novelty: None });
            }
            if let Some(e) = failed {
                return Err(e);
            }
            start = end;
        }
        Ok(())
    }
}

/// Pass 2 of [`Reconstructor::run_blocked`], second half: `model`'s GP predictions of the
/// block's frames from their raw ones (its fallbacks applied, the noise added, scaled by each
/// frame's subject scale), as `predict_all` makes them frame by frame.
fn gate_block(model: &Model, blk: &mut Block) {
    let n = model.n_joints();
    for b in 0..blk.frames.len() {
        let (info, frame) = blk.frames[b];
        if frame.is_none() {
            continue;
        }
        for j in 0..n {
            let idx = b * n + j;
            match model.gp(j) {
                None => {
                    blk.mu[idx] = ZERO;
                    blk.var[idx] = 1.0;
                }
                Some(gp) => {
                    let r = gp.gated_prediction(blk.raw[idx], true);
                    blk.put(gp, idx, info.scale, r);
                }
            }
        }
    }
}

/// Frames per block of [`Reconstructor::run_blocked`]: the block's arrays (about 100 doubles a
/// joint a frame) stay in the L2 cache beside one joint's GP.
pub const RUN_BLOCK: usize = 128;

/// Per-frame arrays of one block of [`Reconstructor::run_blocked`], (frame, joint) row-major.
struct Block {
    xl: Vec<Vec3>,
    xc: Vec<Vec3>,
    f: Vec<Vec3>,
    st: Vec<u8>,
    user_len: Vec<f64>,
    mu: Vec<Vec3>,
    var: Vec<f64>,
    nov: Vec<f64>,
    /// Raw GP predictions (mean without the fallback, latent variance), before [`gate_block`].
    raw: Vec<(Vec3, f64)>,
    frames: Vec<(FrameInfo, Option<BodyFrame>)>,
}

impl Block {
    /// Room for `cap` frames of `n` joints.
    fn new(cap: usize, n: usize) -> Self {
        Self {
            raw: vec![(ZERO, 0.0); cap * n],
            xl: vec![ZERO; cap * n],
            xc: vec![ZERO; cap * n],
            f: vec![ZERO; cap * n],
            st: vec![0; cap * n],
            user_len: vec![0.0; cap * n],
            mu: vec![ZERO; cap * n],
            var: vec![0.0; cap * n],
            nov: vec![f64::NAN; cap * n],
            frames: Vec::with_capacity(cap),
        }
    }
}

impl Block {
    /// One frame's scaled GP prediction of joint `idx % J` into the block, as `predict_all`.
    #[inline]
    fn put(&mut self, gp: &SparseGp, idx: usize, sc: f64, (m, v): (Vec3, f64)) {
        self.mu[idx] = scale(sc, m);
        self.var[idx] = v * sc * sc;
        self.nov[idx] = gp.relative_variance(v - gp.noise_variance());
    }
}

/// Where [`Reconstructor::run_with_outputs`] writes each frame's status code and novelty.
struct FrameSink<'a> {
    status: Option<&'a mut [u8]>,
    novelty: Option<&'a mut [f64]>,
}

impl FrameSink<'_> {
    #[inline]
    fn put(&mut self, i: usize, info: &FrameInfo, novelty: f64) {
        if let Some(st) = self.status.as_deref_mut() {
            st[i] = info.status() as u8;
        }
        if let Some(nv) = self.novelty.as_deref_mut() {
            nv[i] = novelty;
        }
    }
}

/// The mean of the finite values of `v` (NaN if none).
fn mean_finite(v: &[f64]) -> f64 {
    let (sum, count) = v.iter().filter(|x| x.is_finite()).fold((0.0, 0_usize), |(s, c), &x| (s + x, c + 1));
    if count == 0 { f64::NAN } else { sum / count as f64 }
}

fn fill_user_lengths(bones: &BoneWindow, model: &Model, out: &mut [f64]) {
    out.copy_from_slice(model.ref_lengths());
    for (j, o) in out.iter_mut().enumerate() {
        if model.skeleton().parent(j).is_some() {
            if let Some(m) = bones.median(j) {
                *o = m;
            }
        }
    }
}

fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), CoreError> {
    if expected == got {
        Ok(())
    } else {
        Err(CoreError::ShapeMismatch { what, expected, got })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{kinect_v1_model, kinect_v1_model_untargeted, kinect_v1_sequence};

    #[test]
    fn joints_without_a_gp_carry_the_corrections_in_the_output_only() {
        // No GP for ElbowLeft (5), WristLeft (6), FootLeft (15): they move by the carried
        // corrections of their corrected neighbours, frame after frame, by exactly that much
        // and nothing more. Held still with a strong temporal term, a carried correction fed
        // back through the history would grow from frame to frame.
        let model = kinect_v1_model_untargeted(16, 3, UpMode::Camera, &[], &[5, 6, 15]);
        let carry = model.carried_corrections();
        let config = EnergyConfig { w_temporal: 5.0, w_reliability: 0.0, ..EnergyConfig::default() };
        let mut rec = Reconstructor::new(model, config).unwrap();
        let (pos, _, _) = kinect_v1_sequence(1, 4);
        let mut out = vec![0.0; 60];
        let mut moved = 0.0_f64;
        for t in 0..120 {
            rec.step(&pos, &[TRACKED; 20], f64::from(t) / 30.0, &mut out).unwrap();
            for (j, weights) in &carry {
                let mut want = ZERO;
                for &(g, w) in weights {
                    want = add(want, scale(w, sub(load(&out, g), load(&pos, g))));
                }
                let got = sub(load(&out, *j), load(&pos, *j));
                assert!(norm(sub(got, want)) < 1e-9, "frame {t}, joint {j}: {got:?} against {want:?}");
                moved = moved.max(norm(got));
            }
        }
        assert!(moved > 1e-3, "the corrections carried were {moved} m: the test shows nothing");
    }

    #[test]
    fn reset_rules_passthrough_and_errors() {
        let model = kinect_v1_model(16, 2, UpMode::Camera);
        let mut rec = Reconstructor::new(model, EnergyConfig::default()).unwrap();
        let (pos, mut states, _) = kinect_v1_sequence(6, 1);
        let mut out = vec![0.0; 60];
        // No root and no hips: nothing to anchor the body to, the input comes back unchanged.
        for j in [0, 12, 16] {
            states[j] = NOT_TRACKED;
        }
        let info = rec.step(&pos[..60], &states[..20], 0.0, &mut out).unwrap();
        assert!(info.passthrough && out == pos[..60]);
        // Time is not checked against a passed-through frame; then it must increase.
        let info = rec.step(&pos[60..120], &[TRACKED; 20], -1.0, &mut out).unwrap();
        assert!(!info.passthrough && !info.reset && info.iterations == 1);
        let err = rec.step(&pos[120..180], &[TRACKED; 20], -1.0, &mut out).unwrap_err();
        assert!(matches!(err, CoreError::TimeNotIncreasing { .. }));
        assert!(matches!(rec.step(&pos[120..180], &[3; 20], 0.0, &mut out), Err(CoreError::InvalidState { joint: 0, value: 3 })));
        assert!(matches!(rec.step(&pos[120..180], &[TRACKED; 20], f64::NAN, &mut out), Err(CoreError::NonFiniteTime { .. })));
        assert!(matches!(rec.step(&pos[120..170], &[TRACKED; 20], 0.0, &mut out), Err(CoreError::ShapeMismatch { .. })));
        // A gap longer than max_gap drops the temporal history.
        assert!(!rec.step(&pos[120..180], &[TRACKED; 20], -1.0 + 1.0 / 30.0, &mut out).unwrap().reset);
        assert!(rec.step(&pos[180..240], &[TRACKED; 20], 5.0, &mut out).unwrap().reset);
        // A NaN joint counts as not tracked: its reliability is 0 and the output stays finite.
        let mut p = pos[240..300].to_vec();
        p[3 * 7 + 1] = f64::NAN;
        rec.step(&p, &[TRACKED; 20], 5.1, &mut out).unwrap();
        assert!(out.iter().all(|v| v.is_finite()));
        assert!(rec.reliability()[7].abs() < 1e-300);
        rec.reset();
        assert!(rec.step(&pos[..60], &[TRACKED; 20], 0.0, &mut out).is_ok());
    }

    #[test]
    fn nothing_tracked_holds_the_last_output_and_a_teleport_resets() {
        let model = kinect_v1_model(16, 2, UpMode::Camera);
        let mut rec = Reconstructor::new(model, EnergyConfig::default()).unwrap();
        let (pos, _, _) = kinect_v1_sequence(8, 3);
        let (mut out, mut held) = (vec![0.0; 60], vec![1.0; 60]);
        // Before any output, a frame with nothing tracked (or all NaN) gives zeros, flagged.
        let info = rec.step(&[f64::NAN; 60], &[TRACKED; 20], 0.0, &mut held).unwrap();
        assert!(info.held && info.status() == FrameStatus::Held && held.iter().all(|&v| v == 0.0));
        for i in 0..3 {
            rec.step(&pos[60 * i..60 * (i + 1)], &[TRACKED; 20], 0.1 + i as f64 / 30.0, &mut out).unwrap();
        }
        let lengths = {
            let mut l = vec![0.0; 20];
            rec.user_lengths(&mut l).unwrap();
            l
        };
        let info = rec.step(&pos[180..240], &[NOT_TRACKED; 20], 0.2, &mut held).unwrap();
        assert!(info.held && held == out);
        // Held frames leave the user's state alone: the next frame continues from the last one.
        let info = rec.step(&pos[180..240], &[TRACKED; 20], 0.2 + 1.0 / 30.0, &mut out).unwrap();
        assert_eq!(info.status(), FrameStatus::Ok);
        // The root 2 m away one frame later: another person, the user's bone lengths are dropped.
        let mut far = pos[240..300].to_vec();
        for v in far.chunks_exact_mut(3) {
            v[0] += 2.0;
        }
        let info = rec.step(&far, &[TRACKED; 20], 0.2 + 2.0 / 30.0, &mut out).unwrap();
        assert!(info.teleport && info.status() == FrameStatus::Reset);
        let mut after = vec![0.0; 20];
        rec.user_lengths(&mut after).unwrap();
        assert_ne!(after, lengths);
        // A slow walk of the same distance is no teleport.
        let cfg = EnergyConfig::default();
        assert!(2.0 > cfg.teleport_min + cfg.teleport_speed / 30.0 && 2.0 < cfg.teleport_min + cfg.teleport_speed * 1.0);
        let info = rec.step(&pos[240..300], &[TRACKED; 20], 1.1, &mut out).unwrap();
        assert!(!info.teleport);
    }

    #[test]
    fn bone_window_median_matches_a_sort_of_the_last_values() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut w = BoneWindow::new(2);
        let mut all = Vec::new();
        assert!(w.median(1).is_none());
        for i in 0..400 {
            // Repeated values test removal of duplicates.
            let v = if i % 7 == 0 { 0.5 } else { rng.random_range(0.2..0.6) };
            w.push(1, v);
            all.push(v);
            let start = all.len().saturating_sub(BONE_WINDOW);
            let mut window = all[start..].to_vec();
            let want = crate::normalize::median_in_place(&mut window);
            assert_eq!(w.median(1), Some(want));
        }
        assert!(w.median(0).is_none());
    }
}

#[cfg(test)]
mod run_tests {
    use super::*;
    use crate::synthetic::{kinect_v1_model, kinect_v1_model_without, kinect_v1_sequence};

    /// A model whose training sensor never gave the hands: whatever the hands do (tracked, lost,
    /// thrown about), every other joint's output is the same, and the hands pass through, moved
    /// by the wrist's carried correction.
    #[test]
    fn absent_joints_move_no_other_joint_and_pass_through() {
        const HANDS: [usize; 2] = [7, 11];
        let t = 90;
        let model = kinect_v1_model_without(16, 2, UpMode::Camera, &HANDS);
        let (pos, states, _) = kinect_v1_sequence(t, 4);
        let times: Vec<f64> = (0..t).map(|i| i as f64 / 30.0).collect();
        let mut wild = pos.clone();
        let mut lost = states.clone();
        for i in 0..t {
            for &h in &HANDS {
                for c in 0..3 {
                    wild[3 * (20 * i + h) + c] += 0.3 * ((i * 7 + h * 3 + c) as f64).sin();
                }
                lost[20 * i + h] = NOT_TRACKED;
            }
        }
        let mut outs = Vec::new();
        for (p, s) in [(&pos, &states), (&wild, &states), (&pos, &lost)] {
            let mut rec = Reconstructor::new(model.clone(), EnergyConfig::default()).unwrap();
            let mut out = vec![0.0; p.len()];
            rec.run(p, s, &times, &mut out).unwrap();
            outs.push(out);
        }
        for i in 0..t {
            for j in (0..20).filter(|j| !HANDS.contains(j)) {
                for c in 0..3 {
                    let k = 3 * (20 * i + j) + c;
                    assert_eq!(outs[0][k].to_bits(), outs[1][k].to_bits(), "frame {i} joint {j}");
                    assert_eq!(outs[0][k].to_bits(), outs[2][k].to_bits(), "frame {i} joint {j}");
                }
            }
            for &h in &HANDS {
                let (k, w) = (3 * (20 * i + h), 3 * (20 * i + h - 1));
                if states[20 * i + h] != NOT_TRACKED && states[20 * i + h - 1] != NOT_TRACKED {
                    for c in 0..3 {
                        let carried = outs[1][w + c] - wild[w + c];
                        assert!((outs[1][k + c] - (wild[k + c] + carried)).abs() < 1e-9, "frame {i}: the hand passes through, carried: {} vs {} + {}", outs[1][k + c], wild[k + c], carried);
                    }
                }
            }
        }
        // A joint with a GP, or in another joint's input, cannot be absent.
        let full = kinect_v1_model(16, 2, UpMode::Camera);
        assert!((*full).clone().with_absent(&[7]).is_err());
    }

    /// A joint left uncorrected outputs the sensor's position wherever it is tracked or inferred
    /// (its own correction where it is lost), and every other joint's output is bit for bit
    /// that of the same model without it.
    #[test]
    fn a_passed_through_joint_is_the_sensors_and_moves_no_other_joint() {
        const KNEE: usize = 13;
        let t = 90;
        let full = kinect_v1_model(16, 2, UpMode::Camera);
        let passed = Arc::new((*full).clone().with_passthrough(&[KNEE]).unwrap());
        let (pos, mut states, _) = kinect_v1_sequence(t, 4);
        for i in (0..t).step_by(9) {
            states[20 * i + KNEE] = NOT_TRACKED;
        }
        let times: Vec<f64> = (0..t).map(|i| i as f64 / 30.0).collect();
        let mut outs = Vec::new();
        for model in [full.clone(), passed] {
            let mut rec = Reconstructor::new(model, EnergyConfig::default()).unwrap();
            let mut out = vec![0.0; pos.len()];
            rec.run(&pos, &states, &times, &mut out).unwrap();
            outs.push(out);
        }
        for i in 0..t {
            for j in 0..20 {
                let k = 3 * (20 * i + j);
                if j == KNEE && states[20 * i + j] != NOT_TRACKED {
                    assert_eq!(&outs[1][k..k + 3], &pos[k..k + 3], "frame {i}: the knee is the sensor's");
                } else {
                    for c in 0..3 {
                        assert_eq!(outs[0][k + c].to_bits(), outs[1][k + c].to_bits(), "frame {i} joint {j}");
                    }
                }
            }
        }
        assert!((*full).clone().with_passthrough(&[20]).is_err());
    }

    /// `run_variants` against a fresh `run` per variant: the same bits for every variant (other
    /// weights, solvers, fallbacks, joints left uncorrected, in any order), over block
    /// boundaries, a gap, lost joints and a passed-through start; the variants it refuses.
    #[test]
    fn run_variants_equals_a_run_per_variant() {
        let t = RUN_BLOCK + 41;
        let model = kinect_v1_model(16, 2, UpMode::Auto);
        let gated = |shrink: f64, reach: f64, knee: f64| Arc::new((*model).clone().with_gates(shrink, reach, knee).unwrap());
        let passed = Arc::new((*model).clone().with_passthrough(&[13]).unwrap());
        let (pos, mut states, _) = kinect_v1_sequence(t, 5);
        let mut times: Vec<f64> = (0..t).map(|i| i as f64 / 30.0).collect();
        for j in [0, 12, 16] {
            states[j] = NOT_TRACKED;
        }
        for time in &mut times[70..] {
            *time += 1.0;
        }
        for i in 20..40 {
            states[20 * i + 9] = NOT_TRACKED;
        }
        let base = EnergyConfig::default();
        let variants = [
            (Arc::clone(&model), base),
            (gated(2.0, 1.0, 1.0), EnergyConfig { w_temporal: 5.0, w_continuity: 3.0, w_reliability: 0.0, ..base }),
            (Arc::clone(&model), EnergyConfig { w_temporal: 0.0, form: Form::Paper, ..base }),
            (gated(0.5, 0.4, 2.0), base),
            (passed, base),
            (gated(f64::INFINITY, 1.0, 1.0), base),
            (gated(2.0, 1.0, 1.0), EnergyConfig { solver: SolverKind::GaussNewton, w_bone: 0.5, gn_iterations: 3, ..base }),
        ];
        let mut outs = vec![vec![0.0; 60 * t]; variants.len()];
        {
            let mut slices: Vec<&mut [f64]> = outs.iter_mut().map(Vec::as_mut_slice).collect();
            Reconstructor::run_variants(&variants, &pos, &states, &times, &mut slices).unwrap();
        }
        for ((m, cfg), got) in variants.iter().zip(&outs) {
            let mut want = vec![0.0; 60 * t];
            Reconstructor::new(Arc::clone(m), *cfg).unwrap().run(&pos, &states, &times, &mut want).unwrap();
            assert!(got.iter().zip(&want).all(|(x, y)| x.to_bits() == y.to_bits()), "{cfg:?}");
        }
        assert_ne!(outs[0], outs[1]);
        assert_ne!(outs[0], outs[3]);
        let mut one = vec![0.0; 60 * t];
        let coupled = EnergyConfig { solver: SolverKind::GaussNewton, coupled_inputs: true, ..base };
        let gap = EnergyConfig { max_gap: 0.1, ..base };
        let other = kinect_v1_model(16, 3, UpMode::Auto);
        for bad in [[(Arc::clone(&model), base), (Arc::clone(&model), coupled)], [(Arc::clone(&model), base), (Arc::clone(&model), gap)],
                    [(Arc::clone(&model), base), (other, base)]] {
            let mut slices: Vec<&mut [f64]> = vec![&mut one[..], &mut []];
            assert!(Reconstructor::run_variants(&bad, &pos, &states, &times, &mut slices).is_err());
        }
        // A failing frame: every variant's output holds the frames before it.
        let mut broken = times.clone();
        broken[RUN_BLOCK + 5] = broken[RUN_BLOCK + 4];
        let mut outs2 = vec![vec![0.0; 60 * t]; 2];
        let mut slices: Vec<&mut [f64]> = outs2.iter_mut().map(Vec::as_mut_slice).collect();
        let err = Reconstructor::run_variants(&variants[..2], &pos, &states, &broken, &mut slices).unwrap_err();
        assert!(err.to_string().contains(&format!("{}", RUN_BLOCK + 5)), "{err}");
        for (k, o) in outs2.iter().enumerate() {
            assert!(o[..60 * (RUN_BLOCK + 5)].iter().zip(&outs[k]).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }

    /// `run` (blocked where the mode allows) against `step` frame by frame: the same bits, the
    /// same state after, the same error at the same frame, across block boundaries, resets,
    /// passed-through and non-finite frames.
    #[test]
    fn run_equals_step_by_step() {
        let t = 2 * RUN_BLOCK + 37;
        let model = kinect_v1_model(16, 2, UpMode::Auto);
        let (mut pos, mut states, _) = kinect_v1_sequence(t, 4);
        let mut times: Vec<f64> = (0..t).map(|i| i as f64 / 30.0).collect();
        // Passthrough at the start (no root, no hips), a gap, a NaN joint, not-tracked joints.
        for j in [0, 12, 16] {
            states[j] = NOT_TRACKED;
            states[20 + j] = NOT_TRACKED;
        }
        for time in &mut times[RUN_BLOCK - 3..] {
            *time += 2.0;
        }
        pos[3 * (20 * 50 + 7) + 1] = f64::NAN;
        for i in 60..90 {
            states[20 * i + 9] = NOT_TRACKED;
            states[20 * i + 14] = 1;
        }
        // Nothing tracked for a while (held), then another person 1.5 m away (teleport).
        for i in 100..110 {
            states[20 * i..20 * (i + 1)].fill(NOT_TRACKED);
        }
        for v in pos[60 * (RUN_BLOCK + 20)..].chunks_exact_mut(3) {
            v[0] += 1.5;
        }
        let gn = |coupled| EnergyConfig { solver: SolverKind::GaussNewton, coupled_inputs: coupled, gn_iterations: 3, ..EnergyConfig::default() };
        let configs = [EnergyConfig::default(), EnergyConfig { scale_offsets: false, form: Form::Paper, ..EnergyConfig::default() }, gn(false), gn(true)];
        for cfg in configs {
            let mut a = Reconstructor::new(Arc::clone(&model), cfg).unwrap();
            let mut b = Reconstructor::new(Arc::clone(&model), cfg).unwrap();
            let (mut oa, mut ob) = (vec![0.0; 60 * t], vec![0.0; 60 * t]);
            let (mut sa, mut sb) = (vec![9; t], vec![9; t]);
            let mut novelty = vec![-1.0; t];
            a.run_with_outputs(&pos, &states, &times, &mut oa, Some(&mut sa), Some(&mut novelty)).unwrap();
            b.run_frame_by_frame(&pos, &states, &times, &mut ob, Some(&mut sb)).unwrap();
            assert!(oa.iter().zip(&ob).all(|(x, y)| x.to_bits() == y.to_bits()), "{cfg:?}");
            // The novelty: NaN exactly where nothing was predicted (the first two frames pass
            // through, then the held ones), in [0, 1] elsewhere, and the last frame's that of
            // stepping.
            for (i, v) in novelty.iter().enumerate() {
                assert_eq!(v.is_nan(), i < 2 || (100..110).contains(&i), "frame {i}: {v}");
                assert!(v.is_nan() || (0.0..=1.0).contains(v), "frame {i}: {v}");
            }
            assert_eq!(a.novelty().to_bits(), b.novelty().to_bits());
            assert_eq!(novelty[t - 1].to_bits(), b.novelty().to_bits());
            assert_eq!(sa, sb);
            assert!(sa[100..110].iter().all(|&v| v == FrameStatus::Held as u8));
            assert_eq!(sa[RUN_BLOCK + 20], FrameStatus::Reset as u8);
            assert!(sa.iter().all(|&v| v <= 2) && oa.iter().all(|v| v.is_finite()));
            assert_eq!(a.info(), b.info());
            assert_eq!(a.reliability(), b.reliability());
            // Continuing the state, with an error mid-block: frames before it are done.
            let mut t2: Vec<f64> = times.iter().map(|v| v + 10.0).collect();
            t2[RUN_BLOCK + 5] = t2[RUN_BLOCK + 4];
            let (mut oa, mut ob) = (vec![0.0; 60 * t], vec![0.0; 60 * t]);
            let ea = a.run(&pos, &states, &t2, &mut oa).unwrap_err();
            let eb = b.run_frame_by_frame(&pos, &states, &t2, &mut ob, None).unwrap_err();
            assert_eq!(format!("{ea}"), format!("{eb}"));
            assert!(oa.iter().zip(&ob).all(|(x, y)| x.to_bits() == y.to_bits()));
            let (mut ra, mut rb) = (vec![0.0; 60], vec![0.0; 60]);
            a.step(&pos[..60], &states[40..60], 1e3, &mut ra).unwrap();
            b.step(&pos[..60], &states[40..60], 1e3, &mut rb).unwrap();
            assert_eq!(ra, rb);
        }
    }
}
