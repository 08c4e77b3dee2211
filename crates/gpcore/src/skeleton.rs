//! A joint set as indices: the bone tree, the joints that define the body frame, and the
//! traversal orders the normalisation needs. Built once and validated, so the per-frame code
//! can index without checks failing on user input.

use crate::CoreError;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skeleton {
    parents: Vec<Option<usize>>,
    root: usize,
    hip_left: usize,
    hip_right: usize,
    spine_top: usize,
    shoulders: Option<(usize, usize)>,
    bones: Vec<(usize, usize)>,
    order: Vec<usize>,
}

impl Skeleton {
    /// A skeleton from parent indices (`-1` for the root) and the special joints.
    ///
    /// `shoulders` is the (left, right) pair tried for the body frame when the hips cannot
    /// give a direction (the reference's mirrored children of `spine_top`), or None.
    pub fn new(
        parents: &[i64],
        root: usize,
        hips: (usize, usize),
        spine_top: usize,
        shoulders: Option<(usize, usize)>,
    ) -> Result<Self, CoreError> {
        let n = parents.len();
        if n == 0 {
            return Err(CoreError::InvalidSkeleton { what: "no joints" });
        }
        let mut par = Vec::with_capacity(n);
        for &p in parents {
            par.push(match p {
                -1 => None,
                p if p >= 0 && (p as usize) < n => Some(p as usize),
                _ => return Err(CoreError::InvalidSkeleton { what: "parent index out of range" }),
            });
        }
        let (hl, hr) = hips;
        let special = [Some(root), Some(hl), Some(hr), Some(spine_top), shoulders.map(|s| s.0), shoulders.map(|s| s.1)];
        if special.iter().flatten().any(|&j| j >= n) {
            return Err(CoreError::InvalidSkeleton { what: "root, hip, spine-top or shoulder index out of range" });
        }
        if par[root].is_some() || par.iter().filter(|p| p.is_none()).count() != 1 {
            return Err(CoreError::InvalidSkeleton { what: "exactly the root must have no parent" });
        }
        for j in 0..n {
            let (mut k, mut steps) = (j, 0);
            while let Some(p) = par[k] {
                k = p;
                steps += 1;
                if steps > n {
                    return Err(CoreError::InvalidSkeleton { what: "parent links form a cycle" });
                }
            }
        }
        let bones = (0..n).filter_map(|c| par[c].map(|p| (p, c))).collect();
        // Depth first from the root, children in index order: the reference's topological order.
        let mut order = Vec::with_capacity(n);
        let mut stack = vec![root];
        while let Some(j) = stack.pop() {
            order.push(j);
            stack.extend((0..n).rev().filter(|&c| par[c] == Some(j)));
        }
        Ok(Self { parents: par, root, hip_left: hl, hip_right: hr, spine_top, shoulders, bones, order })
    }

    /// The Kinect v1 (SDK 1.x) 20-joint skeleton, as `kinect_recon.skeletons.KINECT_V1`.
    pub fn kinect_v1() -> Self {
        const PARENTS: [i64; 20] = [-1, 0, 1, 2, 2, 4, 5, 6, 2, 8, 9, 10, 0, 12, 13, 14, 0, 16, 17, 18];
        // Indices are constant and valid, so this cannot fail; fall back to a bare chain anyway
        // rather than panic.
        Self::new(&PARENTS, 0, (12, 16), 2, Some((4, 8))).unwrap_or_else(|_| Self::chain(20))
    }

    fn chain(n: usize) -> Self {
        let parents: Vec<Option<usize>> = (0..n).map(|j| j.checked_sub(1)).collect();
        let bones = (1..n).map(|c| (c - 1, c)).collect();
        Self { parents, root: 0, hip_left: 0, hip_right: 0, spine_top: 0, shoulders: None, bones, order: (0..n).collect() }
    }

    pub fn n_joints(&self) -> usize {
        self.parents.len()
    }

    pub fn parent(&self, j: usize) -> Option<usize> {
        self.parents[j]
    }

    pub fn root(&self) -> usize {
        self.root
    }

    pub fn hips(&self) -> (usize, usize) {
        (self.hip_left, self.hip_right)
    }

    pub fn spine_top(&self) -> usize {
        self.spine_top
    }

    pub fn shoulders(&self) -> Option<(usize, usize)> {
        self.shoulders
    }

    /// (parent, child) pairs in child order.
    pub fn bones(&self) -> &[(usize, usize)] {
        &self.bones
    }

    /// Every parent before its children, root first.
    pub fn topological_order(&self) -> &[usize] {
        &self.order
    }

    /// The joints sharing a bone with `j`: parent first, then children in index order.
    pub fn neighbours(&self, j: usize) -> Vec<usize> {
        self.parents[j].into_iter().chain((0..self.n_joints()).filter(|&c| self.parents[c] == Some(j))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinect_v1_structure() {
        let s = Skeleton::kinect_v1();
        assert_eq!(s.n_joints(), 20);
        assert_eq!(s.bones().len(), 19);
        assert_eq!(s.neighbours(2), vec![1, 3, 4, 8]);
        assert_eq!(s.neighbours(0), vec![1, 12, 16]);
        let order = s.topological_order();
        assert_eq!(order[0], 0);
        let pos: Vec<usize> = (0..20).map(|j| order.iter().position(|&o| o == j).unwrap()).collect();
        for &(p, c) in s.bones() {
            assert!(pos[p] < pos[c]);
        }
    }

    #[test]
    fn rejects_bad_trees() {
        assert!(Skeleton::new(&[], 0, (0, 0), 0, None).is_err());
        assert!(Skeleton::new(&[-1, 5], 0, (0, 1), 0, None).is_err());
        assert!(Skeleton::new(&[-1, -1], 0, (0, 1), 0, None).is_err());
        assert!(Skeleton::new(&[1, 0, -1], 2, (0, 1), 0, None).is_err());
        assert!(Skeleton::new(&[-1, 0], 0, (0, 7), 0, None).is_err());
        assert!(Skeleton::new(&[-1, 0], 1, (0, 1), 0, None).is_err());
        assert!(Skeleton::new(&[-1, 0, 0], 0, (1, 2), 0, Some((1, 2))).is_ok());
    }
}
