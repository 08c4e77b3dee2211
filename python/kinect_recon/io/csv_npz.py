"""Readers and writers of the interchange formats of FORMATS.md: CSV, NPZ and paired folders.

All readers raise :class:`~kinect_recon.errors.FormatError` with the file name, and for CSV the line
number and column, of the first thing that is wrong.
"""

from __future__ import annotations

import math
import os
import re
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from typing import Any
from pathlib import Path

import numpy as np

from ..errors import FormatError, KinectReconError, SkeletonError
from ..sequence import Sequence
from ..skeletons import DEFAULT_SKELETON, Skeleton, find_skeleton_by_joints, get_skeleton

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
    _write(seq, tmp, suffix, comments or [])
    os.replace(tmp, path)


def write_sequence_to(seq: Sequence, path: str | os.PathLike[str], comments: list[str] | None = None) -> None:
    """Write ``seq`` to ``path`` (format by extension) in place, with no temporary name: for a
    caller that renames the file into place itself (the batch)."""
    path = Path(path)
    _write(seq, path, _suffix(path), comments or [])


def _write(seq: Sequence, path: Path, suffix: str, comments: list[str]) -> None:
    """``seq`` to ``path`` as ``suffix`` (``.csv`` or ``.npz``)."""
    if suffix == ".csv":
        _write_csv(seq, path, comments)
    else:
        with open(path, "wb") as fh:
            np.savez(fh, time=seq.time, positions=seq.positions, states=seq.states,
                     joints=np.array(seq.skeleton.joints, dtype=str))


# ---------------------------------------------------------------- CSV

def csv_header(skeleton: Skeleton) -> str:
    """The header line (no newline) of a joint set's CSV."""
    header = _HEADER_LINES.get(skeleton.joints)
    if header is None:
        header = _HEADER_LINES[skeleton.joints] = ",".join(
            ["time"] + [f"{j}.{a}" for j in skeleton.joints for a in _AXES])
    return header


_HEADER_LINES: dict[tuple[str, ...], str] = {}


def _fmt(x: float) -> str:
    return "" if x != x else repr(float(x))  # repr round-trips float64 exactly; NaN -> empty


def format_csv_row(time: float, positions: np.ndarray, states: np.ndarray) -> str:
    """One CSV data line (no newline) for one frame; not-tracked NaN positions become empty cells.
    (The live recorder's row at a time; whole files go through :func:`_write_csv`, the same text.)"""
    cells = [repr(float(time))]
    for p, s in zip(positions.tolist(), states.tolist()):
        cells.extend((_fmt(p[0]), _fmt(p[1]), _fmt(p[2]), str(int(s))))
    return ",".join(cells)


def _write_csv(seq: Sequence, path: Path, comments: list[str]) -> None:
    from .. import _gpcore   # the data lines are formatted in Rust (docs/formats.md, "Speed")
    head = [f"# skeleton: {seq.skeleton.name}\n"]
    for c in comments:
        head.extend(f"# {line}\n" for line in str(c).splitlines() or [""])
    head.append(csv_header(seq.skeleton) + "\n")
    body = _gpcore.csv_format_rows(seq.time, seq.positions, seq.states)
    with open(path, "wb") as fh:
        fh.write("".join(head).encode("utf-8"))
        fh.write(body)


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


#: Headers already matched to a joint set, by (header line, the ``# skeleton:`` name): every
#: file of a dataset has the same header, and matching it costs more than parsing a short file.
_HEADERS: dict[tuple[str, str | None], Skeleton] = {}


def _read_csv(path: Path) -> Sequence:
    """The Rust reader (``_gpcore.csv_prefix`` / ``csv_rows``) does the bytes; the header, the
    skeleton and every message are here."""
    from .. import _gpcore
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    header_line: str | None = None
    try:
        first_comment, lineno, header_line = _gpcore.csv_prefix(raw)
        named: str | None = None
        if first_comment is not None:
            text = first_comment.strip()
            if text.lower().startswith("skeleton:"):
                named = text.split(":", 1)[1].strip()
        if header_line is None:
            raise FormatError(f"{path}: empty file (no header line)")
        skeleton = _HEADERS.get((header_line, named))
        if skeleton is None:
            skeleton = _skeleton_from_header(path, header_line.split(","), named, lineno)
            if len(_HEADERS) < 64:
                _HEADERS[(header_line, named)] = skeleton
        time, positions, states = _gpcore.csv_rows(raw, lineno, 1 + 4 * skeleton.n_joints)
    except _gpcore.CsvRowError as exc:
        raise FormatError(_row_error(path, raw, header_line, exc.args)) from None
    if time.shape[0] == 0:
        raise FormatError(f"{path}: no data rows after the header")
    # The Rust reader checked everything Sequence checks (finite, strictly increasing times;
    # states 0-2; finite positions of tracked and inferred joints; shapes from the header).
    return Sequence.checked(time, positions, states, skeleton)


def _row_error(path: Path, raw: bytes, header_line: str | None, args: tuple) -> str:
    """The one-line message of a :class:`_gpcore.CsvRowError` (what the Rust reader found)."""
    kind, *rest = args
    if kind == "utf8":
        try:
            raw.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            return f"{path}: not a UTF-8 text file (byte {exc.start}: {exc.reason})"
        return f"{path}: not a UTF-8 text file (byte {rest[0]})"
    names = [c.strip() for c in (header_line or "").split(",")]
    line = rest[0]
    where = f"{path}:{line}"
    if kind == "columns":
        return f"{where}: expected {len(names)} columns, got {rest[1]}"
    if kind == "empty":
        return f"{where}: column {names[rest[1]]!r} is empty"
    if kind == "number":
        return f"{where}: column {names[rest[1]]!r}: {rest[2]!r} is not a number"
    if kind == "state":
        return f"{where}: column {names[rest[1]]!r}: state must be 0, 1 or 2, got {rest[2]!r}"
    if kind == "finite":
        return f"{where}: column {names[rest[1]]!r}: {rest[2]!r} is not finite"
    if kind == "empty_position":
        joint = names[1 + 4 * rest[1]].rsplit(".", 1)[0]
        return f"{where}: joint {joint!r} has state {rest[2]} but an empty position"
    if kind == "tracked_not_finite":
        col, cell, state = rest[1:]
        joint = names[col].rsplit(".", 1)[0]
        return (f"{where}: column {names[col]!r}: {cell!r} is not finite, but joint {joint!r} has "
                f"state {state} (only a not-tracked joint, state 0, may lack a position)")
    if kind == "order":
        t, previous, previous_line = rest[1:]
        return (f"{where}: time {t!r} is not after {previous!r} on line {previous_line} "
                "(times must be strictly increasing)")
    return f"{where}: unreadable row ({kind})"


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


#: The header numpy writes for a C-ordered array of a plain dtype (``np.lib.format``'s dict
#: literal, padded): parsed here without ``ast.literal_eval``, which cost most of loading a
#: model of a few hundred small arrays.
_NPY_HEADER = re.compile(rb"\{'descr': '([<>|=][a-zA-Z]\d+)', 'fortran_order': False, "
                         rb"'shape': \(((?:\d+, ?)*\d*)\), \} *\n")


def _plain_member(z: "np.lib.npyio.NpzFile", key: str) -> np.ndarray | None:
    """Array ``key`` of an open NPZ read directly when it is a C-ordered array of a plain
    (not object) dtype with a well-formed header and exactly its bytes; None otherwise (the
    caller then asks numpy, which says what is wrong)."""
    archive = getattr(z, "zip", None)   # numpy's open ZipFile (an attribute, not an API)
    if archive is None:
        return None
    try:
        raw = archive.read(f"{key}.npy")
    except NPZ_ERRORS:
        return None
    if raw[:6] != b"\x93NUMPY" or len(raw) < 12:
        return None
    start, size = {1: (10, 2), 2: (12, 4), 3: (12, 4)}.get(raw[6], (0, 0))
    if not start:
        return None
    end = start + int.from_bytes(raw[8:start], "little")
    m = _NPY_HEADER.fullmatch(raw, start, end)
    if m is None:
        return None
    try:
        dtype = np.dtype(m[1].decode("ascii"))
    except TypeError:
        return None
    shape = tuple(int(v) for v in m[2].split(b",") if v.strip())
    count = math.prod(shape)
    if dtype.hasobject or len(raw) - end != count * dtype.itemsize:
        return None
    return np.frombuffer(raw, dtype, count, offset=end).reshape(shape).copy()


def npz_member(path: Path, z: "np.lib.npyio.NpzFile", key: str,
               error: type[KinectReconError] = FormatError) -> np.ndarray:
    """Array ``key`` of an open NPZ; an object (pickled) array or a corrupt member is an
    ``error`` (the reader's exception class) naming it."""
    plain = _plain_member(z, key)
    if plain is not None:
        return plain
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
    """One paired recording: the sensor's sequence and the ground truth, frame for frame.
    ``tags``: what the sensor file's ``# KEY: VALUE`` comments say of it (``subject``,
    ``motion``: whom and what it records, for folds that hold out whole people or motions)."""

    name: str
    kinect: Sequence
    mocap: Sequence
    tags: dict[str, str] = field(default_factory=dict, compare=False)
    #: What training derived from this pair alone (its body frames), kept for the next model
    #: trained on it (the selection trains dozens); keyed by a checksum of the data.
    cache: dict[Any, Any] = field(default_factory=dict, compare=False, repr=False)


#: The ``# KEY: VALUE`` comments a pair's tags are read from.
PAIR_TAGS = ("subject", "motion")


def comment_lines(path: str | os.PathLike[str], limit: int = 50) -> list[str]:
    """The leading ``#`` lines of a CSV file, without the ``#`` (an NPZ file carries none)."""
    path = Path(path)
    if path.suffix.lower() != ".csv":
        return []
    lines: list[str] = []
    with open(path, encoding="utf-8-sig") as fh:
        for line in fh:
            if not line.startswith("#") or len(lines) >= limit:
                break
            lines.append(line[1:].strip())
    return lines


def comment_tags(path: str | os.PathLike[str], keys: tuple[str, ...] = PAIR_TAGS) -> dict[str, str]:
    """``{key: value}`` of the file's ``# key: value`` comment lines for ``keys`` (the first of each)."""
    tags: dict[str, str] = {}
    for line in comment_lines(path):
        key, sep, value = line.partition(":")
        key = key.strip().lower()
        if sep and key in keys and key not in tags and value.strip():
            tags[key] = value.strip()
    return tags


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
    return Pair(name, kinect, mocap, comment_tags(kinect_path))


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
