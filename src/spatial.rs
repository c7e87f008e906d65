//! Neighbourhood queries shared by perception and estimation.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rustc_hash::FxHashMap;

/// Single-linkage (Euclidean) clusters: points closer than `tolerance_m` share a label.
/// Labels run from 0 in order of each cluster's first point; returns them and the count,
/// `None` when no kd-tree can be built over `points`.
pub fn euclidean_labels(points: &[[f32; 3]], tolerance_m: f64) -> Option<(Vec<u32>, usize)> {
    if points.is_empty() {
        return Some((Vec::new(), 0));
    }
    let tree = ImmutableKdTree::<f32, 3>::new_from_slice(points).ok()?;
    let tol2 = (tolerance_m * tolerance_m) as f32;
    Some(flood_labels(points.len(), |q, near| {
        let hits = tree
            .query(&points[q])
            .within::<SquaredEuclidean<f32>>(tol2)
            .unsorted()
            .execute();
        near.extend(hits.iter().map(|h| h.item as usize));
    }))
}

/// Connected components by flood fill over `n` nodes, where `neighbours(i, out)` appends
/// the nodes joined to `i`: a label per node, from 0 in order of each component's first
/// node, and the count.
pub fn flood_labels(n: usize, mut neighbours: impl FnMut(usize, &mut Vec<usize>)) -> (Vec<u32>, usize) {
    let mut label = vec![u32::MAX; n];
    let mut next = 0u32;
    let (mut stack, mut near) = (Vec::new(), Vec::new());
    for seed in 0..n {
        if label[seed] != u32::MAX {
            continue;
        }
        label[seed] = next;
        stack.push(seed);
        while let Some(q) = stack.pop() {
            near.clear();
            neighbours(q, &mut near);
            for &j in &near {
                if label[j] == u32::MAX {
                    label[j] = next;
                    stack.push(j);
                }
            }
        }
        next += 1;
    }
    (label, next as usize)
}

/// The `k` nearest neighbours of every point within `radius_m` (itself excluded), nearest
/// first, as (index, distance). A hashed voxel grid of cell `radius_m` answers it exactly:
/// every neighbour lies in the 27 cells around a point's own, gathered once per cell.
pub fn radius_knn(points: &[[f32; 3]], k: usize, radius_m: f64) -> Vec<Vec<(u32, f32)>> {
    let cell = radius_m as f32;
    let key = |p: &[f32; 3]| -> [i32; 3] { [0, 1, 2].map(|a| (p[a] / cell).floor() as i32) };
    let mut grid: FxHashMap<u64, ([i32; 3], Vec<u32>)> = FxHashMap::default();
    for (i, p) in points.iter().enumerate() {
        if p.iter().all(|v| v.is_finite()) {
            let c = key(p);
            grid.entry(pack(c)).or_insert_with(|| (c, Vec::new())).1.push(i as u32);
        }
    }
    let r2 = cell * cell;
    // Ties go to the lower index, so the graph does not depend on hash order.
    let order = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let mut out = vec![Vec::new(); points.len()];
    let (mut candidates, mut near): (Vec<u32>, Vec<(f32, u32)>) = (Vec::new(), Vec::new());
    for (c, members) in grid.values() {
        candidates.clear();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some((_, m)) = grid.get(&pack([c[0] + dx, c[1] + dy, c[2] + dz])) {
                        candidates.extend_from_slice(m);
                    }
                }
            }
        }
        for &i in members {
            let p = &points[i as usize];
            near.clear();
            for &j in &candidates {
                let d2 = dist2(p, &points[j as usize]);
                if j != i && d2 <= r2 {
                    near.push((d2, j));
                }
            }
            if near.len() > k {
                near.select_nth_unstable_by(k, order);
                near.truncate(k);
            }
            near.sort_unstable_by(order);
            out[i as usize] = near.iter().map(|&(d2, j)| (j, d2.sqrt())).collect();
        }
    }
    out
}

/// Squared distance between two points.
pub fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// One word per grid cell (21 bits an axis: ±10 km at 1 cm), hashed as one.
fn pack(c: [i32; 3]) -> u64 {
    c.iter().fold(0u64, |acc, &v| (acc << 21) | (v as u64 & 0x1f_ffff))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radius_knn_matches_brute_force() {
        // A seeded scatter dense enough that many points have more than k neighbours.
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) as f32 / (1u64 << 31) as f32) * 0.2
        };
        let pts: Vec<[f32; 3]> = (0..600).map(|_| [next(), next(), next() * 0.1]).collect();
        let (k, r) = (8, 0.025);
        let got = radius_knn(&pts, k, r);
        for (i, p) in pts.iter().enumerate() {
            let mut want: Vec<(f32, u32)> = pts
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(j, q)| (dist2(p, q), j as u32))
                .filter(|&(d2, _)| d2 <= (r * r) as f32)
                .collect();
            want.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            want.truncate(k);
            let got_idx: Vec<u32> = got[i].iter().map(|n| n.0).collect();
            let want_idx: Vec<u32> = want.iter().map(|n| n.1).collect();
            assert_eq!(got_idx, want_idx, "point {i}");
        }
        assert!(
            got.iter().any(|n| n.len() == k),
            "the scatter must be dense enough to cap at k"
        );
        assert!(
            got.iter().any(|n| n.len() < k),
            "and sparse enough somewhere to fall short of k"
        );
    }

    #[test]
    fn chains_of_close_points_form_one_cluster_and_far_points_another() {
        // 0 - 1 - 2 are 4 cm apart in a chain (0 and 2 are 8 cm apart); 3 is far away.
        let pts = [[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.08, 0.0, 0.0], [1.0, 0.0, 0.0]];
        assert_eq!(euclidean_labels(&pts, 0.05), Some((vec![0, 0, 0, 1], 2)));
        assert_eq!(euclidean_labels(&pts, 0.03), Some((vec![0, 1, 2, 3], 4)));
        assert_eq!(euclidean_labels(&[], 0.05), Some((Vec::new(), 0)));
    }
}
