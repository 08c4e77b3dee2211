//! Run many frames of one mode for a profiler: `cargo run --release --example profile_frame -- gn 128`
//! (modes: `closed`, `gn`, `run` = the closed form's blocked `Reconstructor::run`).
use gpcore::synthetic::{kinect_v1_model, kinect_v1_sequence};
use gpcore::{EnergyConfig, Reconstructor, SolverKind, UpMode};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let gn = args.get(1).is_some_and(|a| a == "gn");
    let m: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(128);
    let frames: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(3000);
    let cfg = if gn {
        EnergyConfig { solver: SolverKind::GaussNewton, coupled_inputs: true, gn_tol: 0.0, ..EnergyConfig::default() }
    } else {
        EnergyConfig::default()
    };
    let model = kinect_v1_model(m, 7, UpMode::Camera);
    let (pos, states, times) = kinect_v1_sequence(frames, 3);
    let mut rec = Reconstructor::new(model, cfg).unwrap_or_else(|e| panic!("{e}"));
    if args.get(1).is_some_and(|a| a == "run") {
        let mut all = vec![0.0; 60 * frames];
        let start = std::time::Instant::now();
        for _ in 0..10 {
            rec.reset();
            rec.run(&pos, &states, &times, &mut all).unwrap_or_else(|e| panic!("{e}"));
        }
        let el = start.elapsed();
        eprintln!("{} frames x 10 runs, {:.1} us/frame", frames, el.as_secs_f64() * 1e6 / (10 * frames) as f64);
        return;
    }
    let mut out = vec![0.0; 60];
    let start = std::time::Instant::now();
    let mut iters = 0;
    for t in 0..frames {
        if let Ok(info) = rec.step(&pos[60 * t..60 * (t + 1)], &states[20 * t..20 * (t + 1)], times[t], &mut out) {
            iters += info.iterations;
        }
    }
    let el = start.elapsed();
    eprintln!("{} frames, {:.1} us/frame, mean iterations {:.2}", frames, el.as_secs_f64() * 1e6 / frames as f64, iters as f64 / frames as f64);
}
