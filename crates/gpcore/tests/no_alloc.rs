//! `Reconstructor::step` allocates nothing: a counting global allocator watches every frame of
//! every solver mode (this test binary only; the library keeps the system allocator).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use gpcore::synthetic::{kinect_v1_model, kinect_v1_sequence};
use gpcore::{EnergyConfig, Form, Reconstructor, SolverKind, UpMode};

struct Counting;

thread_local! {
    // Const-initialised `Cell`s need no lazy setup, so the allocator can read them safely.
    static WATCHING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

fn note() {
    if WATCHING.with(Cell::get) {
        COUNT.with(|c| c.set(c.get() + 1));
    }
}

// SAFETY: forwards to the system allocator; the bookkeeping touches only thread-local cells.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_during<R>(f: impl FnOnce() -> R) -> (R, usize) {
    COUNT.with(|c| c.set(0));
    WATCHING.with(|w| w.set(true));
    let out = f();
    WATCHING.with(|w| w.set(false));
    (out, COUNT.with(Cell::get))
}

#[test]
fn step_does_not_allocate_in_any_mode() {
    let (pos, states, mut times) = kinect_v1_sequence(80, 4);
    // A gap (history reset) and NaN joints on the way.
    for t in times.iter_mut().skip(40) {
        *t += 1.0;
    }
    let mut pos = pos;
    pos[3 * 20 * 10 + 3 * 7] = f64::NAN;
    pos[3 * 20 * 11 + 3 * 5 + 1] = f64::INFINITY;
    let configs = [
        EnergyConfig::default(),
        EnergyConfig { solver: SolverKind::GaussNewton, coupled_inputs: true, ..EnergyConfig::default() },
        EnergyConfig { solver: SolverKind::GaussNewton, coupled_inputs: false, w_bone: 1.0, ..EnergyConfig::default() },
        EnergyConfig { solver: SolverKind::GaussNewton, coupled_inputs: true, w_bone: 0.5, form: Form::Paper, ..EnergyConfig::default() },
    ];
    for up in [UpMode::Camera, UpMode::Auto] {
        let model = kinect_v1_model(32, 1, up);
        for cfg in configs {
            let mut rec = Reconstructor::new(model.clone(), cfg).unwrap();
            let mut out = vec![0.0; 60];
            for t in 0..times.len() {
                let (p, s) = (&pos[60 * t..60 * (t + 1)], &states[20 * t..20 * (t + 1)]);
                let (res, n) = allocations_during(|| rec.step(p, s, times[t], &mut out));
                res.unwrap();
                assert_eq!(n, 0, "frame {t} of {cfg:?} allocated {n} times");
                assert!(out.iter().all(|v| v.is_finite()) || rec.info().passthrough);
            }
            // Errors do not allocate either (CoreError is Copy).
            let (res, n) = allocations_during(|| rec.step(&pos[..60], &states[..20], 0.0, &mut out));
            assert!(res.is_err());
            assert_eq!(n, 0);
        }
    }
}

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = allocations_during(|| vec![1u8; 100]);
    assert_eq!(v.len(), 100);
    assert!(n >= 1);
}
