"""Per-frame latency of the reconstruction from Python: the Rust engine against the NumPy
reference and against GP libraries as peers, all in one run, with the ratios.

    .venv/bin/python benches/bench_frame.py [--model MODEL] [--frames 3000] [--json FILE]

Without ``--model`` a 20-joint kinect_v1 model with M = 128 inducing inputs per joint is trained
on synthetic pairs (SIMULATED stick figures, ``tests/synthetic.py``; about a minute). A
``--model`` of another joint set is timed on its bundled SIMULATED sample, played forwards and
backwards to the length asked. Timed:

- ``Reconstructor.step`` per frame (median, p99) over one 3000-frame synthetic sequence, for the
  closed form and for Gauss-Newton with 5 iterations (``gn_tol=0``: no early stop on a small
  update; a frame ends sooner only where no damped step lowers the energy); the NumPy reference
  on the first ``--reference-frames`` frames only (it is slow), which the table says;
- the GP part alone, all joints of one frame (20 for the synthetic model): Rust (one call), the reference's
  ``predict_one`` loop, GPy 1.15 (``GPy.core.SparseGP`` with the same Z, hyper-parameters and
  posterior, one ``predict`` per joint), scikit-learn if installed (an exact GP on the same
  inducing inputs and kernel: a speed peer only);
- ``run_many`` throughput (frames/s) on 1 and 2 worker threads;
- the constant-bone skeleton fit (``SkeletonFit.step``) on top of the closed-form step, each
  alone and both (``--fit-only``: just these).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from kinect_recon.engine import Reconstructor, build_core, run_many  # noqa: E402
from kinect_recon.model import Model, load_model  # noqa: E402
from kinect_recon.reference import normalize as nz  # noqa: E402
from kinect_recon.reference.reconstructor import Reconstructor as Reference  # noqa: E402
from kinect_recon.sequence import Sequence  # noqa: E402
from kinect_recon.train import TrainConfig, train_model  # noqa: E402

GN5 = {"solver": "gauss-newton", "coupled_inputs": True, "gn_iterations": 5, "gn_tol": 0.0}


def synthetic_model(inducing: int) -> Model:
    from synthetic import synthetic_pair
    pairs = [synthetic_pair(f"train{i}", 100 + i, frames=300) for i in range(10)]
    return train_model(pairs, TrainConfig(inducing=inducing, fit_frames=1000, max_iter=50),
                       progress=False)


def test_sequence(frames: int, skeleton: str = "kinect_v1", seed: int = 7) -> Sequence:
    """``frames`` frames of the model's joint set: kinect_v1, a synthetic sequence; another joint
    set (a ``--model`` of kinect_v2 or nite2), its bundled SIMULATED sample played forwards and
    backwards in turn (a continuous motion, the clock going on) until ``frames``, from frame
    ``seed`` on (so that sequences of other seeds differ)."""
    if skeleton == "kinect_v1":
        from synthetic import synthetic_pair
        return synthetic_pair("bench", seed, frames=frames).kinect
    from kinect_recon.default import sample_paths
    from kinect_recon.io import read_sequence

    sample = read_sequence(sample_paths(skeleton)[0])
    n = sample.n_frames
    order = np.array([k % n if (k // n) % 2 == 0 else n - 1 - k % n for k in range(seed, seed + frames)])
    dt = float(np.median(np.diff(sample.time)))
    return Sequence(sample.time[0] + dt * np.arange(frames), sample.positions[order].copy(),
                    sample.states[order].copy(), sample.skeleton)


def stats_us(ns: list[int]) -> dict[str, float]:
    a = np.asarray(ns, dtype=np.float64) / 1e3
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
            "mean_us": float(a.mean()), "n": int(a.size)}


def time_steps(rec, seq: Sequence, frames: int, out: np.ndarray | None = None) -> dict[str, float]:
    pos, st, tm = seq.positions, seq.states, seq.time
    ns = []
    clock = time.perf_counter_ns
    for t in range(frames):
        t0 = clock()
        if out is None:
            rec.step(pos[t], st[t], tm[t])
        else:
            rec.step(pos[t], st[t], tm[t], out=out)
        ns.append(clock() - t0)
    return stats_us(ns)


def time_fit(model: Model, seq: Sequence, frames: int) -> dict[str, dict[str, float]]:
    """The constant-bone skeleton fit (``SkeletonFit.step``, into given arrays) on top of the
    closed-form ``Reconstructor.step``: each alone and both in one frame, per frame."""
    from kinect_recon.skeleton_fit import SkeletonFit

    J = model.skeleton.n_joints
    # The free step (whatever the model's own output stage), the fit on its output, and the
    # reconstructor with the fit as its output stage (skeleton_fit=True: OutputFit, online).
    rec, fit = Reconstructor(model, skeleton_fit=False), SkeletonFit(model.skeleton)
    staged = Reconstructor(model, skeleton_fit=True)
    out, fpos, fq = np.empty((J, 3)), np.empty((J, 3)), np.empty((J, 4))
    pos, st, tm = seq.positions, seq.states, seq.time
    clock = time.perf_counter_ns
    step_ns, fit_ns, both_ns, staged_ns = [], [], [], []
    for rounds in (min(50, frames), frames):                       # warm-up, then timed
        rec.reset()
        fit.reset()
        staged.reset()
        step_ns, fit_ns, both_ns, staged_ns = [], [], [], []
        for t in range(rounds):
            t0 = clock()
            rec.step(pos[t], st[t], tm[t], out=out)
            t1 = clock()
            fit.step(out, out=fpos, out_quats=fq)
            t2 = clock()
            staged.step(pos[t], st[t], tm[t], out=out)
            t3 = clock()
            step_ns.append(t1 - t0)
            fit_ns.append(t2 - t1)
            both_ns.append(t2 - t0)
            staged_ns.append(t3 - t2)
    return {"fit_step": stats_us(step_ns), "fit_only": stats_us(fit_ns), "fit_step_plus_fit": stats_us(both_ns),
            "fit_stage": stats_us(staged_ns)}


def frame_features(model: Model, seq: Sequence, frames: int) -> list[np.ndarray]:
    """Retarget the first frames as the reconstructor does (observed joints only)."""
    out = []
    for t in range(frames):
        fr = nz.body_frame(seq.positions[t], seq.states[t], model.skeleton)
        if fr is None:
            continue
        xl = nz.to_local(seq.positions[t], *fr)
        out.append(np.ascontiguousarray(nz.retarget(xl, model.skeleton, model.ref_lengths,
                                                    model.ref_pose)))
    return out


def gpy_models(model: Model):
    """One GPy SparseGP per joint carrying exactly our posterior (alpha, W), so its predict is
    the same GP: mean = k alpha, var = k** - k W k (+ noise)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import GPy  # type: ignore[import-untyped]
        from GPy.inference.latent_function_inference import VarDTC
        from GPy.inference.latent_function_inference.posterior import Posterior
    out = []
    for gp in model.gps:
        if gp is None:
            out.append(None)
            continue
        d = gp.input_dim
        kern = (GPy.kern.RBF(d, variance=gp.t0, lengthscale=1.0 / np.sqrt(gp.t1))
                + GPy.kern.Bias(d, variance=gp.t2))
        m = GPy.core.SparseGP(gp.Z.copy(), np.zeros((gp.n_inducing, 3)), gp.Z.copy(), kern,
                              GPy.likelihoods.Gaussian(variance=1.0 / gp.beta),
                              inference_method=VarDTC())
        kmm = kern.K(gp.Z)
        m.posterior = Posterior(woodbury_inv=np.array(gp.W), woodbury_vector=np.array(gp.alpha),
                                K=kmm)
        out.append(m)
    return out


def inputs_of(model: Model, F: np.ndarray, j: int) -> np.ndarray:
    return F[list(model.input_joints(j))].reshape(1, -1)


def time_gp_peers(model: Model, feats: list[np.ndarray], results: dict) -> None:
    core = build_core(model, model.energy)
    ref = Reference(model)
    clock = time.perf_counter_ns

    ns = []
    for F in feats:
        t0 = clock()
        core.predict(F)
        ns.append(clock() - t0)
    results["gp_rust"] = stats_us(ns)

    ns = []
    for F in feats[:200]:
        t0 = clock()
        ref._predict(F, 1.0)
        ns.append(clock() - t0)
    results["gp_reference"] = stats_us(ns)

    try:
        gpys = gpy_models(model)
    except ImportError as exc:
        print(f"GPy: skipped ({exc})")
    else:
        # Same GP: check the numbers before timing them.
        F = feats[0]
        mu, var = core.predict(F)
        dm, dv = 0.0, 0.0
        for j, m in enumerate(gpys):
            if m is None:
                continue
            gm, gv = m.predict(inputs_of(model, F, j), include_likelihood=True)
            dm = max(dm, float(np.max(np.abs(gm[0] + model.gps[j].prior - mu[j]))))
            dv = max(dv, float(abs(gv[0, 0] - var[j]) / var[j]))
        results["gpy_max_mean_difference_m"] = dm
        results["gpy_max_var_relative_difference"] = dv
        results["gp_gpy"] = time_per_joint_peer(
            model, feats, gpys, lambda m, x: m.predict(x, include_likelihood=True))

    try:
        from sklearn.gaussian_process import GaussianProcessRegressor  # type: ignore
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel  # type: ignore
    except ImportError as exc:
        print(f"scikit-learn: not available ({exc}), skipped (pip install scikit-learn to include it)")
        return
    regs = []
    for gp in model.gps:
        if gp is None:
            regs.append(None)
            continue
        kern = (ConstantKernel(gp.t0, "fixed") * RBF(1.0 / np.sqrt(gp.t1), "fixed")
                + ConstantKernel(gp.t2, "fixed"))
        reg = GaussianProcessRegressor(kern, alpha=1.0 / gp.beta, optimizer=None)
        reg.fit(gp.Z, gp.predict(gp.Z)[0])
        regs.append(reg)
    results["gp_sklearn_exact"] = time_per_joint_peer(
        model, feats, regs, lambda r, x: r.predict(x, return_std=True))


def time_per_joint_peer(model: Model, feats: list[np.ndarray], peers: list, predict) -> dict:
    """A peer library's prediction of one frame's GP inputs for every joint (``peers[j]`` the
    peer's model of joint j, None without a GP), over the first 200 frames."""
    clock = time.perf_counter_ns
    ns = []
    for F in feats[:200]:
        xs = [inputs_of(model, F, j) for j in range(len(peers))]
        t0 = clock()
        for peer, x in zip(peers, xs):
            if peer is not None:
                predict(peer, x)
        ns.append(clock() - t0)
    return stats_us(ns)


def time_batch(model: Model, seqs: list[Sequence], options: dict, threads: int) -> float:
    frames = sum(s.n_frames for s in seqs)
    run_many(model, seqs[:1], threads=threads, **options)            # warm the pool
    t0 = time.perf_counter()
    run_many(model, seqs, threads=threads, **options)
    return frames / (time.perf_counter() - t0)


def work_per_frame(model: Model) -> dict[str, float]:
    """Arithmetic and W bytes of one frame's GP prediction (the part that scales with M)."""
    flops, w_bytes, exps = 0.0, 0.0, 0
    for gp in model.gps:
        if gp is None:
            continue
        m, d = gp.n_inducing, gp.input_dim
        flops += 3 * m * d + 3 * m + 6 * m + 2 * m * (m + 1) / 2 + 2 * m   # d2, exp arg, mean, kWk
        # the upper triangle in blocks of eight rows, each block from its first column
        w_bytes += 8 * sum(min(8, m - b0) * (m - b0) for b0 in range(0, m, 8))
        exps += m
    return {"gp_flops": flops, "w_bytes": w_bytes, "exps": exps}


def coupled_slots(model: Model) -> list[set[int]]:
    """Per joint, the joints its spatial residual depends on (itself, its GP inputs but the
    root): the Rust core's ``Coupling``."""
    root = model.skeleton.root
    return [{j} | {q for q in model.input_joints(j) if q != root} for j in range(model.skeleton.n_joints)]


def sparse_cholesky_work(model: Model) -> tuple[float, int]:
    """Flops of one sparse Cholesky factorisation and its two triangular solves of the coupled
    normal equations (joints linked by a shared residual block or a bone; three unknowns each),
    eliminated joint by joint in minimum-degree order with fill, and the factor's entries."""
    J = model.skeleton.n_joints
    linked = [set() for _ in range(J)]
    for slots in coupled_slots(model):
        for a in slots:
            linked[a] |= slots - {a}
    for p, c in model.skeleton.bones:
        linked[p].add(c)
        linked[c].add(p)
    remaining, flops, nnz = set(range(J)), 0.0, 0
    while remaining:
        q = min(remaining, key=lambda k: (len(linked[k] & remaining), k))
        later = linked[q] & remaining - {q}
        for extra in (2, 1, 0):                      # the joint's three columns
            c = 3 * len(later) + extra               # entries below the diagonal
            flops += c * c + 2 * c + 1
            nnz += c + 1
        for a in later:
            linked[a] |= later - {a}
        remaining.remove(q)
    return flops + 4 * nnz, nnz


def gn_work_per_frame(model: Model, iterations: int) -> dict[str, float]:
    """Arithmetic of one Gauss-Newton frame with coupled inputs, each first trial accepted: the
    closed form's prediction, then the mean at the warm start and at each trial (kernel row and
    mean), the mean's gradient at each accepted point, the coupled normal equations (sparse
    Cholesky and two triangular solves) and their assembly (lower triangle)."""
    closed = work_per_frame(model)
    mean = grad = assemble = 0.0
    slots = coupled_slots(model)
    for j, gp in enumerate(model.gps):
        if gp is None:
            continue
        m, d = gp.n_inducing, gp.input_dim
        mean += 3 * m * d + 3 * m + 6 * m                 # d2, exp argument, mean
        grad += 3 * m + 2 * 3 * m * d                     # w = alpha k, sum_m w_m (x - z_m)
        s = len(slots[j])
        assemble += 2 * 27 * s * (s + 1) / 2
    solve, nnz = sparse_cholesky_work(model)
    flops = closed["gp_flops"] + (1 + iterations) * mean + iterations * (grad + solve + assemble)
    return {"gn_flops": flops, "gn_exps": (2 + iterations) * closed["exps"],
            "gn_solve_flops": iterations * solve, "gn_factor_entries": nnz}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="model file (default: train one on synthetic pairs)")
    ap.add_argument("--inducing", type=int, default=128, help="M when training (128)")
    ap.add_argument("--frames", type=int, default=3000, help="frames of the timed sequence")
    ap.add_argument("--reference-frames", type=int, default=300,
                    help="frames timed for the NumPy reference, closed form (GN: a third)")
    ap.add_argument("--batch-sequences", type=int, default=8)
    ap.add_argument("--json", help="write the figures to FILE")
    ap.add_argument("--fit-only", action="store_true",
                    help="only the skeleton-fit rows (step, fit, step + fit)")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    model = load_model(args.model) if args.model else synthetic_model(args.inducing)
    ms = sorted({gp.n_inducing for gp in model.gps if gp is not None})
    print(f"model: {model.skeleton.name}, {model.skeleton.n_joints} joints, M = {ms} "
          f"({'loaded from ' + args.model if args.model else 'trained on synthetic pairs'}, "
          f"{time.perf_counter() - t0:.1f} s)")
    seq = test_sequence(args.frames, model.skeleton.name)
    results: dict = {"machine": platform.processor() or platform.machine(),
                     "cpus": os.cpu_count(), "frames": args.frames, "inducing": ms}

    results.update(time_fit(model, seq, args.frames))
    print(f"\n{'per frame, from Python (the same frames)':<50}{'p50 us':>10}{'p99 us':>10}")
    for key, label in (("fit_step", "Reconstructor.step (closed form, free output)"),
                       ("fit_only", "SkeletonFit.step on its output"),
                       ("fit_step_plus_fit", "both, one after the other"),
                       ("fit_stage", "Reconstructor(skeleton_fit=True).step")):
        print(f"{label:<50}{results[key]['median_us']:>10.1f}{results[key]['p99_us']:>10.1f}")
    if args.fit_only:
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=2))
        return 0

    out = np.empty((model.skeleton.n_joints, 3))
    for name, options, ref_frames in (("closed", {}, args.reference_frames),
                                      ("gn5", GN5, max(30, args.reference_frames // 3))):
        rust = Reconstructor(model, **options)
        time_steps(rust, seq, min(50, args.frames), out)               # warm-up
        rust.reset()
        results[f"{name}_rust"] = time_steps(rust, seq, args.frames, out)
        core = build_core(model, rust.config)
        results[f"{name}_rust_core"] = time_steps(core, seq, args.frames, out)
        ref = Reference(model, **options)
        results[f"{name}_reference"] = time_steps(ref, seq, min(ref_frames, args.frames))

    feats = frame_features(model, seq, min(1000, args.frames))
    time_gp_peers(model, feats, results)

    batch_seqs = [test_sequence(args.frames, model.skeleton.name, seed=20 + i) for i in range(args.batch_sequences)]
    for name, options in (("closed", {}), ("gn5", GN5)):
        seqs = batch_seqs if name == "closed" else batch_seqs[: max(1, len(batch_seqs) // 4)]
        for threads in (1, 2):
            results[f"batch_{name}_{threads}threads_fps"] = time_batch(model, seqs, options, threads)
    results["work"] = work_per_frame(model)
    results["work"].update(gn_work_per_frame(model, GN5["gn_iterations"]))

    def row(label: str, key: str, base: str | None = None, note: str = "") -> None:
        r = results.get(key)
        if r is None:
            return
        ratio = f"{results[key]['median_us'] / results[base]['median_us']:9.1f}x" if base else " " * 10
        print(f"{label:<50}{r['median_us']:>10.1f}{r['p99_us']:>10.1f}{ratio}  {note}")

    print(f"\n{'per frame, from Python':<50}{'p50 us':>10}{'p99 us':>10}{'vs Rust':>10}")
    for name, label in (("closed", "closed form"), ("gn5", "Gauss-Newton x5")):
        row(f"{label}: Rust Reconstructor.step", f"{name}_rust", None,
            f"({results[f'{name}_rust']['n']} frames)")
        row(f"{label}: Rust _gpcore step (no wrapper)", f"{name}_rust_core", f"{name}_rust")
        row(f"{label}: NumPy reference step", f"{name}_reference", f"{name}_rust",
            f"(first {results[f'{name}_reference']['n']} frames only)")
    print(f"\n{f'GP prediction, all {model.skeleton.n_joints} joints of one frame':<50}{'p50 us':>10}{'p99 us':>10}{'vs Rust':>10}")
    row("Rust (one call)", "gp_rust")
    row("NumPy reference predict_one x 20", "gp_reference", "gp_rust")
    row("GPy 1.15 SparseGP.predict x 20 (same GP)", "gp_gpy", "gp_rust",
        f"(vs Rust: mean {results.get('gpy_max_mean_difference_m', float('nan')):.0e} m, "
        f"var {results.get('gpy_max_var_relative_difference', float('nan')):.0e} rel.)")
    row("scikit-learn exact GP on Z, predict x 20", "gp_sklearn_exact", "gp_rust")
    print("\nrun_many throughput (frames/s)")
    for name in ("closed", "gn5"):
        one, two = results[f"batch_{name}_1threads_fps"], results[f"batch_{name}_2threads_fps"]
        print(f"  {name:<8} 1 thread {one:>10.0f}   2 threads {two:>10.0f}   speed-up {two / one:.2f}")
    w = results["work"]
    med = results["gp_rust"]["median_us"] * 1e-6
    print(f"\nGP work per frame: {w['gp_flops'] / 1e6:.2f} Mflop, {w['exps']} exp, "
          f"{w['w_bytes'] / 1e6:.2f} MB of W -> {w['gp_flops'] / med / 1e9:.1f} GFLOP/s, "
          f"{w['w_bytes'] / med / 1e9:.1f} GB/s at the measured GP median")
    gn_med = results["gn5_rust_core"]["median_us"] * 1e-6
    print(f"Gauss-Newton x5 work per frame: {w['gn_flops'] / 1e6:.2f} Mflop "
          f"({w['gn_solve_flops'] / 1e6:.2f} in the 5 sparse Cholesky solves, "
          f"{w['gn_factor_entries']} factor entries), {w['gn_exps']} exp -> "
          f"{w['gn_flops'] / gn_med / 1e9:.1f} GFLOP/s at the measured median")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
