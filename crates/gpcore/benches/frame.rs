//! The hot path at M = 64, 128, 256 inducing inputs on a synthetic 20-joint Kinect v1 model
//! (the `kinect_v1` neighbour structure, GPs of trained magnitudes; SIMULATED data):
//! one GP prediction (mean and noisy variance of one joint), one frame of the closed form, one
//! frame of Gauss-Newton with 5 iterations (coupled GP inputs, `gn_tol = 0`).
//!
//! `cargo bench -p gpcore` (criterion; `--bench frame -- <filter>` for one group).

use std::hint::black_box;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use gpcore::synthetic::{kinect_v1_model, kinect_v1_sequence};
use gpcore::{EnergyConfig, Model, Reconstructor, SolverKind, UpMode};

const SIZES: [usize; 3] = [64, 128, 256];
const FRAMES: usize = 300;

fn gp_predict(c: &mut Criterion) {
    let mut group = c.benchmark_group("gp_predict");
    for m in SIZES {
        let model = kinect_v1_model(m, 7, UpMode::Camera);
        // Joint 2 (shoulder centre) has the most neighbours: D = 15, the largest input.
        let Some(gp) = model.gp(2) else { continue };
        let x: Vec<f64> = (0..gp.input_dim()).map(|i| 0.01 * i as f64).collect();
        let mut k = vec![0.0; m];
        group.bench_with_input(BenchmarkId::from_parameter(m), &m, |b, _| {
            b.iter(|| gp.predict_into(black_box(&x), &mut k, true));
        });
    }
    group.finish();
}

/// A reconstructor in steady state: each iteration reconstructs the next frame of a looping
/// sequence, with time always increasing by one frame step.
fn bench_frames(c: &mut Criterion, name: &str, config: EnergyConfig) {
    let (pos, states, _) = kinect_v1_sequence(FRAMES, 3);
    let mut group = c.benchmark_group(name);
    for m in SIZES {
        let model: Arc<Model> = kinect_v1_model(m, 7, UpMode::Camera);
        let mut rec = Reconstructor::new(model, config).unwrap_or_else(|e| panic!("{e}"));
        let mut out = vec![0.0; 60];
        let mut t = 0usize;
        group.bench_with_input(BenchmarkId::from_parameter(m), &m, |b, _| {
            b.iter(|| {
                let i = t % FRAMES;
                let r = rec.step(&pos[60 * i..60 * (i + 1)], &states[20 * i..20 * (i + 1)], t as f64 / 30.0, &mut out);
                t += 1;
                black_box(r.is_ok())
            });
        });
    }
    group.finish();
}

fn frame_closed(c: &mut Criterion) {
    bench_frames(c, "frame_closed", EnergyConfig::default());
}

fn frame_gauss_newton(c: &mut Criterion) {
    let config = EnergyConfig { solver: SolverKind::GaussNewton, coupled_inputs: true, gn_iterations: 5, gn_tol: 0.0, ..EnergyConfig::default() };
    bench_frames(c, "frame_gauss_newton_5", config);
}

criterion_group!(benches, gp_predict, frame_closed, frame_gauss_newton);
criterion_main!(benches);
