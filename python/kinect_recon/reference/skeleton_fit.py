"""NumPy reference of the constant-bone skeleton fit (the Rust core's ``skeleton_fit.rs``).

Plain loops over joints, one 3-vector at a time, in the core's order, so the two agree to
rounding (``tests/test_skeleton_fit.py``). See :mod:`kinect_recon.skeleton_fit` for the method;
in short:

- rest skeleton: each joint's child offsets in its own rest frame (every rotation the identity);
  a joint with several children is a rigid cluster whose offsets are the component-wise medians
  of the child offsets in the cluster's data frame (:func:`frame`); a joint with one child gets
  the median bone length along the median direction of the bone in the root's data frame;
- per frame: world rotations warm-started at the previous frame's; a follow-the-leader pass,
  then ``sweeps`` exact block-coordinate-descent sweeps of the squared position error (root
  translation, then each joint's rotation with its subtrees moving rigidly: the minimal
  rotation for one child, Horn's quaternion for a cluster);
- knee limit (``set_knee_limit``): a knee's shin aim kept within ``margin`` ahead of the thigh
  line (the nearest direction on the cap ``d . g <= sin(margin)``, ``g = (x perp u) x u``, ``u``
  the thigh, ``x`` the root cluster's left-to-right axis).
"""

from __future__ import annotations

import numpy as np

from ..skeletons import Skeleton

TINY = 1e-12
PROXIMAL = 1e-4   # weight, relative to a cluster's targets, of staying at its current rotation


def frame(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Rows x, y, z: y along ``a``, x along the part of ``b`` orthogonal to it, z = x cross y."""
    la = np.sqrt(a @ a)
    if la <= TINY:
        return None
    y = a / la
    bo = b - (b @ y) * y
    lb = np.sqrt(bo @ bo)
    if lb <= TINY:
        return None
    x = bo / lb
    return np.array([x, y, np.cross(x, y)])


def min_rotation(u: np.ndarray, v: np.ndarray) -> np.ndarray | None:
    """The smallest rotation turning the direction of ``u`` into that of ``v``."""
    lu, lv = np.sqrt(u @ u), np.sqrt(v @ v)
    if lu <= TINY or lv <= TINY:
        return None
    a, b = u / lu, v / lv
    c = a @ b
    k = np.cross(a, b)
    if c < -1.0 + 1e-12:
        e = np.eye(3)[int(np.argmin(np.abs(a)))]
        ax = np.cross(a, e)
        ax = ax / np.sqrt(ax @ ax)
        return quat_to_matrix(np.array([0.0, *ax]))
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + kx + (kx @ kx) / (1.0 + c)


def horn_matrix(s: np.ndarray) -> np.ndarray:
    (sxx, sxy, sxz), (syx, syy, syz), (szx, szy, szz) = s
    return np.array([
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of unit quaternions ``(..., 4)`` ``(w, x, y, z)`` -> ``(..., 3, 3)``."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)``, ``w >= 0``, of a rotation matrix (Shepperd)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = np.sqrt(tr + 1.0) * 2.0
        qs = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        qs = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        qs = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        qs = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(qs)
    q /= np.sqrt(q @ q)
    return -q if q[0] < 0.0 else q


def _cluster_axes(kids: list[int], off) -> tuple[np.ndarray, np.ndarray]:
    a = off(kids[0])
    b = off(kids[-1]) - off(kids[1]) if len(kids) >= 3 else off(kids[1])
    return a, b


class SkeletonFit:
    """Reference of ``_gpcore.RustSkeletonFit``: ``step`` -> (fitted (J, 3), quats (J, 4))."""

    def __init__(self, skeleton: Skeleton, calib_frames: int = 30, sweeps: int = 4) -> None:
        if calib_frames < 1:
            raise ValueError("calib_frames must be at least 1")
        self.skeleton = skeleton
        self.calib_frames, self.sweeps = int(calib_frames), int(sweeps)
        self.refine_frames = self.calib_frames
        n = skeleton.n_joints
        self.order = list(skeleton.topological_order)
        self.kids = [list(c) for c in skeleton.children]
        self.subtree: list[list[int]] = [[] for _ in range(n)]
        for j in range(n):
            k = j
            while k != -1:
                self.subtree[k].append(j)
                k = skeleton.parents[k]
        self.subtree = [sorted(s, key=self.order.index) for s in self.subtree]
        self.weights = np.ones(n)
        self.knees: set[int] = set()
        self.knee_sin = 0.0
        self.reset()

    def set_knee_limit(self, knees: list[int], margin: float) -> None:
        sk = self.skeleton
        if not (np.isfinite(margin) and 0.0 <= margin < np.pi / 2):
            raise ValueError("knee limit margin must be in [0, pi/2) radians")
        for k in knees:
            if not (0 <= k < sk.n_joints) or sk.parents[k] == -1 or len(self.kids[k]) != 1:
                raise ValueError("a knee must be a joint with a parent and one child")
        if knees and len(self.kids[sk.root]) < 3:
            raise ValueError("the knee limit needs a root with at least three children")
        self.knees = set(int(k) for k in knees)
        self.knee_sin = float(np.sin(margin))

    def _limit_knee(self, j: int, target: np.ndarray, fitted: np.ndarray) -> np.ndarray:
        thigh = fitted[j] - fitted[self.skeleton.parents[j]]
        x = self.rot[self.skeleton.root][:, 0]
        lt, lg = np.sqrt(thigh @ thigh), np.sqrt(target @ target)
        if lt <= TINY or lg <= TINY:
            return target
        u = thigh / lt
        nx = x - (x @ u) * u
        ln = np.sqrt(nx @ nx)
        if ln <= 1e-6:
            return target
        g = np.cross(nx / ln, u)
        d = target / lg
        sg = d @ g
        if sg <= self.knee_sin:
            return target
        rest = d - sg * g
        lr = np.sqrt(rest @ rest)
        c = np.sqrt(1.0 - self.knee_sin * self.knee_sin)
        on_cap = self.knee_sin * g + (c * u if lr <= TINY else (c / lr) * rest)
        return lg * on_cap

    def set_weights(self, weights: np.ndarray) -> None:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (self.skeleton.n_joints,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
            raise ValueError("weights must be finite, >= 0 and not all 0")
        self.weights = w.copy()

    def set_refine_frames(self, refine_frames: int) -> None:
        if refine_frames < self.calib_frames:
            raise ValueError("refine_frames must be at least calib_frames")
        self.refine_frames = int(refine_frames)
        if self.buf:
            self.reset()

    def reset(self) -> None:
        n = self.skeleton.n_joints
        self.rest = np.zeros((n, 3))
        self.calibrated = self.frozen = False
        self.buf: list[np.ndarray] = []
        self.rot = np.tile(np.eye(3), (n, 1, 1))
        self.has_prev = False

    def set_offsets(self, offsets: np.ndarray) -> None:
        self.rest = np.array(offsets, dtype=np.float64).reshape(self.skeleton.n_joints, 3)
        self.rest[self.skeleton.root] = 0.0
        self.calibrated = self.frozen = True
        self.has_prev = False

    def calibrate(self, frames: np.ndarray) -> None:
        frames = np.asarray(frames, dtype=np.float64)
        self.buf = list(frames[: self.refine_frames])
        self._estimate_rest()
        self.calibrated = self.frozen = True
        self.has_prev = False

    def _estimate_due(self, count: int) -> bool:
        q, r = divmod(count, self.calib_frames)
        pow2 = count & (count - 1) == 0
        return ((count <= self.calib_frames and pow2) or count in (self.calib_frames, self.refine_frames)
                or (r == 0 and q & (q - 1) == 0))

    def _estimate_rest(self) -> None:
        sk = self.skeleton
        X = np.array(self.buf)
        root = sk.root
        for j in range(sk.n_joints):
            kids = self.kids[j]
            for c in kids:
                if len(kids) >= 2:
                    local = []
                    for x in X:
                        fr = frame(*_cluster_axes(kids, lambda k: x[k] - x[j]))
                        fr = np.eye(3) if fr is None else fr
                        local.append([fr[axis] @ (x[c] - x[j]) for axis in range(3)])
                    self.rest[c] = np.median(np.array(local), axis=0)
                else:
                    length = np.median([np.sqrt((x[c] - x[j]) @ (x[c] - x[j])) for x in X])
                    dirs = []
                    for x in X:
                        fr = None
                        if len(self.kids[root]) >= 2:
                            fr = frame(*_cluster_axes(self.kids[root], lambda k: x[k] - x[root]))
                        fr = np.eye(3) if fr is None else fr
                        v = x[c] - x[j]
                        lv = np.sqrt(v @ v)
                        dirs.append([fr[axis] @ v / lv if lv > TINY else 0.0 for axis in range(3)])
                    u = np.median(np.array(dirs), axis=0)
                    lu = np.sqrt(u @ u)
                    self.rest[c] = length * (u / lu if lu > TINY else np.array([0.0, 1.0, 0.0]))
        self.rest[root] = 0.0

    def _solve(self, j: int, targets: list[tuple[np.ndarray, float]]) -> None:
        kids = self.kids[j]
        if len(kids) == 1:
            r = min_rotation(self.rot[j] @ self.rest[kids[0]], targets[0][0])
            if r is not None:
                self.rot[j] = r @ self.rot[j]
            return
        total = sum(t[1] for t in targets)
        if total <= 0.0:
            return
        s = np.zeros((3, 3))
        for c, (m, w) in zip(kids, targets):
            o = self.rest[c]
            s += w * np.outer(o, m) + PROXIMAL * total * np.outer(o, self.rot[j] @ o)
        nm = horn_matrix(s)
        if np.all(np.abs(nm) < TINY):
            return
        vals, vecs = np.linalg.eigh(nm)
        q = vecs[:, int(np.argmax(vals))]
        self.rot[j] = quat_to_matrix(q / np.sqrt(q @ q))

    def step(self, positions: np.ndarray, tracked: bool = True) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(positions, dtype=np.float64)
        sk = self.skeleton
        n = sk.n_joints
        if x.shape != (n, 3) or not np.all(np.isfinite(x)):
            raise ValueError(f"positions must be finite ({n}, 3)")
        if not self.frozen and (tracked or not self.buf):
            self.buf.append(x.copy())
            if self._estimate_due(len(self.buf)):
                self._estimate_rest()
            self.calibrated = len(self.buf) >= self.calib_frames
            self.frozen = len(self.buf) == self.refine_frames
        if not self.has_prev:
            self.rot = np.tile(np.eye(3), (n, 1, 1))
        fitted = np.zeros((n, 3))
        fitted[sk.root] = x[sk.root]
        for j in self.order:
            kids = self.kids[j]
            if not kids:
                continue
            targets = [(x[c] - fitted[j], 1.0) for c in kids]
            if j in self.knees:
                targets[0] = (self._limit_knee(j, targets[0][0], fitted), 1.0)
            self._solve(j, targets)
            for c in kids:
                fitted[c] = fitted[j] + self.rot[j] @ self.rest[c]
        for _ in range(self.sweeps):
            resid = x - fitted
            wsum = {c: float(self.weights[self.subtree[c]].sum()) for c in range(n)}
            mean = (self.weights[:, None] * resid).sum(axis=0) / wsum[sk.root]
            fitted += mean
            resid -= mean
            for j in self.order:
                kids = self.kids[j]
                if not kids:
                    continue
                targets = []
                for c in kids:
                    w, sub = wsum[c], self.subtree[c]
                    bone = fitted[c] - fitted[j]
                    s = (self.weights[sub, None] * resid[sub]).sum(axis=0)
                    targets.append((bone + s / w, w) if w > 0 else (bone, 0.0))
                if j in self.knees:
                    targets[0] = (self._limit_knee(j, targets[0][0], fitted), targets[0][1])
                self._solve(j, targets)
                for c in kids:
                    delta = fitted[j] + self.rot[j] @ self.rest[c] - fitted[c]
                    fitted[self.subtree[c]] += delta
                    resid[self.subtree[c]] -= delta
        out = np.zeros((n, 3))
        out[sk.root] = fitted[sk.root]
        for c in self.order[1:]:
            p = sk.parents[c]
            out[c] = out[p] + self.rot[p] @ self.rest[c]
        self.has_prev = True
        quats = np.zeros((n, 4))
        for j in range(n):
            p = sk.parents[j]
            if p == -1:
                quats[j] = matrix_to_quat(self.rot[j])
            elif self.kids[j]:
                quats[j] = matrix_to_quat(self.rot[p].T @ self.rot[j])
            else:
                quats[j] = [1.0, 0.0, 0.0, 0.0]
        return out, quats
