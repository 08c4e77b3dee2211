"""The BVH reader: forward kinematics against hand-computed poses and an independent per-frame
reference, channel orders, end sites, units, malformed files, speed, and the real data."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from kinect_recon.io.bvh import UNIT_SCALES, BVH, read_bvh
from kinect_recon.errors import BVHError, FormatError

POS6 = "Xposition Yposition Zposition Zrotation Xrotation Yrotation"


def write(tmp_path: Path, text: str, name: str = "clip.bvh") -> Path:
    path = tmp_path / name
    path.write_text(text.strip("\n") + "\n")
    return path


def motion(rows: list[list[float]], frame_time: float = 1 / 30) -> str:
    lines = "\n".join(" ".join(repr(float(v)) for v in row) for row in rows)
    return f"MOTION\nFrames: {len(rows)}\nFrame Time: {frame_time}\n{lines}\n"


def two_joint_chain(root_channels: str, child_channels: str, rows: list[list[float]],
                    child_offset: str = "1 0 0", end_offset: str = "1 0 0") -> str:
    n_root, n_child = len(root_channels.split()), len(child_channels.split())
    return f"""HIERARCHY
ROOT A
{{
  OFFSET 0 0 0
  CHANNELS {n_root} {root_channels}
  JOINT B
  {{
    OFFSET {child_offset}
    CHANNELS {n_child} {child_channels}
    End Site
    {{
      OFFSET {end_offset}
    }}
  }}
}}
""" + motion(rows)


# ---------------------------------------------------------------- forward kinematics by hand

def test_child_of_root_rotated_90_about_z(tmp_path: Path) -> None:
    # Rz(90) turns +x into +y: B (1 m along x) lands on +y, its end site 1 m further.
    text = two_joint_chain(POS6, "Zrotation Xrotation Yrotation", [[0, 0, 0, 90, 0, 0, 0, 0, 0]])
    bvh = read_bvh(write(tmp_path, text), units="m")
    assert bvh.joint_names == ["A", "B", "B_End"]
    assert bvh.parents == [-1, 0, 1]
    assert bvh.is_end_site == [False, False, True]
    np.testing.assert_allclose(bvh.world_positions()[0], [[0, 0, 0], [0, 1, 0], [0, 2, 0]],
                               atol=1e-12)


@pytest.mark.parametrize(("channels", "values", "expected"), [
    # R = Rz(90) @ Rx(90): Rx turns +y into +z, Rz leaves +z alone.
    ("Zrotation Xrotation Yrotation", [90, 90, 0], [0, 0, 1]),
    # R = Rx(90) @ Rz(90): Rz turns +y into -x, Rx leaves -x alone.
    ("Xrotation Yrotation Zrotation", [90, 0, 90], [-1, 0, 0]),
    # R = Ry(90) @ Rx(-90): Rx(-90) turns +y into -z, Ry(90) turns -z into -x.
    ("Yrotation Xrotation Zrotation", [90, -90, 0], [-1, 0, 0]),
])
def test_channel_order_is_the_listed_order(tmp_path: Path, channels: str, values: list[float],
                                            expected: list[float]) -> None:
    text = two_joint_chain(channels, "Zrotation Xrotation Yrotation", [values + [0, 0, 0]],
                           child_offset="0 1 0")
    bvh = read_bvh(write(tmp_path, text), units="m")
    np.testing.assert_allclose(bvh.world_positions()[0, 1], expected, atol=1e-12)


def test_three_channel_child_under_six_channel_root(tmp_path: Path) -> None:
    # Root at (1, 2, 3) turned Ry(90) (+x -> -z); child 1 m along its x lands at (1, 2, 2); the
    # child's own Rz(90) points its end site (1 m along x) along the root's +y = world +y.
    text = two_joint_chain("Xposition Yposition Zposition Yrotation Xrotation Zrotation",
                           "Zrotation Yrotation Xrotation", [[1, 2, 3, 90, 0, 0, 90, 0, 0]])
    pos = read_bvh(write(tmp_path, text), units="m").world_positions()[0]
    np.testing.assert_allclose(pos, [[1, 2, 3], [1, 2, 2], [1, 3, 2]], atol=1e-12)


def test_position_channels_replace_offset(tmp_path: Path) -> None:
    # As in the Bandai files: the child's OFFSET (5 5 5) is a stale rest pose; its position
    # channels (0 2 0) are the bone.
    text = two_joint_chain(POS6, POS6, [[0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0]], child_offset="5 5 5")
    pos = read_bvh(write(tmp_path, text), units="m").world_positions()[0]
    np.testing.assert_allclose(pos[1], [0, 2, 0], atol=1e-12)
    np.testing.assert_allclose(pos[2], [1, 2, 0], atol=1e-12)


def test_a_single_position_channel_replaces_only_its_axis(tmp_path: Path) -> None:
    # B's OFFSET is (0.3, 9, 0.2); its one position channel, Yposition = 1.5, replaces the 9 only.
    text = two_joint_chain("Zrotation", "Yposition Zrotation", [[0, 1.5, 0]], child_offset="0.3 9 0.2")
    bvh = read_bvh(write(tmp_path, text), units="m")
    assert bvh.channels == [("Zrotation",), ("Yposition", "Zrotation"), ()]
    np.testing.assert_allclose(bvh.world_positions()[0, 1], [0.3, 1.5, 0.2], atol=1e-12)


def test_end_sites_are_named_after_their_joint(tmp_path: Path) -> None:
    text = """HIERARCHY
ROOT Hips {
  OFFSET 0 0 0
  CHANNELS 3 Xposition Yposition Zposition
  End Site { OFFSET 0 1 0 }
  End Site { OFFSET 0 -1 0 }
}
""" + motion([[0, 0, 0], [1, 0, 0]])
    bvh = read_bvh(write(tmp_path, text), units="m")
    assert bvh.joint_names == ["Hips", "Hips_End", "Hips_End2"]
    assert bvh.index("Hips_End2") == 2
    np.testing.assert_allclose(bvh.world_positions()[1], [[1, 0, 0], [1, 1, 0], [1, -1, 0]])
    assert bvh.n_frames == 2 and bvh.frame_time == pytest.approx(1 / 30)
    np.testing.assert_allclose(bvh.time, [0, 1 / 30])
    with pytest.raises(BVHError, match="no joint 'Head'"):
        bvh.index("Head")


def test_world_transforms_map_local_points(tmp_path: Path) -> None:
    text = two_joint_chain(POS6, "Zrotation Xrotation Yrotation", [[0, 0, 0, 90, 0, 0, 0, 0, 90]])
    bvh = read_bvh(write(tmp_path, text), units="m")
    rot, pos = bvh.world_transforms()
    assert rot.shape == (1, 3, 3, 3) and pos.shape == (1, 3, 3)
    # The end site is B's local (1, 0, 0) mapped through B's world transform.
    np.testing.assert_allclose(pos[0, 2], pos[0, 1] + rot[0, 1] @ [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(bvh.local_translations()[0], [[0, 0, 0], [1, 0, 0], [1, 0, 0]])


# ---------------------------------------------------------------- against an independent reference

def _elementary(axis: str, degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _reference_positions(tree: list[tuple[int, list[float], list[str]]], values: np.ndarray) -> np.ndarray:
    """Per frame, per joint 4x4 homogeneous matrices, the textbook way (slow and obvious)."""
    out = np.zeros((values.shape[0], len(tree), 3))
    for t in range(values.shape[0]):
        world: list[np.ndarray] = []
        col = 0
        for parent, offset, channels in tree:
            local = np.eye(4)
            local[:3, 3] = offset
            rot = np.eye(3)
            for ch in channels:
                v = values[t, col]
                col += 1
                if ch.endswith("position"):
                    local[:3, 3]["XYZ".index(ch[0])] = v
                else:
                    rot = rot @ _elementary(ch[0], v)
            local[:3, :3] = rot
            world.append(local if parent < 0 else world[parent] @ local)
            out[t, len(world) - 1] = world[-1][:3, 3]
    return out


def test_random_rig_matches_per_frame_reference(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    rot_names = ["Xrotation", "Yrotation", "Zrotation"]
    pos_names = ["Xposition", "Yposition", "Zposition"]
    tree: list[tuple[int, list[float], list[str]]] = []
    for j in range(12):
        parent = -1 if j == 0 else int(rng.integers(0, j))
        channels = list(rng.permutation(rot_names))
        if j == 0 or rng.random() < 0.3:
            channels = list(rng.permutation(pos_names)) + channels
        tree.append((parent, rng.normal(size=3).tolist(), channels))
    children: dict[int, list[int]] = {}
    for j, (p, _, _) in enumerate(tree):
        children.setdefault(p, []).append(j)

    def block(j: int, depth: int) -> str:
        pad = "  " * depth
        parent, offset, channels = tree[j]
        head = "ROOT" if parent < 0 else "JOINT"
        inner = "".join(block(c, depth + 1) for c in children.get(j, []))
        return (f"{pad}{head} J{j}\n{pad}{{\n{pad}  OFFSET {' '.join(map(repr, offset))}\n"
                f"{pad}  CHANNELS {len(channels)} {' '.join(channels)}\n{inner}{pad}}}\n")

    # The BVH must list children right after their parent; renumber the tree in that order.
    order: list[int] = []
    stack = [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children.get(j, [])))
    n_values = sum(len(ch) for _, _, ch in tree)
    values_by_joint = rng.uniform(-180, 180, size=(9, n_values))
    text = "HIERARCHY\n" + block(0, 0) + motion(values_by_joint.tolist())
    bvh = read_bvh(write(tmp_path, text), units="m")
    assert bvh.joint_names == [f"J{j}" for j in order]
    renum = {old: new for new, old in enumerate(order)}
    ordered_tree = [(renum[tree[j][0]] if tree[j][0] >= 0 else -1, tree[j][1], tree[j][2]) for j in order]
    # The file's motion columns are in file (= `order`) order too.
    expected = _reference_positions(ordered_tree, values_by_joint)
    np.testing.assert_allclose(bvh.world_positions(), expected, rtol=0, atol=1e-9)


# ---------------------------------------------------------------- units

FIGURE_M = """HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {{
    OFFSET 0 {spine} 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {{
      OFFSET 0 {neck} 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {{
        OFFSET 0 {head} 0
      }}
    }}
    JOINT Arm
    {{
      OFFSET {clavicle} 0 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT Hand
      {{
        OFFSET 0 -{arm} 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {{
          OFFSET 0 -{hand} 0
        }}
      }}
    }}
  }}
  JOINT Leg
  {{
    OFFSET {hip} 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Foot
    {{
      OFFSET 0 -{leg} 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {{
        OFFSET 0 0 {foot}
      }}
    }}
  }}
}}
"""
# A stick adult in metres: its longest end-to-end chain (hand tip to toe) is 2.1 m.
FIGURE_PARTS = dict(spine=0.5, neck=0.25, head=0.2, clavicle=0.18, arm=0.55, hand=0.1, hip=0.1,
                    leg=0.85, foot=0.15)


def figure_file(tmp_path: Path, scale: float, name: str, root_travel: float = 0.0) -> Path:
    """The stick adult written in a unit of ``scale`` metres, the root travelling ``root_travel`` m
    along x over two frames (a locomotion clip's root leaves the figure's size alone)."""
    parts = {k: repr(v / scale) for k, v in FIGURE_PARTS.items()}
    rows = [[0, 0.95 / scale, 0] + [0.0] * 21,
            [root_travel / scale, 0.95 / scale, 0] + [10.0] * 3 + [5.0] * 18]
    return write(tmp_path, FIGURE_M.format(**parts) + motion(rows), name)


@pytest.mark.parametrize("unit", sorted(UNIT_SCALES))
def test_auto_units_detect_each_unit(tmp_path: Path, unit: str) -> None:
    scale = UNIT_SCALES[unit]
    reference = read_bvh(figure_file(tmp_path, 1.0, "m.bvh"), units="m").world_positions()
    bvh = read_bvh(figure_file(tmp_path, scale, f"{unit}.bvh", root_travel=50.0))
    assert bvh.units == unit and bvh.scale_to_m == scale
    np.testing.assert_allclose(bvh.world_positions()[0], reference[0], atol=1e-9)
    explicit = read_bvh(figure_file(tmp_path, scale, f"{unit}.bvh"), units=unit)
    np.testing.assert_allclose(explicit.world_positions()[0], reference[0], atol=1e-9)


def test_numeric_units_scale_every_length(tmp_path: Path) -> None:
    path = figure_file(tmp_path, 0.01, "cm.bvh")
    cm = read_bvh(path, units="cm")
    custom = read_bvh(path, units=0.02)
    assert custom.units == "custom" and custom.scale_to_m == 0.02
    np.testing.assert_allclose(custom.world_positions(), 2 * cm.world_positions(), atol=1e-12)


@pytest.mark.parametrize("units", ["furlong", -1.0, 0, float("nan"), True])
def test_bad_units_are_rejected(tmp_path: Path, units: object) -> None:
    with pytest.raises(BVHError, match="units"):
        read_bvh(figure_file(tmp_path, 1.0, "m.bvh"), units=units)  # type: ignore[arg-type]


def test_auto_units_need_a_figure(tmp_path: Path) -> None:
    text = "HIERARCHY\nROOT A\n{\n  OFFSET 0 0 0\n  CHANNELS 1 Zrotation\n}\n" + motion([[0]])
    with pytest.raises(BVHError, match="units="):
        read_bvh(write(tmp_path, text))


# ---------------------------------------------------------------- malformed files

GOOD = two_joint_chain(POS6, "Zrotation Xrotation Yrotation",
                       [[0, 0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 10, 0, 0, 0, 0, 0]])
# Line numbers in GOOD: B's OFFSET 8, its CHANNELS 9, End Site 10, the root's closing brace 15,
# MOTION 16, Frames 17, Frame Time 18, motion lines 19 and 20.


def edit(text: str, line: int, new: str | None) -> str:
    """``text`` with 1-based ``line`` replaced (None: the line and everything after it removed)."""
    lines = text.splitlines()
    return "\n".join(lines[: line - 1] if new is None else lines[: line - 1] + [new] + lines[line:])


def test_good_file_reads(tmp_path: Path) -> None:
    lines = GOOD.splitlines()
    assert lines[15] == "MOTION" and lines[7].split()[0] == "OFFSET" and len(lines) == 20
    assert read_bvh(write(tmp_path, GOOD), units="m").n_frames == 2


@pytest.mark.parametrize(("text", "line", "message"), [
    (edit(GOOD, 20, "0 0 0 10 0 0 0 0 0 0"), 20, "has 10 values, the hierarchy declares 9 channels"),
    (edit(GOOD, 19, "0 0 0 0 0 0 0 0"), 19, "has 8 values"),
    (edit(GOOD, 20, "0 0 0 10 abc 0 0 0 0"), 20, "'abc', is not a number"),
    (edit(GOOD, 20, "0 0 0 10 nan 0 0 0 0"), 20, "NaN or infinite"),
    (edit(GOOD, 20, "0 0 0 10 inf 0 0 0 0"), 20, "NaN or infinite"),
    (edit(GOOD, 20, None), 19, "Frames says 2 but the file has 1 motion lines"),
    (edit(GOOD, 19, None), 18, "Frames says 2 but the file has no motion lines"),
    (edit(GOOD, 20, "0 0 0 10 0"), 20, "(file truncated?)"),
    (edit(GOOD, 17, "Frames: 0"), 17, "zero frames"),
    (edit(GOOD, 17, "Frames: many"), 17, "whole number"),
    (edit(GOOD, 18, "Frame Time: -1"), 18, "must be positive"),
    (edit(GOOD, 18, "Frame Time: fast"), 18, "is not a number"),
    (edit(GOOD, 18, "Frame Rate: 30"), 18, "expected 'Frame Time: VALUE'"),
    (edit(GOOD, 18, None), 17, "file ends before the 'Frame Time' line"),
    (GOOD + "0 0 0 0 0 0 0 0 0", 21, "more motion lines than Frames"),
    (edit(GOOD, 9, "    CHANNELS 3 Zrotation Xrotation Wrotation"), 9, "unknown channel 'Wrotation'"),
    (edit(GOOD, 9, "    CHANNELS 7 Zrotation Xrotation Yrotation"), 9, "CHANNELS count must be 0 to 6"),
    (edit(GOOD, 8, "    OFFSET 1 x 0"), 8, "OFFSET: 'x' is not a number"),
    (edit(GOOD, 8, "    OFFSET 1 0"), 9, "OFFSET: 'CHANNELS' is not a number"),
    (edit(GOOD, 15, ""), 16, "unexpected MOTION while reading the hierarchy"),
    (edit(GOOD, 10, "    End Sight"), 10, "expected 'End Site'"),
    (edit(GOOD, 6, "  JOINT A"), 6, "duplicate joint name 'A'"),
    (edit(GOOD, 6, "  BONE B"), 6, "unexpected 'BONE' in joint 'A'"),
    (edit(GOOD, 1, "HIERARCH"), 1, "not a BVH file"),
    (edit(GOOD, 16, None), 15, "no MOTION section"),
    (GOOD.replace("  OFFSET 0 0 0\n", "", 1), 2, "joint 'A' has no OFFSET"),
])
def test_malformed_files_name_file_and_line(tmp_path: Path, text: str, line: int, message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(BVHError) as info:
        read_bvh(path, units="m")
    assert str(info.value).startswith(f"{path}:{line}: "), str(info.value)
    assert message in str(info.value)


def test_bvh_errors_are_format_errors(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="cannot read"):
        read_bvh(tmp_path / "missing.bvh")
    with pytest.raises(ValueError, match="no ROOT"):
        read_bvh(write(tmp_path, "HIERARCHY\nMOTION\nFrames: 1\nFrame Time: 0.1\n\n"))


# ---------------------------------------------------------------- speed

def test_5000_frames_parse_well_under_a_second(tmp_path: Path) -> None:
    # A Bandai-sized rig: 27 joints x 6 channels, written by numpy (not timed).
    joints = "".join(f"JOINT J{k}\n{{\nOFFSET 1 0 0\nCHANNELS 6 {POS6}\n" for k in range(26))
    text = "HIERARCHY\nROOT R\n{\nOFFSET 0 0 0\nCHANNELS 6 " + POS6 + "\n" + joints
    text += "End Site\n{\nOFFSET 1 0 0\n}\n" + "}\n" * 27
    values = np.random.default_rng(0).uniform(-90, 90, size=(5000, 27 * 6))
    path = tmp_path / "long.bvh"
    with open(path, "w") as fh:
        fh.write(text + "MOTION\nFrames: 5000\nFrame Time: 0.0333333\n")
        np.savetxt(fh, values, fmt="%.6f")
    start = time.perf_counter()
    bvh = read_bvh(path, units="cm")
    positions = bvh.world_positions()
    elapsed = time.perf_counter() - start
    assert positions.shape == (5000, 28, 3)
    np.testing.assert_allclose(bvh.motion, values, atol=1e-6)
    assert elapsed < 1.0, f"5000 frames took {elapsed:.2f} s"


# ---------------------------------------------------------------- real data

def bandai_clip(shared_data: Path) -> Path:
    return shared_data / "bandai" / "dataset-1" / "dataset-1_bye_normal_001.bvh"


def test_real_files_units_rates_and_frames(shared_data: Path) -> None:
    bandai = read_bvh(bandai_clip(shared_data))
    assert bandai.units == "cm" and bandai.fps == pytest.approx(30, rel=1e-5)
    assert bandai.joint_names[:3] == ["joint_Root", "Hips", "Spine"]
    assert all(len(c) == 6 for c, end in zip(bandai.channels, bandai.is_end_site) if not end)
    for path in sorted((shared_data / "cmu").glob("*.bvh")):
        cmu = read_bvh(path)
        assert cmu.units == "cmu" and cmu.fps == pytest.approx(120, rel=1e-4)
        header = path.read_text().split("Frames:")[1].split()[0]
        assert cmu.n_frames == int(header) and cmu.motion.shape[0] == cmu.n_frames
        # Y is up: the head's end site stands well above the toes, even mid-hop.
        pos = cmu.world_positions()
        assert np.all(pos[:, cmu.index("Head_End"), 1] > pos[:, cmu.index("LeftToe"), 1] + 0.7)


@pytest.mark.parametrize("clip", ["bandai/dataset-1/dataset-1_bye_normal_001.bvh",
                                  "bandai/dataset-1/dataset-1_dance-short_normal_001.bvh",
                                  "cmu/131_03.bvh"])
def test_world_positions_match_bvhio(shared_data: Path, clip: str) -> None:
    """An independent implementation (PyPI ``bvhio``, float32 inside) agrees to 1e-6 relative."""
    bvhio = pytest.importorskip("bvhio", reason="bvhio (optional cross-check) is not installed")
    path = shared_data / clip
    bvh = read_bvh(path)
    mine = bvh.world_positions() / bvh.scale_to_m  # bvhio works in file units
    root = bvhio.readAsHierarchy(str(path))
    layout = root.layout()
    idx = [bvh.index(entry[0].Name) for entry in layout]
    for frame in np.linspace(0, bvh.n_frames - 1, 12).astype(int):
        root.loadPose(int(frame))
        theirs = np.array([np.array(entry[0].PositionWorld, dtype=np.float64) for entry in layout])
        scale = np.abs(mine[frame, idx]).max()
        np.testing.assert_allclose(mine[frame, idx], theirs, rtol=0, atol=1e-6 * scale)


def test_bandai_root_offset_is_not_the_root_position(shared_data: Path) -> None:
    """Why position channels must win over OFFSET: Bandai's Hips OFFSET is 4.5 m from the clip's
    Hips (the other joints' OFFSETs repeat their constant position channels)."""
    bvh = read_bvh(shared_data / "bandai" / "dataset-1" / "dataset-1_bow_active_001.bvh")
    hips = bvh.index("Hips")
    assert bvh.offsets[hips, 2] < -400  # cm, in the OFFSET line
    assert np.all(np.abs(bvh.world_positions()[:, hips, 2]) < 1.0)  # m, from the channels
    spine = bvh.index("Spine")
    expected = np.broadcast_to(bvh.offsets[spine] * 0.01, (bvh.n_frames, 3))
    np.testing.assert_allclose(bvh.local_translations()[:, spine], expected, atol=1e-7)
    assert isinstance(bvh, BVH)
