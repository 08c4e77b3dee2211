//! A seeded random driver over the core's entry points (`cargo test`, time-boxed): random
//! skeletons, GPs, models and energy options through the constructors, and random frames (NaN,
//! infinities, huge and tiny values, all joints not tracked, bad states, bad times, wrong buffer
//! sizes) through `Reconstructor::step`, `run` and `run_many`. Every call must return `Ok` with
//! finite outputs or a typed error; a panic fails the test and names the seed.
//!
//! Each target always runs a fixed number of seeds (0, 1, 2, ...: the same cases on every
//! machine), then more seeds until its time box is used up: `GPCORE_FUZZ_SECONDS` (default 1.5 s,
//! so the four targets stay near 6 s in a debug build). `GPCORE_FUZZ_SEED` replays one case.

// Joint indices here are below 16, so usize -> i64 casts cannot wrap.
#![allow(clippy::cast_possible_wrap)]

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Arc;
use std::time::{Duration, Instant};

use faer::Mat;
use gpcore::synthetic::{kinect_v1_model, kinect_v1_sequence, SplitMix, BASE_POSE};
use gpcore::{
    run_many, Combine, EnergyConfig, Form, Model, ModelArrays, Reconstructor, ReliabilityConfig, SequenceRef, Skeleton,
    SolverKind, SparseGp, UpMode,
};

fn time_box() -> Duration {
    let secs = std::env::var("GPCORE_FUZZ_SECONDS").ok().and_then(|s| s.parse::<f64>().ok()).unwrap_or(1.5);
    Duration::from_secs_f64(secs.max(0.0))
}

/// Runs `case(seed)` for seeds 0, 1, 2, ... until the time box is used up (at least `min_cases`),
/// or only `GPCORE_FUZZ_SEED`; a panic is re-raised with its seed. Returns the cases run.
fn drive(target: &str, min_cases: u64, case: impl Fn(u64)) -> u64 {
    if let Some(seed) = std::env::var("GPCORE_FUZZ_SEED").ok().and_then(|s| s.parse::<u64>().ok()) {
        case(seed);
        return 1;
    }
    let (start, limit) = (Instant::now(), time_box());
    let mut seed = 0;
    while seed < min_cases || start.elapsed() < limit {
        if let Err(e) = catch_unwind(AssertUnwindSafe(|| case(seed))) {
            let msg = e.downcast_ref::<String>().cloned().or_else(|| e.downcast_ref::<&str>().map(ToString::to_string));
            panic!("{target}: seed {seed} panicked (replay: GPCORE_FUZZ_SEED={seed}): {}", msg.unwrap_or_default());
        }
        seed += 1;
    }
    seed
}

/// Random values with the magnitudes that break numerics.
struct Gen(SplitMix);

impl Gen {
    fn new(seed: u64) -> Self {
        Self(SplitMix::new(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0x5EED))
    }

    fn below(&mut self, n: usize) -> usize {
        (self.0.next_u64() % n.max(1) as u64) as usize
    }

    fn chance(&mut self, p: f64) -> bool {
        self.0.uniform(0.0, 1.0) < p
    }

    fn unit(&mut self) -> f64 {
        self.0.uniform(-1.0, 1.0)
    }

    /// A float that is usually ordinary and sometimes hostile: NaN, infinite, signed zero,
    /// subnormal-small, 1e6, or (with `huge`) 1e150 up to `f64::MAX`.
    fn wild_of(&mut self, huge: bool) -> f64 {
        match self.below(14) {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => f64::NEG_INFINITY,
            3 => 0.0,
            4 => -0.0,
            5 if huge => f64::MAX * self.unit().signum(),
            6 => f64::MIN_POSITIVE,
            7 if huge => 10f64.powf(self.0.uniform(150.0, 300.0)) * self.unit(),
            8 => 1e-300 * self.unit(),
            9 => 1e6 * self.unit(),
            _ => self.unit(),
        }
    }

    fn wild(&mut self) -> f64 {
        self.wild_of(true)
    }

    /// A positive parameter: usually in range, sometimes zero, negative, NaN or infinite.
    fn param(&mut self, typical: f64) -> f64 {
        if self.chance(0.8) {
            typical * self.0.uniform(0.1, 10.0)
        } else {
            self.wild()
        }
    }
}

/// `Skeleton::new`'s arguments: parents, root, hips, spine top, shoulders.
type SkeletonSpec = (Vec<i64>, usize, (usize, usize), usize, Option<(usize, usize)>);

fn random_skeleton(g: &mut Gen) -> SkeletonSpec {
    let n = 1 + g.below(8);
    let mut parents: Vec<i64> = (0..n).map(|j| if j == 0 { -1 } else { g.below(j) as i64 }).collect();
    if g.chance(0.3) {
        let j = g.below(n);
        parents[j] = match g.below(4) {
            0 => -1,
            1 => n as i64 + g.below(3) as i64,
            2 => -2 - g.below(5) as i64,
            _ => g.below(n) as i64, // maybe a cycle
        };
    }
    let idx = |g: &mut Gen| if g.chance(0.1) { n + g.below(3) } else { g.below(n) };
    let root = if g.chance(0.9) { 0 } else { idx(g) };
    let hips = (idx(g), idx(g));
    let spine = idx(g);
    let shoulders = g.chance(0.5).then(|| (idx(g), idx(g)));
    (parents, root, hips, spine, shoulders)
}

fn random_gp(g: &mut Gen, d: usize, hostile: bool) -> Result<SparseGp, gpcore::CoreError> {
    let m = if g.chance(0.05) { 0 } else { 1 + g.below(6) };
    let dz = if g.chance(0.1) { g.below(d + 3) } else { d };
    let bad = hostile && g.chance(0.2);
    let val = |g: &mut Gen, scale: f64| if bad && g.chance(0.1) { g.wild() } else { scale * g.unit() };
    let z = Mat::from_fn(m, dz, |_, _| val(g, 1.0));
    let alpha = Mat::from_fn(m, if g.chance(0.05) { 2 } else { 3 }, |_, _| val(g, 0.01));
    let wm = if g.chance(0.05) { m + 1 } else { m };
    let w = Mat::from_fn(wm, wm, |a, b| if a == b { val(g, 1.0).abs() } else { val(g, 0.1) });
    let prior: Vec<f64> = (0..if g.chance(0.05) { 2 } else { 3 }).map(|_| val(g, 0.01)).collect();
    let param = |g: &mut Gen, v: f64| if hostile { g.param(v) } else { v * g.0.uniform(0.3, 3.0) };
    let params = [param(g, 1e-3), param(g, 20.0), param(g, 1e-4), param(g, 2.5e4)];
    SparseGp::new(params, z.as_ref(), alpha.as_ref(), w.as_ref(), &prior)
}

/// Random energy options: `hostile` ones may be NaN, infinite, zero, negative or 1e300 (for the
/// constructor); the others are within 0.3-3x of the defaults (what a user might set).
fn random_config(g: &mut Gen, hostile: bool) -> EnergyConfig {
    let d = EnergyConfig::default();
    let pick = |g: &mut Gen, v: f64| if !hostile { v * g.0.uniform(0.3, 3.0) } else if g.chance(0.85) { v } else { g.wild() };
    EnergyConfig {
        w_spatial: pick(g, d.w_spatial),
        w_temporal: pick(g, d.w_temporal),
        w_reliability: pick(g, d.w_reliability),
        w_continuity: if g.chance(0.5) { g.0.uniform(0.0, 3.0) } else { pick(g, d.w_continuity) },
        w_bone: if g.chance(0.5) { g.0.uniform(0.0, 2.0) } else { pick(g, 0.0) },
        form: if g.chance(0.5) { Form::Calibrated } else { Form::Paper },
        paper_unit: pick(g, d.paper_unit),
        solver: if g.chance(0.5) { SolverKind::Closed } else { SolverKind::GaussNewton },
        coupled_inputs: g.chance(0.5),
        gn_iterations: if !hostile || g.chance(0.9) { 1 + g.below(6) } else { g.below(2) },
        gn_tol: pick(g, d.gn_tol),
        bone_sd: pick(g, d.bone_sd),
        max_gap: if g.chance(0.1) { f64::INFINITY } else { pick(g, d.max_gap) },
        teleport_speed: if g.chance(0.1) { f64::INFINITY } else { pick(g, d.teleport_speed) },
        teleport_min: pick(g, d.teleport_min),
        frame_dt: pick(g, d.frame_dt),
        scale_offsets: g.chance(0.7),
        reliability: ReliabilityConfig {
            dead_zone: pick(g, 0.005),
            length_tol: pick(g, 0.15),
            inferred: if !hostile || g.chance(0.9) { g.0.uniform(0.0, 1.0) } else { g.wild() },
            combine: if g.chance(0.5) { Combine::Product } else { Combine::Min },
        },
    }
}

/// A random model for a random skeleton (`hostile`: with NaN, infinite, negative or huge
/// values and wrong sizes); `None` where the constructor refused it.
fn random_model(g: &mut Gen, hostile: bool) -> Option<Arc<Model>> {
    let (parents, root, hips, spine, shoulders) = random_skeleton(g);
    let skeleton = Skeleton::new(&parents, root, hips, spine, shoulders).ok()?;
    let n = skeleton.n_joints();
    let mut inputs = Model::neighbour_inputs(&skeleton);
    if hostile && g.chance(0.1) {
        inputs[g.below(n)].push(n + g.below(3));
    }
    if hostile && g.chance(0.05) {
        inputs.pop();
    }
    let gps: Vec<Option<SparseGp>> =
        inputs.iter().map(|inp| if g.chance(0.7) { random_gp(g, 3 * inp.len(), hostile).ok() } else { None }).collect();
    let bad = hostile && g.chance(0.2);
    let arr = |g: &mut Gen, len: usize, scale: f64| -> Vec<f64> {
        let len = if bad && g.chance(0.03) { len + 1 } else { len };
        (0..len).map(|_| if bad && g.chance(0.1) { g.wild() } else { scale * g.0.uniform(0.01, 1.0) }).collect()
    };
    let (ref_lengths, var_temporal, var_offset) = (arr(g, n, 0.4), arr(g, n, 1e-5), arr(g, n, 1e-3));
    let ref_pose: Vec<f64> = (0..3 * n).map(|_| if bad && g.chance(0.05) { g.wild() } else { 0.5 * g.unit() }).collect();
    let arrays = ModelArrays { ref_lengths: &ref_lengths, ref_pose: &ref_pose, var_temporal: &var_temporal, var_offset: &var_offset };
    let up = if g.chance(0.5) { UpMode::Camera } else { UpMode::Auto };
    Model::new(skeleton, inputs, gps, arrays, up).ok().map(Arc::new)
}

/// A frame of `n` joints around a standing pose, with random faults: hostile coordinates
/// (huge finite ones only with `huge`), every joint at the origin, nothing tracked, states
/// above 2, a jump of the whole body.
fn random_frame(g: &mut Gen, n: usize, huge: bool, pos: &mut Vec<f64>, states: &mut Vec<u8>) {
    pos.clear();
    states.clear();
    let fault = g.below(10);
    let jump = if g.chance(0.05) { 3.0 * g.unit() } else { 0.0 };
    for j in 0..n {
        let base = BASE_POSE[j % BASE_POSE.len()];
        for (a, b) in base.iter().enumerate() {
            let offset = [jump, 0.9, 2.5][a];
            let v = match fault {
                0 if g.chance(0.3) => g.wild_of(huge),
                1 if huge => b * 1e8,
                2 => 0.0,
                3 => g.wild_of(huge),
                _ => b + offset + 0.02 * g.unit(),
            };
            pos.push(v);
        }
        states.push(match fault {
            4 => 0,
            5 if g.chance(0.1) => 3 + g.below(250) as u8,
            _ => [0, 1, 2, 2, 2, 2][g.below(6)],
        });
    }
}

fn random_dt(g: &mut Gen) -> f64 {
    match g.below(12) {
        0 => 0.0,
        1 => -0.01,
        2 => f64::NAN,
        3 => 1e-12,
        4 => 5.0,
        5 => 2.0 / 30.0,
        _ => 1.0 / 30.0,
    }
}

fn assert_finite(what: &str, seed: u64, out: &[f64]) {
    if let Some(k) = out.iter().position(|v| !v.is_finite()) {
        panic!("{what}, seed {seed}: output {k} is {} (of {})", out[k], out.len());
    }
}

#[test]
fn constructors_never_panic() {
    let cases = drive("constructors", 2000, |seed| {
        let mut g = Gen::new(seed);
        let (parents, root, hips, spine, shoulders) = random_skeleton(&mut g);
        let _ = Skeleton::new(&parents, root, hips, spine, shoulders);
        let d = 3 + 3 * g.below(4);
        let _ = random_gp(&mut g, d, true);
        let config = random_config(&mut g, true);
        if let Some(model) = random_model(&mut g, true) {
            let _ = Reconstructor::new(model, config);
        }
        let _ = config.validate();
    });
    assert!(cases >= 2000);
}

#[test]
fn step_gives_finite_output_or_a_typed_error() {
    step_target("step", false);
}

#[test]
fn step_with_huge_coordinates_gives_finite_output_or_a_typed_error() {
    step_target("step (huge coordinates)", true);
}

fn step_target(target: &str, huge: bool) {
    let cases = drive(target, 60, |seed| {
        let mut g = Gen::new(seed);
        let model = if g.chance(0.5) {
            kinect_v1_model(1 + g.below(12), seed, if g.chance(0.5) { UpMode::Camera } else { UpMode::Auto })
        } else {
            match random_model(&mut g, false) {
                Some(m) => m,
                None => return,
            }
        };
        let config = if g.chance(0.6) {
            EnergyConfig {
                solver: if g.chance(0.5) { SolverKind::Closed } else { SolverKind::GaussNewton },
                w_bone: if g.chance(0.5) { 0.5 } else { 0.0 },
                ..EnergyConfig::default()
            }
        } else {
            random_config(&mut g, false)
        };
        let Ok(mut rec) = Reconstructor::new(model, config) else { return };
        let n = rec.n_joints();
        let (mut pos, mut states, mut out) = (Vec::new(), Vec::new(), vec![0.0; 3 * n]);
        let mut time = 0.0;
        for _ in 0..40 {
            random_frame(&mut g, n, huge, &mut pos, &mut states);
            time += random_dt(&mut g);
            let mut bad_len = vec![0.0; 3 * n + 1];
            let result = match g.below(30) {
                0 => rec.step(&pos[..pos.len() - 1], &states, time, &mut out),
                1 => rec.step(&pos, &states[..n - 1], time, &mut out),
                2 => rec.step(&pos, &states, time, &mut bad_len),
                3 => rec.step(&pos, &states, f64::INFINITY, &mut out),
                _ => rec.step(&pos, &states, time, &mut out),
            };
            if result.is_ok() {
                assert_finite(target, seed, &out);
            }
            if g.chance(0.02) {
                rec.reset();
            }
        }
        let mut lengths = vec![0.0; n];
        if rec.user_lengths(&mut lengths).is_ok() {
            assert!(lengths.iter().all(|v| !v.is_nan()), "seed {seed}: user lengths {lengths:?}");
        }
    });
    assert!(cases >= 60);
}

#[test]
fn run_and_run_many_give_finite_output_or_a_typed_error() {
    let cases = drive("run", 12, |seed| {
        let mut g = Gen::new(seed);
        let model = kinect_v1_model(1 + g.below(8), seed, UpMode::Camera);
        let frames = 1 + g.below(60);
        let (mut pos, mut states, mut times) = kinect_v1_sequence(frames, seed);
        for _ in 0..g.below(12) {
            let t = g.below(frames);
            match g.below(6) {
                0 => pos[60 * t + g.below(60)] = g.wild_of(false),
                1 => states[20 * t..20 * (t + 1)].fill(0),
                2 => pos[60 * t..60 * (t + 1)].fill(0.0),
                3 => times.iter_mut().skip(t).for_each(|v| *v += 1.0),
                4 => pos.iter_mut().skip(60 * t).step_by(3).for_each(|v| *v += 2.0),
                _ => times[t] = g.wild_of(false),
            }
        }
        let config = EnergyConfig { solver: if g.chance(0.5) { SolverKind::Closed } else { SolverKind::GaussNewton }, coupled_inputs: g.chance(0.5), ..EnergyConfig::default() };
        let mut out = vec![0.0; pos.len()];
        let mut status = vec![0u8; frames];
        let mut rec = Reconstructor::new(Arc::clone(&model), config).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        match rec.run_with_status(&pos, &states, &times, &mut out, Some(&mut status)) {
            Ok(()) => {
                assert_finite("run", seed, &out);
                assert!(status.iter().all(|&s| s <= 2), "seed {seed}: status {status:?}");
            }
            Err(e) => assert!(e.frame.is_some() || e.sequence.is_none(), "seed {seed}: {e}"),
        }
        let split = frames / 2;
        let seqs = [
            SequenceRef { positions: &pos[..60 * split], states: &states[..20 * split], times: &times[..split] },
            SequenceRef { positions: &pos[60 * split..], states: &states[20 * split..], times: &times[split..] },
        ];
        let (a, b) = out.split_at_mut(60 * split);
        let mut outs: Vec<&mut [f64]> = vec![a, b];
        if g.chance(0.1) {
            outs.pop();
        }
        if run_many(&model, &config, &seqs, &mut outs, 1 + g.below(2)).is_ok() {
            assert_finite("run_many", seed, &out);
        }
    });
    assert!(cases >= 12);
}
