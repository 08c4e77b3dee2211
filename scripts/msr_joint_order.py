"""Establish the joint order of the MSR Action3D skeleton files from the data, and print the evidence.

REAL data (MSR Action3D, no ground truth). The files hold 20 rows ``x y z c`` per frame in an
undocumented order. This script shows, on every file in the folder:

1. units and axes (value ranges, the body's extent per axis);
2. which row pairs are bones: a bone keeps its length, so the sd over time of the distance between
   its two rows is low; a minimum spanning tree on that sd matrix recovers the limbs;
3. the torso order (rigidity cannot tell inside the rigid torso blocks; height does);
4. left and right: mirror bones, which side moves in the one-arm and one-leg actions, and that
   the frame is right-handed;
5. up: the head is above the hip centre;
6. the established mapping against alternatives (random permutations, single left/right swaps);
7. confidence -> tracking state: jitter by confidence;

and draws ``docs/figures/msr_joint_order.png``. Run: ``python scripts/msr_joint_order.py
[MSR_DIR] [--figure PNG]`` (about 20 s on 2 cores).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import minimum_spanning_tree

from kinect_recon.msr import (FPS, MSR_JOINTS, MSR_ROW_OF_V1, TRACKED_CONFIDENCE, MsrName,
                              find_msr_files, parse_msr_name, read_msr_rows)
from kinect_recon.skeletons import KINECT_V1

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DIR = ROOT.parent / "shared" / "data" / "msr_action3d"
DEFAULT_FIGURE = ROOT / "docs" / "figures" / "msr_joint_order.png"
MIN_FRAMES = 5
#: Actions done with one arm and with one leg (the right one, by the data set's description).
ONE_ARM = range(1, 10)
ONE_LEG = (14, 15)
N = len(MSR_JOINTS)


def row(joint: str) -> int:
    """0-based MSR row of a kinect_v1 joint under the established mapping."""
    return MSR_JOINTS.index(joint)


@dataclass
class Recording:
    name: MsrName
    xyz: np.ndarray    # (T, 20, 3) frames with a skeleton only, file row order
    conf: np.ndarray   # (T, 20)
    consecutive: np.ndarray  # (T,) True where the previous kept frame is the previous file frame


def load(src: Path) -> list[Recording]:
    out = []
    for path in find_msr_files(src):
        raw = read_msr_rows(path)
        keep = np.any(raw[:, :, :3] != 0, axis=(1, 2))
        idx = np.flatnonzero(keep)
        consecutive = np.r_[False, np.diff(idx) == 1]
        name = parse_msr_name(path)
        assert name is not None
        out.append(Recording(name, raw[keep, :, :3], raw[keep, :, 3], consecutive))
    return out


# ---------------------------------------------------------------- statistics

@dataclass
class DistanceStats:
    """Pairwise distance statistics, each a mean over recordings of a per-recording figure."""

    length_cm: np.ndarray   # (20, 20) mean distance
    sd_cm: np.ndarray       # (20, 20) sd over time of the distance
    rel_sd: np.ndarray      # (20, 20) sd / mean
    rigid: np.ndarray       # (20, 20) fraction of recordings where the distance is constant (< 1e-5 m sd)
    per_file_rel: np.ndarray  # (files, 20, 20)


def distance_stats(recs: list[Recording]) -> DistanceStats:
    L, S, R, Z = [], [], [], []
    for r in recs:
        if len(r.xyz) < MIN_FRAMES:
            continue
        d = np.linalg.norm(r.xyz[:, :, None] - r.xyz[:, None], axis=3)
        m, s = d.mean(0), d.std(0)
        L.append(m)
        S.append(s)
        R.append(s / np.maximum(m, 1e-9))
        Z.append(s < 1e-5)
    return DistanceStats(np.mean(L, 0) * 100, np.mean(S, 0) * 100, np.mean(R, 0), np.mean(Z, 0),
                         np.array(R))


def v1_bones_as_rows(mapping: np.ndarray) -> list[tuple[int, int]]:
    """The kinect_v1 bones as MSR row pairs under ``mapping`` (kinect_v1 joint -> MSR row)."""
    return [(int(mapping[p]), int(mapping[c])) for p, c in KINECT_V1.bones]


def descendants(joint: int) -> set[int]:
    """A kinect_v1 joint and every joint below it."""
    out, stack = set(), [joint]
    while stack:
        j = stack.pop()
        out.add(j)
        stack.extend(KINECT_V1.children[j])
    return out


def bone_score(stats: DistanceStats, mapping: np.ndarray) -> float:
    """Mean relative length sd (%) over the 19 kinect_v1 bones: lower is more consistent."""
    return float(np.mean([stats.rel_sd[a, b] for a, b in v1_bones_as_rows(mapping)]) * 100)


def mst_edges(stats: DistanceStats) -> list[tuple[int, int]]:
    """Minimum spanning tree on the distance sd (cm), ties broken towards the shorter distance."""
    w = stats.sd_cm + 1e-3 * stats.length_cm
    np.fill_diagonal(w, 0.0)
    t = minimum_spanning_tree(w).toarray()
    return sorted((min(int(i), int(j)), max(int(i), int(j))) for i, j in zip(*np.nonzero(t)))


def rigid_blocks(stats: DistanceStats, frac: float = 0.5) -> list[list[int]]:
    """Groups of rows whose mutual distances are exactly constant in most recordings."""
    seen, blocks = set(), []
    for i in range(N):
        if i in seen:
            continue
        block = [j for j in range(N) if stats.rigid[i, j] >= frac]
        if len(block) > 1:
            blocks.append(block)
            seen.update(block)
    return blocks


def path_lengths(r: Recording) -> np.ndarray:
    """(20,) path length of each row relative to the hip centre (body-relative motion), metres."""
    rel = r.xyz - r.xyz[:, row("HipCenter"):row("HipCenter") + 1]
    return np.linalg.norm(np.diff(rel, axis=0), axis=2).sum(0)


def handedness(r: Recording, mapping_rows: dict[str, int]) -> np.ndarray:
    """Per frame ``right . (forward x up)``: positive in a right-handed frame with right labelled right."""
    x = r.xyz
    g = {k: x[:, v] for k, v in mapping_rows.items()}
    right = (g["ShoulderRight"] - g["ShoulderLeft"]) + (g["HipRight"] - g["HipLeft"])
    up = g["ShoulderCenter"] - g["HipCenter"]
    forward = (g["FootLeft"] - g["AnkleLeft"]) + (g["FootRight"] - g["AnkleRight"])
    return np.einsum("ti,ti->t", right, np.cross(forward, up))


# ---------------------------------------------------------------- report

def section(title: str) -> None:
    print(f"\n## {title}\n")


def label(i: int) -> str:
    return f"{i + 1:>2} {MSR_JOINTS[i]}"


def report_units(recs: list[Recording]) -> None:
    section("1. Units and axes")
    allx = np.concatenate([r.xyz.reshape(-1, 3) for r in recs])
    lo, hi = allx.min(0), allx.max(0)
    for k, a in enumerate("xyz"):
        print(f"{a}: {lo[k]:+.2f} .. {hi[k]:+.2f} m")
    head, ank = row("Head"), [row("AnkleLeft"), row("AnkleRight")]
    ext = np.concatenate([np.abs(r.xyz[:, head] - r.xyz[:, ank].mean(1)) for r in recs])
    print("median |head - ankle midpoint| per axis (cm): "
          + ", ".join(f"{a} {v:.1f}" for a, v in zip("xyz", np.median(ext, 0) * 100)))
    print("-> metres (a body about 1.5 m from head joint to ankles), not pixels; z positive "
          "everywhere (1.4-3.9 m, a Kinect's range): depth; the body extends along y: vertical.")


def report_bones(stats: DistanceStats) -> None:
    section("2. Bones: distance sd over time (mean over recordings)")
    mapping = np.array(MSR_ROW_OF_V1)
    bones = v1_bones_as_rows(mapping)
    print("| kinect_v1 bone | MSR rows | length cm | sd cm | rel sd % | constant in % of files | "
          "steadiest other parent for the child: rows, sd cm, rel sd % |")
    print("|---|---|---:|---:|---:|---:|---|")
    for (p, c), (a, b) in zip(KINECT_V1.bones, bones):
        # Another parent for the child: any row but the child, its parent and its descendants.
        below = {MSR_ROW_OF_V1[d] for d in descendants(c)}
        alt = [k for k in range(N) if k not in below and k != a]
        k = min(alt, key=lambda k: stats.sd_cm[b, k])
        print(f"| {KINECT_V1.joints[p]}-{KINECT_V1.joints[c]} | {a + 1}-{b + 1} | "
              f"{stats.length_cm[a, b]:.1f} | {stats.sd_cm[a, b]:.2f} | {stats.rel_sd[a, b] * 100:.2f} | "
              f"{stats.rigid[a, b] * 100:.0f} | {b + 1}-{k + 1} ({MSR_JOINTS[k]}): "
              f"{stats.sd_cm[b, k]:.2f}, {stats.rel_sd[b, k] * 100:.2f} |")
    blocks = rigid_blocks(stats)
    print("\nrigid blocks (distances exactly constant in at least half the recordings): "
          + "; ".join("{" + ", ".join(str(i + 1) for i in b) + "}" for b in blocks))
    mst = mst_edges(stats)
    v1 = {tuple(sorted(b)) for b in bones}
    print("minimum spanning tree on the sd matrix (rows, 1-based):")
    print("  shared with kinect_v1: " + " ".join(f"{a + 1}-{b + 1}" for a, b in mst if (a, b) in v1))
    print("  only in the tree:      " + " ".join(f"{a + 1}-{b + 1}" for a, b in mst if (a, b) not in v1))
    print("  only in kinect_v1:     " + " ".join(f"{a + 1}-{b + 1}" for a, b in sorted(v1) if (a, b) not in mst))
    print("-> every limb bone of the tree is a kinect_v1 bone (arms 1-8-10-12, 2-9-11-13; legs "
          "5-14-16-18, 6-15-17-19; hips 5-7, 6-7). The differences lie inside or between the rigid "
          "torso blocks, where distances cannot say which point a neighbour hangs from; section 3 "
          "names those rows by position.")


def report_torso(recs: list[Recording]) -> None:
    section("3. Torso order (camera y, frames with a skeleton)")
    y = np.concatenate([r.xyz[:, :, 1] for r in recs])
    sc, sp, hc, hd = row("ShoulderCenter"), row("Spine"), row("HipCenter"), row("Head")
    sh = (y[:, row("ShoulderLeft")] + y[:, row("ShoulderRight")]) / 2
    hips = (y[:, row("HipLeft")] + y[:, row("HipRight")]) / 2
    checks = [
        ("head (20) above row 3", y[:, hd] > y[:, sc]),
        ("row 3 above the shoulder midpoint (1, 2)", y[:, sc] > sh),
        ("row 4 below the shoulder midpoint", y[:, sp] < sh),
        ("row 4 above row 7", y[:, sp] > y[:, hc]),
        ("row 7 within 5 cm of the hip midpoint (5, 6) in height", np.abs(y[:, hc] - hips) < 0.05),
    ]
    for text, ok in checks:
        print(f"{text}: {ok.mean() * 100:.1f} % of {ok.size} frames")
    print(f"median height above row 7 (cm): row 4 {np.median(y[:, sp] - y[:, hc]) * 100:.1f}, "
          f"shoulders {np.median(sh - y[:, hc]) * 100:.1f}, row 3 {np.median(y[:, sc] - y[:, hc]) * 100:.1f}, "
          f"head {np.median(y[:, hd] - y[:, hc]) * 100:.1f}")
    print("-> from the hips up: 7 HipCenter, 4 Spine, 3 ShoulderCenter, 20 Head.")


def report_left_right(recs: list[Recording]) -> None:
    section("4. Left and right")
    pairs = [(KINECT_V1.bones[i], KINECT_V1.bones[j]) for i in range(len(KINECT_V1.bones))
             for j in range(len(KINECT_V1.bones))
             if KINECT_V1.mirror[KINECT_V1.bones[i][1]] == KINECT_V1.bones[j][1] and i < j]
    print("mirror bones: median over frames of |length left - length right| (cm), median over files")
    for (pl, cl), (pr, cr) in pairs:
        a = (row(KINECT_V1.joints[pl]), row(KINECT_V1.joints[cl]))
        b = (row(KINECT_V1.joints[pr]), row(KINECT_V1.joints[cr]))
        diffs = [np.median(np.abs(np.linalg.norm(r.xyz[:, a[0]] - r.xyz[:, a[1]], axis=1)
                                  - np.linalg.norm(r.xyz[:, b[0]] - r.xyz[:, b[1]], axis=1))) * 100 for r in recs]
        print(f"  {KINECT_V1.joints[cl]:<12} {a[0] + 1}-{a[1] + 1} vs {b[0] + 1}-{b[1] + 1}: {np.median(diffs):.2f}")
    print("\nbody-relative path length, right (odd rows 9-13 / 15-19) vs left: files where right > left")
    print("| action | files | hand 13 > 12 | foot 19 > 18 |")
    print("|---|---:|---:|---:|")
    by_action: dict[int, list[np.ndarray]] = {}
    for r in recs:
        if len(r.xyz) >= 2:
            by_action.setdefault(r.name.action, []).append(path_lengths(r))
    one_arm = one_arm_n = one_leg = one_leg_n = 0
    for action in sorted(by_action):
        p = np.array(by_action[action])
        hand = int(np.sum(p[:, row("HandRight")] > p[:, row("HandLeft")]))
        foot = int(np.sum(p[:, row("FootRight")] > p[:, row("FootLeft")]))
        print(f"| a{action:02d} {MsrName(action, 0, 0).action_name} | {len(p)} | {hand} | {foot} |")
        if action in ONE_ARM:
            one_arm, one_arm_n = one_arm + hand, one_arm_n + len(p)
        if action in ONE_LEG:
            one_leg, one_leg_n = one_leg + foot, one_leg_n + len(p)
    print(f"\none-arm actions a01-a09: hand 13 moves more in {one_arm}/{one_arm_n} files; "
          f"kicks a14-a15: foot 19 moves more in {one_leg}/{one_leg_n}")
    rows = {j: row(j) for j in MSR_JOINTS}
    h = np.concatenate([handedness(r, rows) for r in recs])
    fwd = np.concatenate([((r.xyz[:, row("FootLeft")] - r.xyz[:, row("AnkleLeft")])
                           + (r.xyz[:, row("FootRight")] - r.xyz[:, row("AnkleRight")]))[:, 2] for r in recs])
    right_x = np.concatenate([(r.xyz[:, row("ShoulderRight")] - r.xyz[:, row("ShoulderLeft")])[:, 0] for r in recs])
    print(f"toes nearer the sensor than the ankles (subject faces the sensor): {np.mean(fwd < 0) * 100:.1f} % of frames")
    print(f"right shoulder (2) at larger x than the left (1): {np.mean(right_x > 0) * 100:.1f} % of frames")
    print(f"right . (forward x up) > 0 (right-handed frame, right side labelled right): "
          f"{np.mean(h > 0) * 100:.1f} % of {h.size} frames")
    print("-> odd rows 9-19 (and 2, 6) are the right side; x points to the subject's right when they "
          "face the sensor, i.e. to the sensor's left, as in the Kinect SDK: the frame is right-handed "
          "with y up and z depth, the transform to FORMATS.md camera space is the identity.")


def report_up(recs: list[Recording]) -> None:
    section("5. Up")
    v = np.concatenate([r.xyz[:, row("Head")] - r.xyz[:, row("HipCenter")] for r in recs])
    print(f"head above hip centre (y): {np.mean(v[:, 1] > 0) * 100:.2f} % of {len(v)} frames")
    u = v / np.linalg.norm(v, axis=1, keepdims=True)
    m = u.mean(0) / np.linalg.norm(u.mean(0))
    print(f"mean direction hip centre -> head: ({m[0]:+.3f}, {m[1]:+.3f}, {m[2]:+.3f}); "
          f"{np.degrees(np.arccos(m[1])):.1f} deg from +y")
    legs = np.concatenate([(r.xyz[:, row("HipLeft")] - r.xyz[:, row("AnkleLeft")]) for r in recs])
    ul = legs / np.linalg.norm(legs, axis=1, keepdims=True)
    print(f"median angle of ankle -> hip from +y: {np.degrees(np.median(np.arccos(ul[:, 1]))):.1f} deg "
          "(standing legs are near vertical, so y is the vertical, not just the body axis)")


def report_alternatives(stats: DistanceStats, seed: int = 0, n: int = 2000) -> None:
    section("6. The established mapping against alternatives (mean relative bone-length sd, %)")
    est = np.array(MSR_ROW_OF_V1)
    print(f"established: {bone_score(stats, est):.2f}")
    mirror = np.array(KINECT_V1.mirror)
    print(f"all left/right swapped: {bone_score(stats, est[mirror]):.2f} (identical: lengths cannot tell "
          "left from right; section 4 does)")
    singles = []
    for j in range(KINECT_V1.n_joints):
        if mirror[j] > j:
            m = est.copy()
            m[[j, mirror[j]]] = m[[mirror[j], j]]
            singles.append((bone_score(stats, m), KINECT_V1.joints[j]))
    print("one left/right pair swapped: " + ", ".join(f"{name[:-4]} {s:.2f}" for s, name in sorted(singles)))
    rng = np.random.default_rng(seed)
    rand = np.array([bone_score(stats, rng.permutation(N)) for _ in range(n)])
    print(f"{n} random permutations: min {rand.min():.2f}, 1st percentile {np.percentile(rand, 1):.2f}, "
          f"median {np.median(rand):.2f}")
    swap34 = est.copy()
    sc, sp = KINECT_V1.index("ShoulderCenter"), KINECT_V1.index("Spine")
    swap34[[sc, sp]] = swap34[[sp, sc]]
    print(f"rows 3 and 4 exchanged (ShoulderCenter <-> Spine): {bone_score(stats, swap34):.2f} "
          "(more consistent: the head keeps a steadier distance to row 4 and the hips to row 3, "
          "but row 3 is above the shoulders and row 4 below them, section 3)")


def report_confidence(recs: list[Recording]) -> None:
    section("7. Confidence -> tracking state")
    conf = np.concatenate([r.conf for r in recs])
    print("fraction of rows with c == 0: " + ", ".join(
        f"{i + 1} {np.mean(conf[:, i] == 0) * 100:.0f}%" for i in range(N)))
    derived = [row(j) for j in ("ShoulderCenter", "Spine", "HipCenter", "FootLeft", "FootRight")]
    print("-> rows " + ", ".join(str(i + 1) for i in derived) + " are derived (c = 0 in most rows); "
          "they take their source joints' state")
    acc, cc = [], []
    for r in recs:
        ok = r.consecutive[1:-1] & r.consecutive[2:]
        if not ok.any():
            continue
        a = np.linalg.norm(r.xyz[2:] - 2 * r.xyz[1:-1] + r.xyz[:-2], axis=2) * FPS ** 2
        acc.append(a[ok])
        cc.append(r.conf[1:-1][ok])
    A, C = np.concatenate(acc), np.concatenate(cc)
    print("\nmedian |acceleration| (m/s^2) of the measured joints by confidence")
    print("| row | c = 1 | 0.5 <= c < 1 | 0 < c < 0.5 | c = 0 | (c < 0.5) / (c >= 0.5) |")
    print("|---|---:|---:|---:|---:|---:|")
    ratios = []
    for i in range(N):
        if i in derived:
            continue
        a, c = A[:, i], C[:, i]
        bins = [c == 1, (c >= TRACKED_CONFIDENCE) & (c < 1), (c > 0) & (c < TRACKED_CONFIDENCE), c == 0]
        cells = [f"{np.median(a[b]):.2f}" if b.sum() >= 20 else "-" for b in bins]
        ratio = np.median(a[c < TRACKED_CONFIDENCE]) / np.median(a[c >= TRACKED_CONFIDENCE])
        ratios.append(ratio)
        print(f"| {label(i)} | " + " | ".join(cells) + f" | {ratio:.2f} |")
    print(f"\n-> below c = {TRACKED_CONFIDENCE:g} a joint jitters {min(ratios):.1f}-{max(ratios):.1f} times "
          "as much (median over joints "
          f"{np.median(ratios):.1f}): inferred; at and above: tracked.")


# ---------------------------------------------------------------- figure

def draw(recs: list[Recording], stats: DistanceStats, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = next(r for r in recs if r.name.stem == "a01_s01_e01") if any(
        r.name.stem == "a01_s01_e01" for r in recs) else recs[0]
    x = rec.xyz[0]
    bones = v1_bones_as_rows(np.array(MSR_ROW_OF_V1))
    side = {i: ("Right" in MSR_JOINTS[i]) - ("Left" in MSR_JOINTS[i]) for i in range(N)}
    colour = {1: "tab:red", -1: "tab:blue", 0: "black"}
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.6), gridspec_kw={"width_ratios": [1, 0.8, 1.25]})
    for ax, (h, title) in zip(axes[:2], [(0, "front, as the sensor sees it (x grows to the left)"),
                                         (2, "side (z = depth, sensor on the left)")]):
        for a, b in bones:
            s = side[b] if side[b] else side[a]
            ax.plot([x[a, h], x[b, h]], [x[a, 1], x[b, 1]], "-", color=colour[s], lw=2)
        for i in range(N):
            ax.plot(x[i, h], x[i, 1], "o", color=colour[side[i]], ms=4)
            ax.annotate(str(i + 1), (x[i, h], x[i, 1]), textcoords="offset points", xytext=(4, 2), fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)" if h == 0 else "z (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].invert_xaxis()
    im = axes[2].imshow(np.log10(stats.sd_cm + 0.01), cmap="viridis")
    for a, b in bones:
        for i, j in ((a, b), (b, a)):
            axes[2].add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=1.5))
    axes[2].set_xticks(range(N), [str(i + 1) for i in range(N)], fontsize=7)
    axes[2].set_yticks(range(N), [label(i) for i in range(N)], fontsize=7)
    axes[2].set_title("sd over time of each row-to-row distance (log10 cm);\nred: the kinect_v1 bones",
                      fontsize=10)
    fig.colorbar(im, ax=axes[2], fraction=0.046)
    fig.suptitle(f"REAL data: MSR Action3D, {rec.name.stem}_skeleton3D.txt frame 0, rows drawn with the "
                 "inferred bones (red right, blue left); sd over "
                 f"{len(stats.per_file_rel)} recordings", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"\nwrote {path}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", nargs="?", default=str(DEFAULT_DIR), help="folder of *_skeleton3D.txt files")
    ap.add_argument("--figure", default=str(DEFAULT_FIGURE), help="PNG to write ('' for none)")
    args = ap.parse_args(argv)
    recs = load(Path(args.src))
    frames = sum(len(r.xyz) for r in recs)
    print(f"# MSR Action3D joint order (REAL data): {len(recs)} recordings, {frames} frames with a skeleton")
    stats = distance_stats(recs)
    report_units(recs)
    report_bones(stats)
    report_torso(recs)
    report_left_right(recs)
    report_up(recs)
    report_alternatives(stats)
    report_confidence(recs)
    if args.figure:
        draw(recs, stats, Path(args.figure))
    return 0


if __name__ == "__main__":
    sys.exit(main())
