"""The evaluation report (``kinect-recon evaluate ... --report DIR``): every method on every clip.

One pass over the clips (a progress bar) runs each method and collects, per clip and method, the
joint errors against the ground truth (where there is one), the bone-length variation and jitter
of the output (:mod:`kinect_recon.metrics`) and the wall time; with ground truth it also runs the
energy-term ablation of the ``gp`` method (:data:`kinect_recon.options.ABLATION`).
:func:`write_report` then writes ``DIR/report.md`` (the paper's Tables 2 and 3, per-joint errors,
smoothness, latency, the figures linked), ``DIR/report.json`` and the figures drawn by
:mod:`kinect_recon.report_plots`.

Without ground truth (``--no-truth``, e.g. MSR Action3D) only bone-length variation, jitter and
latency are reported, before (``raw``) and after each method, with the animation of raw against
reconstructed.

The data source comes from the files' comment lines: ``SIMULATED`` where any file says so (the
simulator writes it), ``REAL`` where they say ``REAL`` (the importers of real recordings write
it), otherwise ``UNLABELLED``; the title and every plot carry it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError
from ..evaluation.collect import (DEFAULT_JOINTS, TRUTH, Clip, Collection, DataSource,  # noqa: F401 (also their old path)
                                  MethodFn, MethodRun, ablation_methods, add_skeleton_fit, choose_joint, collect,
                                  data_source, load_clips, resolve_methods)
from ..evaluation.evaluate import DEFINITION_FREE_LABEL
from ..evaluation.metrics import SmoothnessStats, bone_names
from ..options import ABLATION
from ..skeletons import Skeleton


def fit_table(col: Collection) -> str:
    """Per method: error and bone-length sd without and with the skeleton fit."""
    assert col.fit is not None
    header = ["method"] + (["mean error cm", "with fit", "change"] if col.has_truth else []) + \
        ["bone-length sd cm", "with fit"]
    rows = []
    for m, r in col.fit.items():
        row = [m] + ([_f(r["mean_error_cm"]), _f(r["fit_mean_error_cm"]), f"{r['fit_change_cm']:+.2f}"]
                     if col.has_truth else [])
        rows.append(row + [_f(r["bone_length_sd_cm"]), _f(r["fit_bone_length_sd_cm"], 4)])
    return _md_table(header, rows)


# ---------------------------------------------------------------- tables

def margins(col: Collection, method: str = "gp") -> dict[str, dict[str, Any]]:
    """Per motion (and ``all``): ``method``'s error against the best other method's.

    ``margin_cm`` = best other - ``method`` (positive: ``method`` is better); empty when
    ``method`` or any other method is missing.
    """
    others = [m for m in col.methods if m != method]
    if method not in col.methods or not others or not col.has_truth:
        return {}
    rows = {g: col.grouped[g] for g in sorted(col.grouped)}
    rows["all"] = col.overall
    out = {}
    for g, stats in rows.items():
        best = min(others, key=lambda m: stats[m].mean_cm)
        ours, theirs = stats[method].mean_cm, stats[best].mean_cm
        out[g] = {"best_other": best, "best_other_cm": theirs, f"{method}_cm": ours,
                  "margin_cm": theirs - ours, "margin_pct": 100 * (theirs - ours) / theirs if theirs else math.nan}
    return out


def _f(x: float, digits: int = 2) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _md_table(header: list[str], rows: list[list[str]], right_from: int = 1) -> str:
    align = ["---" if i < right_from else "---:" for i in range(len(header))]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def motion_table(col: Collection) -> str:
    """The paper's Table 2 layout: rows motion, columns methods, then gp's margin."""
    mg = margins(col)
    header = ["motion", "clips", *col.methods] + (["best other", "gp margin cm", "gp margin %"] if mg else [])
    clips_per = {g: sum(1 for c in col.clips if c.motion == g) for g in col.grouped}
    rows = []
    for g in [*sorted(col.grouped), "all"]:
        stats = col.overall if g == "all" else col.grouped[g]
        row = [f"**{g}**" if g == "all" else g, str(len(col.clips) if g == "all" else clips_per[g])]
        row += [_f(stats[m].mean_cm) for m in col.methods]
        if mg:
            row += [mg[g]["best_other"], f"{mg[g]['margin_cm']:+.2f}", f"{mg[g]['margin_pct']:+.1f}"]
        rows.append(row)
    return _md_table(header, rows, right_from=1)


def ablation_table(col: Collection) -> str:
    """The paper's Table 3 layout: rows motion, columns raw and the gp ablation variants."""
    labels = list(col.ablation)
    rows = []
    for g in [*sorted(col.ablation_grouped), "all"]:
        stats = col.ablation if g == "all" else col.ablation_grouped[g]
        rows.append([f"**{g}**" if g == "all" else g] + [_f(stats[lab].mean_cm) for lab in labels])
    return _md_table(["motion", *labels], rows)


def per_joint_table(col: Collection) -> str:
    per = {m: e.per_joint_cm() for m in col.methods if (e := col.runs[m].errors) is not None}
    rows = [[j] + [_f(per[m].get(j, math.nan)) for m in per] for j in col.clips[0].kinect.joints
            if any(j in per[m] for m in per)]
    return _md_table(["joint", *per], rows)


def definition_free_table(col: Collection) -> str:
    """Per joint (rows; ``all`` first): each method's usual error and its definition-free error
    (each recording's constant offset per joint removed), side by side."""
    stats = {m: e for m in col.methods if (e := col.runs[m].errors) is not None}
    if not stats:
        return ""
    header = ["joint"] + [h for m in stats for h in (f"{m}", f"{m} definition-free")]
    rows = [["**all**"] + [x for e in stats.values() for x in (_f(e.mean_cm), _f(e.definition_free_cm))]]
    per = {m: (e.per_joint_cm(), e.definition_free_per_joint_cm()) for m, e in stats.items()}
    for j in col.clips[0].kinect.joints:
        if any(j in usual for usual, _ in per.values()):
            rows.append([j] + [_f(d.get(j, math.nan)) for usual, free in per.values() for d in (usual, free)])
    return _md_table(header, rows)


def per_state_table(col: Collection) -> str:
    """Mean error by the sensor's state of the joint (rows), per method (columns)."""
    stats = {m: e for m in col.methods if (e := col.runs[m].errors) is not None}
    if not stats:
        return ""
    shares = next(iter(stats.values())).state_shares()
    rows = [[f"{state.replace('_', ' ')} ({share:.1%})"] + [_f(e.per_state_cm().get(state, math.nan))
                                                        for e in stats.values()]
            for state, share in shares.items()]
    return _md_table(["sensor state (share)", *stats], rows)


def _smooth_columns(col: Collection) -> dict[str, SmoothnessStats]:
    cols = {m: col.runs[m].smooth for m in col.methods}
    if col.truth_smooth is not None:
        cols[TRUTH] = col.truth_smooth
    return cols


def summary_table(col: Collection) -> str:
    """Per method: mean error (with truth), bone-length variation, jitter, latency."""
    header = ["method"] + (["mean error cm"] if col.has_truth else []) + \
        ["bone-length sd cm", "jitter m/s^2", "us/frame", "set-up ms/clip", "us/frame with set-up"]
    rows = []
    for m in col.methods:
        run = col.runs[m]
        row = [m] + ([_f(run.errors.mean_cm)] if run.errors is not None else [])
        rows.append(row + [_f(run.smooth.bone_sd_cm), _f(run.smooth.jitter), _f(run.frame_us, 1),
                           _f(run.setup_ms, 2), _f(run.latency_us, 1)])
    if col.truth_smooth is not None:
        rows.append([TRUTH, "", _f(col.truth_smooth.bone_sd_cm), _f(col.truth_smooth.jitter), "", "", ""])
    return _md_table(header, rows)


def per_bone_table(col: Collection) -> str:
    cols = _smooth_columns(col)
    per = {m: s.per_bone_sd_cm() for m, s in cols.items()}
    names = [b for b in bone_names(col.clips[0].kinect.skeleton) if any(b in per[m] for m in per)]
    return _md_table(["bone", *cols], [[b] + [_f(per[m].get(b, math.nan)) for m in cols] for b in names])


def per_joint_jitter_table(col: Collection) -> str:
    cols = _smooth_columns(col)
    per = {m: s.per_joint_jitter() for m, s in cols.items()}
    names = [j for j in col.clips[0].kinect.joints if any(j in per[m] for m in per)]
    return _md_table(["joint", *cols], [[j] + [_f(per[m].get(j, math.nan)) for m in cols] for j in names])


def per_clip_table(col: Collection) -> str:
    rows = [[c.name, str(c.kinect.n_frames)] + [_f(col.per_clip[c.name][m].mean_cm) for m in col.methods]
            for c in col.clips]
    return _md_table(["clip", "frames", *col.methods], rows)


# ---------------------------------------------------------------- output

def _clean(x: Any) -> Any:
    """JSON-safe: NaN and infinities become null, NumPy scalars plain numbers."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def report_json(col: Collection, source: DataSource, meta: dict[str, Any]) -> dict[str, Any]:
    """The report as a JSON document; ``methods`` extends the ``evaluate --json`` of FORMATS.md."""
    doc: dict[str, Any] = {"data_source": source.label, "data_source_note": source.note, **meta,
                           "ground_truth": col.has_truth, "clips": [c.name for c in col.clips],
                           "frames": col.frames, "skipped_methods": col.skipped, "methods": {}}
    for m in col.methods:
        run = col.runs[m]
        entry = run.errors.to_json() if run.errors is not None else \
            {"mean_error_cm": None, "per_joint_cm": {}, "frames": run.frames}
        entry.update({k: v for k, v in run.smooth.to_json().items() if k != "frames"})
        entry.update({"seconds": run.seconds, "latency_us_per_frame": run.latency_us,
                      "frame_us": run.frame_us, "setup_ms_per_clip": run.setup_ms})
        doc["methods"][m] = entry
    if col.has_truth:
        assert col.truth_smooth is not None
        doc["ground_truth_smoothness"] = col.truth_smooth.to_json()
        doc["motions"] = {g: {m: s.to_json() for m, s in col.grouped[g].items()} for g in sorted(col.grouped)}
        doc["margins"] = margins(col)
        doc["per_clip"] = {c: {m: s.to_json() for m, s in v.items()} for c, v in col.per_clip.items()}
        if col.ablation:
            doc["ablation"] = {"options": {k: v for k, v in ABLATION.items() if k in col.ablation},
                               "methods": {k: s.to_json() for k, s in col.ablation.items()},
                               "motions": {g: {k: s.to_json() for k, s in v.items()}
                                           for g, v in sorted(col.ablation_grouped.items())}}
    if col.fit is not None:
        doc["skeleton_fit"] = col.fit
    return _clean(doc)


def write_report(col: Collection, out_dir: str | Path, source: DataSource, joint: str | None = None,
                 gif: bool = True, meta: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``report.md``, ``report.json`` and the figures into ``out_dir``; their paths by name."""
    from ..viz import report_plots as plots

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise FormatError(f"{out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(meta or {})
    joint = choose_joint(col.shown.kinect.skeleton, joint, col.shown.truth)
    meta.update({"figure_clip": col.shown.name, "figure_joint": joint})
    label = source.label
    figures: dict[str, Path] = {}
    if col.has_truth:
        figures["joint_error"] = plots.joint_error_plot(col, joint, out / "joint_error.png", label)
        figures["per_motion"] = plots.motion_bars(col, out / "per_motion.png", label)
        figures["error_vs_jitter"] = plots.error_vs_jitter(col, out / "error_vs_jitter.png", label)
    else:
        figures["smoothness"] = plots.smoothness_bars(col, out / "smoothness.png", label)
    if gif:
        figures["animation"] = plots.skeleton_gif(col, out / "skeleton.gif", label)
    meta["figures"] = {k: p.name for k, p in figures.items()}
    doc = report_json(col, source, meta)
    (out / "report.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "report.md").write_text(report_markdown(col, source, meta, figures))
    return {"report.md": out / "report.md", "report.json": out / "report.json", **figures}


def report_markdown(col: Collection, source: DataSource, meta: dict[str, Any], figures: dict[str, Path]) -> str:
    """The Markdown report."""
    kind = "evaluation against ground truth" if col.has_truth else "smoothness (no ground truth)"
    md = [f"# {source.label} data: {kind}", ""]
    md.append(f"**Data source: {source.label}.** " + (
        f"The files say: \"{source.note}\" ({source.files} of {len(col.clips)} files)."
        if source.files else f"{source.note[0].upper()}{source.note[1:]}."))
    md.append("")
    facts = [("folder", meta.get("folder")), ("model", meta.get("model")), ("engine", meta.get("engine")),
             ("command", f"`{meta['command']}`" if meta.get("command") else None),
             ("clips", f"{len(col.clips)} ({col.frames} frames, {len(col.grouped) or 'no'} motions)"),
             ("methods", ", ".join(col.methods))]
    md += [f"- {k}: {v}" for k, v in facts if v]
    if col.skipped:
        md.append("- skipped (not available with this model): " +
                  "; ".join(f"`{m}`: {why}" for m, why in col.skipped.items()))
    md.append("")
    if col.has_truth:
        md += ["## Mean joint error per motion (cm; the paper's Table 2 layout)", "",
               "Mean over frames and joints with ground truth, frames weighing equally. "
               + ("The margin is the best other method's error minus gp's (positive: gp is better)."
                  if margins(col) else ""), "", motion_table(col), ""]
        if col.ablation:
            md += ["## Energy-term ablation of gp (cm; the paper's Table 3 layout)", "",
                   "Each column overrides the model's energy settings: "
                   + "; ".join(f"{k}: `{v or 'model settings'}`" for k, v in ABLATION.items() if k in col.ablation)
                   + ".", "", ablation_table(col), ""]
    md += ["## Summary per method", "",
           "Bone-length sd: standard deviation over time of each bone's length, per clip, averaged over "
           "bones and clips. Jitter: mean magnitude of the second difference over the real time steps "
           "(m/s^2); the ground truth's is the motion's own acceleration. Both on the joints the sensor "
           "tracked or inferred, the same frames for every method. Timing (wall clock, this machine, "
           "offline runs on whole clips): us/frame once set up = (whole-clip runs - one-frame runs) / "
           "(frames - clips); set-up = a one-frame run per clip (building the method, e.g. gp's "
           "Reconstructor); with set-up = whole-clip runs / frames.", "",
           summary_table(col), ""]
    if col.fit is not None:
        md += ["## Skeleton fit: constant bones (cm)", "",
               "Each method's output with the user's constant-bone skeleton fitted (`--skeleton-fit`, "
               "`-o X.bvh`; docs/animation.md): the rest skeleton from the whole clip, then a rotation per "
               "joint per frame. A model's output weighs the joints the model reconstructs; raw's weighs "
               "all joints alike. The fitted bone-length sd is zero up to rounding. Where the model's own "
               "output stage is the fit, gp's columns without it are its free output.", "", fit_table(col), ""]
    if col.has_truth:
        md += ["## Mean error by the sensor's tracking state (cm)", "",
               "The error of each method on the joint-frames the sensor reported tracked, inferred or "
               "not tracked (share of the scored joint-frames in brackets).", "", per_state_table(col), ""]
        md += ["## Mean error per joint (cm)", "", per_joint_table(col), ""]
        md += [f"## Mean error and {DEFINITION_FREE_LABEL}, per joint (cm)", "",
               "Definition-free: per recording and per joint, the mean over that recording's valid "
               "frames of (estimate - ground truth) is subtracted before the Euclidean error is taken, so "
               "a constant difference between the ground truth's joint definition and the sensor's (e.g. "
               "markers on the body surface against joint centres) does not count, only the "
               "pose-dependent error. A joint with fewer than 2 valid frames in a recording adds nothing "
               "for that recording. Pooled over recordings like the usual error (frames weigh equally).",
               "", definition_free_table(col), ""]
    md += ["## Bone-length sd per bone (cm)", "", per_bone_table(col), "",
           "## Jitter per joint (m/s^2)", "", per_joint_jitter_table(col), ""]
    if col.has_truth:
        md += ["## Mean error per clip (cm)", "", per_clip_table(col), ""]
    md += ["## Figures", ""]
    captions = {
        "joint_error": f"Error of {meta['figure_joint']} over the frames of {col.shown.name}, per method "
                       "(the paper's Figure 6).",
        "per_motion": "Mean joint error per motion and method.",
        "error_vs_jitter": "Mean error against jitter: a filter that trades accuracy for smoothness sits "
                           "left and high; the dashed line is the ground truth's own jitter.",
        "smoothness": "Bone-length sd and jitter per method (no ground truth).",
        "animation": f"{col.shown.name}: raw sensor, reconstruction"
                     + (", its skeleton fit" if col.fit_outputs else "")
                     + (" and ground truth" if col.has_truth else "") + " (the paper's Figure 4); raw: "
                     "inferred joints orange, not-tracked ones left out.",
    }
    for key, path in figures.items():
        md += [f"![{captions[key]}]({path.name})", "", f"*{source.label}.* {captions[key]}", ""]
    return "\n".join(md)



def smoothness_text(col: Collection) -> str:
    """The plain-text table ``evaluate --no-truth`` prints: smoothness and latency per method."""
    width = max(10, *(len(m) + 2 for m in col.methods))
    lines = [f"{'method':<{width}}{'bone sd cm':>12}{'jitter m/s^2':>14}{'us/frame':>10}{'set-up ms':>11}"
             f"   ({len(col.clips)} clips, {col.frames} frames, no ground truth)"]
    for m in col.methods:
        s, run = col.runs[m].smooth, col.runs[m]
        lines.append(f"{m:<{width}}{s.bone_sd_cm:>12.2f}{s.jitter:>14.2f}{run.frame_us:>10.1f}{run.setup_ms:>11.2f}")
    return "\n".join(lines)


def no_truth_json(col: Collection) -> dict[str, Any]:
    """``evaluate --no-truth --json``: FORMATS.md's keys (``mean_error_cm`` null, ``per_joint_cm``
    empty: there is no ground truth) plus the smoothness figures and latency."""
    doc: dict[str, Any] = {"ground_truth": False, "methods": {}}
    for m in col.methods:
        run = col.runs[m]
        doc["methods"][m] = {"mean_error_cm": None, "per_joint_cm": {}, "frames": run.frames,
                             "bone_length_sd_cm": run.smooth.bone_sd_cm, "jitter_m_s2": run.smooth.jitter,
                             "latency_us_per_frame": run.latency_us, "frame_us": run.frame_us,
                             "setup_ms_per_clip": run.setup_ms}
    return _clean(doc)
