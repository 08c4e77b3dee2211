"""Skeleton definitions: orders from FORMATS.md, bones, neighbours, mirrors."""

from __future__ import annotations

import pytest

from kinect_recon.errors import SkeletonError
from kinect_recon.skeletons import KINECT_V1, KINECT_V2, NITE2, SKELETONS, get_skeleton


def test_joint_counts_and_orders() -> None:
    assert KINECT_V1.n_joints == 20 and KINECT_V2.n_joints == 25 and NITE2.n_joints == 15
    assert KINECT_V1.joints[:4] == ("HipCenter", "Spine", "ShoulderCenter", "Head")
    assert KINECT_V2.joints[20:] == ("SpineShoulder", "HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight")
    assert NITE2.joints[8] == "Torso"


@pytest.mark.parametrize("skel", list(SKELETONS.values()))
def test_tree_mirror_and_neighbours(skel) -> None:
    assert len(skel.bones) == skel.n_joints - 1
    order = skel.topological_order
    assert sorted(order) == list(range(skel.n_joints)) and order[0] == skel.root
    pos = {j: k for k, j in enumerate(order)}
    assert all(pos[p] < pos[c] for p, c in skel.bones)
    for j in range(skel.n_joints):
        m = skel.mirror[j]
        name, mname = skel.joints[j], skel.joints[m]
        if "Left" in name:
            assert mname == name.replace("Left", "Right")
        elif "Right" not in name:
            assert m == j
        # mirrored joints have mirrored parents
        if skel.parents[j] != -1:
            assert skel.parents[m] == skel.mirror[skel.parents[j]]
        for nb in skel.neighbours[j]:
            assert j in skel.neighbours[nb]
    assert skel.mirror[skel.hip_left] == skel.hip_right


def test_named_lookups() -> None:
    assert KINECT_V1.neighbours[KINECT_V1.index("ElbowLeft")] == (
        KINECT_V1.index("ShoulderLeft"), KINECT_V1.index("WristLeft"))
    assert get_skeleton("nite2") is NITE2
    with pytest.raises(SkeletonError, match="unknown skeleton 'kinect_v3'"):
        get_skeleton("kinect_v3")
    with pytest.raises(SkeletonError, match="no joint"):
        KINECT_V1.index("Tail")
