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

/// Each point's nearest neighbours as (index, distance), nearest first, stored flat (one
/// allocation per frame rather than one per point).
#[derive(Debug, Clone, Default)]
pub struct KnnGraph {
    spans: Vec<[u32; 2]>,
    items: Vec<(u32, f32)>,
    /// The most neighbours a point was given room for.
    k: usize,
}

impl KnnGraph {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.spans.len()
    }

    /// The most neighbours a point can have: a point with fewer lists every point within
    /// the radius.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Whether the graph has no points.
    pub fn is_empty(&self) -> bool {
        self.spans.is_empty()
    }

    /// The neighbours of point `i`, nearest first (panics if `i` is not a point's index).
    pub fn of(&self, i: usize) -> &[(u32, f32)] {
        let [a, b] = self.spans[i];
        &self.items[a as usize..b as usize]
    }
}

/// The `k` nearest neighbours of every point within `radius_m` (itself excluded), nearest
/// first; a point that is not finite, or lies more than about 2²⁰ radii from the origin,
/// gets none. A voxel grid of cell `radius_m` answers it exactly: every neighbour lies in the
/// 27 cells around a point's own. Points are sorted by cell, so a column of three cells
/// stacked in z is one contiguous run, and a cell's candidates (its own points and the later
/// cells' runs) are gathered into one block that each of its points scans in one loop. Each
/// pair is measured once, from the earlier of its two cells, and offered to both points'
/// rows of the `k` best so far (no candidate list is collected and selected from afterwards).
pub fn radius_knn(points: &[[f32; 3]], k: usize, radius_m: f64) -> KnnGraph {
    let cell = radius_m as f32;
    let key = |p: &[f32; 3]| -> [i32; 3] { [0, 1, 2].map(|a| (p[a] / cell).floor() as i32) };
    // (cell, point), sorted: ties within a cell go by index, so nothing depends on input order.
    // A point outside the grid's range (or not finite) has no neighbours, as a lone point.
    let mut keyed: Vec<(u64, u32)> = points
        .iter()
        .enumerate()
        .filter(|(_, p)| p.iter().all(|v| v.is_finite()))
        .map(|(i, p)| (key(p), i as u32))
        .filter(|(c, _)| c.iter().all(|v| (-CELL_REACH..CELL_REACH).contains(v)))
        .map(|(c, i)| (pack(c), i))
        .collect();
    keyed.sort_unstable();
    // Coordinates in cell order, one array an axis.
    let [xs, ys, zs]: [Vec<f32>; 3] = [0, 1, 2].map(|a| keyed.iter().map(|&(_, i)| points[i as usize][a]).collect());
    // Occupied cells in key order, and where each one's points start.
    let (mut cells, mut starts) = (Vec::new(), Vec::new());
    for (n, &(c, _)) in keyed.iter().enumerate() {
        if cells.last() != Some(&c) {
            cells.push(c);
            starts.push(n);
        }
    }
    starts.push(keyed.len());
    let r2 = cell * cell;
    let n_pts = keyed.len();
    // No point has more than n - 1 neighbours: rows no longer than that, however large k.
    let k = k.min(n_pts.saturating_sub(1));
    // Input index of each point in cell order.
    let index: Vec<u32> = keyed.iter().map(|&(_, i)| i).collect();
    // Each point's k best so far (see `offer`), a row a point.
    let mut best = vec![u64::MAX; n_pts.saturating_mul(k)];
    let grid = Grid {
        cells: &cells,
        starts: &starts,
        xyz: [&xs, &ys, &zs],
    };
    // Each pair is offered to both its points' rows. Rows of the default length take a
    // fixed-size insertion without a branch a slot (`offer_fixed`), others `offer`'s loop.
    if k == FIXED_ROW {
        let (rows, _) = best.as_chunks_mut::<FIXED_ROW>();
        grid.pairs(r2, |m, j, d2| {
            offer_fixed(&mut rows[m], rank(d2, index[j]));
            offer_fixed(&mut rows[j], rank(d2, index[m]));
        });
    } else if k > 0 {
        grid.pairs(r2, |m, j, d2| {
            offer(&mut best[m * k..(m + 1) * k], rank(d2, index[j]));
            offer(&mut best[j * k..(j + 1) * k], rank(d2, index[m]));
        });
    }
    let mut graph = KnnGraph {
        spans: vec![[0, 0]; points.len()],
        items: Vec::with_capacity(best.len()),
        k,
    };
    for m in 0..n_pts {
        let from = graph.items.len() as u32;
        let row = &best[m * k..(m + 1) * k];
        graph.items.extend(
            row.iter()
                .take_while(|&&c| c != u64::MAX)
                .map(|&c| (c as u32, f32::from_bits((c >> 32) as u32).sqrt())),
        );
        graph.spans[index[m] as usize] = [from, graph.items.len() as u32];
    }
    graph
}

/// The row length given a fixed-size path in `radius_knn` (the walk's default neighbours).
const FIXED_ROW: usize = 8;

/// Points sorted by cell: the occupied cells in key order, where each one's points start
/// (one more entry than cells), and the points' coordinates in that order, an array an axis.
struct Grid<'a> {
    cells: &'a [u64],
    starts: &'a [usize],
    xyz: [&'a [f32]; 3],
}

impl Grid<'_> {
    /// Calls `pair(m, j, d²)` once for every pair of points (in cell order) no farther apart
    /// than `r2` squared, where the cell is the radius: each cell against itself and the
    /// 13 of its 26 neighbours that come after it in key order (distances are symmetric,
    /// bit for bit).
    fn pairs(&self, r2: f32, mut pair: impl FnMut(usize, usize, f32)) {
        let Grid { cells, starts, xyz } = *self;
        // Columns (x + 1, y + dy) and (x, y + 1) whole, and the cell above in its own column.
        let columns = [(1, -1, -1), (1, 0, -1), (1, 1, -1), (0, 1, -1), (0, 0, 1)];
        // Where each column's run starts and ends among the cells. Cells are visited in key
        // order and a column's bounds are the cell's key plus a fixed offset, so both only
        // move forward: a cursor walks them, a few steps a cell, where a binary search would
        // take a dozen unpredictable ones.
        let mut bounds = [(0usize, 0usize); 5];
        let mut block: Vec<u32> = Vec::new();
        let mut block_xyz: [Vec<f32>; 3] = Default::default();
        let (mut near, mut hits): (Vec<f32>, Vec<u32>) = (Vec::new(), Vec::new());
        for (c, &own) in cells.iter().enumerate() {
            let [x, y, z] = unpack(own);
            // The cell's own points, then the later cells' runs, gathered into one block.
            let (start, end) = (starts[c], starts[c + 1]);
            block.clear();
            block.extend(start as u32..end as u32);
            for ((dx, dy, dz), (lo, hi)) in columns.into_iter().zip(bounds.iter_mut()) {
                let (first, last) = (pack([x + dx, y + dy, z + dz]), pack([x + dx, y + dy, z + 1]));
                while *lo < cells.len() && cells[*lo] < first {
                    *lo += 1;
                }
                while *hi < cells.len() && cells[*hi] <= last {
                    *hi += 1;
                }
                block.extend(starts[*lo] as u32..starts[*hi] as u32);
            }
            for (axis, out) in xyz.into_iter().zip(block_xyz.iter_mut()) {
                out.clear();
                out.extend(block.iter().map(|&j| axis[j as usize]));
            }
            let [bx, by, bz] = &block_xyz;
            let [ox, oy, oz] = xyz.map(|axis| &axis[start..end]);
            for (i, ((&px, &py), &pz)) in ox.iter().zip(oy).zip(oz).enumerate() {
                let m = start + i;
                // The rest of its own cell, then the later cells: distances first, in a
                // loop that vectorises.
                let from = i + 1;
                near.clear();
                near.extend(
                    bx[from..]
                        .iter()
                        .zip(&by[from..])
                        .zip(&bz[from..])
                        .map(|((x, y), z)| sum_sq(px - x, py - y, pz - z)),
                );
                // The pairs within the radius, kept without a branch a pair (about half
                // are in, unpredictably).
                if hits.len() < near.len() {
                    hits.resize(near.len(), 0);
                }
                let mut n_hits = 0;
                for (at, &d2) in near.iter().enumerate() {
                    hits[n_hits] = at as u32;
                    n_hits += (d2 <= r2) as usize;
                }
                for &at in &hits[..n_hits] {
                    pair(m, block[from + at as usize] as usize, near[at as usize]);
                }
            }
        }
    }
}

/// A candidate neighbour as one word, distance² above the input index: a non-negative
/// float's bits order as the float does, so words order as (distance, index), and ties go
/// to the lower index, which keeps the graph independent of the grid. `u64::MAX` is an
/// empty slot, after every candidate: its upper word would be a negative NaN, and a
/// distance² is never negative.
fn rank(d2: f32, index: u32) -> u64 {
    ((d2.to_bits() as u64) << 32) | index as u64
}

/// Offers candidate `c` to a row of the `k` best so far, kept sorted: the `k` smallest of
/// a total order are one set whatever order the pairs arrive in.
#[inline(always)]
fn offer(row: &mut [u64], c: u64) {
    let Some(&last) = row.last() else { return };
    if c >= last {
        return;
    }
    let mut at = row.len() - 1;
    while at > 0 && c < row[at - 1] {
        row[at] = row[at - 1];
        at -= 1;
    }
    row[at] = c;
}

/// `offer` for a row of fixed length, without a branch a slot: each slot takes the one
/// before it, the candidate or itself, whichever the sorted row with `c` holds there.
#[inline(always)]
fn offer_fixed<const K: usize>(row: &mut [u64; K], c: u64) {
    if K == 0 || c >= row[K - 1] {
        return;
    }
    let old = *row;
    for i in (1..K).rev() {
        let kept = if c < old[i] { c } else { old[i] };
        row[i] = if c < old[i - 1] { old[i - 1] } else { kept };
    }
    row[0] = old[0].min(c);
}

/// Points as three coordinate columns, for nearest-point scans that vectorise: over a
/// component of an arm's cloud (about a thousand points) a scan costs less than building a
/// kd-tree, and an arm's stray specks ask only a few questions of each. Runs of `BLOCK`
/// points carry their bounding box, so a scan under a bound skips runs that cannot hold a
/// nearer point.
#[derive(Debug, Clone, Default)]
pub struct Columns {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// `[min, max]` corners of each run of `BLOCK` points.
    boxes: Vec<[[f32; 3]; 2]>,
}

/// Lanes of the scan's running minima: eight f32 fill one AVX register.
const LANES: usize = 8;
/// Points a box covers.
const BLOCK: usize = 4 * LANES;

impl Columns {
    /// The columns of `points`, in their order.
    pub fn new(points: impl IntoIterator<Item = [f32; 3]>) -> Self {
        let mut c = Self::default();
        for p in points {
            if c.x.len() % BLOCK == 0 {
                c.boxes.push([p, p]);
            }
            if let Some([lo, hi]) = c.boxes.last_mut() {
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
            c.x.push(p[0]);
            c.y.push(p[1]);
            c.z.push(p[2]);
        }
        c
    }

    /// The point nearest `p`: its squared distance (as `dist2` computes it) and index, the
    /// first of equals; `None` when there are no points or no distance is below infinity.
    pub fn nearest(&self, p: &[f32; 3]) -> Option<(f32, usize)> {
        self.nearest_below(p, f32::INFINITY)
    }

    /// As `nearest`, among the points whose squared distance is below `bound`.
    pub fn nearest_below(&self, p: &[f32; 3], bound: f32) -> Option<(f32, usize)> {
        let mut best: Option<(f32, usize)> = None;
        for (b, [lo, hi]) in self.boxes.iter().enumerate() {
            let limit = best.map_or(bound, |x| x.0);
            // Every point of the run is at least this far (in f32 too: rounding is
            // monotonic), and runs come in index order, so an equal one would not be first.
            let gap = |a: usize| {
                if p[a] < lo[a] {
                    lo[a] - p[a]
                } else if p[a] > hi[a] {
                    p[a] - hi[a]
                } else {
                    0.0
                }
            };
            if sum_sq(gap(0), gap(1), gap(2)) >= limit {
                continue;
            }
            let start = b * BLOCK;
            let end = (start + BLOCK).min(self.x.len());
            if let Some((v, k)) = self.scan(p, start, end)
                && v < limit
            {
                best = Some((v, k));
            }
        }
        best
    }

    /// The nearest of points `start..end`, first of equals.
    fn scan(&self, p: &[f32; 3], start: usize, end: usize) -> Option<(f32, usize)> {
        let d = |x: f32, y: f32, z: f32| sum_sq(x - p[0], y - p[1], z - p[2]);
        // A running minimum per lane, with the chunk that first reached it (a strict `<`),
        // so the first of equals is the least index among the lanes that hold the least value.
        let mut lanes = [f32::INFINITY; LANES];
        let mut at = [0u32; LANES];
        let (xs, ys, zs) = (
            self.x[start..end].chunks_exact(LANES),
            self.y[start..end].chunks_exact(LANES),
            self.z[start..end].chunks_exact(LANES),
        );
        let tail = xs.remainder().len();
        for (c, ((x, y), z)) in xs.zip(ys).zip(zs).enumerate() {
            for l in 0..LANES {
                let v = d(x[l], y[l], z[l]);
                if v < lanes[l] {
                    lanes[l] = v;
                    at[l] = c as u32;
                }
            }
        }
        let mut best: Option<(f32, usize)> = None;
        for l in 0..LANES {
            let k = start + at[l] as usize * LANES + l;
            if lanes[l] < f32::INFINITY && best.is_none_or(|(b, i)| lanes[l] < b || (lanes[l] == b && k < i)) {
                best = Some((lanes[l], k));
            }
        }
        for k in end - tail..end {
            let v = d(self.x[k], self.y[k], self.z[k]);
            if v < f32::INFINITY && best.is_none_or(|(b, _)| v < b) {
                best = Some((v, k));
            }
        }
        best
    }
}

/// Squared distance between two points.
pub fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    sum_sq(a[0] - b[0], a[1] - b[1], a[2] - b[2])
}

/// x² + y² + z², summed in that order: `dist2` and `radius_knn`'s per-axis loop share it,
/// so both give the same bits.
#[inline(always)]
fn sum_sq(x: f32, y: f32, z: f32) -> f32 {
    x.powi(2) + y.powi(2) + z.powi(2)
}

/// Bias that makes a cell coordinate non-negative, so packed keys sort as (x, y, z).
const CELL_BIAS: i64 = 1 << 20;
/// A point's cell lies in `-CELL_REACH..CELL_REACH` on every axis, so each neighbour cell
/// (±1 an axis) has a biased coordinate in `0..2²¹`: none wraps, and `pack` stays linear
/// and order-preserving, which the column cursors rely on (±26 km at the 2.5 cm edge the
/// walk uses).
const CELL_REACH: i32 = (1 << 20) - 1;

/// One word per grid cell (21 bits an axis), ordered as (x, y, z).
fn pack(c: [i32; 3]) -> u64 {
    c.iter().fold(0u64, |acc, &v| {
        (acc << 21) | ((v as i64 + CELL_BIAS) as u64 & 0x1f_ffff)
    })
}

/// The cell a packed key names.
fn unpack(w: u64) -> [i32; 3] {
    [42, 21, 0].map(|shift| ((w >> shift) & 0x1f_ffff) as i32 - CELL_BIAS as i32)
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
        // Centred on the origin, so cells on both sides of zero are searched.
        let mut pts: Vec<[f32; 3]> = (0..600)
            .map(|_| [next() - 0.1, next() - 0.1, next() * 0.1 - 0.01])
            .collect();
        // Duplicates tie on distance (the lower index goes first); a NaN point is nobody's.
        pts.extend_from_slice(&[pts[3], pts[3], pts[17], [f32::NAN, 0.0, 0.0]]);
        let r = 0.025;
        // k = usize::MAX asks for every point within the radius; rows stay n - 1 long over
        // the n finite points.
        for k in [1, 8, usize::MAX] {
            let got = radius_knn(&pts, k, r);
            assert_eq!(got.k(), k.min(pts.len() - 2));
            for (i, p) in pts.iter().enumerate() {
                let mut want: Vec<(f32, u32)> = pts
                    .iter()
                    .enumerate()
                    .filter(|&(j, q)| j != i && p.iter().chain(q).all(|v| v.is_finite()))
                    .map(|(j, q)| (dist2(p, q), j as u32))
                    .filter(|&(d2, _)| d2 <= (r * r) as f32)
                    .collect();
                want.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                want.truncate(k);
                let got_idx: Vec<u32> = got.of(i).iter().map(|n| n.0).collect();
                let want_idx: Vec<u32> = want.iter().map(|n| n.1).collect();
                assert_eq!(got_idx, want_idx, "k {k}, point {i}");
            }
        }
        let k = 8;
        let got = radius_knn(&pts, k, r);
        assert!(got.of(pts.len() - 1).is_empty(), "the NaN point has no neighbours");
        assert!(
            got.of(3).iter().take(2).all(|n| n.1 == 0.0),
            "its two copies are nearest"
        );
        assert!(radius_knn(&[], k, r).is_empty());
        assert!(
            (0..got.len()).any(|i| got.of(i).len() == k),
            "the scatter must be dense enough to cap at k"
        );
        assert!(
            (0..got.len()).any(|i| got.of(i).len() < k),
            "and sparse enough somewhere to fall short of k"
        );
    }

    #[test]
    fn a_column_scan_finds_what_a_kd_tree_finds() {
        use crate::rng::Draw;
        let mut rng = crate::rng::stream(11, 0);
        for n in [1usize, 7, 8, 9, 45, 64, 1000, 1001] {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|_| [0, 1, 2].map(|_| rng.uniform(-1.0, 1.0) as f32))
                .collect();
            let cols = Columns::new(pts.iter().copied());
            let tree = ImmutableKdTree::<f32, 3>::new_from_slice(&pts).expect("tree");
            for _ in 0..50 {
                let q = [0, 1, 2].map(|_| rng.uniform(-1.5, 1.5) as f32);
                let (d2, k) = cols.nearest(&q).expect("a point");
                let hit = tree.query(&q).nearest_one::<SquaredEuclidean<f32>>().execute();
                assert_eq!(d2, hit.distance, "n {n}");
                assert_eq!(d2, dist2(&q, &pts[k]), "n {n}");
                assert!(pts.iter().all(|p| dist2(&q, p) >= d2), "n {n}");
                // Under a bound: the same point where it is below, nothing where it is not.
                assert_eq!(cols.nearest_below(&q, d2 * 1.5 + 1e-6), Some((d2, k)), "n {n}");
                assert_eq!(cols.nearest_below(&q, d2), None, "n {n}");
            }
        }
        // Nothing from nothing.
        assert_eq!(Columns::default().nearest(&[0.0; 3]), None);
    }

    /// The first point strictly below `bound` nearest `q`, by a plain scan.
    fn first_nearest_below(pts: &[[f32; 3]], q: &[f32; 3], bound: f32) -> Option<(f32, usize)> {
        let mut best: Option<(f32, usize)> = None;
        for (k, p) in pts.iter().enumerate() {
            let d = dist2(q, p);
            if d < best.map_or(bound, |b| b.0) {
                best = Some((d, k));
            }
        }
        best
    }

    #[test]
    fn a_column_scan_under_a_bound_keeps_the_first_of_equals_where_its_boxes_prune() {
        use crate::rng::Draw;
        // Equals inside one run, across its lanes and chunks and its tail.
        let mut pts = vec![[9.0f32, 9.0, 9.0]; 20];
        for k in [17, 3, 12] {
            pts[k] = [1.0, 0.0, 0.0];
        }
        assert_eq!(
            Columns::new(pts.iter().copied()).nearest(&[2.0, 0.0, 0.0]),
            Some((1.0, 3))
        );
        // Equals in two runs: the first run's, whatever the second's box says.
        let mut far = vec![[5.0f32, 5.0, 5.0]; 2 * BLOCK];
        far[BLOCK + 1] = [1.0, 0.0, 0.0];
        far[3] = [1.0, 0.0, 0.0];
        assert_eq!(Columns::new(far).nearest(&[2.0, 0.0, 0.0]), Some((1.0, 3)));
        // Points on a coarse grid (many equals), sorted along x so that most runs' boxes
        // are far from a query and pruned, against a plain scan under random bounds.
        let mut rng = crate::rng::stream(12, 0);
        for n in [5usize, 31, 32, 33, 45, 200, 1001] {
            let mut pts: Vec<[f32; 3]> = (0..n)
                .map(|_| [0, 1, 2].map(|_| rng.int_in(0, 12) as f32 * 0.25))
                .collect();
            pts.sort_by(|a, b| a[0].total_cmp(&b[0]));
            let cols = Columns::new(pts.iter().copied());
            for _ in 0..200 {
                let q = [0, 1, 2].map(|_| rng.int_in(0, 12) as f32 * 0.25 + 0.125 * rng.int_in(0, 1) as f32);
                let bound = match rng.int_in(0, 2) {
                    0 => f32::INFINITY,
                    1 => dist2(&q, &pts[rng.int_in(0, n - 1)]),
                    _ => rng.uniform(0.0, 2.0) as f32,
                };
                assert_eq!(
                    cols.nearest_below(&q, bound),
                    first_nearest_below(&pts, &q, bound),
                    "n {n}"
                );
            }
        }
    }

    #[test]
    fn packed_cells_unpack_and_sort_as_x_y_z() {
        let cells = [[-3, 7, -1], [-3, 7, 0], [-3, 7, 1], [-3, 8, -5], [0, -9, 2], [4, 0, 0]];
        for c in cells {
            assert_eq!(unpack(pack(c)), c);
        }
        assert!(
            cells.windows(2).all(|w| pack(w[0]) < pack(w[1])),
            "keys keep (x, y, z) order"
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
