//! A small static 3-d k-d tree for exact k-nearest-neighbour queries, as statistical outlier
//! removal needs (PCL and PDAL use a k-d tree, FLANN and nanoflann, for the same query).
//!
//! Implicit layout: the points' indices are permuted so that each subrange's middle element
//! splits it on one axis (cycling x, y, z). Deterministic: no randomness in build or query.

/// A k-d tree over a borrowed point set.
#[derive(Debug)]
pub struct KdTree<'a> {
    points: &'a [[f64; 3]],
    order: Vec<u32>,
}

impl<'a> KdTree<'a> {
    /// Builds the tree over `points`.
    pub fn build(points: &'a [[f64; 3]]) -> Self {
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        build_range(points, &mut order, 0);
        Self { points, order }
    }

    /// Distances from `query` to its `k` nearest points other than index `skip`, ascending.
    pub fn nearest(&self, query: [f64; 3], k: usize, skip: Option<u32>) -> Vec<f64> {
        let mut best: Vec<(f64, u32)> = Vec::with_capacity(k + 1);
        self.search(&self.order, 0, query, k, skip, &mut best);
        best.iter().map(|(d2, _)| d2.sqrt()).collect()
    }

    fn search(
        &self,
        range: &[u32],
        depth: usize,
        q: [f64; 3],
        k: usize,
        skip: Option<u32>,
        best: &mut Vec<(f64, u32)>,
    ) {
        if range.is_empty() || k == 0 {
            return;
        }
        let mid = range.len() / 2;
        let idx = range[mid];
        let p = self.points[idx as usize];
        if Some(idx) != skip {
            let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
            if best.len() < k || d2 < best[best.len() - 1].0 {
                let at = best.partition_point(|&(b, j)| (b, j) < (d2, idx));
                best.insert(at, (d2, idx));
                best.truncate(k);
            }
        }
        let axis = depth % 3;
        let diff = q[axis] - p[axis];
        let (near, far) = if diff < 0.0 {
            (&range[..mid], &range[mid + 1..])
        } else {
            (&range[mid + 1..], &range[..mid])
        };
        self.search(near, depth + 1, q, k, skip, best);
        if best.len() < k || diff * diff < best[best.len() - 1].0 {
            self.search(far, depth + 1, q, k, skip, best);
        }
    }
}

fn build_range(points: &[[f64; 3]], range: &mut [u32], depth: usize) {
    if range.len() <= 1 {
        return;
    }
    let axis = depth % 3;
    let mid = range.len() / 2;
    range.select_nth_unstable_by(mid, |&a, &b| {
        points[a as usize][axis]
            .total_cmp(&points[b as usize][axis])
            .then(a.cmp(&b))
    });
    let (left, right) = range.split_at_mut(mid);
    build_range(points, left, depth + 1);
    build_range(points, &mut right[1..], depth + 1);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng, rngs::StdRng};

    #[test]
    fn matches_brute_force() {
        let mut rng = StdRng::seed_from_u64(0);
        for n in [1, 2, 9, 100, 1000] {
            let pts: Vec<[f64; 3]> = (0..n)
                .map(|_| [rng.random(), rng.random(), 0.1 * rng.random::<f64>()])
                .collect();
            let tree = KdTree::build(&pts);
            for (i, &q) in pts.iter().enumerate().take(50) {
                let got = tree.nearest(q, 8, Some(i as u32));
                let mut all: Vec<f64> = pts
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != i)
                    .map(|(_, p)| {
                        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
                            .sqrt()
                    })
                    .collect();
                all.sort_by(f64::total_cmp);
                all.truncate(8);
                assert_eq!(got.len(), all.len());
                for (a, b) in got.iter().zip(&all) {
                    assert!((a - b).abs() < 1e-12);
                }
            }
        }
    }
}
