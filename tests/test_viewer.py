"""The Rerun viewer: ``view --save``, ``live --view``, ``evaluate --rrd``, read back with the SDK's
own reader (``rerun.chunk.RrdReader``), and the one-line errors."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import kinect_recon as kr
from kinect_recon.cli import main
from kinect_recon.method.default import load_default_model, sample_paths
from kinect_recon.io import write_pair, write_sequence
from kinect_recon.evaluation.methods import make_method
from kinect_recon.viz.viewer import gap_times, usable_raw

FRAMES = 60
DROPPED = (20, 21, 22)          # frames left out of the files: a gap on the timeline


@pytest.fixture(scope="module")
def rerun():
    return pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")


@pytest.fixture(scope="module")
def model():
    return load_default_model()


@pytest.fixture(scope="module")
def pair() -> tuple[kr.Sequence, kr.Sequence]:
    """The bundled SIMULATED sample, 60 frames with three dropped."""
    kin, moc = (kr.read_sequence(p) for p in sample_paths())
    keep = np.setdiff1d(np.arange(FRAMES), DROPPED)
    cut = [kr.Sequence(s.time[keep], s.positions[keep], s.states[keep], s.skeleton) for s in (kin, moc)]
    return cut[0], cut[1]


def read_rrd(path: Path) -> dict[str, dict[str, list]]:
    """``{entity: {column: values in time order}}`` of the temporal rows on the ``time``
    timeline, plus ``{entity: {"static": [component names]}}`` for static ones."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[tuple[int, dict]]] = {}
    static: dict[str, list[str]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        rb = chunk.to_record_batch()
        batch = {name: (rb.column(name).cast("int64") if name == "time" else rb.column(name)).to_pylist()
                 for name in rb.schema.names if name == "time" or ":" in name}
        if chunk.is_static:
            static.setdefault(chunk.entity_path, []).extend(k for k in batch if ":" in k)
            continue
        if "time" not in batch:
            continue
        for i, t in enumerate(batch["time"]):
            rows.setdefault(chunk.entity_path, []).append(
                (int(t), {k: v[i] for k, v in batch.items() if ":" in k}))
    out: dict[str, dict[str, list]] = {}
    for entity, items in rows.items():
        items.sort(key=lambda r: r[0])
        cols: dict[str, list] = {"time_ns": [t for t, _ in items]}
        for _, values in items:
            for k, v in values.items():
                cols.setdefault(k, []).append(v)
        out[entity] = cols
    for entity, names in static.items():
        out.setdefault(entity, {})["static"] = names
    return out


def _positions(rows: list) -> np.ndarray:
    return np.array([p for row in rows for p in row], dtype=np.float64).reshape(-1, 3)


def test_view_save_reads_back_to_the_files(rerun, model, pair, tmp_path):
    kin, moc = pair
    kp, mp = tmp_path / "take.kinect.csv", tmp_path / "other_name.csv"
    write_sequence(kin, kp, comments=["SIMULATED test data"])
    write_sequence(moc, mp)
    out = tmp_path / "take.rrd"
    assert main(["view", str(kp), "--truth", str(mp), "--save", str(out), "-q"]) == 0
    kin, moc = kr.read_sequence(kp), kr.read_sequence(mp)      # what the files hold (CSV digits)
    got = read_rrd(out)
    for entity in ("/raw/joints", "/raw/bones", "/gp/joints", "/gp/bones", "/truth/joints", "/truth/bones",
                   "/plots/error_cm/raw", "/plots/error_cm/gp", "/plots/novelty/gp",
                   "/plots/joint_states/tracked", "/plots/joint_states/inferred"):
        assert entity in got, f"{entity} missing: {sorted(got)}"
    for entity in ("/floor", "/sensor", "/about", "/raw", "/gp", "/truth"):
        assert got[entity]["static"], entity
    n = kin.n_frames
    raw = got["/raw/joints"]
    assert len(raw["time_ns"]) == n == FRAMES - len(DROPPED)
    np.testing.assert_allclose(np.array(raw["time_ns"]) / 1e9, kin.time, rtol=0, atol=1e-9)
    # raw: the joints worth drawing, in joint order, with their states as class ids
    usable = usable_raw(kin.positions, kin.states)
    np.testing.assert_allclose(_positions(raw["Points3D:positions"]), kin.positions[usable], rtol=0, atol=1e-6)
    assert [list(r) for r in raw["Points3D:keypoint_ids"]] == [list(np.flatnonzero(u)) for u in usable]
    assert np.concatenate(raw["Points3D:class_ids"]).tolist() == kin.states[usable].tolist()
    # gp: the method's output, every joint of every frame
    gp = make_method("gp", model)(kin)
    np.testing.assert_allclose(_positions(got["/gp/joints"]["Points3D:positions"]), gp.reshape(-1, 3),
                               rtol=0, atol=1e-6)
    bones = np.array(kin.skeleton.bones)
    strips = got["/gp/bones"]["LineStrips3D:strips"]
    assert len(strips) == n and all(len(row) == len(bones) for row in strips)
    np.testing.assert_allclose(np.array(strips[0], dtype=np.float64),
                               np.stack([gp[0][bones[:, 0]], gp[0][bones[:, 1]]], axis=1), rtol=0, atol=1e-6)
    truth = got["/truth/joints"]
    present = moc.states > 0
    np.testing.assert_allclose(_positions(truth["Points3D:positions"]), moc.positions[present], rtol=0, atol=1e-6)
    # the per-frame error: frames with ground truth, in cm
    err = got["/plots/error_cm/gp"]
    assert len(err["time_ns"]) == n
    want = 100 * np.nanmean(np.linalg.norm(gp - moc.positions, axis=2), axis=1)
    np.testing.assert_allclose(np.concatenate(err["Scalars:scalars"]), want, rtol=1e-9)
    # dropped frames (ours between frames 19 and 23, and the sample's own): a clear of each
    # skeleton and the plots one median step after the frame before each gap
    gaps = gap_times(kin.time)
    assert any(kin.time[19] < g < kin.time[20] for g in gaps)
    for entity in ("/raw", "/gp", "/truth", "/plots"):
        np.testing.assert_allclose(got[entity]["time_ns"], gaps * 1e9, rtol=0, atol=2, err_msg=entity)


def test_view_of_a_paired_folder_has_every_method_of_the_model(rerun, pair, tmp_path):
    kin, moc = pair
    for name in ("a_wave_001", "b_wave_001"):
        write_pair(tmp_path / "pairs", name, kin.slice(0, 30), moc.slice(0, 30), ext=".npz")
    out = tmp_path / "pairs.rrd"
    assert main(["view", str(tmp_path / "pairs"), "--save", str(out), "-q"]) == 0
    got = read_rrd(out)
    for clip in ("a_wave_001", "b_wave_001"):
        for method in ("raw", "gp", "holt", "one-euro", "kalman", "truth"):
            assert len(got[f"/{clip}/{method}/joints"]["time_ns"]) == 30, (clip, method)
        assert f"/{clip}/plots/error_cm/kalman" in got


def test_live_view_streams_every_frame_to_a_file(rerun, pair, tmp_path):
    kin, _ = pair
    src = tmp_path / "take.csv"
    write_sequence(kin.slice(0, 30), src)
    out = tmp_path / "live.rrd"
    assert main(["live", "--source", f"replay:{src}", "--fast", "--view", str(out), "-q"]) == 0
    got = read_rrd(out)
    for entity in ("/user1/raw/joints", "/user1/gp/joints", "/user1/gp/bones"):
        assert len(got[entity]["time_ns"]) == 30, entity
    assert len(got["/plots/novelty/user1"]["Scalars:scalars"]) == 30       # (+ a clear at a gap)
    first = kin.slice(0, 1)
    usable = usable_raw(first.positions, first.states)[0]
    np.testing.assert_allclose(_positions(got["/user1/raw/joints"]["Points3D:positions"][:1]),
                               first.positions[0][usable], rtol=0, atol=1e-6)


def test_evaluate_report_adds_the_worst_recording(rerun, pair, tmp_path):
    kin, moc = pair
    write_pair(tmp_path / "pairs", "calm_001", kin.slice(0, 25), moc.slice(0, 25))
    noisy = kin.slice(0, 25)
    noisy = noisy.with_positions(noisy.positions + np.random.default_rng(0).normal(0, 0.08, noisy.positions.shape))
    write_pair(tmp_path / "pairs", "noisy_001", noisy, moc.slice(0, 25))
    report = tmp_path / "report"
    assert main(["evaluate", str(tmp_path / "pairs"), "--report", str(report), "--rrd", "--no-gif", "-q"]) == 0
    got = read_rrd(report / "worst_recording.rrd")
    assert len(got["/gp/joints"]["time_ns"]) == 25
    np.testing.assert_allclose(_positions(got["/truth/joints"]["Points3D:positions"][:1]),
                               moc.positions[0][moc.states[0] > 0], rtol=0, atol=1e-6)
    raw0 = _positions(got["/raw/joints"]["Points3D:positions"][:1])
    usable = usable_raw(noisy.positions[:1], noisy.states[:1])[0]
    np.testing.assert_allclose(raw0, kr.read_sequence(tmp_path / "pairs" / "noisy_001.kinect.csv")
                               .positions[0][usable], rtol=0, atol=1e-6)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_missing_extra_is_one_error_line(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "rerun", None)          # import rerun -> ImportError
    src = tmp_path / "take.csv"
    write_sequence(kr.read_sequence(sample_paths()[0]).slice(0, 5), src)
    assert main(["view", str(src), "--save", str(tmp_path / "x.rrd")]) == 2
    assert "kinect_recon[viewer]" in _one_error_line(capsys)
    assert main(["live", "--source", f"replay:{src}", "--fast", "--view", "-q"]) == 2
    assert "kinect_recon[viewer]" in _one_error_line(capsys)


def test_no_display_bad_file_and_bad_target_are_one_error_line(rerun, monkeypatch, capsys, tmp_path):
    src = tmp_path / "take.csv"
    write_sequence(kr.read_sequence(sample_paths()[0]).slice(0, 5), src)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(src)]) == 2
    assert "--save" in _one_error_line(capsys)
    bad = tmp_path / "bad.csv"
    bad.write_text("time,nonsense\n0,1\n")
    assert main(["view", str(bad), "--save", str(tmp_path / "x.rrd")]) == 2
    assert str(bad) in _one_error_line(capsys)
    assert main(["view", str(src), "--save", str(tmp_path / "x.png")]) == 2
    assert ".rrd" in _one_error_line(capsys)
    assert main(["view", str(src), "--save", str(tmp_path / "no" / "x.rrd")]) == 2
    assert "does not exist" in _one_error_line(capsys)
    assert main(["live", "--source", f"replay:{src}", "--fast", "--view", "somewhere", "-q"]) == 2
    assert "--view" in _one_error_line(capsys)


def test_without_save_a_viewer_is_spawned_with_the_layout(rerun, monkeypatch, tmp_path):
    calls: list[dict] = []
    monkeypatch.setattr(rerun.RecordingStream, "spawn", lambda self, **kw: calls.append(kw))
    monkeypatch.setenv("DISPLAY", ":0")
    src = tmp_path / "take.csv"
    write_sequence(kr.read_sequence(sample_paths()[0]).slice(0, 5), src)
    assert main(["view", str(src), "-q"]) == 0
    (kw,) = calls
    assert kw["default_blueprint"] is not None
