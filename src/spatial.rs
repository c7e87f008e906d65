//! Neighbourhood queries shared by perception and estimation.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// Single-linkage (Euclidean) clusters: points closer than `tolerance_m` share a label.
/// Labels run from 0 in order of each cluster's first point; returns them and the count,
/// `None` when no kd-tree can be built over `points`.
pub fn euclidean_labels(points: &[[f32; 3]], tolerance_m: f64) -> Option<(Vec<u32>, usize)> {
    if points.is_empty() {
        return Some((Vec::new(), 0));
    }
    let tree = ImmutableKdTree::<f32, 3>::new_from_slice(points).ok()?;
    let tol2 = (tolerance_m * tolerance_m) as f32;
    let mut label = vec![u32::MAX; points.len()];
    let mut next = 0u32;
    let mut stack = Vec::new();
    for seed in 0..points.len() {
        if label[seed] != u32::MAX {
            continue;
        }
        label[seed] = next;
        stack.push(seed);
        while let Some(q) = stack.pop() {
            let hits = tree
                .query(&points[q])
                .within::<SquaredEuclidean<f32>>(tol2)
                .unsorted()
                .execute();
            for h in hits {
                let j = h.item as usize;
                if label[j] == u32::MAX {
                    label[j] = next;
                    stack.push(j);
                }
            }
        }
        next += 1;
    }
    Some((label, next as usize))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chains_of_close_points_form_one_cluster_and_far_points_another() {
        // 0 - 1 - 2 are 4 cm apart in a chain (0 and 2 are 8 cm apart); 3 is far away.
        let pts = [[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.08, 0.0, 0.0], [1.0, 0.0, 0.0]];
        assert_eq!(euclidean_labels(&pts, 0.05), Some((vec![0, 0, 0, 1], 2)));
        assert_eq!(euclidean_labels(&pts, 0.03), Some((vec![0, 1, 2, 3], 4)));
        assert_eq!(euclidean_labels(&[], 0.05), Some((Vec::new(), 0)));
    }
}
