//! The paper's skeleton (Sec. III-B): k-means centroids of an arm's points, k chosen by
//! the elbow method, ordered from the base to the end effector.
//!
//! Each frame warm-starts from the previous frame's centroids, so a moving arm costs a
//! few Lloyd iterations a frame instead of a full elbow search.

use crate::config::SkeletonConfig;

type P = [f32; 3];

/// Lloyd iterations spent judging a candidate k.
const CANDIDATE_ITERATIONS: usize = 4;

/// Ordered skeleton points of one arm in one frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Skeleton {
    /// Centroids, base first (camera frame, metres).
    pub points: Vec<P>,
    /// Mean squared distance of the clustered points to their centroid, m².
    pub cost: f32,
}

/// One k-means solution with its per-cluster statistics.
#[derive(Debug, Clone)]
struct Fit {
    centroids: Vec<P>,
    cost: f64,
    sizes: Vec<u32>,
    sse: Vec<f64>,
    farthest: Vec<(f32, u32)>,
}

/// Stateful skeletoniser: keeps the last frame's centroids for the warm start.
#[derive(Debug, Clone)]
pub struct Skeletoniser {
    cfg: SkeletonConfig,
    previous: Vec<P>,
    points: Vec<P>,
    assign: Vec<u16>,
}

#[inline]
fn d2(a: &P, b: &P) -> f32 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

impl Skeletoniser {
    /// A skeletoniser with the given parameters.
    pub fn new(cfg: SkeletonConfig) -> Self {
        Self {
            cfg,
            previous: Vec::new(),
            points: Vec::new(),
            assign: Vec::new(),
        }
    }

    /// Forgets the warm start (call between unrelated sequences).
    pub fn reset(&mut self) {
        self.previous.clear();
    }

    /// Skeleton of `points` (non-finite ones are skipped). `base` orders the result:
    /// the centroid nearest to it comes first. Too few points give an empty skeleton
    /// and reset the warm start.
    pub fn skeletonise(&mut self, points: impl IntoIterator<Item = P>, base: Option<P>) -> Skeleton {
        self.points.clear();
        self.points
            .extend(points.into_iter().filter(|p| p.iter().all(|v| v.is_finite())));
        let n = self.points.len();
        if n < self.cfg.k_min.max(1) {
            self.previous.clear();
            return Skeleton::default();
        }
        if n > self.cfg.max_points {
            // Even stride subsampling: deterministic and spatially uniform on a scan.
            let m = self.cfg.max_points;
            for i in 0..m {
                self.points[i] = self.points[i * n / m];
            }
            self.points.truncate(m);
        }
        let n = self.points.len();
        let k_min = self.cfg.k_min;
        let k_max = self.cfg.k_max.min(n);
        let warm = (k_min..=k_max).contains(&self.previous.len());
        let start = if warm {
            std::mem::take(&mut self.previous)
        } else {
            self.maximin(k_min)
        };
        let full = self.cfg.max_iterations;
        let mut best = self.lloyd(start, full);
        let mut changed_k = false;
        // Candidates get a few iterations only: enough to judge the elbow, and the
        // warm start keeps refining whichever k wins over the following frames.
        let probe = CANDIDATE_ITERATIONS.min(full);
        while best.centroids.len() < k_max && best.cost > 1e-12 {
            let cand = self.lloyd(split(&best, &self.points), probe);
            if (best.cost - cand.cost) / best.cost >= self.cfg.elbow_gain {
                best = cand;
                changed_k = true;
            } else {
                break;
            }
        }
        if warm && !changed_k {
            while best.centroids.len() > k_min {
                let cand = self.lloyd(drop_smallest(&best), probe);
                if cand.cost <= 1e-12 || (cand.cost - best.cost) / cand.cost < self.cfg.elbow_gain {
                    best = cand;
                    changed_k = true;
                } else {
                    break;
                }
            }
        }
        if changed_k {
            best = self.lloyd(best.centroids, full);
        }
        self.previous = best.centroids.clone();
        Skeleton {
            points: order_from_base(&best.centroids, base),
            cost: (best.cost / n as f64) as f32,
        }
    }

    /// Farthest-point initialisation: deterministic and spreads along elongated shapes.
    fn maximin(&self, k: usize) -> Vec<P> {
        let pts = &self.points;
        let n = pts.len() as f32;
        let mean = pts
            .iter()
            .fold([0f32; 3], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n, a[2] + p[2] / n]);
        let from_mean: Vec<f32> = pts.iter().map(|p| d2(p, &mean)).collect();
        let first = pts[argmax(&from_mean)];
        let mut cents = vec![first];
        let mut nearest: Vec<f32> = pts.iter().map(|p| d2(p, &first)).collect();
        while cents.len() < k {
            let c = pts[argmax(&nearest)];
            for (d, p) in nearest.iter_mut().zip(pts) {
                *d = d.min(d2(p, &c));
            }
            cents.push(c);
        }
        cents
    }

    /// Lloyd iterations from `centroids` until assignments settle or `max_iterations`.
    fn lloyd(&mut self, mut centroids: Vec<P>, max_iterations: usize) -> Fit {
        let k = centroids.len();
        let pts = &self.points;
        self.assign.clear();
        self.assign.resize(pts.len(), u16::MAX);
        let mut sums = vec![[0f64; 3]; k];
        let mut sizes = vec![0u32; k];
        let mut sse = vec![0f64; k];
        let mut farthest = vec![(0f32, 0u32); k];
        // Hamerly's bounds: per point, an upper bound on the distance to its centroid and
        // a lower bound on the distance to any other (metres). Where they part by more
        // than f32 rounding could close, the assignment cannot change and the other
        // centroids are not scanned; elsewhere the scan below runs as plain Lloyd's would.
        let mut upper = vec![f64::INFINITY; pts.len()];
        let mut lower = vec![0f64; pts.len()];
        let mut moved = vec![0f64; k];
        for _ in 0..max_iterations {
            sums.iter_mut().for_each(|s| *s = [0.0; 3]);
            sizes.iter_mut().for_each(|s| *s = 0);
            sse.iter_mut().for_each(|s| *s = 0.0);
            farthest.iter_mut().for_each(|f| *f = (-1.0, 0));
            let mut changed = 0usize;
            for (i, p) in pts.iter().enumerate() {
                let held = usize::from(self.assign[i]);
                let mut kept = None;
                if held < k && upper[i] * BOUND_MARGIN < lower[i] {
                    let d = d2(p, &centroids[held]);
                    upper[i] = f64::from(d).sqrt();
                    if upper[i] * BOUND_MARGIN < lower[i] {
                        kept = Some((held, d));
                    }
                }
                let (bj, bd) = kept.unwrap_or_else(|| {
                    // The nearest (first of equals) and the distance to the next nearest.
                    let (mut bj, mut bd, mut next) = (0usize, f32::INFINITY, f32::INFINITY);
                    for (j, c) in centroids.iter().enumerate() {
                        let d = d2(p, c);
                        if d < bd {
                            next = bd;
                            bd = d;
                            bj = j;
                        } else if d < next {
                            next = d;
                        }
                    }
                    upper[i] = f64::from(bd).sqrt();
                    lower[i] = f64::from(next).sqrt();
                    (bj, bd)
                });
                if self.assign[i] != bj as u16 {
                    self.assign[i] = bj as u16;
                    changed += 1;
                }
                let s = &mut sums[bj];
                s[0] += f64::from(p[0]);
                s[1] += f64::from(p[1]);
                s[2] += f64::from(p[2]);
                sizes[bj] += 1;
                sse[bj] += f64::from(bd);
                if bd > farthest[bj].0 {
                    farthest[bj] = (bd, i as u32);
                }
            }
            // Noisy scans keep a few boundary points flipping for many iterations; a
            // settled fraction of 99.8 % moves the centroids by well under a millimetre.
            if changed * 500 <= pts.len() {
                break;
            }
            let before = centroids.clone();
            update_centroids(&mut centroids, &sums, &sizes, &mut farthest, pts);
            // Each bound moves by at most how far the centroids moved.
            for (m, (a, b)) in moved.iter_mut().zip(before.iter().zip(&centroids)) {
                *m = (0..3)
                    .map(|x| (f64::from(a[x]) - f64::from(b[x])).powi(2))
                    .sum::<f64>()
                    .sqrt();
            }
            let (first, most, second) = two_largest(&moved);
            for (i, &a) in self.assign.iter().enumerate() {
                let a = usize::from(a);
                upper[i] += moved[a];
                lower[i] -= if a == first { second } else { most };
            }
        }
        Fit {
            cost: sse.iter().sum(),
            centroids,
            sizes,
            sse,
            farthest,
        }
    }
}

/// Each centroid to the mean of its points; an empty cluster restarts at the worst-served
/// point (the farthest of the cluster with the farthest, which is then spent).
fn update_centroids(centroids: &mut [P], sums: &[[f64; 3]], sizes: &[u32], farthest: &mut [(f32, u32)], pts: &[P]) {
    let k = centroids.len();
    for j in 0..k {
        if sizes[j] > 0 {
            let n = f64::from(sizes[j]);
            centroids[j] = [
                (sums[j][0] / n) as f32,
                (sums[j][1] / n) as f32,
                (sums[j][2] / n) as f32,
            ];
        } else {
            let worst = (0..k)
                .max_by(|&a, &b| farthest[a].0.total_cmp(&farthest[b].0))
                .unwrap_or(0);
            centroids[j] = pts[farthest[worst].1 as usize];
            farthest[worst].0 = -1.0;
        }
    }
}

/// How far Hamerly's bounds must part before a point keeps its centroid unscanned: far
/// beyond the relative error of an f32 squared distance (a few 1e-7), so a point kept is
/// one a full scan would keep too.
const BOUND_MARGIN: f64 = 1.0 + 1e-4;

/// Index of the largest value (`usize::MAX` when none is above 0), the largest, and the
/// largest of the others (0 where there are none).
fn two_largest(values: &[f64]) -> (usize, f64, f64) {
    let (mut at, mut most, mut second) = (usize::MAX, 0f64, 0f64);
    for (i, &v) in values.iter().enumerate() {
        if v > most {
            (second, most, at) = (most, v, i);
        } else if v > second {
            second = v;
        }
    }
    (at, most, second)
}

fn argmax(values: &[f32]) -> usize {
    let mut best = (0usize, f32::NEG_INFINITY);
    for (i, &v) in values.iter().enumerate() {
        if v > best.1 {
            best = (i, v);
        }
    }
    best.0
}

/// k + 1 centroids: the worst cluster (largest SSE) gains one at its farthest point.
fn split(fit: &Fit, pts: &[P]) -> Vec<P> {
    let worst = (0..fit.sse.len())
        .max_by(|&a, &b| fit.sse[a].total_cmp(&fit.sse[b]))
        .unwrap_or(0);
    let mut c = fit.centroids.clone();
    c.push(pts[fit.farthest[worst].1 as usize]);
    c
}

/// k − 1 centroids: the smallest cluster is dropped.
fn drop_smallest(fit: &Fit) -> Vec<P> {
    let smallest = (0..fit.sizes.len()).min_by_key(|&j| fit.sizes[j]).unwrap_or(0);
    let mut c = fit.centroids.clone();
    c.remove(smallest);
    c
}

/// Orders centroids along their minimum spanning tree, by tree distance from the
/// centroid nearest `base` (or from one end of the tree's diameter without a hint).
pub fn order_from_base(cents: &[P], base: Option<P>) -> Vec<P> {
    let k = cents.len();
    if k <= 1 {
        return cents.to_vec();
    }
    // Prim's algorithm, O(k²) on the small dense graph.
    let mut parent = vec![usize::MAX; k];
    let mut best = vec![f32::INFINITY; k];
    let mut in_tree = vec![false; k];
    best[0] = 0.0;
    let mut adj = vec![Vec::new(); k];
    for _ in 0..k {
        let u = (0..k)
            .filter(|&i| !in_tree[i])
            .min_by(|&a, &b| best[a].total_cmp(&best[b]))
            .unwrap_or(0);
        in_tree[u] = true;
        if parent[u] != usize::MAX {
            let w = d2(&cents[u], &cents[parent[u]]).sqrt();
            adj[u].push((parent[u], w));
            adj[parent[u]].push((u, w));
        }
        for v in 0..k {
            let d = d2(&cents[u], &cents[v]);
            if !in_tree[v] && d < best[v] {
                best[v] = d;
                parent[v] = u;
            }
        }
    }
    let tree_dist = |root: usize| {
        let mut dist = vec![f32::INFINITY; k];
        dist[root] = 0.0;
        let mut stack = vec![root];
        while let Some(u) = stack.pop() {
            for &(v, w) in &adj[u] {
                if dist[v].is_infinite() {
                    dist[v] = dist[u] + w;
                    stack.push(v);
                }
            }
        }
        dist
    };
    let root = match base {
        Some(b) => (0..k)
            .min_by(|&i, &j| d2(&cents[i], &b).total_cmp(&d2(&cents[j], &b)))
            .unwrap_or(0),
        None => argmax(&tree_dist(argmax(&tree_dist(0)))),
    };
    let dist = tree_dist(root);
    let mut idx: Vec<usize> = (0..k).collect();
    idx.sort_by(|&a, &b| dist[a].total_cmp(&dist[b]));
    idx.into_iter().map(|i| cents[i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::rng::Draw;

    fn line(n: usize, len: f32) -> Vec<P> {
        (0..n).map(|i| [0.0, 0.0, 1.0 + len * i as f32 / n as f32]).collect()
    }

    #[test]
    fn elbow_picks_cluster_count_of_separated_blobs() {
        // Eight tight, well-separated blobs: the elbow must stop at eight.
        let mut pts = Vec::new();
        for b in 0..8 {
            for i in 0..100 {
                let t = i as f32 * 0.61803;
                pts.push([
                    b as f32 * 0.5 + 0.005 * t.sin(),
                    0.005 * (2.0 * t).cos(),
                    2.0 + 0.005 * t.cos(),
                ]);
            }
        }
        let mut s = Skeletoniser::new(Config::default().skeleton);
        let sk = s.skeletonise(pts, Some([-1.0, 0.0, 2.0]));
        assert_eq!(sk.points.len(), 8);
        // Ordered from the base hint outwards.
        for w in sk.points.windows(2) {
            assert!(w[0][0] < w[1][0], "{:?}", sk.points);
        }
    }

    #[test]
    fn skeleton_of_a_line_is_ordered_from_the_base_and_spans_it() {
        let mut s = Skeletoniser::new(Config::default().skeleton);
        let sk = s.skeletonise(line(2000, 1.0), Some([0.0, 0.0, 2.5]));
        assert!(sk.points.len() >= 5);
        for w in sk.points.windows(2) {
            assert!(w[0][2] > w[1][2], "not ordered from the hint: {:?}", sk.points);
        }
        assert!(sk.points[0][2] > 1.8 && sk.points.last().unwrap()[2] < 1.2);
    }

    #[test]
    fn warm_start_tracks_a_moving_shape() {
        let mut s = Skeletoniser::new(Config::default().skeleton);
        let first = s.skeletonise(line(2000, 1.0), None);
        let shifted: Vec<P> = line(2000, 1.0).into_iter().map(|p| [p[0] + 0.01, p[1], p[2]]).collect();
        let second = s.skeletonise(shifted, None);
        assert_eq!(first.points.len(), second.points.len());
    }

    /// Lloyd's iterations as `lloyd` ran them before Hamerly's bounds: every centroid
    /// scanned for every point (the update step, which the bounds do not touch, shared).
    fn plain_lloyd(pts: &[P], mut centroids: Vec<P>, max_iterations: usize) -> (Vec<P>, Vec<u16>, f64) {
        let k = centroids.len();
        let mut assign = vec![u16::MAX; pts.len()];
        let mut cost = 0.0;
        for _ in 0..max_iterations {
            let (mut sums, mut sizes, mut far) = (vec![[0f64; 3]; k], vec![0u32; k], vec![(-1f32, 0u32); k]);
            let mut changed = 0;
            cost = 0.0;
            for (i, p) in pts.iter().enumerate() {
                let (mut bj, mut bd) = (0usize, f32::INFINITY);
                for (j, c) in centroids.iter().enumerate() {
                    let d = d2(p, c);
                    if d < bd {
                        (bj, bd) = (j, d);
                    }
                }
                if assign[i] != bj as u16 {
                    assign[i] = bj as u16;
                    changed += 1;
                }
                (0..3).for_each(|a| sums[bj][a] += f64::from(p[a]));
                sizes[bj] += 1;
                cost += f64::from(bd);
                if bd > far[bj].0 {
                    far[bj] = (bd, i as u32);
                }
            }
            if changed * 500 <= pts.len() {
                break;
            }
            update_centroids(&mut centroids, &sums, &sizes, &mut far, pts);
        }
        (centroids, assign, cost)
    }

    #[test]
    fn bounded_lloyd_gives_what_a_full_scan_gives() {
        // Noisy bent tubes, on a 1 mm grid so that many distances tie exactly, from starts
        // that leave clusters empty (two centroids on one point) and from spread ones.
        let mut rng = crate::rng::stream(5, 0);
        let mut checked = 0;
        for trial in 0..12 {
            let n = 300 + 150 * trial;
            let pts: Vec<P> = (0..n)
                .map(|i| {
                    let t = i as f32 / n as f32;
                    let bend = if t < 0.5 { [t, 0.0] } else { [0.5, t - 0.5] };
                    let mut p = [bend[0], bend[1], 2.0];
                    for v in &mut p {
                        *v += 0.02 * (rng.uniform(-1.0, 1.0) as f32);
                        if trial % 2 == 0 {
                            *v = (*v * 1000.0).round() / 1000.0;
                        }
                    }
                    p
                })
                .collect();
            let k = 5 + trial % 10;
            let mut start: Vec<P> = (0..k).map(|j| pts[j * n / k]).collect();
            if trial % 3 == 0 {
                start[1] = start[0];
            }
            for iterations in [1, 4, 25] {
                let mut s = Skeletoniser::new(Config::default().skeleton);
                s.points = pts.clone();
                let fit = s.lloyd(start.clone(), iterations);
                let (centroids, assign, cost) = plain_lloyd(&pts, start.clone(), iterations);
                assert_eq!(fit.centroids, centroids, "trial {trial}, {iterations} iterations");
                assert_eq!(s.assign, assign, "trial {trial}, {iterations} iterations");
                assert!(
                    (fit.cost - cost).abs() <= 1e-9 * cost.max(1.0),
                    "{} against {cost}",
                    fit.cost
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 36);
    }

    #[test]
    fn too_few_or_non_finite_points_give_an_empty_skeleton() {
        let mut s = Skeletoniser::new(Config::default().skeleton);
        assert!(s.skeletonise(vec![[f32::NAN; 3]; 100], None).points.is_empty());
        assert!(s.skeletonise(vec![[0.0, 0.0, 1.0]; 3], None).points.is_empty());
    }
}
