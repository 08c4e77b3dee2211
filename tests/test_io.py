"""CSV/NPZ round trips, format details of FORMATS.md, paired folders and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinect_recon.errors import FormatError
from kinect_recon.io import csv_header, load_pairs, read_sequence, write_pair, write_sequence
from kinect_recon.sequence import Sequence
from kinect_recon.skeletons import KINECT_V1, KINECT_V2, NITE2



@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_round_trip_is_exact(tmp_path: Path, random_sequence: Sequence, ext: str) -> None:
    path = tmp_path / f"seq{ext}"
    write_sequence(random_sequence, path, comments=["made by a test", "second line"])
    back = read_sequence(path)
    assert back.skeleton is KINECT_V1
    np.testing.assert_array_equal(back.time, random_sequence.time)
    np.testing.assert_array_equal(back.states, random_sequence.states)
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(random_sequence.positions))
    ok = ~np.isnan(random_sequence.positions)
    np.testing.assert_array_equal(back.positions[ok], random_sequence.positions[ok])
    assert back.positions.dtype == np.float64 and back.states.dtype == np.uint8


def test_csv_layout_matches_formats(tmp_path: Path, random_sequence: Sequence) -> None:
    path = tmp_path / "s.csv"
    write_sequence(random_sequence, path, comments=["hello"])
    lines = path.read_text().splitlines()
    assert lines[0] == "# skeleton: kinect_v1"
    assert lines[1] == "# hello"
    assert lines[2].startswith("time,HipCenter.x,HipCenter.y,HipCenter.z,HipCenter.state,Spine.x")
    assert lines[2].endswith("FootRight.state")
    assert len(lines[3].split(",")) == 1 + 4 * 20
    # not tracked with NaN position -> empty cells, state 0
    assert lines[3].split(",")[1:5] == ["0.0", "0.0", "0.0", "0"]


def test_reads_hand_written_csv_with_zeros_empty_cells_and_comments(tmp_path: Path) -> None:
    header = csv_header(KINECT_V1)
    cells = ["0.5"]
    for j in range(20):
        if j == 3:
            cells += ["", "", "", "0"]          # not tracked, empty
        elif j == 4:
            cells += ["0", "0", "0", "0"]       # not tracked, SDK zeros
        else:
            cells += [f"{j * 0.1:.3f}", "-0.2310", "2.4051", "1" if j == 5 else "2"]
    text = "# a comment without skeleton line\n" + header + "\n# mid comment\n" + ",".join(cells) + "\n\n"
    path = tmp_path / "k.csv"
    path.write_text(text)
    seq = read_sequence(path)
    assert seq.n_frames == 1 and seq.skeleton is KINECT_V1
    assert seq.states[0, 3] == 0 and np.all(np.isnan(seq.positions[0, 3]))
    assert seq.states[0, 4] == 0 and np.all(seq.positions[0, 4] == 0)
    assert seq.states[0, 5] == 1
    np.testing.assert_allclose(seq.positions[0, 6], [0.6, -0.231, 2.4051])


@pytest.mark.parametrize("skeleton", [KINECT_V2, NITE2])
def test_other_joint_sets_round_trip_and_are_named(tmp_path: Path, skeleton) -> None:
    rng = np.random.default_rng(0)
    seq = Sequence(np.arange(4) / 30.0, rng.normal(size=(4, skeleton.n_joints, 3)),
                   np.full((4, skeleton.n_joints), 2, np.uint8), skeleton)
    for ext in (".csv", ".npz"):
        write_sequence(seq, tmp_path / f"s{ext}")
        assert read_sequence(tmp_path / f"s{ext}").skeleton is skeleton
    assert (tmp_path / "s.csv").read_text().startswith(f"# skeleton: {skeleton.name}\n")


def _write_csv(tmp_path: Path, body: str, name: str = "bad.csv") -> Path:
    path = tmp_path / name
    path.write_text(body)
    return path


def _row(state: str = "2", value: str = "0.1", n: int = 20) -> str:
    return ",".join(["0.0"] + [value, value, value, state] * n)


@pytest.mark.parametrize("body, message", [
    ("", "empty file"),
    ("# only a comment\n", "empty file"),
    (csv_header(KINECT_V1) + "\n", "no data rows"),
    ("frame,HipCenter.x\n1,2\n", "must start with 'time'"),
    (csv_header(KINECT_V1) + "\n" + _row()[:-4] + "\n", "expected 81 columns"),
    (csv_header(KINECT_V1) + "\n" + _row(value="abc") + "\n", "is not a number"),
    (csv_header(KINECT_V1) + "\n" + _row(value="nan") + "\n", "not finite"),
    (csv_header(KINECT_V1) + "\n" + _row(state="3") + "\n", "state must be 0, 1 or 2"),
    (csv_header(KINECT_V1) + "\n" + _row(state="") + "\n", "is empty"),
    (csv_header(KINECT_V1) + "\n" + _row(value="") + "\n", "has state 2 but an empty position"),
    (csv_header(KINECT_V1) + "\n" + _row() + "\n" + _row() + "\n", "strictly increasing"),
    ("# skeleton: kinect_v9\n" + csv_header(KINECT_V1) + "\n" + _row() + "\n", "unknown skeleton"),
    ("# skeleton: kinect_v2\n" + csv_header(KINECT_V1) + "\n" + _row() + "\n", "do not match skeleton"),
    (csv_header(KINECT_V1).replace("Spine.", "Spline.") + "\n" + _row() + "\n", "match no known skeleton"),
    (csv_header(KINECT_V1).replace("Spine.z", "Spine.w") + "\n" + _row() + "\n", "must be Spine.x"),
])
def test_bad_csv_gives_a_clear_error(tmp_path: Path, body: str, message: str) -> None:
    path = _write_csv(tmp_path, body)
    with pytest.raises(FormatError, match=message) as info:
        read_sequence(path)
    assert str(path) in str(info.value)


def test_bad_npz_and_unknown_extension(tmp_path: Path) -> None:
    (tmp_path / "x.npz").write_bytes(b"not a zip")
    with pytest.raises(FormatError, match="not a readable .npz"):
        read_sequence(tmp_path / "x.npz")
    np.savez(tmp_path / "y.npz", time=np.zeros(2))
    with pytest.raises(FormatError, match="missing arrays"):
        read_sequence(tmp_path / "y.npz")
    with pytest.raises(FormatError, match="unknown sequence format"):
        read_sequence(tmp_path / "x.txt")
    with pytest.raises(FormatError, match="no such file"):
        read_sequence(tmp_path / "absent.csv")


def test_pairs_load_and_are_checked(tmp_path: Path, random_sequence: Sequence) -> None:
    write_pair(tmp_path, "b", random_sequence, random_sequence)
    write_pair(tmp_path, "a", random_sequence, random_sequence, ext=".npz")
    pairs = load_pairs(tmp_path)
    assert [p.name for p in pairs] == ["a", "b"]
    short = random_sequence.slice(0, 5)
    write_sequence(short, tmp_path / "c.kinect.csv")
    write_sequence(random_sequence, tmp_path / "c.mocap.csv")
    with pytest.raises(FormatError, match="frames but"):
        load_pairs(tmp_path)
    (tmp_path / "c.mocap.csv").unlink()
    with pytest.raises(FormatError, match="no matching c.mocap"):
        load_pairs(tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match="no paired recordings"):
        load_pairs(tmp_path / "empty")


# ---------------------------------------------------------------- the Rust reader and writer (issue 17)

_OLD_STYLE_CELLS = ["nan", "NaN", "-nan", "inf", "-Infinity", "1e999", ""]


@pytest.mark.parametrize("cell", _OLD_STYLE_CELLS)
def test_a_not_tracked_joint_may_carry_any_position_nan_and_inf_included(tmp_path: Path, cell: str) -> None:
    """FORMATS.md: a not-tracked joint may carry any position. A non-finite one reads as NaN (no
    position); the joint's state stays 0 and nothing else changes."""
    cells = ["0.5"]
    for j in range(20):
        cells += [cell, "0.25", cell, "0"] if j == 7 else ["0.125", "-0.25", "2.5", "2"]
    path = _write_csv(tmp_path, csv_header(KINECT_V1) + "\n" + ",".join(cells) + "\n")
    seq = read_sequence(path)
    assert seq.states[0, 7] == 0
    assert np.isnan(seq.positions[0, 7, 0]) and np.isnan(seq.positions[0, 7, 2])
    assert seq.positions[0, 7, 1] == 0.25
    assert np.all(seq.positions[0, 8] == [0.125, -0.25, 2.5])


@pytest.mark.parametrize("state", ["1", "2"])
@pytest.mark.parametrize("cell", ["nan", "inf", "-inf", "1e999"])
def test_a_tracked_or_inferred_joint_with_a_non_finite_position_is_refused_naming_it(
        tmp_path: Path, state: str, cell: str) -> None:
    cells = ["0.5"]
    for j in range(20):
        cells += ["0.1", cell, "0.1", state] if j == 9 else ["0.1", "0.1", "0.1", "2"]
    path = _write_csv(tmp_path, "# c\n" + csv_header(KINECT_V1) + "\n" + ",".join(cells) + "\n")
    with pytest.raises(FormatError) as err:
        read_sequence(path)
    assert str(err.value) == (f"{path}:3: column 'ElbowRight.y': {cell!r} is not finite, but joint "
                              f"'ElbowRight' has state {state} (only a not-tracked joint, state 0, "
                              "may lack a position)")


def test_python_spellings_rust_does_not_take_are_refused_not_misread(tmp_path: Path) -> None:
    """Python's float() takes digit underscores and non-ASCII digits; the reader refuses them as
    not a number (docs/formats.md) rather than guess."""
    for cell in ("1_0", "\u0661", "0x10"):
        path = _write_csv(tmp_path, csv_header(KINECT_V1) + "\n" + _row(value=cell) + "\n")
        with pytest.raises(FormatError, match=f":2: column 'HipCenter.x': {cell!r} is not a number"):
            read_sequence(path)


def test_line_ends_bom_and_blank_or_comment_lines_anywhere(tmp_path: Path) -> None:
    rows = [_row().replace("0.0", str(t), 1) for t in (0.0, 0.5, 1.0)]
    for sep in ("\n", "\r\n", "\r"):
        text = sep.join(["# skeleton: kinect_v1", csv_header(KINECT_V1), rows[0], "# mid", "   ",
                         rows[1], "", rows[2]]) + sep
        path = tmp_path / "k.csv"
        path.write_bytes(b"\xef\xbb\xbf" + text.encode())
        seq = read_sequence(path)
        assert seq.n_frames == 3 and list(seq.time) == [0.0, 0.5, 1.0]
    # A cut line is still named by its number after a CR-only file's lines.
    path.write_bytes("\r".join([csv_header(KINECT_V1), rows[0], rows[1][:50]]).encode())
    with pytest.raises(FormatError, match=r":3: expected 81 columns, got"):
        read_sequence(path)


def _repr_cells(path: Path) -> list[str]:
    return [c for line in path.read_text().splitlines()[2:] for c in line.split(",")]


def test_written_floats_are_pythons_repr_exactly(tmp_path: Path) -> None:
    """The writer's text is repr() of every float (the old Python writer's bytes): random bit
    patterns, every magnitude, and exact ties between two shortest candidates."""
    rng = np.random.default_rng(17)
    bits = rng.integers(0, 2**63, size=(40, 20, 3), dtype=np.uint64).view(np.float64)
    pos = np.where(np.isfinite(bits), bits, 1.0)
    pos[:10] = rng.normal(size=(10, 20, 3)) * 10.0 ** rng.integers(-12, 18, size=(10, 20, 3))
    pos[10:20] = rng.integers(0, 2**50, size=(10, 20, 3)) * 2.0 ** -5     # ...822.625-like ties
    pos[0, 0] = [211583342183822.625, -0.0, 1e16]
    pos[0, 1] = [1e-4, 9.999e-5, 5e-324]
    seq = Sequence(np.arange(40) / 30.0 + 1e-7, pos, np.full((40, 20), 2, np.uint8), KINECT_V1)
    path = tmp_path / "w.csv"
    write_sequence(seq, path)
    want = []
    for t in range(40):
        want.append(repr(float(seq.time[t])))
        for j in range(20):
            want += [repr(float(x)) for x in seq.positions[t, j]] + ["2"]
    assert _repr_cells(path) == want
    assert "211583342183822.62" in want and "9.999e-05" in want and "1e+16" in want
    back = read_sequence(path)
    assert back.positions.tobytes() == seq.positions.tobytes() and back.time.tobytes() == seq.time.tobytes()


def test_what_the_csv_reader_gives_passes_every_check_of_sequence(tmp_path: Path) -> None:
    """The reader builds its Sequence without checking it again (Sequence.checked): what it
    gives must pass Sequence's own checks, NaN and infinite not-tracked cells included, and a
    second file with the same header (the header cache) must read the same way."""
    header = csv_header(KINECT_V1)
    rows = []
    for t in range(3):
        cells = [str(0.1 * t)]
        for j in range(20):
            cells += (["", "inf", "nan", "0"] if j == 2 else [str(0.01 * j), "1.5", "2.25", "2" if j else "1"])
        rows.append(",".join(cells))
    for name in ("a.csv", "b.csv"):
        (tmp_path / name).write_text("\n".join([header, *rows]) + "\n")
        seq = read_sequence(tmp_path / name)
        again = Sequence(seq.time, seq.positions, seq.states, seq.skeleton)   # raises if not
        assert seq.time.flags.c_contiguous and seq.positions.flags.c_contiguous
        assert (seq.time.dtype, seq.positions.dtype, seq.states.dtype) == (np.float64, np.float64, np.uint8)
        assert seq.positions.shape == (3, 20, 3) and np.isnan(seq.positions[:, 2]).all()
        assert again.states.tobytes() == seq.states.tobytes()


def test_npz_members_read_directly_are_numpys_arrays_and_anything_odd_goes_to_numpy(tmp_path: Path) -> None:
    """The NPZ fast path (model files hold hundreds of small arrays) gives numpy's arrays,
    bit for bit and writeable, and hands anything it does not know (Fortran order, object
    arrays) back to numpy, whose errors stay the readers' errors."""
    from kinect_recon.io import csv_npz as io
    arrays = {"f8": np.random.default_rng(0).normal(size=(7, 5)), "scalar": np.array(2.5),
              "text": np.array("skeleton: kinect_v1"), "names": np.array(["a", "bc"]),
              "u1": np.arange(6, dtype=np.uint8).reshape(2, 3), "empty": np.zeros((0, 3)),
              "big": np.arange(4, dtype=">i4"), "b": np.array([True, False]),
              "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
              "objects": np.array([{"a": 1}, None], dtype=object)}
    path = tmp_path / "a.npz"
    np.savez_compressed(path, **arrays)
    with np.load(path, allow_pickle=False) as z:
        for key, want in arrays.items():
            got = io._plain_member(z, key)
            if key in ("fortran", "objects"):
                assert got is None, key
                continue
            assert got is not None and got.flags.writeable, key
            assert got.dtype == want.dtype and got.shape == want.shape and got.tobytes() == want.tobytes(), key
        np.testing.assert_array_equal(io.npz_member(path, z, "fortran"), arrays["fortran"])
        with pytest.raises(FormatError, match="pickled object array"):
            io.npz_member(path, z, "objects")
        assert io._plain_member(z, "absent") is None
