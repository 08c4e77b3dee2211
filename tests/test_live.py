"""The live loop: per-user Reconstructors, recordings flushed per frame, status line, CLI."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

import kinect_recon as kr
from kinect_recon.capture import ReplaySource
from kinect_recon.cli import main
from kinect_recon.method.default import load_default_model, sample_paths
from kinect_recon.apps.live import LiveLoop, Recorder, user_path


@pytest.fixture(scope="module")
def model():
    return load_default_model()


@pytest.fixture(scope="module")
def sample() -> kr.Sequence:
    return kr.read_sequence(sample_paths()[0]).slice(0, 90)


def _shifted(seq: kr.Sequence, dx: float, dt: float = 0.0) -> kr.Sequence:
    pos = seq.positions.copy()
    pos[..., 0] += dx
    return kr.Sequence(seq.time + dt, pos, seq.states.copy(), seq.skeleton)


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_one_reconstructor_per_user_matches_offline_runs(model, sample, tmp_path):
    other = _shifted(sample.slice(10, 90), 1.0)
    got: dict[int, list[np.ndarray]] = {1: [], 2: []}
    loop = LiveLoop(model, ReplaySource([sample, other], realtime=False), status=None)
    stats = loop.run(on_frame=lambda f, res: [got[u].append(p) for u, p in res.items()])
    for uid, seq in ((1, sample), (2, other)):
        offline = kr.Reconstructor(model).run(seq.positions, seq.states, seq.time)
        np.testing.assert_allclose(np.stack(got[uid]), offline, rtol=0, atol=1e-12)
    assert stats.frames == sample.n_frames and stats.user_frames == sample.n_frames + other.n_frames
    assert stats.dropped == 0 and stats.users_seen == {1, 2} and len(stats.recon_us) == stats.frames
    assert loop.reconstructors.keys() == {1, 2}     # both tracked to the last frame: none lost


def test_lost_users_are_dropped_and_new_ids_start_fresh(model, sample):
    first = sample.slice(0, 30)
    later = _shifted(sample.slice(0, 30), 0.0, dt=float(sample.time[30] - sample.time[0]))
    seen: dict[int, list[np.ndarray]] = {1: [], 2: []}
    loop = LiveLoop(model, ReplaySource([first, later], user_ids=[1, 2], realtime=False), status=None)
    alive: list[set[int]] = []
    loop.run(on_frame=lambda f, res: (alive.append(set(loop.reconstructors)),
                                      [seen[u].append(p) for u, p in res.items()]))
    assert alive[29] == {1} and alive[30] == {2}                  # user 1 reported lost at frame 30
    fresh = kr.Reconstructor(model).run(later.positions, later.states, later.time)
    np.testing.assert_allclose(np.stack(seen[2]), fresh, rtol=0, atol=1e-12)


def test_unseen_users_are_dropped_after_a_while(model, sample):
    loop = LiveLoop(model, ReplaySource(sample, realtime=False), status=None, drop_after=0.5)
    loop.process(next(iter(ReplaySource(sample.slice(0, 1), realtime=False))))
    assert set(loop.reconstructors) == {1}
    empty = kr.capture.Frame(time=float(sample.time[0]) + 0.6, users=())
    loop.process(empty)
    assert loop.reconstructors == {}


def test_recording_one_user_is_the_file_itself_and_flushed_per_frame(model, sample, tmp_path):
    out, raw = tmp_path / "take.csv", tmp_path / "raw.csv"
    rows_seen: list[int] = []

    def check(frame, results):  # the rows are on disk before the next frame is read
        rows_seen.append(sum(1 for line in out.read_text().splitlines() if line[:1].isdigit()))

    loop = LiveLoop(model, ReplaySource(sample, realtime=False), record=out, record_raw=raw, status=None)
    loop.run(on_frame=check)
    assert rows_seen == list(range(1, sample.n_frames + 1))
    rec = kr.read_sequence(out)
    offline = kr.Reconstructor(model).run(sample.positions, sample.states, sample.time)
    np.testing.assert_array_equal(rec.positions, offline)          # repr() round-trips float64
    np.testing.assert_array_equal(rec.states, sample.states)
    np.testing.assert_array_equal(rec.time, sample.time)
    back = kr.read_sequence(raw)
    ok = sample.states > 0
    np.testing.assert_array_equal(back.positions[ok], sample.positions[ok])
    assert not list(tmp_path.glob("*.user*"))


def test_recording_several_users_gets_user_suffixes(model, sample, tmp_path):
    out = tmp_path / "take.csv"
    late = _shifted(sample.slice(5, 40), 1.0)
    loop = LiveLoop(model, ReplaySource([sample.slice(0, 40), late], user_ids=[3, 8], realtime=False),
                    record=out, status=None)
    loop.run()
    assert not out.exists()
    assert {p.name for p in tmp_path.iterdir()} == {"take.user3.csv", "take.user8.csv"}
    assert kr.read_sequence(tmp_path / "take.user3.csv").n_frames == 40      # renamed, kept appending
    assert kr.read_sequence(tmp_path / "take.user8.csv").n_frames == late.n_frames
    assert user_path("a/b.csv", 12) == Path("a/b.user12.csv")


def test_recorder_refuses_npz(tmp_path):
    with pytest.raises(kr.FormatError, match="CSV"):
        Recorder(tmp_path / "take.npz", kr.KINECT_V1)


def test_status_line_is_refreshed_in_place(model, sample):
    tty = _Tty()
    LiveLoop(model, ReplaySource(sample, realtime=False), status=tty).run()
    text = tty.getvalue()
    assert text.startswith("\r") and "fps" in text and "users 1" in text and "p99" in text
    # the last line but the novelty warning (the REAL-trained model on the SIMULATED sample)
    assert [ln for ln in text.rstrip().splitlines() if not ln.startswith("warning:")][-1].startswith("live: 90 frames")
    quiet = io.StringIO()                       # not a terminal: only the final summary (and the warning)
    LiveLoop(model, ReplaySource(sample, realtime=False), status=quiet).run()
    lines = quiet.getvalue().splitlines()
    assert lines[0].startswith("live: 90 frames") and all(ln.startswith("warning:") for ln in lines[1:])
    assert len(lines) <= 2


def test_show_writes_an_image_per_frame(model, sample, tmp_path):
    from PIL import Image

    LiveLoop(model, ReplaySource(sample.slice(0, 5), realtime=False), status=None,
             show=tmp_path / "frames").run()
    images = sorted((tmp_path / "frames").glob("frame_*.png"))
    with Image.open(images[0]) as first:
        assert len(images) == 5 and first.size == (300, 300)


def test_cli_live_replay_records_and_stops(tmp_path, capsys):
    kinect, _ = sample_paths()
    out = tmp_path / "fixed.csv"
    assert main(["live", "--source", f"replay:{kinect}", "--fast", "--record", str(out), "--frames", "20",
                 "-q"]) == 0
    assert kr.read_sequence(out).n_frames == 20
    assert capsys.readouterr().err == ""


def test_cli_live_errors_are_one_line(tmp_path, capsys, monkeypatch):
    for var in ("OPENNI2_REDIST64", "OPENNI2_REDIST"):
        monkeypatch.delenv(var, raising=False)
    kinect, _ = sample_paths()
    cases = [
        (["live", "--source", f"replay:{kinect}", "--record", str(tmp_path / "x.npz")], "x.npz"),
        (["live", "--source", f"replay:{tmp_path / 'none.csv'}"], "none.csv: no such file"),
        (["live", "--source", "bogus"], "unknown source"),
        (["live", "--source", f"replay:{kinect}", "--frames", "0"], "--frames must be >= 1"),
    ]
    if not any((Path(d) / "libOpenNI2.so").is_file() for d in kr.capture.openni.openni2_dirs()):
        cases.append((["live"], "libOpenNI2.so: not found"))
    for argv, needle in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: ") and needle in err, (argv, err)


def test_model_is_optional_everywhere(tmp_path):
    kinect, _ = sample_paths()
    out = tmp_path / "fixed.csv"
    assert main(["reconstruct", str(kinect), "-o", str(out)]) == 0
    seq = kr.read_sequence(kinect)
    # A whole recording: the bundled model's own output stage, offline (engine.reconstruct_recording).
    from kinect_recon.method.engine import reconstruct_recording
    offline = reconstruct_recording(load_default_model(), seq)
    np.testing.assert_array_equal(kr.read_sequence(out).positions, offline)
    assert main(["evaluate", str(kinect.parent), "--methods", "raw,gp", "-q",
                 "--json", str(tmp_path / "e.json")]) == 0


def test_live_replay_without_model_uses_the_recordings_joint_set(tmp_path):
    kinect, _ = sample_paths("kinect_v2")
    out = tmp_path / "live.csv"
    assert main(["live", "--source", f"replay:{kinect}", "--fast", "--frames", "5", "-q",
                 "--record", str(out)]) == 0
    assert kr.read_sequence(out).skeleton.name == "kinect_v2"


def test_novelty_warning_is_one_line_at_the_end(model, sample, monkeypatch):
    import kinect_recon.method.novelty as novelty

    # The bundled model learned from REAL UI-PRMD pairs; the bundled sample is SIMULATED (other
    # motions, the simulator's error): it lies outside, and one line at the end says so.
    out = io.StringIO()
    loop = LiveLoop(model, ReplaySource(sample, realtime=False), status=out)
    loop.run()
    assert len(loop._early[next(iter(loop._early))]) == 90
    lines = [line for line in out.getvalue().splitlines() if line.startswith("warning:")]
    assert len(lines) == 1 and "lies mostly outside the training data" in lines[0]
    assert "train a model on pairs" in lines[0]
    assert out.getvalue().rstrip().splitlines()[-1] == lines[0]
    monkeypatch.setattr(novelty, "WARN_LEVEL", 1.0)      # no input is above: nothing is said
    quiet = io.StringIO()
    LiveLoop(model, ReplaySource(sample, realtime=False), status=quiet).run()
    assert "warning" not in quiet.getvalue()
