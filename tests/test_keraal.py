"""The KERAAL importer: real data (if present), a synthetic case with known lag and transform, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinect_recon.errors import FormatError
from kinect_recon.io import load_pairs
from kinect_recon.io.keraal import (TARGET_TO_JOINT, format_reports, import_keraal, read_keraal_txt)
from kinect_recon.skeletons import get_skeleton

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
KERAAL = SHARED / "keraal"
V2 = get_skeleton("kinect_v2")
TRUTH = sorted(TARGET_TO_JOINT.values())


# ---------------------------------------------------------------- real data

@pytest.fixture(scope="module")
def real(tmp_path_factory):
    if not (KERAAL / "group3" / "kinect").is_dir():
        pytest.skip(f"KERAAL data not found at {KERAAL} (shared/data/keraal/group3); real-data tests skipped")
    out = tmp_path_factory.mktemp("keraal")
    return import_keraal(KERAAL, out, progress=False), out


def test_real_all_pairs_import(real) -> None:
    reports, out = real
    assert len(reports) == 9
    for r in reports:
        assert 150 < r.frames < 250
        assert abs(r.lag_frames) <= 5 and abs(r.lag_seconds - r.lag_frames / 30.0) < 1e-12
        assert r.correlation > 0.55
        # Measured 7.5-8.5 cm (CTK, RTK) and 12.4-14.5 cm (ELK): targets sit on the body surface.
        assert r.registration_rms_cm < (16.0 if r.name.startswith("ELK") else 10.0), r
        assert sorted(r.joints_with_truth) == TRUTH
    table = format_reports(reports)
    assert table.count("\n") == 11 and "CTK-P1T1-Unknown-C-0" in table


def test_real_read_back(real) -> None:
    reports, out = real
    pairs = load_pairs(out)
    assert [p.name for p in pairs] == [r.name for r in reports]
    truth = [V2.index(j) for j in TRUTH]
    other = [j for j in range(V2.n_joints) if j not in truth]
    for p, r in zip(pairs, reports):
        assert p.kinect.skeleton.name == p.mocap.skeleton.name == "kinect_v2"
        assert p.kinect.n_frames == p.mocap.n_frames == r.frames
        np.testing.assert_allclose(p.kinect.time, np.arange(r.frames) / 30.0, atol=1e-12)
        np.testing.assert_array_equal(p.kinect.time, p.mocap.time)
        zero = np.all(p.kinect.positions == 0, axis=2)
        np.testing.assert_array_equal(p.kinect.states, np.where(zero, 0, 2))
        assert set(np.unique(p.mocap.states)) <= {0, 2}
        assert np.all(p.mocap.states[:, other] == 0) and np.all(p.mocap.positions[:, other] == 0)
        assert (p.mocap.states[:, truth] == 2).mean() > 0.95
        # registered: mapped mocap points lie near their Kinect joints
        ok = (p.mocap.states == 2) & (p.kinect.states == 2)
        d = np.linalg.norm(p.mocap.positions - p.kinect.positions, axis=2)[ok]
        assert np.median(d) < 0.2
    text = (out / f"{reports[0].name}.mocap.csv").read_text()
    assert "REAL data" in text and "G3-Vicon-" in text and "research use" in text and "lag" in text


# ---------------------------------------------------------------- synthetic

def _motion(t: np.ndarray, n: int, seed: int) -> np.ndarray:
    """(len(t), n, 3) smooth, non-periodic motion around a body-sized layout, metres."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(-0.5, 0.5, (n, 3)) + np.array([0.0, 0.0, 2.5])
    out = np.repeat(base[None], len(t), axis=0)
    for _ in range(4):
        amp = rng.uniform(0.02, 0.15, (n, 3))
        f = rng.uniform(0.2, 1.5, (n, 3))
        ph = rng.uniform(0, 2 * np.pi, (n, 3))
        out += amp * np.sin(2 * np.pi * f * t[:, None, None] + ph)
    return out


def _write(path: Path, pos: np.ndarray) -> None:
    quat = np.zeros(pos.shape[:2] + (4,))
    quat[..., 3] = 1.0
    rows = np.concatenate([pos, quat], axis=2).reshape(pos.shape[0], -1)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, fmt="%.6f")


def _rot(axis, angle) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _synthetic(root: Path, name: str, delay_s: float, R: np.ndarray, t: np.ndarray, T: int = 180):
    """Kinect at 30 fps; Vicon at 60 fps, ``delay_s`` ahead, in a lab frame ``x_lab = R x + t`` (mm)."""
    kt = np.arange(T) / 30.0
    kin = _motion(kt, 25, 1)
    kin[40:45, V2.index("HandTipLeft")] = 0.0          # not tracked
    vt = np.arange(2 * T - 1) / 60.0 + delay_s
    truth = _motion(vt, 25, 1)
    vic = np.zeros((len(vt), 17, 3))
    for target, joint in TARGET_TO_JOINT.items():
        vic[:, target] = truth[:, V2.index(joint)]
    others = [i for i in range(17) if i not in TARGET_TO_JOINT]
    vic[:, others] = _motion(vt, len(others), 7)
    vic = (vic @ R.T + t) * 1000.0
    _write(root / "group3" / "kinect" / f"G3-Kinect-{name}.txt", kin)
    _write(root / "group3" / "vicon" / f"G3-Vicon-{name}.txt", vic)
    return kin


def test_synthetic_recovers_lag_and_transform(tmp_path: Path) -> None:
    R = _rot([0.3, 1.0, -0.2], 2.1)
    t = np.array([1.2, -0.4, 3.0])
    kin = _synthetic(tmp_path / "src", "SYN-A", 0.1, R, t)      # Vicon 3 Kinect frames ahead
    reports = import_keraal(tmp_path / "src" / "group3", tmp_path / "out", progress=False)
    (r,) = reports
    assert abs(r.lag_frames - (-3.0)) <= 1.0
    assert r.correlation > 0.9
    np.testing.assert_allclose(r.rotation, R.T, atol=1e-3)
    assert np.linalg.norm(r.rotation @ t + r.translation) < 1e-3
    lab = kin[kin.any(axis=2)] @ R.T + t                          # body points in the lab frame
    back = lab @ r.rotation.T + r.translation
    assert np.abs(back - kin[kin.any(axis=2)]).max() < 1e-3           # transform recovered to < 1 mm
    assert r.registration_rms_cm < 0.5          # sub-frame lag estimate is off by ~0.04 frame
    (p,) = load_pairs(tmp_path / "out")
    ok = p.mocap.states == 2
    assert ok[:, [V2.index(j) for j in TRUTH]][5:-5].all()
    err = np.linalg.norm(p.mocap.positions - kin, axis=2)[ok]
    assert np.median(err) < 2e-3 and err.max() < 1e-2                  # residual sub-frame lag error
    hand_tip = V2.index("HandTipLeft")
    assert np.all(p.kinect.states[40:45, hand_tip] == 0) and p.kinect.states[39, hand_tip] == 2


def test_session_registration_fits_one_transform_to_every_recording(tmp_path: Path) -> None:
    R = _rot([0.3, 1.0, -0.2], 2.1)
    t = np.array([1.2, -0.4, 3.0])
    for name, delay in (("SYN-A", 0.1), ("SYN-B", 0.0)):
        _synthetic(tmp_path / "src", name, delay, R, t)
    session = import_keraal(tmp_path / "src", tmp_path / "out", progress=False)
    alone = import_keraal(tmp_path / "src", tmp_path / "out1", progress=False, registration="recording")
    assert [r.session_recordings for r in session] == [2, 2]
    assert [r.session_recordings for r in alone] == [1, 1]
    np.testing.assert_array_equal(session[0].rotation, session[1].rotation)
    for r in session + alone:
        np.testing.assert_allclose(r.rotation, R.T, atol=1e-3)            # the same, true transform
        assert r.registration_rms_cm < 0.5 and r.own_registration_rms_cm <= r.registration_rms_cm + 1e-9
        assert r.own_rotation_deg < 0.1 and r.own_translation_cm < 0.1
    for r in alone:                                 # alone, the own fit is the transform used
        assert r.own_rotation_deg == pytest.approx(0.0, abs=1e-5)
        assert r.own_registration_rms_cm == pytest.approx(r.registration_rms_cm)
    assert "registered on" in format_reports(session)
    comments = (tmp_path / "out" / "SYN-A.mocap.csv").read_text().splitlines()[:12]
    assert any("2 recordings of its session together" in c for c in comments)
    with pytest.raises(FormatError, match="unknown registration"):
        import_keraal(tmp_path / "src", tmp_path / "out2", progress=False, registration="pooled")


def test_synthetic_positive_lag(tmp_path: Path) -> None:
    _synthetic(tmp_path, "SYN-B", -0.2, np.eye(3), np.zeros(3))       # Vicon 6 frames behind
    (r,) = import_keraal(tmp_path, tmp_path / "out", progress=False)
    assert abs(r.lag_frames - 6.0) <= 1.0 and abs(r.lag_seconds - 0.2) < 1 / 30


# ---------------------------------------------------------------- errors

def _pair_dir(tmp_path: Path) -> Path:
    _synthetic(tmp_path, "X", 0.0, np.eye(3), np.zeros(3), T=30)
    return tmp_path / "group3"


def test_wrong_column_count(tmp_path: Path) -> None:
    g = _pair_dir(tmp_path)
    f = g / "vicon" / "G3-Vicon-X.txt"
    lines = f.read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:-1])
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=r"G3-Vicon-X\.txt:3: expected 119 values"):
        import_keraal(tmp_path, tmp_path / "out", progress=False)


def test_non_numeric(tmp_path: Path) -> None:
    g = _pair_dir(tmp_path)
    f = g / "kinect" / "G3-Kinect-X.txt"
    lines = f.read_text().splitlines()
    cells = lines[4].split()
    cells[10] = "abc"
    lines[4] = " ".join(cells)
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=r"G3-Kinect-X\.txt:5: 'abc' is not a number"):
        import_keraal(tmp_path, tmp_path / "out", progress=False)


def test_empty_file(tmp_path: Path) -> None:
    g = _pair_dir(tmp_path)
    (g / "kinect" / "G3-Kinect-X.txt").write_text("\n")
    with pytest.raises(FormatError, match=r"G3-Kinect-X\.txt: empty"):
        import_keraal(tmp_path, tmp_path / "out", progress=False)


def test_unmatched_pair(tmp_path: Path) -> None:
    g = _pair_dir(tmp_path)
    (g / "vicon" / "G3-Vicon-X.txt").rename(g / "vicon" / "G3-Vicon-Y.txt")
    with pytest.raises(FormatError, match=r"G3-Kinect-X\.txt: no matching"):
        import_keraal(tmp_path, tmp_path / "out", progress=False)


def test_no_recordings(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="no KERAAL recordings"):
        import_keraal(tmp_path, tmp_path / "out", progress=False)
    with pytest.raises(FormatError, match="not a directory"):
        import_keraal(tmp_path / "missing", tmp_path / "out", progress=False)


def test_read_keraal_txt_shape(tmp_path: Path) -> None:
    g = _pair_dir(tmp_path)
    assert read_keraal_txt(g / "kinect" / "G3-Kinect-X.txt", 25).shape == (30, 25, 7)
