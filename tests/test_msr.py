"""MSR Action3D (REAL skeletons, no ground truth): the reader, the established joint order, the importer.

The joint-order tests read every shared file and check the claims of docs/msr_action3d.md: the
kinect_v1 bones keep their lengths under the established mapping and alternatives do not, mirror
bones are symmetric, the right side is the one that moves in one-arm actions and the frame is
right-handed, the head is above the hip centre. They skip only where the shared data is absent.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinect_recon.cli import main
from kinect_recon.errors import FormatError
from kinect_recon.io import read_sequence
from kinect_recon.io.msr import (FPS, MSR_JOINTS, MSR_ROW_OF_V1, find_msr_files, import_msr,
                              parse_msr_name, read_msr_action3d, read_msr_rows,
                              states_from_confidence)
from kinect_recon.sequence import INFERRED, NOT_TRACKED, TRACKED
from kinect_recon.skeletons import KINECT_V1

MSR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "msr_action3d"
V1 = KINECT_V1
J = V1.n_joints
MIRROR = np.array(V1.mirror)
IDENTITY = np.arange(J)


@pytest.fixture(scope="module")
def msr_dir() -> Path:
    if not MSR.is_dir():
        pytest.skip(f"MSR Action3D data not found at {MSR} (shared/data/msr_action3d); real-data tests skipped")
    return MSR


@pytest.fixture(scope="module")
def recordings(msr_dir: Path) -> list[tuple[str, np.ndarray]]:
    """``(file stem, positions (T, 20, 3) in kinect_v1 order)`` of every file, frames with a skeleton."""
    out = []
    for path in find_msr_files(msr_dir):
        seq = read_msr_action3d(path)
        keep = np.any(seq.states != NOT_TRACKED, axis=1)
        out.append((path.name, seq.positions[keep]))
    return out


@pytest.fixture(scope="module")
def rel_sd(recordings) -> np.ndarray:
    """(files, 20, 20) sd over time / mean of every joint-to-joint distance (kinect_v1 order)."""
    out = []
    for _, x in recordings:
        if len(x) >= 5:
            d = np.linalg.norm(x[:, :, None] - x[:, None], axis=3)
            out.append(d.std(0) / np.maximum(d.mean(0), 1e-9))
    return np.array(out)


def bone_score(rel: np.ndarray, perm: np.ndarray) -> float:
    """Mean relative length sd (%) of the kinect_v1 bones when joint j is read from column perm[j]."""
    return float(np.mean([rel[:, perm[p], perm[c]].mean() for p, c in V1.bones]) * 100)


def asymmetry(recordings, perm: np.ndarray) -> np.ndarray:
    """Per mirror-bone pair, the median over all frames of |left - right| / length (%)."""
    pairs = [(b, c) for b in V1.bones for c in V1.bones if MIRROR[b[1]] == c[1] and b[1] < c[1]]
    out = []
    for (pl, cl), (pr, cr) in pairs:
        ll = np.concatenate([np.linalg.norm(x[:, perm[pl]] - x[:, perm[cl]], axis=1) for _, x in recordings])
        lr = np.concatenate([np.linalg.norm(x[:, perm[pr]] - x[:, perm[cr]], axis=1) for _, x in recordings])
        out.append(np.median(np.abs(ll - lr) / np.maximum((ll + lr) / 2, 1e-9)) * 100)
    return np.array(out)


def swapped(*joints: str) -> np.ndarray:
    """The mapping with the named joints exchanged with their mirrors."""
    perm = IDENTITY.copy()
    for name in joints:
        j = V1.index(name)
        perm[[j, MIRROR[j]]] = perm[[MIRROR[j], j]]
    return perm


# ---------------------------------------------------------------- every file

def test_every_file_parses(msr_dir: Path) -> None:
    files = find_msr_files(msr_dir)
    assert len(files) == len(list(msr_dir.glob("a*_s*_e*_skeleton3D.txt"))) == 387
    frames = 0
    for path in files:
        seq = read_msr_action3d(path)
        assert seq.skeleton is V1 and seq.n_frames >= 1
        np.testing.assert_allclose(np.diff(seq.time), 1.0 / FPS, rtol=1e-12)
        assert np.all(np.isfinite(seq.positions))
        present = seq.states != NOT_TRACKED
        assert np.all(np.linalg.norm(seq.positions[present], axis=1) > 0)
        assert np.all((seq.positions[present][:, 2] > 0.5) & (seq.positions[present][:, 2] < 5.0))
        frames += seq.n_frames
    assert frames == 15809


def test_reader_reorders_rows_into_kinect_v1(msr_dir: Path) -> None:
    path = msr_dir / "a01_s01_e01_skeleton3D.txt"
    raw = np.loadtxt(path).reshape(-1, 20, 4)
    seq = read_msr_action3d(path)
    assert seq.n_frames == raw.shape[0]
    for j, name in enumerate(V1.joints):
        np.testing.assert_array_equal(seq.positions[:, j], raw[:, MSR_JOINTS.index(name), :3])
    np.testing.assert_array_equal(seq.positions[0, V1.index("Head")], raw[0, 19, :3])
    assert sorted(MSR_ROW_OF_V1) == list(range(20))


# ---------------------------------------------------------------- the joint order

def test_bones_keep_their_length(rel_sd: np.ndarray) -> None:
    """Measured: limb bones 0.04-1.9 % relative length sd; HipCenter-Spine 6.8 %, ShoulderCenter-Head 8.1 %."""
    loose = {("HipCenter", "Spine"), ("ShoulderCenter", "Head")}
    for p, c in V1.bones:
        r = rel_sd[:, p, c].mean() * 100
        assert r < (10.0 if (V1.joints[p], V1.joints[c]) in loose else 2.5), (V1.joints[p], V1.joints[c], r)


def test_established_bones_beat_random_permutations(rel_sd: np.ndarray) -> None:
    est = bone_score(rel_sd, IDENTITY)
    rng = np.random.default_rng(0)
    rand = np.array([bone_score(rel_sd, rng.permutation(J)) for _ in range(300)])
    assert est < 1.6, est                              # measured 1.47 %
    assert est < rand.min() / 2.5, (est, rand.min())   # measured minimum over 2000: 4.59 %


def test_single_left_right_swaps_break_consistency_and_symmetry(rel_sd: np.ndarray, recordings) -> None:
    est, asym = bone_score(rel_sd, IDENTITY), asymmetry(recordings, IDENTITY)
    # The tracker keeps mirror bones equally long frame by frame; only the thighs differ (1.49 %).
    assert np.sum(asym < 0.1) == 7 and asym.max() < 2.5, asym
    for joint in ("ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft", "HipLeft", "KneeLeft",
                  "AnkleLeft", "FootLeft"):
        perm = swapped(joint)
        assert bone_score(rel_sd, perm) > est, joint
        assert asymmetry(recordings, perm).sum() > asym.sum() + 1.0, joint   # measured +1.2 to +15.6


def test_whole_left_right_swap_is_told_apart_by_motion_and_handedness(recordings) -> None:
    """Bone lengths cannot tell left from right (a whole swap keeps them); which hand moves can."""
    hr, hl, hc = V1.index("HandRight"), V1.index("HandLeft"), V1.index("HipCenter")
    one_arm = [(x, name) for name, x in recordings
               if parse_msr_name(name).action <= 9 and len(x) >= 2]  # type: ignore[union-attr]
    right_more = 0
    for x, _ in one_arm:
        rel = x - x[:, hc:hc + 1]
        path = np.linalg.norm(np.diff(rel, axis=0), axis=2).sum(0)
        right_more += path[hr] > path[hl]
    assert right_more >= 0.95 * len(one_arm), (right_more, len(one_arm))   # measured 166/166

    def handed(perm: np.ndarray) -> float:
        g = {n: np.concatenate([x[:, perm[V1.index(n)]] for _, x in recordings]) for n in V1.joints}
        right = g["ShoulderRight"] - g["ShoulderLeft"] + g["HipRight"] - g["HipLeft"]
        up = g["ShoulderCenter"] - g["HipCenter"]
        forward = g["FootLeft"] - g["AnkleLeft"] + g["FootRight"] - g["AnkleRight"]
        return float(np.mean(np.einsum("ti,ti->t", right, np.cross(forward, up)) > 0))

    assert handed(IDENTITY) > 0.95           # measured 99.6 %: right-handed, y up, z depth
    assert handed(MIRROR) < 0.05             # the swapped labels would need a mirrored frame


def test_up_axis_and_torso_order(recordings) -> None:
    x = np.concatenate([p for _, p in recordings])
    y = x[:, :, 1]
    g = {n: y[:, V1.index(n)] for n in V1.joints}
    shoulders = (g["ShoulderLeft"] + g["ShoulderRight"]) / 2
    assert np.mean(g["Head"] > g["HipCenter"]) > 0.98          # measured 99.56 %
    assert np.mean(g["Head"] > g["ShoulderCenter"]) > 0.98
    assert np.mean(g["ShoulderCenter"] > shoulders) > 0.9       # measured 94.9 %
    assert np.mean(g["Spine"] < shoulders) > 0.95
    assert np.mean(g["Spine"] > g["HipCenter"]) > 0.98
    feet = x[:, V1.index("FootLeft"), 2] - x[:, V1.index("AnkleLeft"), 2]
    assert np.mean(feet < 0) > 0.9                              # toes towards the sensor: facing it


# ---------------------------------------------------------------- states

def test_states_from_confidence_rule() -> None:
    conf = np.full((3, J), 0.9)
    present = np.ones((3, J), dtype=bool)
    conf[0, V1.index("HandLeft")] = 0.5
    conf[0, V1.index("HandRight")] = 0.49
    conf[0, V1.index("ShoulderCenter")] = 0.0   # derived: takes the shoulders' state
    conf[1, V1.index("HipLeft")] = 0.2           # HipCenter follows the lower hip state
    conf[1, V1.index("AnkleRight")] = 0.0        # FootRight follows its ankle
    conf[1, V1.index("FootLeft")] = 1.0
    conf[1, V1.index("AnkleLeft")] = 0.3
    present[2] = False
    present[2, V1.index("Head")] = True
    s = states_from_confidence(conf, present)
    assert s[0, V1.index("HandLeft")] == TRACKED and s[0, V1.index("HandRight")] == INFERRED
    assert s[0, V1.index("ShoulderCenter")] == TRACKED and s[0, V1.index("Spine")] == TRACKED
    assert s[1, V1.index("HipCenter")] == INFERRED and s[1, V1.index("HipRight")] == TRACKED
    assert s[1, V1.index("FootRight")] == INFERRED and s[1, V1.index("FootLeft")] == INFERRED
    assert s[2, V1.index("Head")] == TRACKED and np.sum(s[2] == NOT_TRACKED) == J - 1


def test_empty_frames_are_not_tracked(msr_dir: Path) -> None:
    path = msr_dir / "a07_s04_e01_skeleton3D.txt"
    raw = read_msr_rows(path)
    seq = read_msr_action3d(path)
    empty = np.all(raw[:, :, :3] == 0, axis=(1, 2))
    assert empty.sum() == 36
    assert np.all(seq.states[empty] == NOT_TRACKED) and np.all(seq.states[~empty] != NOT_TRACKED)
    assert np.all(seq.positions[empty] == 0)


# ---------------------------------------------------------------- malformed input

def _frame(rows: int = 20, value: str = "0.1 0.2 2.5 1.0") -> list[str]:
    return [value] * rows


@pytest.mark.parametrize("lines, expected", [
    (_frame(19), "19 data rows is not a multiple of 20"),
    (_frame(20) + _frame(3), "23 data rows is not a multiple of 20"),
    (_frame(4) + ["0.1 abc 2.5 1.0"] + _frame(15), ":5: y = 'abc' is not a number"),
    (_frame(7) + ["0.1 0.2 nan 1.0"] + _frame(12), ":8: z = 'nan' is not finite"),
    (_frame(2) + ["0.1 0.2 2.5"] + _frame(17), ":3: expected 4 values (x y z c), got 3"),
    (_frame(1) + ["0.1 0.2 2.5 1.7"] + _frame(18), ":2: confidence c = 1.7 is outside [0, 1]"),
    (_frame(1) + ["160 120 2.5 1.0"] + _frame(18), ":2: coordinates 160 120 2.5 are not metres"),
    ([], "empty file"),
])
def test_malformed_input_names_file_and_line(tmp_path: Path, lines: list[str], expected: str) -> None:
    path = tmp_path / "a01_s01_e01_skeleton3D.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError) as err:
        read_msr_action3d(path)
    assert str(err.value).startswith(str(path)) and expected in str(err.value), str(err.value)


def test_missing_file_is_a_format_error(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="cannot read"):
        read_msr_action3d(tmp_path / "a01_s01_e01_skeleton3D.txt")


def test_cli_reports_bad_input_in_one_line(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "a02_s01_e01_skeleton3D.txt").write_text("\n".join(_frame(21)) + "\n")
    res = subprocess.run([sys.executable, "-m", "kinect_recon", "import-msr", str(src), "-o", str(tmp_path / "o")],
                         capture_output=True, text=True)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "a02_s01_e01_skeleton3D.txt" in lines[0]
    assert "Traceback" not in res.stderr
    (src / "a02_s01_e01_skeleton3D.txt").unlink()
    (src / "notes.txt").write_text("not a skeleton file\n")
    assert main(["import-msr", str(src), "-o", str(tmp_path / "o"), "-q"]) == 2


# ---------------------------------------------------------------- import round trip

def test_cli_import_round_trip(msr_dir: Path, tmp_path: Path, capsys) -> None:
    src = tmp_path / "src"
    src.mkdir()
    names = ["a01_s01_e01", "a07_s04_e01", "a14_s03_e02"]
    for n in names:
        (src / f"{n}_skeleton3D.txt").symlink_to(msr_dir / f"{n}_skeleton3D.txt")
    for ext in (".csv", ".npz"):
        out = tmp_path / f"out{ext}"
        assert main(["import-msr", str(src), "-o", str(out), "--format", ext, "-q"]) == 0
        assert sorted(p.name for p in out.iterdir()) == [f"{n}{ext}" for n in names]
        for n in names:
            direct = read_msr_action3d(src / f"{n}_skeleton3D.txt")
            back = read_sequence(out / f"{n}{ext}")
            assert back.skeleton is V1
            np.testing.assert_array_equal(back.time, direct.time)
            np.testing.assert_array_equal(back.states, direct.states)
            np.testing.assert_array_equal(back.positions, direct.positions)
    text = (tmp_path / "out.csv" / "a14_s03_e02.csv").read_text()
    header = [line for line in text.splitlines() if line.startswith("#")]
    assert header[0] == "# skeleton: kinect_v1"
    assert any("REAL data" in line and "no ground truth" in line for line in header)
    assert any("a14_s03_e02_skeleton3D.txt" in line and "forward kick" in line for line in header)
    assert not any("SIMULATED" in line for line in header)
    assert main(["import-msr", str(src), "-o", str(tmp_path / "loud")]) == 0
    summary = capsys.readouterr().out
    assert "wrote 3 REAL MSR Action3D sequences" in summary and "36 without a skeleton" in summary


def test_import_rejects_unknown_format(msr_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="unknown output format"):
        import_msr(msr_dir, tmp_path, ext=".txt")
