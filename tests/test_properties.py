"""Property-based tests (hypothesis) of the readers and of the Python API of both engines.

- CSV and NPZ round trips are exact for any valid sequence of any joint set;
- random garbage and random damage to valid files never raise anything but a KinectReconError;
- ``Reconstructor.step``/``run`` with random shapes, dtypes and memory layouts either work (and
  give the result of the same data as contiguous float64) or raise a ValueError that is a
  KinectReconError, never another exception or a crash;
- random finite/NaN/huge frames, random tracking states and irregular times give finite outputs,
  a status for every frame, and the same statuses in the Rust engine and the NumPy reference.

All data here is SIMULATED (random or a stick figure).
"""

from __future__ import annotations

import os
import sys
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import BASE, synthetic_pair  # noqa: E402

import kinect_recon as kr  # noqa: E402
from kinect_recon import reference  # noqa: E402
from kinect_recon.io.bvh import read_bvh  # noqa: E402
from kinect_recon.errors import KinectReconError  # noqa: E402
from kinect_recon.io import read_sequence, write_sequence  # noqa: E402
from kinect_recon.io.keraal import read_keraal_txt  # noqa: E402
from kinect_recon.method.model import Model, load_model, save_model  # noqa: E402
from kinect_recon.sequence import Sequence  # noqa: E402
from kinect_recon.skeletons import KINECT_V1, KINECT_V2, NITE2  # noqa: E402
from kinect_recon.method.train import TrainConfig, train_model  # noqa: E402

CORPUS = Path(__file__).parent / "data" / "bad"
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SCRATCH = Path(tempfile.mkdtemp(prefix="kinect_recon_properties_"))
ENGINES: dict[str, Callable[..., Any]] = {"rust": kr.Reconstructor, "reference": reference.Reconstructor}
J = KINECT_V1.n_joints
STANDING = BASE + np.array([0.0, 0.9, 2.5])


class _TinyModel:
    """The model of these tests, trained on first use; a short repr keeps hypothesis' reports
    readable (they print every argument)."""

    _model: Model | None = None

    def get(self) -> Model:
        if self._model is None:
            pairs = [synthetic_pair("a", 0, frames=90), synthetic_pair("b", 1, frames=90)]
            type(self)._model = train_model(pairs, TrainConfig(inducing=8, fit_frames=120, max_iter=5),
                                            progress=False)
        assert self._model is not None
        return self._model

    def __repr__(self) -> str:
        return "<tiny model: kinect_v1, M = 8, trained on SIMULATED pairs>"


MODEL = _TinyModel()


def _scratch(name: str) -> Path:
    return SCRATCH / f"{os.getpid()}_{name}"


# ---------------------------------------------------------------- round trips

@st.composite
def sequences(draw: st.DrawFn) -> Sequence:
    skeleton = draw(st.sampled_from([KINECT_V1, KINECT_V2, NITE2]))
    T, n = draw(st.integers(1, 6)), skeleton.n_joints
    coords = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False, width=64)
    positions = draw(hnp.arrays(np.float64, (T, n, 3), elements=coords))
    states = draw(hnp.arrays(np.uint8, (T, n), elements=st.integers(0, 2)))
    lost = draw(hnp.arrays(np.bool_, (T, n))) & (states == 0)
    positions[lost] = np.nan              # a not-tracked joint may be empty
    steps = draw(hnp.arrays(np.float64, T, elements=st.floats(1e-3, 2.0)))
    time = draw(st.floats(-1e3, 1e3)) + np.cumsum(steps)
    assume(np.all(np.diff(time) > 0))
    return Sequence(time, positions, states, skeleton)


@SETTINGS
@given(seq=sequences(), ext=st.sampled_from([".csv", ".npz"]),
       comments=st.lists(st.text(max_size=20), max_size=3))
def test_csv_and_npz_round_trips_are_exact(seq: Sequence, ext: str, comments: list[str]) -> None:
    path = _scratch(f"round{ext}")
    write_sequence(seq, path, comments=comments)
    back = read_sequence(path)
    assert back.skeleton is seq.skeleton
    np.testing.assert_array_equal(back.time, seq.time)
    np.testing.assert_array_equal(back.states, seq.states)
    np.testing.assert_array_equal(back.positions, seq.positions)   # NaN == NaN here


# ---------------------------------------------------------------- garbage in

def _refuses_or_reads(reader: Callable[[Path], Any], path: Path) -> None:
    """``reader(path)`` either returns or raises a KinectReconError that names the file."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # a warning would be a silent half-read
        try:
            reader(path)
        except KinectReconError as exc:
            assert str(path) in str(exc)


_READERS: dict[str, tuple[str, Callable[[Path], Any]]] = {
    "csv": (".csv", read_sequence), "npz": (".npz", read_sequence), "model": (".npz", load_model),
    "bvh": (".bvh", read_bvh), "keraal": (".txt", lambda p: read_keraal_txt(p, 25)),
}


@SETTINGS
@given(kind=st.sampled_from(sorted(_READERS)), data=st.binary(max_size=600))
def test_random_bytes_only_ever_give_a_kinect_recon_error(kind: str, data: bytes) -> None:
    ext, reader = _READERS[kind]
    path = _scratch(f"garbage{ext}")
    path.write_bytes(data)
    _refuses_or_reads(reader, path)


_VALID: dict[str, bytes] = {}


def _valid_file(kind: str) -> bytes:
    """The bytes of one valid file of each kind (made once)."""
    if kind not in _VALID:
        path = _scratch(f"valid_{kind}{_READERS[kind][0]}")
        pair = synthetic_pair("v", 3, frames=4)
        if kind in ("csv", "npz"):
            write_sequence(pair.kinect, path)
        elif kind == "model":
            save_model(train_model([pair, synthetic_pair("w", 4, frames=30)],
                                   TrainConfig(inducing=4, fit_frames=30, max_iter=2), progress=False), path)
        elif kind == "bvh":
            path.write_bytes((CORPUS / "bvh_unknown_rig.bvh").read_bytes())   # a valid BVH, unknown rig
        else:
            row = " ".join(["0.1 0.2 2.0 0 0 0 1"] * 25)
            path.write_text(f"{row}\n{row}\n{row}\n")
        _VALID[kind] = path.read_bytes()
    return _VALID[kind]


@SETTINGS
@given(kind=st.sampled_from(sorted(_READERS)), data=st.data())
def test_damaged_valid_files_only_ever_give_a_kinect_recon_error(kind: str, data: st.DataObject) -> None:
    raw = bytearray(_valid_file(kind))
    text_like = kind in ("csv", "bvh", "keraal")
    for _ in range(data.draw(st.integers(1, 4), label="edits")):
        k = data.draw(st.integers(0, len(raw) - 1), label="at")
        how = data.draw(st.sampled_from(["replace", "delete", "insert", "truncate"]), label="how")
        char = data.draw(st.sampled_from(list(b",.-+e0123456789 \n#naif\x00\xff")) if text_like
                         else st.integers(0, 255), label="byte")
        if how == "replace":
            raw[k] = char
        elif how == "delete":
            del raw[k]
        elif how == "insert":
            raw.insert(k, char)
        else:
            del raw[k:]
        if not raw:
            break
    ext, reader = _READERS[kind]
    path = _scratch(f"damaged{ext}")
    path.write_bytes(bytes(raw))
    _refuses_or_reads(reader, path)


# ---------------------------------------------------------------- the Python API

def _frames(T: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pos = STANDING[None] + rng.normal(scale=0.01, size=(T, J, 3))
    states = np.full((T, J), 2, np.uint8)
    return pos, states, np.arange(T) / 30.0


def _bad_input_or_result(call: Callable[[], np.ndarray]) -> np.ndarray | None:
    """The result of ``call``, or None when it raised a ValueError with a message (the package's
    FormatError is one); anything else (another exception, a warning, a crash of the process)
    fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return call()
        except ValueError as exc:
            assert str(exc)
            return None


_SHAPES = st.lists(st.integers(0, 25), min_size=0, max_size=4).map(tuple)


@SETTINGS
@given(engine=st.sampled_from(sorted(ENGINES)), pshape=_SHAPES, sshape=_SHAPES)
def test_step_with_random_shapes_is_a_clear_error(engine: str, pshape: tuple[int, ...],
                                                  sshape: tuple[int, ...]) -> None:
    assume(pshape != (J, 3) or sshape != (J,))
    rec = ENGINES[engine](MODEL.get())
    positions = np.full(pshape, 1.0)
    states = np.full(sshape, 2, np.uint8)
    assert _bad_input_or_result(lambda: rec.step(positions, states, 0.0)) is None
    # ... and the object still works.
    assert np.all(np.isfinite(rec.step(STANDING, np.full(J, 2, np.uint8), 0.0)))


@SETTINGS
@given(engine=st.sampled_from(sorted(ENGINES)), pshape=_SHAPES, T=st.integers(0, 4), tshape=_SHAPES)
def test_run_with_random_shapes_is_a_clear_error(engine: str, pshape: tuple[int, ...], T: int,
                                                 tshape: tuple[int, ...]) -> None:
    assume(pshape != (T, J, 3) or tshape != (T,))
    rec = ENGINES[engine](MODEL.get())
    positions = np.full(pshape, 1.0)
    times = np.arange(int(np.prod(tshape))).reshape(tshape) / 30.0
    assert _bad_input_or_result(lambda: rec.run(positions, np.full((T, J), 2, np.uint8), times)) is None


REAL_DTYPES = [np.float64, np.float32, np.float16, np.int64, np.int32, np.int8, np.uint16]


@settings(SETTINGS, max_examples=25)
@given(engine=st.sampled_from(sorted(ENGINES)), dtype=st.sampled_from(REAL_DTYPES),
       layout=st.sampled_from(["c", "fortran", "strided", "reversed", "list", "readonly"]))
def test_step_takes_any_real_dtype_and_layout_as_float64(engine: str, dtype: type,
                                                         layout: str) -> None:
    pos, states, times = _frames(3, seed=1)
    pos = (pos * 100).astype(dtype).astype(np.float64) / 100 if np.dtype(dtype).kind != "f" else \
        pos.astype(dtype).astype(np.float64)
    want = ENGINES[engine](MODEL.get()).run(pos, states, times)
    rec = ENGINES[engine](MODEL.get())
    for t in range(3):
        p = pos[t].astype(dtype) if np.dtype(dtype).kind == "f" else pos[t]
        p = {"c": lambda a: a, "fortran": np.asfortranarray,
             "strided": lambda a: np.repeat(a, 2, axis=0)[::2], "reversed": lambda a: a[::-1][::-1],
             "list": lambda a: a.tolist(), "readonly": _readonly}[layout](p)
        s = states[t].astype(np.int64) if layout == "strided" else states[t]
        got = rec.step(p, s, times[t])
        np.testing.assert_array_equal(got, want[t])


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("positions", ["str", "bytes", "complex", "object-str", "datetime"])
def test_step_refuses_positions_that_are_not_real_numbers(engine: str, positions: str) -> None:
    p = {"str": np.full((J, 3), "1.5"), "bytes": np.full((J, 3), b"1.0"),
         "complex": STANDING.astype(np.complex128) + 1j,
         "object-str": np.full((J, 3), "a", dtype=object),
         "datetime": np.full((J, 3), np.datetime64("2020-01-01"))}[positions]
    rec = ENGINES[engine](MODEL.get())
    assert _bad_input_or_result(lambda: rec.step(p, np.full(J, 2, np.uint8), 0.0)) is None


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("value", [3, 7, 255, -1, 1.5, np.nan, np.inf, "2", "x"])
def test_step_refuses_tracking_states_other_than_0_1_2(engine: str, value: Any) -> None:
    rec = ENGINES[engine](MODEL.get())
    states = np.full(J, 2, dtype=object if isinstance(value, str) else np.float64 if isinstance(value, float)
                     else np.int64)
    states[4] = value
    if isinstance(value, str):
        states = states.astype(str)
    assert _bad_input_or_result(lambda: rec.step(STANDING, states, 0.0)) is None


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, "same", "earlier"])
def test_a_refused_time_leaves_the_state_untouched(engine: str, bad: Any) -> None:
    pos, states, times = _frames(6, seed=2)
    want = ENGINES[engine](MODEL.get()).run(pos, states, times)
    rec = ENGINES[engine](MODEL.get())
    for t in range(6):
        if t == 3:
            when = {"same": times[2], "earlier": times[2] - 0.01}.get(bad, bad) if isinstance(bad, str) else bad
            assert _bad_input_or_result(lambda: rec.step(pos[t] + 0.5, states[t], when)) is None
        np.testing.assert_array_equal(rec.step(pos[t], states[t], times[t]), want[t])


FAULTS = ("nan", "inf", "lost", "huge", "far", "teleport", "zeros")


@dataclass(frozen=True)
class FaultyStream:
    """A recipe for frames with random faults (its repr is what a failure report shows; the
    arrays follow from it): NaN/inf joints, all-not-tracked frames, huge and far-off postures,
    teleports, every joint at one point, and irregular steps (dropped frames, long gaps)."""

    frames: int
    seed: int
    noise: float
    states_p: tuple[float, float, float]
    faults: tuple[str, ...]

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        T, rng = self.frames, np.random.default_rng(self.seed)
        pos = STANDING[None] + rng.normal(scale=self.noise, size=(T, J, 3))
        states = rng.choice(np.array([0, 1, 2], np.uint8), size=(T, J), p=self.states_p)
        for fault in self.faults:
            t = int(rng.integers(T))
            if fault == "nan":
                pos[t, rng.integers(J, size=rng.integers(1, J + 1))] = np.nan
            elif fault == "inf":
                pos[t, rng.integers(J), rng.integers(3)] = np.inf * rng.choice([-1, 1])
            elif fault == "lost":
                states[t] = 0
            elif fault == "huge":
                pos[t] *= 10.0 ** rng.uniform(3, 12)
            elif fault == "far":
                pos[t] = STANDING + rng.normal(scale=1.5, size=(J, 3))   # no human posture
            elif fault == "teleport":
                pos[t:] += rng.normal(scale=3.0, size=3)
            else:
                pos[t] = 0.0
        steps = rng.choice([1 / 30, 2 / 30, 1e-4, 0.3, 2.0], size=T, p=[0.7, 0.1, 0.1, 0.05, 0.05])
        return pos, states, np.cumsum(steps)


faulty_streams = st.builds(
    FaultyStream, frames=st.integers(1, 25), seed=st.integers(0, 2**32 - 1),
    noise=st.sampled_from([0.005, 0.05, 0.5]),
    states_p=st.sampled_from([(0.02, 0.08, 0.9), (0.3, 0.3, 0.4), (0.9, 0.05, 0.05)]),
    faults=st.lists(st.sampled_from(FAULTS), max_size=6).map(tuple))
#: Shrinking a seed teaches nothing and costs minutes: a failure reports its recipe as drawn.
STREAM_SETTINGS = settings(SETTINGS, phases=[Phase.explicit, Phase.reuse, Phase.generate])


@settings(STREAM_SETTINGS, max_examples=60)
@given(stream=faulty_streams, solver=st.sampled_from(["closed", "gauss-newton"]))
def test_faulty_frames_give_finite_outputs_and_a_status(stream: FaultyStream, solver: str) -> None:
    pos, states, times = stream.arrays()
    results = {}
    for name, engine in ENGINES.items():
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            out, status = engine(MODEL.get(), solver=solver).run(pos, states, times, return_status=True)
        assert out.shape == pos.shape and np.all(np.isfinite(out)), name
        assert status.shape == (len(times),) and status.dtype == np.uint8 and set(status) <= {0, 1, 2}
        held = np.all(states == 0, axis=1) | np.all(~np.isfinite(pos).all(axis=2) | (states == 0), axis=1)
        np.testing.assert_array_equal(status[held], 1)
        results[name] = (out, status)
    np.testing.assert_array_equal(results["rust"][1], results["reference"][1])


@STREAM_SETTINGS
@given(stream=faulty_streams)
def test_step_by_step_statuses_match_run(stream: FaultyStream) -> None:
    pos, states, times = stream.arrays()
    for engine in ENGINES.values():
        whole, status = engine(MODEL.get()).run(pos, states, times, return_status=True)
        rec = engine(MODEL.get())
        for t in range(len(times)):
            np.testing.assert_array_equal(rec.step(pos[t], states[t], times[t]), whole[t])
            assert rec.last_status == ("ok", "held", "reset")[status[t]]


def test_frames_with_every_joint_at_one_point_keep_the_output_finite() -> None:
    """Found by test_faulty_frames_...: a tracker glitch that reports every joint tracked at one
    point (0, 0, 0) right after a teleport gives the user bone lengths 0, so the subject scale
    and the GP variances become 0; the next real frame (after a gap, so no teleport) was NaN."""
    zeros = np.zeros((J, 3))
    tracked = np.full(J, 2, np.uint8)
    for name, engine in ENGINES.items():
        rec = engine(MODEL.get())
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            for pos, when in ((STANDING, 0.0), (zeros, 1 / 30), (zeros, 2 / 30), (STANDING, 2.1)):
                out = rec.step(pos, tracked, when)
                assert np.all(np.isfinite(out)), f"{name} at t = {when}: {rec.last_status}"
        assert np.abs(out - STANDING).max() < 0.5
