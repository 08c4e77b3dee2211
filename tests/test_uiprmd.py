"""The UI-PRMD importer: forward kinematics, joint centres, sync, quality check on synthetic cases
with known answers; an end-to-end CLI run on a few real repetitions (if ../shared is present); errors."""

from __future__ import annotations

import gzip
import os
from pathlib import Path

import numpy as np
import pytest

from kinect_recon.io import uiprmd
from kinect_recon.cli import main
from kinect_recon.io import find_pairs, load_pairs
from kinect_recon.io import comment_lines
from kinect_recon.evaluation.collect import data_source
from kinect_recon.selection.select import group_keys
from kinect_recon.skeletons import get_skeleton

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "ui_prmd" / "Segmented Movements"
V2 = get_skeleton("kinect_v2")


def _rz(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def _rx(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _ry(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


# ---------------------------------------------------------------- forward kinematics

def test_local_rotation_is_rz_rx_ry() -> None:
    ang = np.array([[20.0, -35.0, 50.0]])  # x, y, z
    np.testing.assert_allclose(uiprmd.local_rotations(ang)[0], _rz(50) @ _rx(20) @ _ry(-35), atol=1e-12)
    np.testing.assert_allclose(uiprmd.local_rotations(ang, "xyz")[0], _rx(20) @ _ry(-35) @ _rz(50), atol=1e-12)


def test_forward_kinematics_known_chain() -> None:
    # root at (1, 2, 3) turned 90 deg about z; child 1 m along local x; grandchild 1 m along the
    # child's local x after the child turned 90 deg about z; a branch from the root along local y.
    parent = (-1, 0, 1, 0)
    off = np.array([[[1.0, 2.0, 3.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]]])
    ang = np.zeros((1, 4, 3))
    ang[0, 0, 2] = 90.0
    ang[0, 1, 2] = 90.0
    ang[0, 2, 0] = 45.0  # the grandchild's own rotation moves only its children (none)
    pos = uiprmd.forward_kinematics(off, ang, parent)[0]
    np.testing.assert_allclose(pos, [[1, 2, 3], [1, 3, 3], [0, 3, 3], [-1, 2, 3]], atol=1e-12)
    # a general case against the explicit product G_parent @ offset
    rng = np.random.default_rng(0)
    off = rng.normal(size=(3, 4, 3))
    ang = rng.uniform(-90, 90, size=(3, 4, 3))
    pos = uiprmd.forward_kinematics(off, ang, parent)
    for t in range(3):
        L = [_rz(a[2]) @ _rx(a[0]) @ _ry(a[1]) for a in ang[t]]
        G0, G1 = L[0], L[0] @ L[1]
        np.testing.assert_allclose(pos[t, 1], off[t, 0] + G0 @ off[t, 1], atol=1e-12)
        np.testing.assert_allclose(pos[t, 2], pos[t, 1] + G1 @ off[t, 2], atol=1e-12)
        np.testing.assert_allclose(pos[t, 3], off[t, 0] + G0 @ off[t, 3], atol=1e-12)


def test_kinect_to_camera_flips_x_and_z() -> None:
    np.testing.assert_allclose(uiprmd.kinect_to_camera(np.array([[10.0, 80.0, -240.0]])), [[-0.1, 0.8, 2.4]])


# ---------------------------------------------------------------- joint centres

def test_chord_known_geometry() -> None:
    # knee centre at the origin, hip 400 mm above, lateral marker 60 mm out along +y, wand in the
    # frontal plane: the chord must return the origin from the medial side (-y)
    hip = np.array([[0.0, 0.0, 400.0]])
    lat = np.array([[0.0, 60.0, 0.0]])
    wand = np.array([[0.0, 80.0, 200.0]])
    got = uiprmd.chord(hip, wand, lat, 60.0, np.array([[0.0, -1.0, 0.0]]))
    # the exact chord solution: at 60 mm from the marker with a right angle at the centre
    d = np.linalg.norm(got - lat)
    assert abs(d - 60.0) < 1e-9
    assert abs(np.dot((hip - got)[0], (lat - got)[0])) < 1e-6
    assert abs(got[0, 0]) < 1e-9 and got[0, 1] < 10.0  # in the frontal plane, medial of the marker


def test_elbow_centre_straight_and_flexed() -> None:
    d = 42.0
    # right arm in the Vicon frame (x forward, y left, z up): lateral is -y
    E = np.zeros((2, 3))
    M = np.array([[0.0, -d, 0.0]] * 2)
    S = np.array([[0.0, 0.0, 300.0]] * 2)
    W = np.array([[0.0, 0.0, -250.0], [250.0, 0.0, 0.0]])  # straight, flexed 90 deg
    np.testing.assert_allclose(uiprmd.elbow_centre(S, M, W, d, +1.0), E, atol=1e-6)
    # the left arm mirrored (y -> -y) with side -1
    mirror = np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(uiprmd.elbow_centre(S * mirror, M * mirror, W * mirror, d, -1.0), E, atol=1e-6)


def _standing_markers(T: int = 1) -> np.ndarray:
    """A synthetic upright body (mm, x forward, y left, z up)."""
    pos = {
        "LFHD": (60, 60, 1650), "RFHD": (60, -60, 1650), "LBHD": (-80, 60, 1670), "RBHD": (-80, -60, 1670),
        "C7": (-70, 0, 1450), "T10": (-90, 0, 1200), "CLAV": (50, 0, 1420), "STRN": (90, 0, 1230),
        "RBAK": (-90, -80, 1300), "LSHO": (0, 190, 1440), "LUPA": (0, 220, 1300), "LELB": (0, 230, 1140),
        "LFRM": (0, 230, 1000), "LWRA": (25, 220, 880), "LWRB": (-25, 220, 880), "LFIN": (0, 220, 800),
        "RSHO": (0, -190, 1440), "RUPA": (0, -220, 1300), "RELB": (0, -230, 1140), "RFRM": (0, -230, 1000),
        "RWRA": (25, -220, 880), "RWRB": (-25, -220, 880), "RFIN": (0, -220, 800),
        "LASI": (100, 125, 1000), "RASI": (100, -125, 1000), "LPSI": (-60, 45, 1000), "RPSI": (-60, -45, 1000),
        "LTHI": (20, 160, 700), "LKNE": (0, 145, 500), "LTIB": (20, 140, 300), "LANK": (0, 130, 80),
        "LHEE": (-60, 100, 40), "LTOE": (120, 100, 40),
        "RTHI": (20, -160, 700), "RKNE": (0, -145, 500), "RTIB": (20, -140, 300), "RANK": (0, -130, 80),
        "RHEE": (-60, -100, 40), "RTOE": (120, -100, 40)}
    X = np.array([pos[m] for m in uiprmd.MARKERS], dtype=float)
    return np.repeat(X[None], T, axis=0)


def test_joint_centres_formulas() -> None:
    X = _standing_markers(2)
    X[1, uiprmd.MARKERS.index("LWRA")] = 0.0  # a missing marker in frame 1
    LL = 900.0
    c, ok = uiprmd.joint_centres(X, LL)
    # Hara 2016 in the pelvis frame (origin mid-ASIS (100, 0, 1000), x forward, y left, z up)
    ap, ml, si = 11 - 0.063 * LL, 8 + 0.086 * LL, -9 - 0.078 * LL
    np.testing.assert_allclose(c["HipLeft"][0] * 1000, [100 + ap, ml, 1000 + si], atol=1e-9)
    np.testing.assert_allclose(c["HipRight"][0] * 1000, [100 + ap, -ml, 1000 + si], atol=1e-9)
    np.testing.assert_allclose(c["SpineBase"][0] * 1000, [100 + ap, 0, 1000 + si], atol=1e-9)
    np.testing.assert_allclose(c["Head"][0] * 1000, [-10, 0, 1660], atol=1e-9)
    np.testing.assert_allclose(c["SpineShoulder"][0] * 1000, [-10, 0, 1435], atol=1e-9)
    np.testing.assert_allclose(c["SpineMid"][0] * 1000, [0, 0, 1215], atol=1e-9)
    np.testing.assert_allclose(c["WristLeft"][0] * 1000, [0, 220, 880], atol=1e-9)
    # shoulder: 50 mm below the marker along the thorax axis (nearly vertical here)
    assert abs(np.linalg.norm(c["ShoulderLeft"][0] * 1000 - [0, 190, 1440]) - 50.0) < 1e-9
    assert c["ShoulderLeft"][0, 2] * 1000 < 1395
    # knee and ankle: medial of the lateral marker by about the half width + marker radius
    kd = uiprmd.KNEE_WIDTH_MM / 2 + uiprmd.MARKER_RADIUS_MM
    assert abs(np.linalg.norm(c["KneeLeft"][0] * 1000 - [0, 145, 500]) - kd) < 1e-9
    assert c["KneeLeft"][0, 1] * 1000 < 145 - 0.8 * kd and c["KneeRight"][0, 1] * 1000 > -145 + 0.8 * kd
    assert c["AnkleLeft"][0, 1] * 1000 < 130 - 20
    # elbow: medial of LELB (the left arm is straight, so about d along -y)
    ed = uiprmd.ELBOW_WIDTH_MM / 2 + uiprmd.MARKER_RADIUS_MM
    assert abs(np.linalg.norm(c["ElbowLeft"][0] * 1000 - [0, 230, 1140]) - ed) < 1.0
    assert c["ElbowLeft"][0, 1] * 1000 < 230 - 0.8 * ed
    assert ok["WristLeft"].tolist() == [True, False] and ok["ElbowLeft"].tolist() == [True, False]
    assert ok["WristRight"].tolist() == [True, True]


def test_leg_length_from_markers() -> None:
    X = _standing_markers(3)
    want = np.linalg.norm([100, -20, 500]) + np.linalg.norm([0, 15, 420])
    assert abs(uiprmd.leg_length_mm(X) - want) < 1e-9


# ---------------------------------------------------------------- synchronisation

def test_sync_recovers_known_lag() -> None:
    rng = np.random.default_rng(5)
    T, lag = 90, 3.4
    t = np.arange(T + 40, dtype=float)
    # a smooth random trajectory of 4 points (three move, one nearly still)
    base = np.cumsum(rng.normal(size=(T + 40, 4, 3)), axis=0)
    k = np.ones(9) / 9
    base = np.stack([[np.convolve(base[:, p, c], k, mode="same") for c in range(3)] for p in range(4)],
                    axis=0).transpose(2, 0, 1) * 0.01
    base[:, 3] *= 0.01
    src = t + 20
    kin = np.stack([[np.interp(src[:T], t, base[:, p, c]) for c in range(3)] for p in range(4)]).transpose(2, 0, 1)
    kin = kin + rng.normal(scale=2e-4, size=kin.shape)
    moc = np.stack([[np.interp(src[:T] + lag, t, base[:, p, c]) for c in range(3)] for p in range(4)]).transpose(2, 0, 1)
    sk, sm = uiprmd.sync_signals(kin, moc)
    got, peak = uiprmd.estimate_lag(sk, sm, 15)
    # kinect[t] = base[t], mocap[t] = base[t + lag]: kinect[t] matches mocap[t - lag]
    assert abs(got + lag) < 0.3 and peak > 0.9


def test_resample_stretch_and_shift() -> None:
    v = np.arange(10, dtype=float)[:, None]
    out, inside = uiprmd.resample(v, 4, scale=3.0, lag=0.5)
    np.testing.assert_allclose(out[:, 0], [1.5, 4.5, 7.5, 9.0])
    assert inside.tolist() == [True, True, True, False]


def test_yaw_registration_recovers_transform() -> None:
    rng = np.random.default_rng(2)
    src = rng.normal(size=(50, 3))
    R_true, _ = uiprmd.yaw_registration(src, src @ uiprmd._UP.T)  # identity yaw
    a = np.radians(170.0)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    dst = src @ (Ry @ uiprmd._UP).T + [0.3, -0.1, 2.4]
    R, t = uiprmd.yaw_registration(src, dst)
    np.testing.assert_allclose(R, Ry @ uiprmd._UP, atol=1e-9)
    np.testing.assert_allclose(t, [0.3, -0.1, 2.4], atol=1e-9)
    np.testing.assert_allclose(R_true, uiprmd._UP, atol=1e-9)


# ---------------------------------------------------------------- quality check

def _synced(kinect: np.ndarray, mocap: np.ndarray, corr: float = 0.95) -> uiprmd._Synced:
    T = kinect.shape[0]
    take = uiprmd.Take("m01_s01_e01", "m01", "s01", "e01", Path("k"), Path("a"), Path("v"))
    rep = uiprmd.UiprmdReport("m01_s01_e01", "s01", "m01", frames=T, correlation=corr)
    valid = np.ones((T, V2.n_joints), bool)
    return uiprmd._Synced(take, kinect, valid, mocap, valid.copy(), rep)


def _body(T: int = 20) -> np.ndarray:
    c, ok = uiprmd.joint_centres(_standing_markers(T), 900.0)
    out = np.zeros((T, V2.n_joints, 3))
    for j, p in c.items():
        out[:, V2.index(j)] = p
    # the legs apart front/back (a lunge), so swapping them is far
    out[:, [V2.index(j) for j in ("KneeLeft", "AnkleLeft", "FootLeft")], 0] += 0.3
    return out


def test_quality_drops_swapped_legs_and_failed_arm() -> None:
    I, z = np.eye(3), np.zeros(3)
    body = _body()
    assert uiprmd._quality(_synced(body.copy(), body), I, z) == ""
    swapped = body.copy()
    for j in ("Hip", "Knee", "Ankle", "Foot"):
        a, b = V2.index(j + "Left"), V2.index(j + "Right")
        swapped[:, [a, b]] = body[:, [b, a]]
    why = uiprmd._quality(_synced(swapped, body), I, z)
    assert "legs swapped" in why
    broken = body.copy()
    broken[:, V2.index("WristRight")] += [0.0, -0.5, 0.2]
    assert "right arm failed" in uiprmd._quality(_synced(broken, body), I, z)
    assert "do not correlate" in uiprmd._quality(_synced(body.copy(), body, corr=0.2), I, z)


# ---------------------------------------------------------------- real data, end to end

REAL_TAKES = ("m01_s04_e01", "m01_s04_e02", "m01_s04_e03", "m07_s04_e01", "m07_s04_e02", "m03_s03_e01")


@pytest.fixture(scope="module")
def real_dir(tmp_path_factory) -> Path:
    if not (SHARED / "Kinect" / "Positions").is_dir():
        pytest.skip(f"UI-PRMD data not found at {SHARED} (shared/data/ui_prmd); real-data tests skipped")
    root = tmp_path_factory.mktemp("uiprmd") / "Segmented Movements"
    for sub, suffix in (("Kinect/Positions", "positions"), ("Kinect/Angles", "angles"), ("Vicon/Positions", "positions")):
        (root / sub).mkdir(parents=True)
        for name in REAL_TAKES:
            src = SHARED / sub / f"{name}_{suffix}.txt.gz"
            if src.is_file():
                os.symlink(src, root / sub / src.name)
    return root


def test_real_end_to_end_cli(real_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "pairs"
    assert main(["import-uiprmd", str(real_dir.parent), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "dropped m03_s03_e01: no Vicon file" in text
    assert "s04: 5 written, 0 dropped" in text and "set-up 1" in text
    found = find_pairs(out)
    assert [n for n, _, _ in found] == sorted(REAL_TAKES[:5])
    pairs = load_pairs(out)
    for (name, kpath, mpath), p in zip(found, pairs):
        comments = comment_lines(kpath)
        assert "subject: s04" in comments and f"motion: {name[:3]}" in comments
        assert any(c.startswith("sync: ") and "lag" in c for c in comments)
        assert any(c.startswith("registration: ") and "RMS" in c for c in comments)
        assert p.kinect.skeleton.name == p.mocap.skeleton.name == "kinect_v2"
        np.testing.assert_allclose(p.kinect.time, np.arange(p.kinect.n_frames) / 30.0, atol=1e-9)
        for j in ("HandLeft", "HandRight", "HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight"):
            assert np.all(p.kinect.states[:, V2.index(j)] == 0) and np.all(p.mocap.states[:, V2.index(j)] == 0)
        assert np.all(p.kinect.states[:, V2.index("SpineBase")] == 2)
        # the subject stands about 2-3.5 m in front of the sensor, upright (head above the spine base)
        sb, head = V2.index("SpineBase"), V2.index("Head")
        assert 1.5 < np.median(p.kinect.positions[:, sb, 2]) < 3.5
        assert np.all(p.kinect.positions[:, head, 1] > p.kinect.positions[:, sb, 1])
        # registered: the torso of the ground truth is within a few cm of the Kinect's
        ok = p.mocap.states[:, sb] == 2
        assert ok.mean() > 0.8
        d = np.linalg.norm(p.kinect.positions[ok][:, [sb, head]] - p.mocap.positions[ok][:, [sb, head]], axis=2)
        assert np.median(d) < 0.10, name
    assert data_source([kp for _, kp, _ in found]).label == "REAL"
    assert group_keys(pairs, "motion", {n: kp for n, kp, _ in found}) == [n[:3] for n, _, _ in found]


def test_real_segmented_folder_itself_and_quiet(real_dir: Path, tmp_path: Path, capsys) -> None:
    assert main(["import-uiprmd", str(real_dir), "-o", str(tmp_path / "q"), "-q", "--subjects", "s04"]) == 0
    assert capsys.readouterr().out == ""
    assert len(find_pairs(tmp_path / "q")) == 5


def test_real_plain_text_files_as_distributed_import_the_same(real_dir: Path, tmp_path: Path) -> None:
    """UI-PRMD is distributed as plain ``.txt`` files (``../shared`` keeps them gzip'ed): both
    import to the same pairs, byte for byte; a folder with both copies reads each take once."""
    plain = tmp_path / "plain" / "Segmented Movements"
    for src in real_dir.rglob("*.txt.gz"):
        dst = plain / src.relative_to(real_dir).with_suffix("")      # name_positions.txt
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(gzip.decompress(src.read_bytes()))
    assert not list(plain.rglob("*.gz"))
    for where, src in (("gz", real_dir), ("plain", plain)):
        assert main(["import-uiprmd", str(src), "-o", str(tmp_path / where), "-q", "--subjects", "s04"]) == 0
    gz, txt = find_pairs(tmp_path / "gz"), find_pairs(tmp_path / "plain")
    assert [n for n, _, _ in gz] == [n for n, _, _ in txt] and len(gz) == 5
    for (_, ka, ma), (_, kb, mb) in zip(gz, txt):
        assert ka.read_bytes() == kb.read_bytes() and ma.read_bytes() == mb.read_bytes()
    for src in real_dir.rglob("*.txt.gz"):           # both copies side by side
        os.symlink(src, plain / src.relative_to(real_dir))
    assert [t.name for t in uiprmd.find_takes(plain)] == sorted(REAL_TAKES)


def test_plain_text_bad_input_names_the_file(tmp_path: Path, capsys) -> None:
    root = tmp_path / "Segmented Movements"
    for sub in ("Kinect/Positions", "Kinect/Angles", "Vicon/Positions"):
        (root / sub).mkdir(parents=True)
    row = ",".join(["1.0"] * 66)
    (root / "Kinect/Positions/m01_s01_e01_positions.txt").write_text(f"{row}\n{row}\n{row[:-4]}\n")
    (root / "Kinect/Angles/m01_s01_e01_angles.txt").write_text(f"{row}\n{row}\n{row}\n")
    assert main(["import-uiprmd", str(root), "-o", str(tmp_path / "o"), "-q"]) == 2
    assert "m01_s01_e01_positions.txt:3: expected 66 comma-separated values, got 65" in _error_line(capsys)
    (root / "Kinect/Angles/m01_s01_e01_angles.txt").unlink()
    assert main(["import-uiprmd", str(root), "-o", str(tmp_path / "o"), "-q"]) == 2
    assert "no matching angles file" in _error_line(capsys)


# ---------------------------------------------------------------- bad input

def _fake_dir(tmp_path: Path, kinect_rows: list[str], vicon_bytes: bytes | None = None) -> Path:
    root = tmp_path / "Segmented Movements"
    for sub in ("Kinect/Positions", "Kinect/Angles", "Vicon/Positions"):
        (root / sub).mkdir(parents=True)
    data = ("\n".join(kinect_rows) + "\n").encode()
    (root / "Kinect/Positions/m01_s01_e01_positions.txt.gz").write_bytes(gzip.compress(data))
    (root / "Kinect/Angles/m01_s01_e01_angles.txt.gz").write_bytes(gzip.compress(data))
    if vicon_bytes is not None:
        (root / "Vicon/Positions/m01_s01_e01_positions.txt.gz").write_bytes(vicon_bytes)
    return root


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_bad_input_missing_folder(tmp_path: Path, capsys) -> None:
    assert main(["import-uiprmd", str(tmp_path / "nope"), "-o", str(tmp_path / "o")]) == 2
    assert "nope: not a directory" in _error_line(capsys)
    assert main(["import-uiprmd", str(tmp_path), "-o", str(tmp_path / "o")]) == 2
    assert "no Kinect/Positions folder" in _error_line(capsys)


def test_bad_input_wrong_column_count(tmp_path: Path, capsys) -> None:
    row = ",".join(["1.0"] * 66)
    root = _fake_dir(tmp_path, [row, row, ",".join(["1.0"] * 65)])
    assert main(["import-uiprmd", str(root), "-o", str(tmp_path / "o"), "-q"]) == 2
    line = _error_line(capsys)
    assert "m01_s01_e01_positions.txt.gz:3: expected 66 comma-separated values, got 65" in line


def test_bad_input_gzip_corruption(tmp_path: Path, capsys) -> None:
    row = ",".join(["1.0"] * 66)
    good = gzip.compress(("\n".join([",".join(["1.0"] * 117)] * 5) + "\n").encode())
    root = _fake_dir(tmp_path, [row, row, row], good[:-12] + b"garbage!" * 2)
    assert main(["import-uiprmd", str(root), "-o", str(tmp_path / "o"), "-q"]) == 2
    line = _error_line(capsys)
    assert "Vicon/Positions/m01_s01_e01_positions.txt.gz: not a readable gzip file" in line


def test_bad_input_not_a_number(tmp_path: Path, capsys) -> None:
    row = ",".join(["1.0"] * 66)
    root = _fake_dir(tmp_path, [row, row.replace("1.0", "abc", 1)])
    assert main(["import-uiprmd", str(root), "-o", str(tmp_path / "o"), "-q"]) == 2
    assert ":2: 'abc' is not a number" in _error_line(capsys)
