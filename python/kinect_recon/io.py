"""Readers and writers of the interchange formats of FORMATS.md: CSV, NPZ and paired folders.

All readers raise :class:`~kinect_recon.errors.FormatError` with the file name, and for CSV the line
number and column, of the first thing that is wrong.
"""

from __future__ import annotations

import os
import struct
import zipfile
import zlib
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FormatError, KinectReconError, SkeletonError
from .sequence import NOT_TRACKED, Sequence
from .skeletons import DEFAULT_SKELETON, Skeleton, find_skeleton_by_joints, get_skeleton

SUFFIXES = (".csv", ".npz")
_AXES = ("x", "y", "z", "state")


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise FormatError(f"{path}: unknown sequence format {suffix or '(none)'!r}; use .csv or .npz")
    return suffix


def read_sequence(path: str | os.PathLike[str]) -> Sequence:
    """Read a skeleton sequence from a ``.csv`` or ``.npz`` file."""
    path = Path(path)
    suffix = _suffix(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    try:
        return _read_csv(path) if suffix == ".csv" else _read_npz(path)
    except FormatError as exc:
        msg = str(exc)
        raise FormatError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None


def write_sequence(seq: Sequence, path: str | os.PathLike[str], comments: list[str] | None = None) -> None:
    """Write ``seq`` to ``path`` (format by extension). Writes to a temporary name, then renames."""
    path = Path(path)
    suffix = _suffix(path)
    tmp = path.with_name(f".{path.name}.tmp")
    if suffix == ".csv":
        _write_csv(seq, tmp, comments or [])
    else:
        with open(tmp, "wb") as fh:
            np.savez(fh, time=seq.time, positions=seq.positions, states=seq.states,
                     joints=np.array(seq.skeleton.joints, dtype=str))
    os.replace(tmp, path)


# ---------------------------------------------------------------- CSV

def csv_header(skeleton: Skeleton) -> str:
    return ",".join(["time"] + [f"{j}.{a}" for j in skeleton.joints for a in _AXES])


def _fmt(x: float) -> str:
    return "" if x != x else repr(float(x))  # repr round-trips float64 exactly; NaN -> empty


def format_csv_row(time: float, positions: np.ndarray, states: np.ndarray) -> str:
    """One CSV data line (no newline) for one frame; not-tracked NaN positions become empty cells."""
    cells = [repr(float(time))]
    for p, s in zip(positions.tolist(), states.tolist()):
        cells.extend((_fmt(p[0]), _fmt(p[1]), _fmt(p[2]), str(int(s))))
    return ",".join(cells)


def _write_csv(seq: Sequence, path: Path, comments: list[str]) -> None:
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(f"# skeleton: {seq.skeleton.name}\n")
        for c in comments:
            for line in str(c).splitlines() or [""]:
                fh.write(f"# {line}\n")
        fh.write(csv_header(seq.skeleton) + "\n")
        for t in range(seq.n_frames):
            fh.write(format_csv_row(seq.time[t], seq.positions[t], seq.states[t]) + "\n")


def _skeleton_from_header(path: Path, cols: list[str], named: str | None, lineno: int) -> Skeleton:
    if not cols or cols[0].strip() != "time":
        raise FormatError(f"{path}:{lineno}: header must start with 'time', got {cols[:1]!r}")
    rest = [c.strip() for c in cols[1:]]
    if len(rest) % 4:
        raise FormatError(f"{path}:{lineno}: header has {len(rest)} joint columns, not a multiple of 4 "
                          "(NAME.x, NAME.y, NAME.z, NAME.state per joint)")
    names = []
    for k in range(0, len(rest), 4):
        base = rest[k].rsplit(".", 1)[0]
        expected = [f"{base}.{a}" for a in _AXES]
        if rest[k:k + 4] != expected:
            raise FormatError(f"{path}:{lineno}: columns {k + 2}-{k + 5} must be {','.join(expected)}, "
                              f"got {','.join(rest[k:k + 4])}")
        names.append(base)
    if named is not None:
        try:
            skeleton = get_skeleton(named)
        except SkeletonError as exc:
            raise FormatError(f"{path}: {exc}") from None
        if tuple(names) != skeleton.joints:
            missing = [j for j in skeleton.joints if j not in names]
            extra = [j for j in names if j not in skeleton.joints]
            detail = (f"missing {missing}" if missing else "") + (f" unknown {extra}" if extra else "")
            raise FormatError(f"{path}:{lineno}: header joints do not match skeleton {named!r} "
                              f"({detail.strip() or 'wrong order'})")
        return skeleton
    found = find_skeleton_by_joints(names)
    if found is None:
        default = get_skeleton(DEFAULT_SKELETON)
        unknown = [j for j in names if j not in default.joints]
        raise FormatError(f"{path}:{lineno}: header joints match no known skeleton and no "
                          f"'# skeleton:' comment names one (unknown joints: {unknown[:5]})")
    return found


def _read_csv(path: Path) -> Sequence:
    try:
        return _read_csv_text(path)
    except UnicodeDecodeError as exc:
        raise FormatError(f"{path}: not a UTF-8 text file (byte {exc.start}: {exc.reason})") from None


def _read_csv_text(path: Path) -> Sequence:
    named: str | None = None
    header: list[str] | None = None
    skeleton: Skeleton | None = None
    # One flat float64 buffer (8 bytes a value, no per-row Python objects kept): memory stays
    # about the size of the arrays however long the file is.
    values = array("d")
    row_lines: list[int] = []
    first_comment = True
    with open(path, encoding="utf-8-sig") as fh:
        for lineno, line in enumerate(fh, start=1):
            line = line.rstrip("\r\n")
            if line.startswith("#"):
                text = line[1:].strip()
                if first_comment and header is None and text.lower().startswith("skeleton:"):
                    named = text.split(":", 1)[1].strip()
                first_comment = False
                continue
            if not line.strip():
                continue
            cells = line.split(",")
            if header is None:
                header = cells
                skeleton = _skeleton_from_header(path, cells, named, lineno)
                ncol = 1 + 4 * skeleton.n_joints
                continue
            if len(cells) != ncol:
                raise FormatError(f"{path}:{lineno}: expected {ncol} columns, got {len(cells)}")
            row = _parse_row(path, lineno, cells, header)
            if row_lines and not row[0] > values[-ncol]:
                raise FormatError(f"{path}:{lineno}: time {row[0]!r} is not after {values[-ncol]!r} on "
                                  f"line {row_lines[-1]} (times must be strictly increasing)")
            values.extend(row)
            row_lines.append(lineno)
    if skeleton is None:
        raise FormatError(f"{path}: empty file (no header line)")
    if not row_lines:
        raise FormatError(f"{path}: no data rows after the header")
    J = skeleton.n_joints
    data = np.frombuffer(values, dtype=np.float64).reshape(-1, 1 + 4 * J)
    joint_data = data[:, 1:].reshape(-1, J, 4)
    states = joint_data[:, :, 3].astype(np.uint8)
    return Sequence(data[:, 0], joint_data[:, :, :3], states, skeleton)


def _parse_row(path: Path, lineno: int, cells: list[str], header: list[str]) -> list[float]:
    out = []
    for c, cell in enumerate(cells):
        cell = cell.strip()
        is_state = c > 0 and (c - 1) % 4 == 3
        if cell == "":
            if c == 0 or is_state:
                raise FormatError(f"{path}:{lineno}: column {header[c].strip()!r} is empty")
            out.append(np.nan)
            continue
        try:
            v = float(cell)
        except ValueError:
            raise FormatError(f"{path}:{lineno}: column {header[c].strip()!r}: {cell!r} is not a number") from None
        if is_state and v not in (0.0, 1.0, 2.0):
            raise FormatError(f"{path}:{lineno}: column {header[c].strip()!r}: state must be 0, 1 or 2, got {cell!r}")
        if v != v or v in (float("inf"), float("-inf")):
            raise FormatError(f"{path}:{lineno}: column {header[c].strip()!r}: {cell!r} is not finite")
        out.append(v)
    # A tracked or inferred joint must have a full position.
    for j in range((len(cells) - 1) // 4):
        base = 1 + 4 * j
        if out[base + 3] != NOT_TRACKED and any(x != x for x in out[base:base + 3]):
            raise FormatError(f"{path}:{lineno}: joint {header[base].strip().rsplit('.', 1)[0]!r} "
                              f"has state {int(out[base + 3])} but an empty position")
    return out


# ---------------------------------------------------------------- NPZ

#: What reading a damaged zip archive can raise (zipfile, zlib and numpy's .npy header parser).
def read_number_rows(path: Path, ncols: int, expected: str,
                     names: str | tuple[str, ...] | None = None) -> list[tuple[int, list[float]]]:
    """The (line number, values) of a text file of whitespace-separated numbers, ``ncols`` per
    line, blank lines skipped: the readers of the KERAAL and MSR text files. A
    :class:`FormatError` names the file and line for a wrong count (``expected`` describes the
    right one), a cell that is not a number or not finite (named by ``names[i]`` if given), an
    unreadable or binary file."""
    rows: list[tuple[int, list[float]]] = []
    try:
        fh = open(path, encoding="utf-8")
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    with fh:
        try:
            for lineno, line in enumerate(fh, start=1):
                cells = line.split()
                if not cells:
                    continue
                if len(cells) != ncols:
                    raise FormatError(f"{path}:{lineno}: expected {expected}, got {len(cells)}")
                row = []
                for i, cell in enumerate(cells):
                    label = f"{names[i]} = " if names else ""
                    try:
                        v = float(cell)
                    except ValueError:
                        raise FormatError(f"{path}:{lineno}: {label}{cell!r} is not a number") from None
                    if not np.isfinite(v):
                        raise FormatError(f"{path}:{lineno}: {label}{cell!r} is not finite")
                    row.append(v)
                rows.append((lineno, row))
        except UnicodeDecodeError:
            raise FormatError(f"{path}: not a text file") from None
    if not rows:
        raise FormatError(f"{path}: empty file (no data rows)")
    return rows


NPZ_ERRORS = (OSError, ValueError, EOFError, KeyError, NotImplementedError, struct.error,
              zipfile.BadZipFile, zlib.error)


def npz_problem(path: Path, exc: BaseException, what: str = ".npz file") -> str:
    """What ``np.load(path, allow_pickle=False)`` refused, in words.

    numpy reports any file that is neither a zip archive nor a ``.npy`` array as "pickled data";
    the first byte tells a real pickle (protocol 2 and later start with 0x80) from other junk.
    """
    if isinstance(exc, ValueError) and "pickled" in str(exc):
        try:
            with open(path, "rb") as fh:
                pickled = fh.read(1) == b"\x80"
        except OSError:
            pickled = False
        if pickled:
            return "pickled data (refused: files are never unpickled)"
        return f"not a readable {what} (neither a zip archive nor a .npy array)"
    return f"not a readable {what} ({exc or type(exc).__name__})"


def npz_member(path: Path, z: "np.lib.npyio.NpzFile", key: str,
               error: type[KinectReconError] = FormatError) -> np.ndarray:
    """Array ``key`` of an open NPZ; an object (pickled) array or a corrupt member is an
    ``error`` (the reader's exception class) naming it."""
    try:
        return z[key]
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise error(f"{path}: holds a pickled object array ({key!r}; refused: files are "
                        "never unpickled)") from None
        raise error(f"{path}: not a readable .npz file (array {key!r}: {exc})") from None
    except NPZ_ERRORS as exc:
        raise error(f"{path}: not a readable .npz file (array {key!r}: {exc})") from None


def _read_npz(path: Path) -> Sequence:
    try:
        with open(path, "rb") as fh:
            loaded = np.load(fh, allow_pickle=False)
            if not isinstance(loaded, np.lib.npyio.NpzFile):
                raise FormatError(f"{path}: a single .npy array, not an .npz archive of time, positions, "
                                  "states and joints")
            with loaded as z:
                missing = [k for k in ("time", "positions", "states", "joints") if k not in z.files]
                if missing:
                    raise FormatError(f"{path}: missing arrays {missing} (need time, positions, states, joints)")
                time, positions, states, joints = (npz_member(path, z, k)
                                                   for k in ("time", "positions", "states", "joints"))
    except FormatError:
        raise
    except NPZ_ERRORS as exc:
        raise FormatError(f"{path}: {npz_problem(path, exc)}") from None
    if joints.dtype.kind not in "US" or joints.ndim != 1:
        raise FormatError(f"{path}: 'joints' must be a 1-D array of strings")
    names = [str(j) for j in joints.tolist()]
    skeleton = find_skeleton_by_joints(names)
    if skeleton is None:
        raise FormatError(f"{path}: joints {names[:4]}... match no known skeleton")
    if positions.dtype.kind != "f" or time.dtype.kind not in "fiu" or states.dtype.kind not in "iuf":
        raise FormatError(f"{path}: wrong dtypes (time {time.dtype}, positions {positions.dtype}, "
                          f"states {states.dtype})")
    return Sequence(time, positions, states, skeleton)


# ---------------------------------------------------------------- paired folders

@dataclass
class Pair:
    """One paired recording: the sensor's sequence and the ground truth, frame for frame."""

    name: str
    kinect: Sequence
    mocap: Sequence


def find_pairs(folder: str | os.PathLike[str]) -> list[tuple[str, Path, Path]]:
    """``(name, kinect_path, mocap_path)`` for every pair in ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"{folder}: not a directory")
    found: dict[str, dict[str, Path]] = {}
    for p in sorted(folder.iterdir()):
        for role in ("kinect", "mocap"):
            for ext in SUFFIXES:
                tail = f".{role}{ext}"
                if p.name.endswith(tail) and p.is_file():
                    found.setdefault(p.name[: -len(tail)], {})[role] = p
    out = []
    for name, roles in sorted(found.items()):
        if set(roles) != {"kinect", "mocap"}:
            have = next(iter(roles.values()))
            lacking = "mocap" if "kinect" in roles else "kinect"
            raise FormatError(f"{have}: no matching {name}.{lacking}.csv or .npz beside it")
        out.append((name, roles["kinect"], roles["mocap"]))
    if not out:
        raise FormatError(f"{folder}: no paired recordings (NAME.kinect.csv + NAME.mocap.csv) found")
    return out


def read_pair(name: str, kinect_path: Path, mocap_path: Path) -> Pair:
    kinect, mocap = read_sequence(kinect_path), read_sequence(mocap_path)
    if kinect.skeleton.name != mocap.skeleton.name:
        raise FormatError(f"{mocap_path}: skeleton {mocap.skeleton.name!r} differs from "
                          f"{kinect.skeleton.name!r} in {kinect_path.name}")
    if kinect.n_frames != mocap.n_frames:
        raise FormatError(f"{mocap_path}: {mocap.n_frames} frames but {kinect_path.name} has {kinect.n_frames}")
    if not np.allclose(kinect.time, mocap.time, rtol=0, atol=1e-6):
        k = int(np.argmax(np.abs(kinect.time - mocap.time) > 1e-6))
        raise FormatError(f"{mocap_path}: time column differs from {kinect_path.name} at frame {k}")
    return Pair(name, kinect, mocap)


def load_pairs(*folders: str | os.PathLike[str]) -> list[Pair]:
    """Every pair of every folder, checked for equal skeleton, length and times."""
    return [read_pair(*found) for folder in folders for found in find_pairs(folder)]


def write_pair(folder: str | os.PathLike[str], name: str, kinect: Sequence, mocap: Sequence,
               ext: str = ".csv", comments: list[str] | None = None) -> tuple[Path, Path]:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    kp, mp = folder / f"{name}.kinect{ext}", folder / f"{name}.mocap{ext}"
    write_sequence(kinect, kp, comments)
    write_sequence(mocap, mp, comments)
    return kp, mp
