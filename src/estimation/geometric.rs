//! The geometric estimator: no training, nothing tied to the chain draw.
//!
//! Per frame, the arm's surface points are ordered by geodesic distance from the base
//! (a walk over a k-nearest-neighbour graph seeded at the support plane), binned into a
//! centre curve over arc length, and the curve's corners are found. Between corners, each
//! link's axis is fitted as a cylinder (principal direction, then a circle fit across it),
//! so joint centres come from where consecutive axes meet, the base from where the first
//! axis meets the support plane and the tip from how far the last link's points reach along
//! its axis, less what of its rounded end the camera can see.
//!
//! Across frames, a joint is a place on the arc where corners recur. The number of links
//! is chosen by Bayesian model selection over joint placements: each arc cell carries the
//! likelihood ratio of its corner record under "a joint here" against "no joint here",
//! both Beta-Binomials (a joint shows a corner in most frames it is seen in, a stretch of
//! straight link in few, and neither rate is known), and the marginal likelihood of `n - 1` joints sums over every placement that
//! keeps joints `min_joint_spacing_m` apart, under a uniform prior over placements. With
//! no evidence every ratio is 1 and the posterior stays uniform. Two more cues enter each
//! cell's ratio as mixtures: motion onsets (a joint that moved starts motion there) and a
//! bump in the mean per-frame bend (a joint that bends too little to show corners).

use std::collections::{BinaryHeap, HashMap, VecDeque};

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::config::GeometricConfig;
use crate::estimation::{ArmFrame, Estimate, Estimator, Hypothesis, JointEstimate, LinkEstimate, P, Plane};
use crate::stats::{median, median_deviation_sorted, quantile_sorted};

type V = Vector3<f64>;

/// Length sigma (m) for a link read only from arc positions, with no axis fits behind it.
const ARC_ONLY_SIGMA_M: f64 = 0.03;
/// Floor on a link's length sigma, metres.
const MIN_SIGMA_M: f64 = 0.001;
/// Points near the support plane closer than this belong to one contact, metres.
const CONTACT_GAP_M: f64 = 0.05;
/// Contacts of two frames closer than this are one place, metres.
const CONTACT_MERGE_M: f64 = 0.08;
/// A last link pointing away from the camera within this cosine of the line of sight shows
/// its far end only as a foreshortened rim at a grazing angle: no tip is read from it.
/// (Seed 7001, geometric, median total-length error: 11.1 / 10.9 / 11.5 / 11.2 mm at a
/// cut of 0.8 / 0.9 / 0.95 / 0.99.)
const TIP_END_ON: f64 = 0.9;
/// A frame reaches the arm's far end (and `tip_cut_m` applies) when its centre curve ends
/// within this of the 90th percentile of the ends seen so far, metres: a frame cut short
/// by occlusion or the field of view ends at no end cap.
const FAR_END_SLACK_M: f64 = 0.05;
/// Largest link radius a cylinder fit may return, metres.
const MAX_RADIUS_M: f64 = 0.25;
/// The hinge fit's still part must lie below this fraction of `onset_still_m`: a part
/// that drifts as a whole (a walk that ran differently) is no hinge. (Seed 7001, geometric:
/// 79.0 / 79.0 / 78.7 % at 0.5 / 0.7 / 1.0.)
const STILL_FLOOR: f64 = 0.7;

/// A joint centre located in one frame.
#[derive(Debug, Clone, Copy)]
struct Vertex {
    /// Arc length from the base, metres.
    s: f64,
    /// Centre, camera frame.
    pos: V,
    /// Bend between the two links, radians.
    bend: f64,
    /// Unit normal of the bend plane (the joint axis for axes across both links).
    axis: V,
}

/// What one frame showed.
#[derive(Debug, Clone)]
struct FrameFit {
    index: u32,
    /// Base: the first axis where it meets the support plane.
    base: Option<V>,
    /// Tip: the far end of the last link's axis.
    tip: Option<(f64, V)>,
    /// Located joints, base to tip.
    vertices: Vec<Vertex>,
}

/// One fitted link axis between two arc positions.
#[derive(Debug, Clone, Copy)]
struct Axis {
    point: V,
    dir: V,
    radius: Option<f64>,
}

/// The per-cell corner record across frames.
#[derive(Debug, Clone, Default)]
struct Cells {
    visible: Vec<u32>,
    corners: Vec<u32>,
    /// Frames whose motion began (proximal part still, distal part moving) in this cell.
    onsets: Vec<u32>,
    /// Sum of the per-frame bends (radians) of the centre-curve bins in this cell...
    bend_sum: Vec<f64>,
    /// ...and how many bins, over all frames, make it up.
    bend_bins: Vec<u32>,
}

/// Training-free chain estimator (see the module docs).
#[derive(Debug, Clone)]
pub struct GeometricEstimator {
    cfg: GeometricConfig,
    min_links: u32,
    max_links: u32,
    frames: u32,
    fits: Vec<FrameFit>,
    cells: Cells,
    /// Largest arc length seen, metres.
    arc_max: f64,
    /// Arc length of the tip per frame it was seen.
    tip_arcs: Vec<f64>,
    /// Arc length of the centre curve's end per frame.
    arc_ends: Vec<f64>,
    /// Where the arm met the support plane.
    contacts: Contacts,
    /// Centre curves of the last `motion_lag_frames` fitted frames, oldest first (frames
    /// that gave no fit are skipped, so the lag spans them too).
    recent: VecDeque<Vec<(f64, V)>>,
    /// Frames in which a motion onset was found.
    onset_frames: u32,
    /// The cells' Beta-Binomial evidence under each prior.
    evidence: Priors,
    /// Joint matches and link lengths over the kept fits, shared by successive estimates
    /// (in a cell because `estimate` reads the estimator; `fold` steps it on).
    link_cache: std::cell::RefCell<LinkCache>,
}

/// The Beta-Binomial evidence of a cell's counts under each configured prior.
#[derive(Debug, Clone)]
struct Priors {
    joint: BetaEvidence,
    none: BetaEvidence,
    spill: BetaEvidence,
    moving: BetaEvidence,
    still: BetaEvidence,
}

impl Priors {
    fn new(cfg: &GeometricConfig) -> Self {
        let w = cfg.evidence_weight;
        Self {
            joint: BetaEvidence::new(cfg.joint_corner_prior, w),
            none: BetaEvidence::new(cfg.false_corner_prior, w),
            spill: BetaEvidence::new(cfg.spill_corner_prior, w),
            moving: BetaEvidence::new(cfg.joint_onset_prior, w),
            still: BetaEvidence::new(cfg.false_onset_prior, w),
        }
    }

    /// Tables for counts up to `n`.
    fn reserve(&mut self, n: u32) {
        for e in [
            &mut self.joint,
            &mut self.none,
            &mut self.spill,
            &mut self.moving,
            &mut self.still,
        ] {
            e.reserve(n);
        }
    }
}

/// A place where the arm meets the support plane, accumulated over frames.
#[derive(Debug, Clone, Copy)]
struct Contact {
    centre: V,
    frames: u32,
}

/// Places on the support plane where the arm met it, with how many frames showed each:
/// the base is the one that stays, a tip dipping to the plane comes and goes.
#[derive(Debug, Clone, Default)]
pub(crate) struct Contacts(Vec<Contact>);

impl Contacts {
    /// The contact seen in the most frames: where the base stands.
    pub(crate) fn base(&self) -> Option<V> {
        self.0.iter().max_by_key(|c| c.frames).map(|c| c.centre)
    }

    /// Counts a frame's contacts, merging each with a known one within `CONTACT_MERGE_M`.
    pub(crate) fn note(&mut self, seen: &[V]) {
        for &c in seen {
            match self.0.iter_mut().find(|k| (k.centre - c).norm() <= CONTACT_MERGE_M) {
                Some(k) => {
                    k.frames += 1;
                    // Running mean: the base does not move, so its estimate settles.
                    k.centre += (c - k.centre) / k.frames as f64;
                }
                None => self.0.push(Contact { centre: c, frames: 1 }),
            }
        }
    }
}

impl GeometricEstimator {
    /// An estimator choosing among `link_counts[0]..=link_counts[1]` links.
    pub fn new(cfg: GeometricConfig, link_counts: [usize; 2]) -> Self {
        Self {
            min_links: link_counts[0].max(1) as u32,
            max_links: link_counts[1].max(link_counts[0]).max(1) as u32,
            frames: 0,
            fits: Vec::new(),
            cells: Cells::default(),
            arc_max: 0.0,
            tip_arcs: Vec::new(),
            arc_ends: Vec::new(),
            contacts: Contacts::default(),
            recent: VecDeque::new(),
            onset_frames: 0,
            evidence: Priors::new(&cfg),
            link_cache: Default::default(),
            cfg,
        }
    }

    fn cell_of(&self, s: f64) -> usize {
        (s / self.cfg.bin_m).floor().max(0.0) as usize
    }

    /// The arc length at the middle of cell `c` (where `cell_of` puts it).
    fn cell_arc(&self, c: usize) -> f64 {
        cell_centre(c, self.cfg.bin_m)
    }

    fn grow_cells(&mut self, n: usize) {
        if self.cells.visible.len() < n {
            self.cells.visible.resize(n, 0);
            self.cells.corners.resize(n, 0);
            self.cells.onsets.resize(n, 0);
            self.cells.bend_sum.resize(n, 0.0);
            self.cells.bend_bins.resize(n, 0);
        }
    }

    /// Log likelihood ratio of each cell: "a joint here" against "no joint here".
    ///
    /// Corners scatter around a joint (rounded bends, folds), so a cell that `overshadowed`
    /// names spill-over from a stronger cell's joint may not host one of its own.
    ///
    /// Also per cell: how much better its corners are explained as another joint's
    /// spill-over (`spill_corner_prior`) than as no joint at all, never below 0.
    fn cell_log_ratios(&self) -> (Vec<f64>, Vec<f64>) {
        let rate: Vec<f64> = self
            .cells
            .visible
            .iter()
            .zip(&self.cells.corners)
            .map(|(&v, &c)| if v > 0 { c as f64 / v as f64 } else { 0.0 })
            .collect();
        let reach = self.reach_cells();
        let moved = self.cfg.joint_moved_prior;
        let (ln_moved, ln_still) = (moved.ln(), (1.0 - moved).ln());
        let m = self.onset_frames;
        let e = &self.evidence;
        let bump = self.bend_contrast();
        let q = self.cfg.small_bend_share;
        let (ln_shows, ln_small) = ((1.0 - q).ln(), q.ln());
        let mut excess = Vec::with_capacity(rate.len());
        let ratios = self
            .cells
            .visible
            .iter()
            .zip(&self.cells.corners)
            .enumerate()
            .map(|(i, (&v, &c))| {
                let spill = self.overshadowed(&rate, i, reach);
                let c = c.min(v);
                // Beta(a, b) over the joint's corner rate, against the false-corner rate.
                let joint = e.joint.at(c, v);
                let none = e.none.at(c, v);
                excess.push((e.spill.at(c, v) - none).max(0.0));
                // A joint either shows corners or bends too little to (then its corners
                // are as rare as a straight link's, and the mean-bend bump tells it).
                let corner = if spill {
                    (joint - none).min(0.0)
                } else {
                    log_add(ln_shows + joint, ln_small + none + self.bend_log_ratio(bump[i])) - none
                };
                // Motion onsets: a joint that moved starts motion in a share of the frames
                // with an onset; one that never moved looks like no joint. So "a joint here"
                // is a mixture, and a cell without onsets costs a joint little.
                let o = self.cells.onsets[i].min(m);
                let moving = e.moving.at(o, m);
                let still = e.still.at(o, m);
                let motion = log_add(ln_moved + moving, ln_still + still) - still;
                corner + motion
            })
            .collect();
        (ratios, excess)
    }

    /// Whether cell `i` is spill-over: a cell within `reach` has a corner rate it falls
    /// below `spill_ratio` of, and the rate between the two never dips under `spill_dip`
    /// of cell `i`'s own (a dip parts two joints, a rounded bend's corners run on).
    fn overshadowed(&self, rate: &[f64], i: usize, reach: usize) -> bool {
        let (own, ratio) = (rate[i], self.cfg.spill_ratio);
        let floor = self.cfg.spill_dip * own;
        let side = |cells: &mut dyn Iterator<Item = usize>| {
            // Lowest rate strictly between cell i and the one looked at.
            let mut low = f64::INFINITY;
            for j in cells {
                if own < ratio * rate[j] {
                    return true;
                }
                low = low.min(rate[j]);
                // Past a dip, no cell further out overshadows this one.
                if low < floor {
                    return false;
                }
            }
            false
        };
        let hi = (i + reach).min(rate.len() - 1);
        side(&mut (i.saturating_sub(reach)..i).rev()) || side(&mut (i + 1..=hi))
    }

    /// Per cell, how far its mean per-frame bend rises over the stretches either side
    /// (degrees): the peak within `bend_peak_m` less the higher of the two sides' means
    /// over `bend_side_m`. NaN where the cell or either side was not seen often enough.
    fn bend_contrast(&self) -> Vec<f64> {
        let cells = &self.cells;
        let n = cells.visible.len();
        let min = self.cfg.bend_min_bins.max(1);
        let mean: Vec<f64> = cells
            .bend_sum
            .iter()
            .zip(&cells.bend_bins)
            .map(|(&s, &k)| if k >= min { s / k as f64 } else { f64::NAN })
            .collect();
        let to_cells = |m: f64| (m / self.cfg.bin_m).round() as usize;
        let (peak, near, far) = (
            to_cells(self.cfg.bend_peak_m),
            to_cells(self.cfg.bend_side_m[0]),
            to_cells(self.cfg.bend_side_m[1]),
        );
        // A side needs this many cells with a mean to count.
        const MIN_SIDE_CELLS: usize = 3;
        let side = |c: usize, up: bool| -> Option<f64> {
            let (mut sum, mut k) = (0.0, 0usize);
            for d in near..=far {
                let i = if up { c + d } else { c.checked_sub(d)? };
                if i >= n {
                    break;
                }
                if mean[i].is_finite() {
                    sum += mean[i];
                    k += 1;
                }
            }
            (k >= MIN_SIDE_CELLS).then(|| sum / k as f64)
        };
        (0..n)
            .map(|c| {
                let top = mean[c.saturating_sub(peak)..(c + peak + 1).min(n)]
                    .iter()
                    .copied()
                    .filter(|x| x.is_finite())
                    .fold(f64::NEG_INFINITY, f64::max);
                match (top.is_finite(), side(c, false), side(c, true)) {
                    (true, Some(a), Some(b)) => (top - a.max(b)).to_degrees(),
                    _ => f64::NAN,
                }
            })
            .collect()
    }

    /// Log-likelihood ratio of a mean-bend bump of `contrast` degrees under "a joint that
    /// bends too little for corners" against "no joint": 0 (no evidence) for NaN.
    fn bend_log_ratio(&self, contrast: f64) -> f64 {
        if contrast.is_nan() {
            return 0.0;
        }
        let ([a0, a1], [lo, hi]) = (self.cfg.bend_contrast_deg, self.cfg.bend_log_ratio);
        let t = ((contrast - a0) / (a1 - a0)).clamp(0.0, 1.0);
        lo + (hi - lo) * t
    }

    /// Log marginal likelihood per joint count 0..=k_max over placements in `cells`
    /// (sum over placements, spacing enforced), less the log number of placements; -inf
    /// for a count no placement fits.
    /// Two consecutive joints at cells p < c fewer than `reach_cells()` apart have
    /// `min(excess[p], excess[c])` taken off their score (`excess` as `cell_log_ratios`
    /// gives it, never below 0, which the shortcut where it is 0 relies on; empty for none).
    fn placement_evidence(&self, ratios: &[f64], excess: &[f64], k_max: usize) -> Vec<f64> {
        debug_assert!(excess.iter().all(|&e| e >= 0.0), "excess below 0: {excess:?}");
        let gap = self.gap_cells();
        let reach = self.reach_cells().max(gap);
        let m = ratios.len();
        // Joints keep `gap` cells from the base and from the tip too.
        let lo = gap.min(m);
        let hi = m.saturating_sub(gap);
        // f[c][k]: the sum over placements of k joints in cells < c; g[c][k]: those whose
        // last joint is at c. Sums and products are `add` and `times(x, c)` (x with a
        // joint at cell c); `near(x, p, c)` joins a last joint at p to one at c within the
        // reach, and is the identity wherever `plain(c)`; flat, row c at c·w.
        // `total` sums the terms of one reach window at once (in log space one logarithm a
        // window, where pairwise `add` would take one a term).
        #[allow(clippy::too_many_arguments)]
        fn run(
            m: usize,
            k_max: usize,
            (lo, hi, gap, reach): (usize, usize, usize, usize),
            (zero, one): (f64, f64),
            add: impl Fn(f64, f64) -> f64,
            total: impl Fn(&[f64]) -> f64,
            times: impl Fn(f64, usize) -> f64,
            near: impl Fn(f64, usize, usize) -> f64,
            plain: impl Fn(usize) -> bool,
        ) -> Vec<f64> {
            let w = k_max + 1;
            let mut f = vec![zero; (m + 1) * w];
            let mut g = vec![zero; m * w];
            let mut terms = Vec::with_capacity(reach + 1);
            for row in f.chunks_exact_mut(w) {
                row[0] = one;
            }
            for c in 0..m {
                for k in 1..=k_max {
                    let skip = f[c * w + k];
                    let take = if c >= lo && c < hi {
                        let before = if k == 1 {
                            one
                        } else if plain(c) {
                            // Every placement of k - 1 joints that ends `gap` cells before.
                            if c + 1 > gap {
                                f[(c + 1 - gap) * w + k - 1]
                            } else {
                                zero
                            }
                        } else {
                            // Predecessors beyond the reach, then those within it.
                            let first = (c + 1).saturating_sub(reach);
                            terms.clear();
                            terms.push(f[first * w + k - 1]);
                            if c >= gap {
                                terms.extend((first..=c - gap).map(|p| near(g[p * w + k - 1], p, c)));
                            }
                            total(&terms)
                        };
                        times(before, c)
                    } else {
                        zero
                    };
                    g[c * w + k] = take;
                    f[(c + 1) * w + k] = add(skip, take);
                }
            }
            f.split_off(m * w)
        }
        let shape = (lo, hi, gap, reach);
        let evidence = run(
            m,
            k_max,
            shape,
            (f64::NEG_INFINITY, 0.0),
            log_add,
            log_sum_exp,
            |x, c| x + ratios[c],
            |x, p, c| x - pair_penalty(excess, p, c),
            |c| excess.get(c).is_none_or(|&e| e == 0.0),
        );
        // The number of placements is a whole number, exact in f64 for these sizes (at most
        // C(m, 5) for m in the hundreds, far below 2⁵³).
        let count: Vec<f64> = run(
            m,
            k_max,
            shape,
            (0.0, 1.0),
            |a, b| a + b,
            // Unused: every cell is plain in the count.
            |xs| xs.iter().sum(),
            |x, _| x,
            |x, _, _| x,
            |_| true,
        )
        .into_iter()
        .map(f64::ln)
        .collect();
        // A count with no placement at all (the arc is too short for its joints) is ruled
        // out: -inf, where -inf less ln 0 would be NaN.
        evidence
            .iter()
            .zip(&count)
            .map(|(e, n)| if n.is_finite() { e - n } else { f64::NEG_INFINITY })
            .collect()
    }

    /// The most likely placement of every joint count `0..=k_max` (cell indices, base to
    /// tip; `None` where that many joints do not fit), with `excess` as in
    /// `placement_evidence`. One table serves every count: the best score of `j` joints
    /// in the first `c` cells does not depend on how many follow.
    fn best_placements(&self, ratios: &[f64], excess: &[f64], k_max: usize) -> Vec<Option<Vec<usize>>> {
        debug_assert!(excess.iter().all(|&e| e >= 0.0), "excess below 0: {excess:?}");
        const NONE: usize = usize::MAX;
        let gap = self.gap_cells();
        let reach = self.reach_cells().max(gap);
        let m = ratios.len();
        let (lo, hi) = (gap.min(m), m.saturating_sub(gap));
        // best[c][j]: best score of j joints in cells < c, with its last joint's cell;
        // last[c][j]: best score of j joints whose last is at c, with the one before.
        // Flat, row c at c·w.
        let w = k_max + 1;
        let mut best = vec![(f64::NEG_INFINITY, NONE); (m + 1) * w];
        let mut last = vec![(f64::NEG_INFINITY, NONE); m * w];
        for row in best.chunks_exact_mut(w) {
            row[0] = (0.0, NONE);
        }
        for c in 0..m {
            for j in 1..=k_max {
                let mut here = best[c * w + j];
                if c >= lo && c < hi {
                    // Predecessors beyond the reach, then those within it.
                    let first = (c + 1).saturating_sub(reach);
                    let (mut score, mut from) = if j == 1 { (0.0, NONE) } else { best[first * w + j - 1] };
                    if j > 1 && c >= gap {
                        for p in first..=c - gap {
                            let x = last[p * w + j - 1].0 - pair_penalty(excess, p, c);
                            if x > score {
                                (score, from) = (x, p);
                            }
                        }
                    }
                    let take = score + ratios[c];
                    last[c * w + j] = (take, from);
                    if take > here.0 {
                        here = (take, c);
                    }
                }
                best[(c + 1) * w + j] = here;
            }
        }
        (0..=k_max)
            .map(|k| {
                let (score, mut cell) = best[m * w + k];
                if !score.is_finite() {
                    return None;
                }
                let mut out = Vec::with_capacity(k);
                for j in (1..=k).rev() {
                    if cell == NONE {
                        return None;
                    }
                    out.push(cell);
                    cell = last[cell * w + j].1;
                }
                out.reverse();
                Some(out)
            })
            .collect()
    }

    /// Cells within which a corner can be spill-over from a joint nearby: the spill rule
    /// looks this far either side of a cell; the pair term takes joints fewer than this apart.
    fn reach_cells(&self) -> usize {
        (self.cfg.spill_reach * self.cfg.min_joint_spacing_m / self.cfg.bin_m).round() as usize + 1
    }

    /// Cells two joints (or a joint and the base or tip) must keep between them.
    fn gap_cells(&self) -> usize {
        (self.cfg.min_joint_spacing_m / self.cfg.bin_m).round().max(1.0) as usize
    }

    /// The chain under `n` links given joint cells `placement` and the tip's arc length.
    /// `links` carries what the hypotheses share: a joint cell's matches in the kept fits
    /// and a link's lengths between two ends, each worked out once however many counts
    /// place a joint there, and kept across frames while estimates go on using them.
    fn hypothesis(&self, n: u32, placement: Option<&[usize]>, tip_arc: f64, links: &mut LinkMemo<'_>) -> Hypothesis {
        let Some(cells) = placement else {
            // No placement fits: spread the arc evenly.
            let l = tip_arc / n as f64;
            return Hypothesis {
                link_count: n,
                links: vec![
                    LinkEstimate {
                        length_m: l,
                        sigma_m: ARC_ONLY_SIGMA_M.max(l),
                    };
                    n as usize
                ],
                joints: Vec::new(),
            };
        };
        let mut ends = Vec::with_capacity(cells.len() + 2);
        ends.push(End::Base);
        ends.extend(cells.iter().map(|&c| End::Joint(c)));
        ends.push(End::Tip);
        Hypothesis {
            link_count: n,
            links: ends.windows(2).map(|w| links.link(self, w[0], w[1], tip_arc)).collect(),
            joints: cells
                .iter()
                .enumerate()
                .filter_map(|(i, &c)| links.joint(self, c).map(|j| JointEstimate { joint: i as u32, ..j }))
                .collect(),
        }
    }

    fn fold(&mut self, fit: Option<(FrameFit, FrameEvidence)>) {
        self.frames += 1;
        // No cell is seen, nor an onset found, in more frames than there are.
        self.evidence.reserve(self.frames);
        let Some((fit, ev)) = fit else { return };
        self.contacts.note(&ev.contacts);
        let cells = self.cell_of(ev.arc_max) + 1;
        self.grow_cells(cells);
        self.arc_max = self.arc_max.max(ev.arc_max);
        push_bounded(&mut self.arc_ends, ev.arc_max, self.cfg.history_frames);
        if let Some((s, _)) = fit.tip {
            push_bounded(&mut self.tip_arcs, s, self.cfg.history_frames);
        }
        let tol = self.cfg.corner_tolerance_m;
        for c in 0..cells {
            let s = self.cell_arc(c);
            if !ev.visible(s) {
                continue;
            }
            self.cells.visible[c] += 1;
            if ev.corners.iter().any(|&k| (k - s).abs() <= tol) {
                self.cells.corners[c] += 1;
            }
        }
        for &(s, bend) in &ev.bends {
            let c = self.cell_of(s);
            if c < cells {
                self.cells.bend_sum[c] += bend;
                self.cells.bend_bins[c] += 1;
            }
        }
        let lag = self.cfg.motion_lag_frames;
        if self.recent.len() >= lag
            && let Some(s0) = self
                .recent
                .front()
                .and_then(|old| motion_onset(&self.cfg, old, &ev.curve))
        {
            self.onset_frames += 1;
            for c in 0..cells {
                let s = self.cell_arc(c);
                if (s - s0).abs() <= tol {
                    self.cells.onsets[c] += 1;
                }
            }
        }
        self.recent.push_back(ev.curve);
        while self.recent.len() > lag {
            self.recent.pop_front();
        }
        self.keep_fit(fit);
    }

    /// Keeps `fit` for the lengths, the oldest leaving past the history, and steps the
    /// link cache on in step.
    fn keep_fit(&mut self, fit: FrameFit) {
        let (bin, tol) = (self.cfg.bin_m, self.cfg.match_tolerance_m);
        let cache = self.link_cache.get_mut();
        cache.advance(bin, tol, &fit);
        push_bounded(&mut self.fits, fit, self.cfg.history_frames);
        cache.keep_last(self.fits.len());
    }
}

/// The corner record of one frame.
#[derive(Debug, Clone)]
struct FrameEvidence {
    arc_max: f64,
    /// Arc spans over which a corner could have been seen.
    spans: Vec<[f64; 2]>,
    corners: Vec<f64>,
    /// Centres of the places where the arm met the support plane.
    contacts: Vec<V>,
    /// The centre curve: (arc length, centre) per filled bin, base to tip.
    curve: Vec<(f64, V)>,
    /// The curve's bend (arc length, radians: between its chords over `window_m` before and
    /// after) at every filled bin with that much curve on both sides.
    bends: Vec<(f64, f64)>,
}

impl FrameEvidence {
    fn visible(&self, s: f64) -> bool {
        self.spans.iter().any(|&[a, b]| s >= a && s <= b)
    }
}

/// One end of a link as the kept fits locate it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum End {
    /// Where the first link meets the support plane.
    Base,
    /// The joint placed in this cell.
    Joint(usize),
    /// The last link's far end.
    Tip,
}

/// The vertex `fit` located nearest arc `a`, if any within `tol`.
fn match_at(fit: &FrameFit, a: f64, tol: f64) -> Option<Vertex> {
    fit.vertices
        .iter()
        .filter(|v| (v.s - a).abs() <= tol)
        .min_by(|x, y| (x.s - a).abs().total_cmp(&(y.s - a).abs()))
        .copied()
}

/// The length `fit` measured from `a` to `b`, given each joint end's match in it.
fn length_in(fit: &FrameFit, (a, ma): (End, Option<&Vertex>), (b, mb): (End, Option<&Vertex>)) -> Option<f64> {
    let at = |e: End, m: Option<&Vertex>| match e {
        End::Base => fit.base,
        End::Joint(_) => m.map(|v| v.pos),
        End::Tip => fit.tip.map(|t| t.1),
    };
    Some((at(b, mb)? - at(a, ma)?).norm())
}

/// What the estimates of successive frames share: per joint cell, the vertex each kept
/// fit located there; per link, the length each kept fit measured, and those lengths in
/// order. `fold` keeps both in step with the fits as they come and go, so an estimate
/// reads a link's median and MAD without rescanning up to `history_frames` fits for every
/// link of every count; an estimate drops the keys it did not use.
#[derive(Debug, Clone, Default)]
struct LinkCache {
    /// Per joint cell, aligned with `GeometricEstimator::fits`.
    cells: HashMap<usize, VecDeque<Option<Vertex>>>,
    /// Per pair of ends; both ends' cells are in `cells`.
    links: HashMap<(End, End), Lengths>,
}

/// The lengths the kept fits measured of one link.
#[derive(Debug, Clone, Default)]
struct Lengths {
    /// Per kept fit, in order: what it measured, if it located both ends.
    per_fit: VecDeque<Option<f64>>,
    /// The measured lengths less any NaN, in `total_cmp` order.
    sorted: Vec<f64>,
    /// How many kept fits measured the link (NaN included, as the MAD's count has them).
    measured: usize,
}

impl Lengths {
    fn push(&mut self, x: Option<f64>) {
        self.per_fit.push_back(x);
        if let Some(x) = x {
            self.measured += 1;
            if !x.is_nan() {
                let at = self.sorted.partition_point(|y| y.total_cmp(&x).is_lt());
                self.sorted.insert(at, x);
            }
        }
    }

    fn pop_front(&mut self) {
        if let Some(Some(x)) = self.per_fit.pop_front() {
            self.measured -= 1;
            // Equal under `total_cmp` is the same bits: any one of equal values will do.
            match self.sorted.binary_search_by(|y| y.total_cmp(&x)) {
                Ok(at) => {
                    self.sorted.remove(at);
                }
                Err(_) => debug_assert!(x.is_nan(), "{x} left the lengths but was not among them"),
            }
        }
    }

    /// Median and MAD-based σ, as `median` over the measured lengths gives them.
    fn estimate(&self) -> Option<LinkEstimate> {
        let m = quantile_sorted(&self.sorted, 0.5)?;
        let mad = median_deviation_sorted(&self.sorted, m).unwrap_or(0.0);
        Some(LinkEstimate {
            length_m: m,
            sigma_m: (1.4826 * mad / (self.measured as f64).sqrt()).max(MIN_SIGMA_M),
        })
    }
}

impl LinkCache {
    /// Extends every kept series by what one more fit shows.
    fn advance(&mut self, bin_m: f64, tol: f64, fit: &FrameFit) {
        let LinkCache { cells, links } = self;
        for (&c, m) in cells.iter_mut() {
            m.push_back(match_at(fit, cell_centre(c, bin_m), tol));
        }
        let newest = |e: End| match e {
            End::Joint(c) => cells.get(&c).and_then(|m| m.back().copied().flatten()),
            End::Base | End::Tip => None,
        };
        for (&(a, b), l) in links.iter_mut() {
            l.push(length_in(fit, (a, newest(a).as_ref()), (b, newest(b).as_ref())));
        }
    }

    /// Drops the oldest entries of every series until each holds `n`, the fits kept: the
    /// series then line up with the fits whatever rule let the fits go.
    fn keep_last(&mut self, n: usize) {
        for m in self.cells.values_mut() {
            while m.len() > n {
                m.pop_front();
            }
            debug_assert_eq!(m.len(), n, "a cell's matches out of step with the fits");
        }
        for l in self.links.values_mut() {
            while l.per_fit.len() > n {
                l.pop_front();
            }
            debug_assert_eq!(l.per_fit.len(), n, "a link's lengths out of step with the fits");
        }
    }
}

/// What the hypotheses of one `estimate` share (see `GeometricEstimator::hypothesis`): the
/// cache across frames, and which of its keys this estimate used.
#[derive(Debug)]
struct LinkMemo<'c> {
    cache: &'c mut LinkCache,
    /// The joints and the links this estimate read, with what it read of each (a few
    /// dozen: a list serves); a link's cells stay in the cache through the link.
    used_cells: Vec<(usize, Option<JointEstimate>)>,
    used_links: Vec<((End, End), LinkEstimate)>,
}

impl<'c> LinkMemo<'c> {
    fn new(cache: &'c mut LinkCache) -> Self {
        Self {
            cache,
            used_cells: Vec::new(),
            used_links: Vec::new(),
        }
    }

    /// The vertex each of `est`'s kept fits located in cell `c` (nearest within
    /// `match_tolerance_m`), in the fits' order.
    fn matches(&mut self, est: &GeometricEstimator, c: usize) -> &VecDeque<Option<Vertex>> {
        self.cache.cells.entry(c).or_insert_with(|| {
            let (a, tol) = (est.cell_arc(c), est.cfg.match_tolerance_m);
            est.fits.iter().map(|fit| match_at(fit, a, tol)).collect()
        })
    }

    /// The joint in cell `c`: where and about which axis the last fit that located it saw
    /// it, and the range its bend covered; `None` if no kept fit located it.
    fn joint(&mut self, est: &GeometricEstimator, c: usize) -> Option<JointEstimate> {
        if let Some((_, j)) = self.used_cells.iter().find(|u| u.0 == c) {
            return *j;
        }
        let mut joint: Option<JointEstimate> = None;
        for (fit, v) in est.fits.iter().zip(self.matches(est, c)) {
            let Some(v) = v else { continue };
            let e = joint.get_or_insert(JointEstimate {
                // Which joint of a hypothesis a cell holds is set by the hypothesis.
                joint: 0,
                frame: fit.index,
                position: v.pos.into(),
                axis: v.axis.into(),
                range_rad: [v.bend, v.bend],
                frames: 0,
            });
            e.frame = fit.index;
            e.position = v.pos.into();
            e.axis = v.axis.into();
            e.range_rad = [e.range_rad[0].min(v.bend), e.range_rad[1].max(v.bend)];
            e.frames += 1;
        }
        self.used_cells.push((c, joint));
        joint
    }

    /// The link from `a` to `b`: the median of the lengths measured in the kept fits that
    /// located both ends, else the arc between them.
    fn link(&mut self, est: &GeometricEstimator, a: End, b: End, tip_arc: f64) -> LinkEstimate {
        if let Some((_, l)) = self.used_links.iter().find(|u| u.0 == (a, b)) {
            return *l;
        }
        // Both ends' cells are kept while the link is: `finish` keeps a link's cells.
        for e in [a, b] {
            if let End::Joint(c) = e {
                self.matches(est, c);
            }
        }
        let LinkCache { cells, links } = &mut *self.cache;
        let lengths = links.entry((a, b)).or_insert_with(|| {
            let of = |e: End| match e {
                End::Joint(c) => cells.get(&c),
                End::Base | End::Tip => None,
            };
            let (ma, mb) = (of(a), of(b));
            let mut l = Lengths::default();
            for (i, fit) in est.fits.iter().enumerate() {
                let (va, vb) = (ma.and_then(|d| d.get(i)?.as_ref()), mb.and_then(|d| d.get(i)?.as_ref()));
                l.push(length_in(fit, (a, va), (b, vb)));
            }
            l
        });
        let link = lengths.estimate().unwrap_or_else(|| {
            // Where the link starts along the arc (a link never starts at the tip, nor ends
            // at the base); the tip's arc is at least the last joint's.
            let start = match a {
                End::Joint(c) => est.cell_arc(c),
                End::Base | End::Tip => 0.0,
            };
            let end = match b {
                End::Joint(c) => est.cell_arc(c),
                End::Base | End::Tip => tip_arc.max(start),
            };
            LinkEstimate {
                length_m: (end - start).max(0.0),
                sigma_m: ARC_ONLY_SIGMA_M,
            }
        });
        self.used_links.push(((a, b), link));
        link
    }

    /// Drops from the cache what this estimate did not use: a kept link's cells stay.
    fn finish(self) {
        let (used_cells, used_links) = (self.used_cells, self.used_links);
        let kept_cell = |c: &usize| {
            used_cells.iter().any(|u| u.0 == *c)
                || used_links
                    .iter()
                    .any(|((a, b), _)| [a, b].iter().any(|e| **e == End::Joint(*c)))
        };
        self.cache.cells.retain(|c, _| kept_cell(c));
        self.cache.links.retain(|l, _| used_links.iter().any(|u| u.0 == *l));
    }
}

impl Estimator for GeometricEstimator {
    fn name(&self) -> &str {
        "geometric"
    }

    fn observe(&mut self, frame: &ArmFrame<'_>) {
        let base = self.contacts.base();
        let far = nearest_rank(&self.arc_ends, 0.9);
        let fit = frame
            .support
            .and_then(|s| fit_frame(&self.cfg, frame.index as u32, frame.points, s, base, far));
        self.fold(fit);
    }

    fn estimate(&self) -> Estimate {
        let k = (self.max_links - self.min_links + 1) as usize;
        let (mut ratios, mut excess) = self.cell_log_ratios();
        // Cells past where most frames end come from a few frames whose walk ran long
        // (a bridge across an occlusion): they hold no joint.
        if let Some(end) = nearest_rank(&self.arc_ends, 0.9) {
            ratios.truncate(self.cell_of(end) + 1);
            excess.truncate(self.cell_of(end) + 1);
        }
        // Two joints within the spill reach: the corners of one of them may be the other's
        // spill-over, so the pair is credited only what spill-over cannot explain.
        let k_max = self.max_links as usize - 1;
        let mut evidence = self.placement_evidence(&ratios, &excess, k_max);
        // A count whose joints do not all fit the arc seen (too short for them at the
        // spacing, or the rest of the arm out of sight) scores as the largest count that
        // fits: joints this estimator cannot place are no evidence against that count.
        for j in 1..evidence.len() {
            if evidence[j] == f64::NEG_INFINITY {
                evidence[j] = evidence[j - 1];
            }
        }
        let seen = self.cells.visible.iter().any(|&v| v > 0);
        let log_likelihood = if seen {
            let tempered: Vec<f64> = (0..k)
                .map(|i| {
                    let joints = self.min_links as usize + i - 1;
                    evidence.get(joints).copied().unwrap_or(f64::NEG_INFINITY) / self.cfg.temperature
                })
                .collect();
            with_failure_share(&tempered, self.cfg.failure_share)
        } else {
            vec![0.0; k]
        };
        let placements = self.best_placements(&ratios, &excess, k_max);
        // One tip for every hypothesis.
        let tip_arc = median(&self.tip_arcs).unwrap_or(self.arc_max);
        let mut cache = self.link_cache.borrow_mut();
        let mut links = LinkMemo::new(&mut cache);
        let hypotheses = (0..k as u32)
            .map(|i| {
                let n = self.min_links + i;
                self.hypothesis(n, placements[n as usize - 1].as_deref(), tip_arc, &mut links)
            })
            .collect();
        links.finish();
        Estimate {
            min_links: self.min_links,
            log_likelihood,
            hypotheses,
            frames: self.frames,
        }
    }

    fn reset(&mut self) {
        *self = Self::new(self.cfg.clone(), [self.min_links as usize, self.max_links as usize]);
    }
}

/// Log-likelihoods `ll` (one per count) as a mixture: with probability `share` the model
/// behind them failed and says nothing (uniform), otherwise they hold. Normalised to sum to
/// one in probability; `share = 0` leaves the normalised `ll`. A count `ll` rules out
/// (-inf) keeps `share / K`; a NaN stays NaN (no evidence, to the belief) and takes no part.
pub(crate) fn with_failure_share(ll: &[f64], share: f64) -> Vec<f64> {
    // In log space throughout, so that with no share a count far below the others keeps
    // its finite (normalised) score instead of underflowing to "ruled out".
    let total = ll
        .iter()
        .copied()
        .filter(|x| !x.is_nan())
        .fold(f64::NEG_INFINITY, log_add);
    if !total.is_finite() {
        // Nothing is possible, or nothing scored: no evidence.
        return vec![0.0; ll.len()];
    }
    let (kept, floor) = ((1.0 - share).ln(), (share / ll.len() as f64).ln());
    ll.iter()
        .map(|&x| {
            if x.is_nan() {
                x
            } else {
                log_add(kept + x - total, floor)
            }
        })
        .collect()
}

/// Appends `x`, dropping the oldest entries beyond `cap`: lengths do not change, so recent
/// frames measure them as well as all frames would, at a cost that stays flat however
/// long an arm is watched.
fn push_bounded<T>(v: &mut Vec<T>, x: T, cap: usize) {
    let cap = cap.max(1);
    v.push(x);
    if v.len() > cap {
        v.drain(..v.len() - cap);
    }
}

/// The arc length at the middle of cell `c` of `bin_m`.
fn cell_centre(c: usize, bin_m: f64) -> f64 {
    (c as f64 + 0.5) * bin_m
}

/// Orders, bins and fits one frame; `None` when too little of the arm is seen.
fn fit_frame(
    cfg: &GeometricConfig,
    index: u32,
    points: &[P],
    support: Plane,
    base_hint: Option<V>,
    far_end: Option<f64>,
) -> Option<(FrameFit, FrameEvidence)> {
    let stride = points.len().div_ceil(cfg.max_points).max(1);
    let pts: Vec<P> = points
        .iter()
        .step_by(stride)
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .copied()
        .collect();
    if pts.len() < 32 {
        return None;
    }
    let up = V::from(support.normal);
    let height = |p: &P| up.dot(&v3(p)) + support.offset;
    let (arc, contacts) = geodesic_from_base(cfg, &pts, &height, base_hint)?;

    // Centre curve: mean point per arc bin.
    let bin = cfg.bin_m;
    let arc_max = arc.iter().copied().filter(|a| a.is_finite()).fold(0.0, f64::max);
    let nb = (arc_max / bin).floor() as usize + 1;
    let mut sums = vec![(V::zeros(), 0usize); nb];
    for (p, &a) in pts.iter().zip(&arc) {
        if a.is_finite() {
            let b = ((a / bin) as usize).min(nb - 1);
            sums[b].0 += v3(p);
            sums[b].1 += 1;
        }
    }
    let raw: Vec<Option<V>> = sums
        .iter()
        .map(|&(s, c)| (c >= cfg.min_bin_points).then(|| s / c as f64))
        .collect();
    // Smooth along the arc (triangular kernel, filled bins only): a corner survives, the
    // side-to-side jitter of a few points per bin does not.
    let half = (cfg.smooth_m / bin).round() as usize;
    let centres: Vec<Option<V>> = (0..nb)
        .map(|k| {
            raw[k]?;
            let (mut acc, mut w) = (V::zeros(), 0.0);
            let lo = k.saturating_sub(half);
            for (i, c) in raw.iter().enumerate().take(k + half + 1).skip(lo) {
                if let Some(c) = c {
                    let wi = (half + 1 - i.abs_diff(k)) as f64;
                    acc += c * wi;
                    w += wi;
                }
            }
            Some(acc / w)
        })
        .collect();

    // Corners: split the centre curve top-down (Douglas–Peucker) wherever it strays from
    // the chord of its span, keep splits whose two sides bend by at least min_corner_deg.
    let valid: Vec<usize> = (0..nb).filter(|&k| centres[k].is_some()).collect();
    if valid.len() < 4 {
        return None;
    }
    let c_at = |i: usize| centres[valid[i]].unwrap_or_default();
    // Direction of the centre curve from point a to point b (indices into `valid`).
    // As `chord` takes it over points a..=b (the mean of each end third), from prefix sums:
    // the corner tests and the per-bin bends below call it often.
    let mut prefix = Vec::with_capacity(valid.len() + 1);
    prefix.push(V::zeros());
    for i in 0..valid.len() {
        let next = prefix[i] + c_at(i);
        prefix.push(next);
    }
    let chord_between = |a: usize, b: usize| -> Option<V> {
        if b <= a {
            return None;
        }
        let t = ((b - a + 1) / 3).max(1);
        let d = (prefix[b + 1] - prefix[b + 1 - t]) - (prefix[a + t] - prefix[a]);
        (d.norm() > 1e-9).then(|| d.normalize())
    };
    let min_bend = cfg.min_corner_deg.to_radians();
    let min_len = ((cfg.window_m / bin).round() as usize).max(2);
    let spacing = ((cfg.min_joint_spacing_m / bin).round() as usize).max(1);
    let mut breaks = vec![0usize, valid.len() - 1];
    let mut stack = vec![(0usize, valid.len() - 1)];
    while let Some((i, j)) = stack.pop() {
        if valid[j] - valid[i] < 2 * min_len {
            continue;
        }
        let (p, q) = (c_at(i), c_at(j));
        let d = (q - p).normalize();
        let (mut far, mut at) = (0.0, None);
        for k in i + 1..j {
            if valid[k] - valid[i] < min_len || valid[j] - valid[k] < min_len {
                continue;
            }
            let x = c_at(k) - p;
            let off = (x - d * x.dot(&d)).norm();
            if off > far {
                far = off;
                at = Some(k);
            }
        }
        if let Some(k) = at
            && far > cfg.corner_tolerance_m * 0.5
        {
            breaks.push(k);
            stack.push((i, k));
            stack.push((k, j));
        }
    }
    breaks.sort_unstable();
    breaks.dedup();
    // Drop breaks whose sides do not bend (chords of the thirds next to the break).
    loop {
        let mut weakest: Option<(f64, usize)> = None;
        for w in 1..breaks.len().saturating_sub(1) {
            let angle = match (
                chord_between(breaks[w - 1], breaks[w]),
                chord_between(breaks[w], breaks[w + 1]),
            ) {
                (Some(a), Some(b)) => a.angle(&b),
                _ => 0.0,
            };
            // Two breaks closer than joints can be are one rounded corner: the weaker goes.
            let crowded =
                valid[breaks[w]] - valid[breaks[w - 1]] < spacing || valid[breaks[w + 1]] - valid[breaks[w]] < spacing;
            if (angle < min_bend || crowded) && weakest.is_none_or(|x| angle < x.0) {
                weakest = Some((angle, w));
            }
        }
        match weakest {
            Some((_, w)) => {
                breaks.remove(w);
            }
            None => break,
        }
    }
    // Arc length along the polyline through the breaks: close to the chain's own arc,
    // where the graph's zig-zag geodesic runs long. Bins in between interpolate.
    let mut poly_arc = vec![0.0f64; breaks.len()];
    for w in 1..breaks.len() {
        poly_arc[w] = poly_arc[w - 1] + (c_at(breaks[w]) - c_at(breaks[w - 1])).norm();
    }
    let bin_arc = |k: usize| -> f64 {
        // k is a bin index; find its place between breaks by bin index.
        let w = breaks.partition_point(|&b| valid[b] <= k).clamp(1, breaks.len() - 1);
        let (b0, b1) = (valid[breaks[w - 1]] as f64, valid[breaks[w]] as f64);
        let t = if b1 > b0 {
            ((k as f64 - b0) / (b1 - b0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        poly_arc[w - 1] + t * (poly_arc[w] - poly_arc[w - 1])
    };
    let corner_bins: Vec<usize> = breaks[1..breaks.len() - 1].iter().map(|&b| valid[b]).collect();
    let corners: Vec<f64> = breaks[1..breaks.len() - 1].iter().map(|&b| bin_arc(valid[b])).collect();
    // A sharp fold brings the two links' surfaces within an edge of each other before the
    // joint, so the walk reaches the far link early and the centre curve cuts across: a
    // second corner 5-12 cm before the joint's own (seed 7001, frames bent past 120°). Of
    // two corners that close which together turn the curve past `fold_deg`, the earlier is
    // the fold's, not a joint. The breaks stay: the axes still end at them.
    let fold = (cfg.fold_deg.to_radians(), cfg.fold_span_m);
    let folded: Vec<bool> = (0..corners.len())
        .map(|i| {
            // Corner i is break i + 1; its partner is the next corner.
            let w = i + 1;
            w + 2 < breaks.len()
                && corners[i + 1] - corners[i] <= fold.1
                && match (
                    chord_between(breaks[w - 1], breaks[w]),
                    chord_between(breaks[w + 1], breaks[w + 2]),
                ) {
                    (Some(a), Some(b)) => a.angle(&b) > fold.0,
                    _ => false,
                }
        })
        .collect();
    let mut evidence_corners: Vec<f64> = corners.iter().zip(&folded).filter(|x| !x.1).map(|x| *x.0).collect();
    let poly_max = poly_arc[poly_arc.len() - 1];
    // The bend at every bin, for the mean-bend record of joints too straight for corners.
    let bends: Vec<(f64, f64)> = (0..valid.len())
        .filter_map(|w| {
            let a = valid.partition_point(|&k| k + min_len <= valid[w]).checked_sub(1)?;
            let b = valid.partition_point(|&k| k < valid[w] + min_len);
            if b >= valid.len() {
                return None;
            }
            let (x, y) = (chord_between(a, w)?, chord_between(w, b)?);
            Some((bin_arc(valid[w]), x.angle(&y)))
        })
        .collect();
    // Spans where a corner could have shown: runs of filled bins, less min_len at each end.
    let max_gap = ((cfg.max_gap_m / bin).round() as usize).max(1);
    let mut spans = Vec::new();
    let mut run_start = valid[0];
    for w in 0..valid.len() {
        // The curve bridges short gaps (a stretch seen at grazing angles, a link passing
        // in front): a corner there is still seen, so only a long gap ends a run.
        let end_of_run = w + 1 == valid.len() || valid[w + 1] > valid[w] + max_gap;
        if end_of_run {
            let (a, b) = (run_start + min_len, valid[w].saturating_sub(min_len));
            if b > a {
                spans.push([bin_arc(a), bin_arc(b)]);
            }
            if w + 1 < valid.len() {
                run_start = valid[w + 1];
            }
        }
    }

    // The end cap bends the curve just before its end: in a frame that reaches the arm's
    // far end, neither the corners there nor the arc they sit on are evidence. (The breaks
    // stay, for the last axis.)
    if cfg.tip_cut_m > 0.0 && far_end.is_none_or(|e| poly_max >= e - FAR_END_SLACK_M) {
        let cut = poly_max - cfg.tip_cut_m;
        evidence_corners.retain(|&s| s <= cut);
        // Every span, not only the last: a cut longer than the last run reaches the one before.
        spans.retain_mut(|span| {
            span[1] = span[1].min(cut);
            span[1] > span[0]
        });
    }

    // Link axes between consecutive corners (and the base and tip).
    let margin = cfg.link_margin_m;
    let mut bounds = vec![0.0];
    bounds.extend(corner_bins.iter().map(|&k| (k as f64 + 0.5) * bin));
    bounds.push(arc_max);
    let axes: Vec<Option<Axis>> = bounds
        .windows(2)
        .map(|ab| {
            let (a, b) = (ab[0] + if ab[0] > 0.0 { margin } else { 0.0 }, ab[1] - margin);
            if b - a < 0.5 * margin {
                return None;
            }
            let sel: Vec<V> = pts
                .iter()
                .zip(&arc)
                .filter(|&(_, &s)| s >= a && s <= b)
                .map(|(p, _)| v3(p))
                .collect();
            // The centre curve's chord over the span orients the axis base to tip.
            let ka = ((a / bin) as usize).min(nb - 1);
            let kb = ((b / bin) as usize).min(nb - 1);
            let curve: Vec<V> = centres[ka..=kb].iter().flatten().copied().collect();
            fit_axis(&sel, chord(&curve)?)
        })
        .collect();

    let mut vertices = Vec::with_capacity(corners.len());
    for (j, &s) in corners.iter().enumerate() {
        if let (Some(a), Some(b)) = (axes[j], axes[j + 1]) {
            let angle = a.dir.angle(&b.dir);
            if angle < min_bend {
                continue;
            }
            if let Some((pa, pb)) = closest_points(&a, &b) {
                let gap = (pa - pb).norm();
                if gap <= 2.0 * margin {
                    vertices.push(Vertex {
                        s,
                        pos: 0.5 * (pa + pb),
                        bend: angle,
                        axis: a.dir.cross(&b.dir).normalize(),
                    });
                }
            }
        }
    }

    let base = axes.first().copied().flatten().and_then(|a| {
        let along = up.dot(&a.dir);
        (along.abs() > 0.3).then(|| a.point - a.dir * ((up.dot(&a.point) + support.offset) / along))
    });
    let tip = axes.last().copied().flatten().and_then(|a| {
        let r = a.radius?;
        let start = bounds[bounds.len() - 2];
        let reach = pts
            .iter()
            .zip(&arc)
            .filter(|&(_, &s)| s >= start)
            .map(|(p, _)| (v3(p) - a.point).dot(&a.dir))
            .fold(f64::NEG_INFINITY, f64::max);
        tip_of(&a, r, reach).map(|tip| (poly_max, tip))
    });

    Some((
        FrameFit {
            index,
            base,
            tip,
            vertices,
        },
        FrameEvidence {
            arc_max: poly_max,
            spans,
            corners: evidence_corners,
            contacts,
            curve: valid
                .iter()
                .filter_map(|&k| centres[k].map(|c| (bin_arc(k), c)))
                .collect(),
            bends,
        },
    ))
}

/// The tip of a last link with axis `a` and radius `r`, given how far its points reach
/// along the axis (`None` when the link points nearly end-on away from the camera, which
/// sits at the origin: see `TIP_END_ON`).
///
/// The far end is a hemisphere. Facing the camera its apex shows, `r` past the end; facing
/// away only its silhouette rim does, `r·sin θ` past it (θ between the axis and the line of
/// sight), so subtracting `r` there read a link pointing away up to `r` short.
fn tip_of(a: &Axis, r: f64, reach: f64) -> Option<V> {
    let end = a.point + a.dir * reach;
    let away = a.dir.dot(&end.normalize());
    let lead = if away <= 0.0 {
        r
    } else {
        r * (1.0 - away * away).max(0.0).sqrt()
    };
    (away < TIP_END_ON).then(|| a.point + a.dir * (reach - lead))
}

/// Geodesic distance of every point from the base over a k-nearest-neighbour graph
/// (infinite where unreachable), and the centres of every contact with the support plane;
/// the walk starts from the contact nearest `base_hint` (the largest without one), and
/// pieces split off by occlusion join nearest first, each walked from its closest point.
pub(crate) fn geodesic_from_base(
    cfg: &GeometricConfig,
    pts: &[P],
    height: &dyn Fn(&P) -> f64,
    base_hint: Option<V>,
) -> Option<(Vec<f64>, Vec<V>)> {
    // Short edges only: links folded back alongside each other must not short-cut the walk.
    let neighbours = crate::spatial::radius_knn(pts, cfg.neighbours, cfg.max_edge_m);
    // The walk follows each point's own nearest neighbours. The edges only the other end
    // lists are short bridges, taken to points the walk has not reached; with them the
    // graph is symmetric (the union of both directions), which says which points form one
    // piece.
    // (the point that does not list it, the point that does, length) per one-way edge.
    let mut unlisted: Vec<(u32, u32, f64)> = Vec::new();
    for i in 0..neighbours.len() {
        for &(j, w) in neighbours.of(i) {
            // j lists i when its list is not full (it then holds every point within the
            // radius) or i is nearer than its farthest; only a tie needs the list read.
            let theirs = neighbours.of(j as usize);
            let listed = match theirs.last() {
                Some(&(_, far)) if theirs.len() >= neighbours.k() => {
                    w < far || (w == far && theirs.iter().any(|&(m, _)| m as usize == i))
                }
                _ => true,
            };
            if !listed {
                unlisted.push((j, i as u32, w as f64));
            }
        }
    }
    // Flat rows by the point that does not list the edge (a stable counting sort keeps
    // each row in the order found), one allocation rather than one a point.
    let (starts, flat) = {
        let mut starts = vec![0usize; neighbours.len() + 1];
        for &(j, _, _) in &unlisted {
            starts[j as usize + 1] += 1;
        }
        for q in 0..neighbours.len() {
            starts[q + 1] += starts[q];
        }
        let mut flat = vec![(0u32, 0.0f64); unlisted.len()];
        let mut at = starts.clone();
        for &(j, i, w) in &unlisted {
            flat[at[j as usize]] = (i, w);
            at[j as usize] += 1;
        }
        (starts, flat)
    };
    let reverse = |q: usize| &flat[starts[q]..starts[q + 1]];
    // Points at the support plane, grouped into contacts. A tip dipping to the plane
    // is a contact too: seeding the walk there as well would merge two fronts, so the
    // walk starts from one contact only, the one nearest where the base has stood.
    let low: Vec<usize> = (0..pts.len()).filter(|&i| height(&pts[i]) < cfg.base_band_m).collect();
    // Single linkage: a ring cut by the plane is one contact however its points are ordered.
    let low_pts: Vec<P> = low.iter().map(|&i| pts[i]).collect();
    let (label, count) = crate::spatial::euclidean_labels(&low_pts, CONTACT_GAP_M)?;
    let mut groups: Vec<(V, Vec<usize>)> = vec![(V::zeros(), Vec::new()); count];
    for (&point, &l) in low.iter().zip(&label) {
        groups[l as usize].1.push(point);
    }
    for (c, m) in groups.iter_mut() {
        *c = m.iter().map(|&j| v3(&pts[j])).sum::<V>() / m.len() as f64;
    }
    let chosen = match base_hint {
        Some(b) => groups
            .iter()
            .min_by(|x, y| (x.0 - b).norm().total_cmp(&(y.0 - b).norm()))?,
        None => groups.iter().max_by_key(|g| g.1.len())?,
    };
    let contacts: Vec<V> = groups.iter().map(|g| g.0).collect();
    let mut dist = vec![f64::INFINITY; pts.len()];
    let mut heap = BinaryHeap::new();
    for &i in &chosen.1 {
        dist[i] = height(&pts[i]).max(0.0);
        heap.push(Least(dist[i], i as u32));
    }
    // Each settled point offers its reverse edges to unreached points as bridges.
    let mut bridges: BinaryHeap<Bridge> = BinaryHeap::new();
    let walk = |heap: &mut BinaryHeap<Entry>, dist: &mut [f64], bridges: &mut BinaryHeap<Bridge>| {
        while let Some(Least(d, i)) = heap.pop() {
            if d > dist[i as usize] {
                continue;
            }
            for &(j, w) in neighbours.of(i as usize) {
                let nd = d + w as f64;
                if nd < dist[j as usize] {
                    dist[j as usize] = nd;
                    heap.push(Least(nd, j));
                }
            }
            for &(j, w) in reverse(i as usize) {
                if dist[j as usize].is_infinite() {
                    bridges.push(Least(w, (j, i)));
                }
            }
        }
    };
    // The nearest bridge to an unreached point, if any.
    let next_bridge = |bridges: &mut BinaryHeap<Bridge>, dist: &[f64]| -> Option<Bridge> {
        while let Some(b) = bridges.peek().copied() {
            let (to, from) = b.1;
            if dist[to as usize].is_infinite() && dist[from as usize].is_finite() {
                return Some(b);
            }
            bridges.pop();
        }
        None
    };
    // Points inside a reached piece that no neighbour list leads to are bridged shortest
    // bridge first (each bridge is a reverse edge of the graph, no longer than max_edge_m),
    // so a whole piece is reached before the next piece joins.
    let settle = |heap: &mut BinaryHeap<Entry>, dist: &mut [f64], bridges: &mut BinaryHeap<Bridge>| {
        while let Some(Least(w, (to, from))) = next_bridge(bridges, dist) {
            bridges.pop();
            dist[to as usize] = dist[from as usize] + w;
            heap.push(Least(dist[to as usize], to));
            walk(heap, dist, bridges);
        }
    };
    walk(&mut heap, &mut dist, &mut bridges);
    settle(&mut heap, &mut dist, &mut bridges);
    // Bridges stay inside a component, so when every point is reached, every component is
    // already joined.
    if dist.iter().all(|d| d.is_finite()) {
        return Some((dist, contacts));
    }
    // Pieces split off by occlusion (and stray specks) are the graph's other components.
    // They join one at a time, nearest first (Prim's order over components), each walked
    // from the point where it comes closest to what is already reached.
    let (label, count) = crate::spatial::flood_labels(neighbours.len(), |q, near| {
        near.extend(neighbours.of(q).iter().map(|&(j, _)| j as usize));
        near.extend(reverse(q).iter().map(|&(j, _)| j as usize));
    });
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); count];
    for (i, &l) in label.iter().enumerate() {
        members[l as usize].push(i as u32);
    }
    let mut joined: Vec<bool> = members
        .iter()
        .map(|m| m.iter().any(|&i| dist[i as usize].is_finite()))
        .collect();
    if joined.iter().all(|&j| j) {
        return Some((dist, contacts));
    }
    // A component's coordinate columns, gathered the first time a search needs them.
    let columns: Vec<std::cell::OnceCell<crate::spatial::Columns>> =
        (0..count).map(|_| std::cell::OnceCell::new()).collect();
    let column =
        |c: usize| columns[c].get_or_init(|| crate::spatial::Columns::new(members[c].iter().map(|&i| pts[i as usize])));
    // Each component's bounding box: no pair between two components is nearer than their
    // boxes' gap.
    let boxes: Vec<[[f32; 3]; 2]> = members
        .iter()
        .map(|m| {
            m.iter()
                .fold([[f32::INFINITY; 3], [f32::NEG_INFINITY; 3]], |[lo, hi], &i| {
                    let p = pts[i as usize];
                    [[0, 1, 2].map(|a| lo[a].min(p[a])), [0, 1, 2].map(|a| hi[a].max(p[a]))]
                })
        })
        .collect();
    // Closest pair (distance, point in a, point in b) between two components.
    let closest = |a: usize, b: usize| -> Option<(f64, u32, u32)> {
        let (small, large, flipped) = if members[a].len() <= members[b].len() {
            (a, b, false)
        } else {
            (b, a, true)
        };
        let mut best: Option<(f64, u32, u32)> = None;
        for &i in &members[small] {
            let p = &pts[i as usize];
            // No point of `large` is nearer than its box.
            if best.is_some_and(|b| beyond(box_gap2([*p, *p], boxes[large]), b.0)) {
                continue;
            }
            // Only a point nearer than the pair held can replace it (`best` holds an f32).
            let bound = best.map_or(f32::INFINITY, |b| b.0 as f32);
            if let Some((d2, k)) = column(large).nearest_below(p, bound) {
                best = Some((d2 as f64, i, members[large][k]));
            }
        }
        best.map(|(d2, i, j)| if flipped { (d2.sqrt(), j, i) } else { (d2.sqrt(), i, j) })
    };
    // bridge[c]: the best way found so far from the joined part into component c.
    let mut bridge: Vec<Option<(f64, u32, u32)>> = vec![None; count];
    let offer = |bridge: &mut Vec<Option<(f64, u32, u32)>>, joined: &[bool], from: usize| {
        for c in 0..count {
            // A bridge no nearer than the one held would not replace it (the margin covers
            // the f32 rounding of the pair's distance).
            if joined[c] || bridge[c].is_some_and(|x| beyond(box_gap2(boxes[from], boxes[c]), x.0 * x.0)) {
                continue;
            }
            if let Some(b) = closest(from, c)
                && bridge[c].is_none_or(|x| b.0 < x.0)
            {
                bridge[c] = Some(b);
            }
        }
    };
    for c in 0..count {
        if joined[c] {
            offer(&mut bridge, &joined, c);
        }
    }
    loop {
        settle(&mut heap, &mut dist, &mut bridges);
        let next = (0..count)
            .filter(|&c| !joined[c])
            .filter_map(|c| bridge[c].map(|b| (c, b)))
            .min_by(|x, y| x.1.0.total_cmp(&y.1.0));
        let Some((c, (d, from, to))) = next else { break };
        joined[c] = true;
        // Every joined piece is reached whole by now, so the bridge starts from a reached point.
        if dist[from as usize].is_finite() {
            dist[to as usize] = dist[from as usize] + d;
            heap.push(Least(dist[to as usize], to));
            walk(&mut heap, &mut dist, &mut bridges);
        }
        offer(&mut bridge, &joined, c);
    }
    Some((dist, contacts))
}

/// Min-heap entry: a distance and what it leads to; the smallest distance pops first,
/// ties to the smallest item, so the walk does not depend on push order.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Least<T>(f64, T);

/// Dijkstra's frontier: (distance, point).
type Entry = Least<u32>;
/// A bridge: (length, (unreached point, reached point)).
type Bridge = Least<(u32, u32)>;

impl<T: Ord> Eq for Least<T> {}

impl<T: Ord> PartialOrd for Least<T> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl<T: Ord> Ord for Least<T> {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

/// Unit direction from the first third of `c` to the last third.
fn chord(c: &[V]) -> Option<V> {
    let t = (c.len() / 3).max(1);
    if c.len() < 2 {
        return None;
    }
    let a: V = c[..t].iter().sum::<V>() / t as f64;
    let b: V = c[c.len() - t..].iter().sum::<V>() / t as f64;
    let d = b - a;
    (d.norm() > 1e-9).then(|| d.normalize())
}

/// A cylinder's axis from points on its visible side: the principal direction, then a
/// circle fitted across it (Kåsa, refined by Gauss–Newton on the geometric distance), so
/// the axis is not pulled toward the camera.
fn fit_axis(pts: &[V], hint: V) -> Option<Axis> {
    if pts.len() < 12 {
        return None;
    }
    let n = pts.len() as f64;
    let mean: V = pts.iter().sum::<V>() / n;
    let mut cov = Matrix3::zeros();
    for p in pts {
        let d = p - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let (imax, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold((0, f64::NEG_INFINITY), |a, (i, &v)| if v > a.1 { (i, v) } else { a });
    let lmax = eig.eigenvalues[imax];
    let second = eig
        .eigenvalues
        .iter()
        .enumerate()
        .filter(|&(i, _)| i != imax)
        .fold(0.0f64, |a, (_, &v)| a.max(v));
    let mut dir: V = eig.eigenvectors.column(imax).into();
    if dir.dot(&hint) < 0.0 {
        dir = -dir;
    }
    // A short, thick span has no clear principal direction: trust the centre curve.
    if lmax < 4.0 * second || dir.angle(&hint) > 0.35 {
        dir = hint;
    }
    let u = dir.cross(&if dir.x.abs() < 0.9 { V::x() } else { V::y() }).normalize();
    let v = dir.cross(&u);
    // Kåsa's algebraic fit as the start of a geometric one.
    let xy: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| {
            let d = p - mean;
            (d.dot(&u), d.dot(&v))
        })
        .collect();
    let circle = kasa_circle(&xy).map(|c| refine_circle(&xy, c));
    let (point, radius) = match circle {
        Some(c) => (mean + u * c.x + v * c.y, Some(c.z)),
        None => (mean, None),
    };
    Some(Axis { point, dir, radius })
}

/// Kåsa's algebraic circle fit, x² + y² + D x + E y + F = 0 in least squares, as
/// `(cx, cy, r)`; `None` when degenerate or wider than `MAX_RADIUS_M`.
fn kasa_circle(xy: &[(f64, f64)]) -> Option<V> {
    let mut a = Matrix3::zeros();
    let mut rhs = V::zeros();
    for &(x, y) in xy {
        let row = V::new(x, y, 1.0);
        a += row * row.transpose();
        rhs += row * -(x * x + y * y);
    }
    let sol = a.try_inverse()? * rhs;
    let (cx, cy) = (-sol[0] / 2.0, -sol[1] / 2.0);
    let r2 = cx * cx + cy * cy - sol[2];
    (r2 > 0.0 && r2.sqrt() < MAX_RADIUS_M).then(|| V::new(cx, cy, r2.sqrt()))
}

/// Gauss–Newton on the geometric circle fit, min Σ (|p − c| − r)², from a Kåsa start
/// `c = (cx, cy, r)`: Kåsa's algebraic fit pulls a partial, noisy arc's centre toward the
/// arc (the side facing the camera). Keeps the start where an update fails or runs off.
fn refine_circle(xy: &[(f64, f64)], start: V) -> V {
    let mut c = start;
    for _ in 0..8 {
        let (mut jtj, mut jtr) = (Matrix3::zeros(), V::zeros());
        for &(x, y) in xy {
            let (dx, dy) = (x - c.x, y - c.y);
            let d = (dx * dx + dy * dy).sqrt();
            if d < 1e-9 {
                continue;
            }
            let row = V::new(-dx / d, -dy / d, -1.0);
            jtj += row * row.transpose();
            jtr += row * (d - c.z);
        }
        let Some(step) = jtj.try_inverse().map(|inv| inv * -jtr) else {
            return start;
        };
        c += step;
        if !(c.iter().all(|v| v.is_finite()) && c.z > 0.0 && c.z < MAX_RADIUS_M) {
            return start;
        }
        if step.norm() < 1e-6 {
            break;
        }
    }
    c
}

/// Where motion begins along the arc between an earlier centre curve and this one: the
/// proximal part stays put, everything past a moving joint is displaced in proportion to
/// its distance from the joint (a hinge profile). `None` when nothing moved.
fn motion_onset(cfg: &GeometricConfig, old: &[(f64, V)], new: &[(f64, V)]) -> Option<f64> {
    let (hi, lo, window) = (cfg.onset_moving_m, cfg.onset_still_m, cfg.onset_window_m);
    let bins = |m: f64| (m / cfg.bin_m).round().max(1.0) as usize;
    let (&(old_start, _), &(old_end, _)) = (old.first()?, old.last()?);
    let mut prof: Vec<(f64, f64)> = Vec::with_capacity(new.len());
    let mut first = 0;
    // Only where the earlier curve reaches: past its end, a part that came into view
    // would read as displaced in proportion to its overhang, the shape of a hinge.
    for &(s, p) in new.iter().filter(|&&(s, _)| s >= old_start && s <= old_end) {
        while first < old.len() && old[first].0 < s - window {
            first += 1;
        }
        let mut best = f64::INFINITY;
        for i in first..old.len() {
            if old[i].0 > s + window {
                break;
            }
            // Consecutive bins make a segment; across a gap only the point counts.
            let d2 = match old.get(i + 1) {
                Some(&(s1, q1)) if s1 - old[i].0 <= 3.0 * cfg.bin_m => seg_dist2(p, old[i].1, q1),
                _ => (p - old[i].1).norm_squared(),
            };
            best = best.min(d2);
        }
        if best.is_finite() {
            prof.push((s, best.sqrt()));
        }
    }
    let n = prof.len();
    // The first point that moved, confirmed by the three after it (noise is one-off).
    let start = (0..n.saturating_sub(3)).find(|&i| prof[i].1 > hi && prof[i..i + 4].iter().all(|x| x.1 > lo))?;
    // A moving part is rigid and moves as a whole: most of what follows is displaced too.
    // Some still part must come before it, or the whole curve moved (a different walk).
    let rest = &prof[start..];
    if (rest.iter().filter(|x| x.1 > lo).count() as f64) < 0.7 * rest.len() as f64 || start < 3 {
        return None;
    }
    // Hinge fit D = c + k·max(0, s − s0) from 30 cm before the first crossing to 9 cm
    // after (in bins): the displacement grows from the joint, so s0 sits before the
    // crossing. A break at the window's first point is the window's, not a hinge.
    let (a, b) = (start.saturating_sub(bins(0.3)), (start + bins(0.1)).min(n));
    let w = &prof[a..b];
    let mut best: Option<(f64, f64, f64)> = None;
    for &(s0, _) in w.iter().take(start - a + 1) {
        let (mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(s, d) in w {
            let x = (s - s0).max(0.0);
            sx += x;
            sy += d;
            sxx += x * x;
            sxy += x * d;
            syy += d * d;
        }
        let m = w.len() as f64;
        let det = m * sxx - sx * sx;
        if det <= 0.0 {
            continue;
        }
        let k = (m * sxy - sx * sy) / det;
        let c = (sy - k * sx) / m;
        let sse = syy - 2.0 * c * sy - 2.0 * k * sxy + m * c * c + 2.0 * c * k * sx + k * k * sxx;
        if k > 0.0 && best.is_none_or(|(e, _, _)| sse < e) {
            best = Some((sse, s0, c));
        }
    }
    best.filter(|b| b.2 < STILL_FLOOR * lo && (a == 0 || b.1 > w[0].0))
        .map(|(_, s0, _)| s0)
}

/// What two consecutive joints at cells `p` and `c` within the reach pay (see
/// `placement_evidence`): 0 where `excess` is empty.
fn pair_penalty(excess: &[f64], p: usize, c: usize) -> f64 {
    let at = |i: usize| excess.get(i).copied().unwrap_or(0.0);
    at(p).min(at(c))
}

/// Squared distance between two axis-aligned boxes (`[min, max]` corners; a point is the
/// box `[p, p]`), zero where they overlap: no pair of points they hold is nearer.
fn box_gap2(a: [[f32; 3]; 2], b: [[f32; 3]; 2]) -> f64 {
    let ([alo, ahi], [blo, bhi]) = (a, b);
    (0..3)
        .map(|k| {
            (blo[k] as f64 - ahi[k] as f64)
                .max(alo[k] as f64 - bhi[k] as f64)
                .max(0.0)
                .powi(2)
        })
        .sum()
}

/// Whether squared distance `lower`, a bound below a pair's, rules the pair out against
/// `held` (a squared distance measured in f32, which can read up to a few parts in 10⁷
/// short): then the pair cannot beat it under a strict `<`.
fn beyond(lower: f64, held: f64) -> bool {
    lower > held * (1.0 + 1e-5) + 1e-12
}

/// Squared distance from `p` to the segment `a`–`b`.
fn seg_dist2(p: V, a: V, b: V) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm_squared()
}

/// Closest points of two axis lines, or `None` when they are parallel.
fn closest_points(a: &Axis, b: &Axis) -> Option<(V, V)> {
    let w = a.point - b.point;
    let (aa, ab, bb) = (a.dir.dot(&a.dir), a.dir.dot(&b.dir), b.dir.dot(&b.dir));
    let (aw, bw) = (a.dir.dot(&w), b.dir.dot(&w));
    let den = aa * bb - ab * ab;
    if den.abs() < 1e-9 {
        return None;
    }
    let s = (ab * bw - bb * aw) / den;
    let t = (aa * bw - ab * aw) / den;
    Some((a.point + a.dir * s, b.point + b.dir * t))
}

fn v3(p: &P) -> V {
    V::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// The nearest-rank `q` quantile.
fn nearest_rank(xs: &[f64], q: f64) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    let rank = ((v.len() - 1) as f64 * q).round() as usize;
    // Selection, not a sort: it runs every frame over the kept history.
    Some(*v.select_nth_unstable_by(rank, f64::total_cmp).1)
}

fn log_add(a: f64, b: f64) -> f64 {
    if a == f64::NEG_INFINITY {
        return b;
    }
    if b == f64::NEG_INFINITY {
        return a;
    }
    let (hi, lo) = if a > b { (a, b) } else { (b, a) };
    // Past 40 nats the smaller term adds under e^-40 ≈ 4.25e-18, below half the gap to
    // either neighbour of any |hi| ≥ 0.1 (2^-57 ≈ 6.9e-18 at worst): the sum is `hi`
    // exactly, without the exp and the log.
    if lo - hi < -40.0 && hi.abs() >= 0.1 {
        return hi;
    }
    hi + (lo - hi).exp().ln_1p()
}

/// ln Σ e^x over `xs` (-inf for none): the largest term plus the log of the others'
/// share of it, one exp a term and one log in all. Terms more than 40 nats below the
/// largest add under e^-40 each and are left out.
fn log_sum_exp(xs: &[f64]) -> f64 {
    if xs.iter().any(|x| x.is_nan()) {
        return f64::NAN;
    }
    let top = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !top.is_finite() {
        // All -inf (nothing), or +inf among them.
        return xs.iter().copied().fold(f64::NEG_INFINITY, log_add);
    }
    let rest: f64 = xs.iter().map(|&x| x - top).filter(|&d| d >= -40.0).map(f64::exp).sum();
    top + rest.ln()
}

/// ln B(a, b) for a, b ≥ 1 (Stirling series on ln Γ; error below 1e-8 there).
fn ln_beta(a: f64, b: f64) -> f64 {
    ln_gamma(a) + ln_gamma(b) - ln_gamma(a + b)
}

/// ln B(k·w + a, (n − k)·w + b) − ln B(a, b): the Beta(a, b)-Binomial evidence of `k`
/// hits in `n` trials of weight `w`, less the binomial coefficient (which every prior
/// shares). lnΓ is tabulated by count, since a cell's counts grow a frame at a time and
/// are re-scored every frame. The same as `ln_beta` at those arguments, to the bit where
/// `w`, `a`, `b` and `a + b` are exact in binary and `w` is 1 (the defaults); within a few
/// ulps otherwise, since lnΓ's arguments are summed in another order.
#[derive(Debug, Clone)]
struct BetaEvidence {
    prior: [f64; 2],
    weight: f64,
    norm: f64,
    /// lnΓ(i·w + a), lnΓ(i·w + b) and lnΓ(i·w + a + b) for counts i in the table.
    tables: [Vec<f64>; 3],
}

/// Counts from this on are scored without the table, so a long-running estimator's tables
/// stay small.
const EVIDENCE_TABLE_MAX: usize = 1 << 14;

impl BetaEvidence {
    fn new(prior: [f64; 2], weight: f64) -> Self {
        Self {
            prior,
            weight,
            norm: ln_beta(prior[0], prior[1]),
            tables: Default::default(),
        }
    }

    /// lnΓ(i·w + a), lnΓ(i·w + b) or lnΓ(i·w + a + b) for `t` 0, 1 or 2, computed: what
    /// the tables hold, and what counts past them are scored with.
    fn ln_gamma_at(&self, t: usize, i: u32) -> f64 {
        let [a, b] = self.prior;
        ln_gamma(i as f64 * self.weight + [a, b, a + b][t])
    }

    fn reserve(&mut self, n: u32) {
        let want = (n as usize + 1).min(EVIDENCE_TABLE_MAX);
        for t in 0..3 {
            for i in self.tables[t].len()..want {
                let g = self.ln_gamma_at(t, i as u32);
                self.tables[t].push(g);
            }
        }
    }

    /// The evidence of `k ≤ n` hits in `n` trials.
    fn at(&self, k: u32, n: u32) -> f64 {
        debug_assert!(k <= n, "{k} hits in {n} trials");
        let g = |t: usize, i: u32| {
            self.tables[t]
                .get(i as usize)
                .copied()
                .unwrap_or_else(|| self.ln_gamma_at(t, i))
        };
        g(0, k) + g(1, n.saturating_sub(k)) - g(2, n) - self.norm
    }
}

fn ln_gamma(x: f64) -> f64 {
    // Shift up to x ≥ 7, where the Stirling series is accurate to ~1e-10.
    // Γ(x) = Γ(x + n) / (x (x + 1) … (x + n - 1)): one logarithm of the product, which
    // stays small for the x ≥ 1 this is used at.
    let mut x = x;
    let mut shift = 1.0;
    while x < 7.0 {
        shift *= x;
        x += 1.0;
    }
    let acc = -shift.ln();
    let x2 = x * x;
    acc + (x - 0.5) * x.ln() - x + 0.5 * (2.0 * std::f64::consts::PI).ln() + 1.0 / (12.0 * x) - 1.0 / (360.0 * x * x2)
        + 1.0 / (1260.0 * x2 * x2 * x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation::fixtures::tube;

    #[test]
    fn tabulated_evidence_matches_the_beta_function() {
        for (prior, w) in [([3.0, 1.0], 1.0), ([1.5, 3.0], 1.0), ([1.0, 60.0], 0.5)] {
            let mut e = BetaEvidence::new(prior, w);
            // Counts inside the table, and past it (scored directly).
            e.reserve(40);
            for (k, n) in [(0, 0), (0, 7), (7, 7), (12, 40), (30, 90), (90, 90)] {
                let (kw, nw) = (k as f64 * w, n as f64 * w);
                let direct = ln_beta(kw + prior[0], nw - kw + prior[1]) - ln_beta(prior[0], prior[1]);
                assert!((e.at(k, n) - direct).abs() < 1e-9, "{prior:?} w {w}: {k} of {n}");
            }
        }
        // At the defaults (weight 1, priors exact in binary) the tables give the direct
        // form's bits, which the estimator's results rely on staying what they were.
        let mut e = BetaEvidence::new([1.5, 3.0], 1.0);
        e.reserve(200);
        for (k, n) in [(0, 0), (3, 17), (17, 17), (60, 199), (150, 300)] {
            let (kf, nf) = (k as f64, n as f64);
            assert_eq!(
                e.at(k, n),
                ln_beta(kf + 1.5, nf - kf + 3.0) - ln_beta(1.5, 3.0),
                "{k} of {n}"
            );
        }
        // With no trials, every prior gives the same (zero) evidence.
        assert_eq!(BetaEvidence::new([2.0, 5.0], 1.0).at(0, 0), 0.0);
    }

    #[test]
    fn log_add_skips_only_what_cannot_change_the_sum() {
        let full = |a: f64, b: f64| {
            let (hi, lo) = if a > b { (a, b) } else { (b, a) };
            hi + (lo - hi).exp().ln_1p()
        };
        let mut his = vec![-1e4, -250.0, -3.7, 2.0, 41.0, 1e3];
        // Around the magnitude bound, on both sides, and a power of two (its lower ulp gap is
        // the smaller one).
        for m in [0.03, 0.06, 0.0999, 0.1, 0.125, 0.13, 0.2, 0.5] {
            his.extend([m, -m]);
        }
        // Gaps across the 40-nat bound finely: a bound moved a little either way fails.
        let gaps = (0..=120)
            .map(|i| 35.0 + 0.05 * i as f64)
            .chain([0.0, 1.0, 20.0, 700.0, 800.0]);
        for gap in gaps {
            for &hi in &his {
                let lo = hi - gap;
                assert_eq!(log_add(hi, lo).to_bits(), full(hi, lo).to_bits(), "{hi} {lo}");
                assert_eq!(log_add(lo, hi).to_bits(), full(hi, lo).to_bits(), "{lo} {hi}");
            }
        }
        // Near zero the small term still shows, and is kept.
        assert!(log_add(1e-3, 1e-3 - 40.5) > 1e-3);
        assert_eq!(log_add(f64::NEG_INFINITY, -2.0), -2.0);
        assert_eq!(log_add(-2.0, f64::NEG_INFINITY), -2.0);
        assert!(log_add(f64::NAN, 1.0).is_nan() && log_add(1.0, f64::NAN).is_nan());
    }

    #[test]
    fn a_window_sums_in_log_space_as_pairwise_log_adds_do() {
        use crate::rng::Draw;
        let mut rng = crate::rng::stream(5, 0);
        for n in 1..=14 {
            for _ in 0..50 {
                // Spread over 120 nats, so that some terms fall past the 40-nat cut.
                let xs: Vec<f64> = (0..n).map(|_| rng.uniform(-60.0, 60.0)).collect();
                let pairwise = xs.iter().copied().fold(f64::NEG_INFINITY, log_add);
                let at_once = log_sum_exp(&xs);
                assert!(
                    (at_once - pairwise).abs() <= 1e-12 * pairwise.abs().max(1.0),
                    "{xs:?}: {at_once} {pairwise}"
                );
            }
        }
        let ninf = f64::NEG_INFINITY;
        assert_eq!(log_sum_exp(&[]), ninf);
        assert_eq!(log_sum_exp(&[ninf, ninf]), ninf);
        assert_eq!(log_sum_exp(&[ninf, -3.0]), -3.0);
        assert!((log_sum_exp(&[0.0, 0.0]) - 2f64.ln()).abs() < 1e-15);
        assert_eq!(log_sum_exp(&[1.0, f64::INFINITY]), f64::INFINITY);
        assert!(log_sum_exp(&[1.0, f64::NAN, 2.0]).is_nan());
    }

    #[test]
    fn links_come_from_the_fits_that_locate_both_ends_and_else_from_the_arc() {
        let cfg = crate::config::Config::default().geometric;
        let (bin, tol) = (cfg.bin_m, cfg.match_tolerance_m);
        let mut est = GeometricEstimator::new(cfg, [2, 6]);
        // A joint in cell 20 (arc 0.205 m), seen near there in two fits; the tip in one.
        let vertex = |s: f64, z: f64, bend: f64| Vertex {
            s,
            pos: V::new(0.0, 0.0, z),
            bend,
            axis: V::x(),
        };
        let at = 20.5 * bin;
        est.fits = vec![
            FrameFit {
                index: 0,
                base: Some(V::zeros()),
                tip: None,
                // The nearer of two vertices within the tolerance is the joint's.
                vertices: vec![vertex(at - 0.5 * tol, 0.9, 0.1), vertex(at + 0.1 * tol, 0.20, 0.3)],
            },
            FrameFit {
                index: 1,
                base: Some(V::zeros()),
                tip: Some((0.5, V::new(0.0, 0.0, 0.5))),
                vertices: vec![vertex(at, 0.22, 0.5)],
            },
            FrameFit {
                index: 2,
                base: None,
                tip: Some((0.5, V::new(0.0, 0.0, 0.6))),
                vertices: vec![vertex(at + 2.0 * tol, 0.3, 0.9)],
            },
        ];
        let mut cache = LinkCache::default();
        let mut memo = LinkMemo::new(&mut cache);
        let h = est.hypothesis(2, Some(&[20]), 0.45, &mut memo);
        assert_eq!(h.links.len(), 2);
        // Base to joint: the fits 0 and 1 (0.20 and 0.22 m), median and MAD.
        assert!((h.links[0].length_m - 0.21).abs() < 1e-12, "{h:?}");
        assert!(
            (h.links[0].sigma_m - 1.4826 * 0.01 / 2f64.sqrt()).abs() < 1e-12,
            "{h:?}"
        );
        // Joint to tip: fit 1 alone (fit 2 did not locate the joint).
        assert!((h.links[1].length_m - 0.28).abs() < 1e-12, "{h:?}");
        assert_eq!(h.links[1].sigma_m, MIN_SIGMA_M);
        // The joint: located in fits 0 and 1, the last of them gives where; its bend range.
        assert_eq!(h.joints.len(), 1);
        let j = &h.joints[0];
        assert_eq!((j.frame, j.frames, j.range_rad), (1, 2, [0.3, 0.5]));
        assert_eq!(j.position, [0.0, 0.0, 0.22]);
        // A second count with the same first link reads the memo's, the same to the bit.
        let h3 = est.hypothesis(3, Some(&[20, 40]), 0.45, &mut memo);
        assert_eq!(h3.links[0], h.links[0]);
        // No fit locates cell 40: its links fall back on the arc, the last one to the tip's
        // arc (0.45 m), never below the joint's own.
        assert!((h3.links[1].length_m - 20.0 * bin).abs() < 1e-12, "{h3:?}");
        assert!((h3.links[2].length_m - (0.45 - 40.5 * bin)).abs() < 1e-12, "{h3:?}");
        assert_eq!(h3.links[2].sigma_m, ARC_ONLY_SIGMA_M);
        let short = est.hypothesis(3, Some(&[20, 60]), 0.45, &mut memo);
        assert_eq!(short.links[2].length_m, 0.0);
        // Each joint says which one it is: cell 20 is j_0 of three links placed at 20 and 40,
        // and j_1 where no fit locates the first joint (cell 10) and cell 20 is the second.
        assert_eq!((h3.joints.len(), h3.joints[0].joint), (1, 0));
        let late = est.hypothesis(3, Some(&[10, 20]), 0.45, &mut memo);
        assert_eq!(late.joints.len(), 1, "{late:?}");
        assert_eq!((late.joints[0].joint, late.joints[0].position), (1, [0.0, 0.0, 0.22]));
    }

    #[test]
    fn ln_gamma_matches_factorials() {
        for (x, f) in [(1.0, 1.0f64), (2.0, 1.0), (5.0, 24.0), (10.5, 1133278.3889487855)] {
            assert!((ln_gamma(x) - f.ln()).abs() < 1e-8, "{x}");
        }
    }

    #[test]
    fn no_evidence_gives_flat_likelihood() {
        let cfg = crate::config::Config::default().geometric;
        let e = GeometricEstimator::new(cfg, [2, 6]).estimate();
        assert_eq!(e.log_likelihood, vec![0.0; 5]);
    }

    #[test]
    fn best_placement_keeps_spacing_and_finds_peaks() {
        let cfg = crate::config::Config::default().geometric;
        let est = GeometricEstimator::new(cfg, [2, 6]);
        let mut r = vec![-5.0; 100];
        r[30] = 10.0;
        r[32] = 9.0;
        r[70] = 8.0;
        assert_eq!(est.best_placements(&r, &[], 2)[2], Some(vec![30, 70]));
        let ev = est.placement_evidence(&r, &[], 3);
        assert!(ev[2] > ev[1] && ev[2] > ev[3], "{ev:?}");
    }

    #[test]
    fn a_failure_share_bounds_what_any_evidence_can_say() {
        let p = |ll: &[f64]| ll.iter().map(|x| x.exp()).collect::<Vec<f64>>();
        // Overwhelming evidence for the first count: the others keep share / K each.
        let out = p(&with_failure_share(&[0.0, -1e6, -1e6, f64::NEG_INFINITY], 0.02));
        assert!((out[0] - (0.98 + 0.005)).abs() < 1e-12, "{out:?}");
        for q in &out[1..] {
            assert!((q - 0.005).abs() < 1e-12, "{out:?}");
        }
        // No share: the softmax, whatever the offset.
        let out = p(&with_failure_share(&[10.0 + 2f64.ln(), 10.0, 10.0], 0.0));
        for (q, want) in out.iter().zip([0.5, 0.25, 0.25]) {
            assert!((q - want).abs() < 1e-12, "{out:?}");
        }
        // No share, and a count far below the others: finite, not underflowed to -inf.
        let out = with_failure_share(&[0.0, -1000.0], 0.0);
        assert!((out[1] + 1000.0).abs() < 1e-9, "{out:?}");
        // Probabilities sum to one; a NaN stays NaN and takes no part.
        let out = p(&with_failure_share(&[-3.0, f64::NAN, -1.0], 0.1));
        assert!(out[1].is_nan());
        assert!((out[0] + out[2] + 0.1 / 3.0 - 1.0).abs() < 1e-12, "{out:?}");
        // Nothing possible: no evidence at all.
        assert_eq!(with_failure_share(&[f64::NEG_INFINITY; 3], 0.02), vec![0.0; 3]);
    }

    #[test]
    fn a_count_whose_joints_do_not_fit_the_arc_scores_as_the_largest_that_fits() {
        let cfg = crate::config::Config::default().geometric;
        let gap = (cfg.min_joint_spacing_m / cfg.bin_m).round() as usize;
        let est = GeometricEstimator::new(cfg, [2, 6]);
        // Room for one joint `gap` cells from both ends, not for two `gap` apart.
        let r = vec![1.0; 3 * gap - 1];
        let ev = est.placement_evidence(&r, &[], 4);
        assert!(ev[..2].iter().all(|x| x.is_finite()), "{ev:?}");
        assert!(ev[2..].iter().all(|&x| x == f64::NEG_INFINITY), "{ev:?}");
        assert_eq!(est.best_placements(&r, &[], 4)[2], None);
        // The estimate scores those counts as the largest that fits, not -inf or NaN.
        let mut est = est;
        est.frames = 10;
        est.evidence.reserve(10);
        est.grow_cells(r.len());
        est.cells.visible.fill(10);
        // A corner record in the middle cell, where the one joint that fits may go.
        est.cells.corners[r.len() / 2] = 9;
        // Every count then ties with the two links that fit.
        let ll = est.estimate().log_likelihood;
        assert!(ll[0].is_finite(), "{ll:?}");
        assert!(ll[1..].iter().all(|&x| x == ll[0]), "{ll:?}");
    }

    /// Surface points of a bent arm whose tip comes down to touch the support plane
    /// (z = 0), away from the base at the origin; returns the points and the tip.
    fn arm_touching_the_plane() -> (Vec<P>, V) {
        let corners = [
            V::zeros(),
            V::new(0.0, 0.0, 0.4),
            V::new(0.35, 0.0, 0.4),
            V::new(0.35, 0.0, 0.0),
        ];
        (tube(&corners, 0.03), corners[3])
    }

    /// Frame `index` of 30 Hz showing `pts` standing on the plane z = 0, folded into `est`.
    fn observe_on_the_plane(est: &mut GeometricEstimator, index: usize, pts: &[P]) {
        est.observe(&ArmFrame {
            index,
            time_s: index as f64 / 30.0,
            points: pts,
            skeleton: &[],
            support: Some(Plane {
                normal: [0.0, 0.0, 1.0],
                offset: 0.0,
            }),
        });
    }

    /// The side of a tube along `axis` that a camera off to the side sees: points whose
    /// outward normal faces it.
    fn seen_from_the_side(axis: &[V]) -> Vec<P> {
        let camera = V::new(0.3, -2.0, 0.5);
        tube(axis, 0.03)
            .into_iter()
            .filter(|p| {
                let q = v3(p);
                let on = |a: V, b: V| a + (b - a) * ((q - a).dot(&(b - a)) / (b - a).norm_squared()).clamp(0.0, 1.0);
                let c = axis
                    .windows(2)
                    .map(|w| on(w[0], w[1]))
                    .min_by(|x, y| (q - x).norm().total_cmp(&(q - y).norm()))
                    .unwrap_or(q);
                (q - c).dot(&(camera - q)) > 0.0
            })
            .collect()
    }

    /// A two-link arm, 0.5 m up and then 0.4 m bent by `bend_deg` in the x-z plane: the
    /// joint sits at arc 0.5 m.
    fn bent_arm_seen_from_the_side(bend_deg: f64) -> Vec<P> {
        let bend = bend_deg.to_radians();
        let joint = V::new(0.0, 0.0, 0.5);
        seen_from_the_side(&[V::zeros(), joint, joint + V::new(bend.sin(), 0.0, bend.cos()) * 0.4])
    }

    #[test]
    fn a_joint_too_straight_for_corners_is_found_by_its_mean_bend() {
        let support = Plane {
            normal: [0.0, 0.0, 1.0],
            offset: 0.0,
        };
        let arm = bent_arm_seen_from_the_side(8.0);
        // Count 1 or 2 links from 40 frames of the arm bent by 8°, below the 15° a corner
        // needs; `share` is the prior share of joints that bend too little for corners.
        let count = |share: f64| {
            let cfg = GeometricConfig {
                small_bend_share: share,
                ..GeometricConfig::default()
            };
            let mut g = GeometricEstimator::new(cfg.clone(), [1, 2]);
            for k in 0..40 {
                let fit = fit_frame(&cfg, k, &arm, support, None, None);
                if let Some((_, ev)) = &fit {
                    assert!(ev.corners.is_empty(), "an 8° bend shows no corner: {:?}", ev.corners);
                }
                g.fold(fit);
            }
            let peak = g
                .bend_contrast()
                .iter()
                .enumerate()
                .filter(|x| x.1.is_finite())
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|(c, &a)| ((c as f64 + 0.5) * cfg.bin_m, a));
            let ll = g.estimate().log_likelihood;
            (if ll[1] > ll[0] { 2 } else { 1 }, peak)
        };
        let (links, peak) = count(GeometricConfig::default().small_bend_share);
        let (s, contrast) = peak.unwrap_or_default();
        // The curve cuts the bend a little, so its arc reads short of the joint's 0.5 m.
        assert!(
            (s - 0.5).abs() < 0.06 && contrast > 4.0,
            "bump {contrast:.1}° at {s:.2} m"
        );
        assert_eq!(links, 2, "the bump is a joint");
        // With no room for such joints, the corner record alone sees one straight link.
        assert_eq!(count(1e-12).0, 1);
    }

    #[test]
    fn the_last_stretch_of_a_frame_that_reaches_the_far_end_is_no_evidence() {
        let support = Plane {
            normal: [0.0, 0.0, 1.0],
            offset: 0.0,
        };
        // A joint at arc 0.5 m with only 0.15 m of link after it.
        let joint = V::new(0.0, 0.0, 0.5);
        let arm = seen_from_the_side(&[V::zeros(), joint, joint + V::new(0.15, 0.0, 0.0)]);
        let mut cfg = crate::config::Config::default().geometric;
        let evidence = |cfg: &GeometricConfig, far_end: Option<f64>| {
            let (_, ev) = fit_frame(cfg, 0, &arm, support, None, far_end).unwrap();
            let at_joint = ev.corners.iter().any(|s| (s - 0.5).abs() < 0.05);
            (at_joint, ev.visible(0.48), ev.arc_max)
        };
        // The default cut leaves the joint's corner in.
        let (kept, seen, end) = evidence(&cfg, None);
        assert!(kept && seen, "the joint 15 cm before the end counts");
        // A cut past the joint takes its corner and the arc it sits on...
        cfg.tip_cut_m = 0.2;
        assert_eq!(evidence(&cfg, None), (false, false, end));
        assert_eq!(evidence(&cfg, Some(end)), (false, false, end));
        // ...only where the frame reaches the far end: one whose curve ends short of where
        // the others end (an occluded or cut-off arm) has no end cap there.
        assert_eq!(evidence(&cfg, Some(end + 0.2)), (true, true, end));
        // 0 turns the rule off.
        cfg.tip_cut_m = 0.0;
        assert_eq!(evidence(&cfg, None), (true, true, end));
    }

    #[test]
    fn the_corner_a_sharp_fold_adds_before_its_joint_counts_for_nothing() {
        let support = Plane {
            normal: [0.0, 0.0, 1.0],
            offset: 0.0,
        };
        let mut cfg = crate::config::Config::default().geometric;
        let corners = |cfg: &GeometricConfig, bend: f64| {
            let (_, ev) = fit_frame(cfg, 0, &bent_arm_seen_from_the_side(bend), support, None, None).unwrap();
            ev.corners
        };
        // Folded by 150°, the surfaces meet about 15 cm before the joint (arc 0.5 m): the
        // walk crosses there, and the curve turns twice before the joint.
        cfg.fold_deg = 180.0;
        let unruled = corners(&cfg, 150.0);
        let near = |c: &[f64]| {
            c.iter()
                .copied()
                .filter(|s| (0.3..0.55).contains(s))
                .collect::<Vec<_>>()
        };
        assert_eq!(near(&unruled).len(), 2, "two corners at the fold: {unruled:?}");
        cfg.fold_deg = 130.0;
        let ruled = corners(&cfg, 150.0);
        assert_eq!(near(&ruled), near(&unruled)[1..], "only the later is kept: {ruled:?}");
        // Two right angles 0.3 m apart also turn the curve by 180°, but no fold is that
        // long: both corners stay.
        let u = seen_from_the_side(&[
            V::zeros(),
            V::new(0.0, 0.0, 0.5),
            V::new(0.3, 0.0, 0.5),
            V::new(0.3, 0.0, 0.1),
        ]);
        let (_, ev) = fit_frame(&cfg, 0, &u, support, None, None).unwrap();
        // (The curve cuts each corner, so the arcs read a few centimetres short.)
        assert_eq!(ev.corners.len(), 2, "{:?}", ev.corners);
        for (s, joint) in ev.corners.iter().zip([0.5, 0.8]) {
            assert!((s - joint).abs() < 0.07, "a corner at {joint} m: {:?}", ev.corners);
        }
    }

    #[test]
    fn the_walk_starts_at_the_base_when_the_tip_also_meets_the_plane() {
        let cfg = crate::config::Config::default().geometric;
        let (pts, tip) = arm_touching_the_plane();
        let height = |p: &P| p[2] as f64;
        let near = |c: V| -> Vec<usize> { (0..pts.len()).filter(|&i| (v3(&pts[i]) - c).norm() < 0.06).collect() };
        for (hint, start, end) in [(V::zeros(), V::zeros(), tip), (tip, tip, V::zeros())] {
            let (arc, contacts) = geodesic_from_base(&cfg, &pts, &height, Some(hint)).unwrap();
            assert_eq!(contacts.len(), 2, "base and tip are both contacts: {contacts:?}");
            let at = |c: V| median(&near(c).iter().map(|&i| arc[i]).collect::<Vec<_>>()).unwrap();
            assert!(
                at(start) < 0.05,
                "the walk should start at {start:?}, arc there {}",
                at(start)
            );
            // Two 0.4 m links and one of 0.35 m lie between the contacts.
            assert!(at(end) > 1.0, "the far contact is {} m along the arm", at(end));
        }
    }

    #[test]
    fn pieces_cut_off_by_occlusion_are_walked_in_order_of_nearness() {
        let cfg = crate::config::Config::default().geometric;
        let (mut pts, tip) = arm_touching_the_plane();
        // An occluder hides 6 cm of the top link (wider than any graph edge), and a stray
        // speck floats far off: both pieces must still be reached, the near one first.
        pts.retain(|p| !(p[2] > 0.35 && (0.15..0.21).contains(&p[0])));
        let speck = [2.0f32, 2.0, 2.0];
        pts.push(speck);
        let height = |p: &P| p[2] as f64;
        let (arc, _) = geodesic_from_base(&cfg, &pts, &height, Some(V::zeros())).unwrap();
        assert!(arc.iter().all(|a| a.is_finite()), "every piece is reached");
        let near_tip: Vec<f64> = (0..pts.len())
            .filter(|&i| (v3(&pts[i]) - tip).norm() < 0.06)
            .map(|i| arc[i])
            .collect();
        let at_tip = median(&near_tip).unwrap();
        // Two 0.4 m links and one of 0.35 m, the gap bridged by about its width.
        assert!((1.05..1.35).contains(&at_tip), "arc at the far contact {at_tip}");
        let at_speck = arc[pts.len() - 1];
        assert!(
            at_speck > at_tip,
            "the far speck joins last, from the nearest reached point: {at_speck}"
        );
    }

    #[test]
    fn the_fits_kept_for_lengths_stay_within_the_history() {
        let mut cfg = crate::config::Config::default().geometric;
        cfg.history_frames = 5;
        let mut est = GeometricEstimator::new(cfg, [2, 6]);
        let (pts, _) = arm_touching_the_plane();
        for index in 0..12 {
            observe_on_the_plane(&mut est, index, &pts);
        }
        assert_eq!(est.frames, 12);
        assert_eq!(est.fits.len(), 5, "fits beyond the history are dropped");
        assert!(est.arc_ends.len() <= 5 && est.tip_arcs.len() <= 5);
        assert_eq!(est.fits.last().map(|f| f.index), Some(11), "the newest fit is kept");
        // The corner record behind the count still holds every frame.
        assert_eq!(est.cells.visible.iter().copied().max(), Some(12));
    }

    #[test]
    fn the_link_cache_matches_a_rebuild_whatever_each_estimate_reads() {
        use crate::rng::Draw;
        let mut rng = crate::rng::stream(3, 0);
        let bin = crate::config::Config::default().geometric.bin_m;
        let ends = [End::Base, End::Joint(20), End::Joint(40), End::Joint(60), End::Tip];
        for history in [1, 4] {
            let mut cfg = crate::config::Config::default().geometric;
            cfg.history_frames = history;
            let mut est = GeometricEstimator::new(cfg, [2, 6]);
            for index in 0..40 {
                // Each fit finds some of the three joints, near their cells, and the base
                // and the tip only now and then.
                let mut vertices = Vec::new();
                for (k, c) in [20.5, 40.5, 60.5].into_iter().enumerate() {
                    if rng.uniform(0.0, 1.0) < 0.7 {
                        let s = c * bin + rng.uniform(-0.03, 0.03);
                        let pos = V::new(rng.uniform(-0.01, 0.01), 0.0, 0.2 * (k + 1) as f64);
                        vertices.push(Vertex {
                            s,
                            pos,
                            bend: rng.uniform(0.2, 1.0),
                            axis: V::x(),
                        });
                    }
                }
                let coin = |rng: &mut crate::rng::SimRng| rng.uniform(0.0, 1.0) < 0.8;
                let fit = FrameFit {
                    index,
                    base: coin(&mut rng).then(V::zeros),
                    tip: coin(&mut rng).then(|| (0.8, V::new(0.0, 0.0, 0.8 + rng.uniform(0.0, 0.01)))),
                    vertices,
                };
                est.keep_fit(fit);
                // Each estimate reads a few links and joints, so keys leave and come back.
                let reads: Vec<(End, End)> = (0..3)
                    .map(|_| {
                        let i = rng.int_in(0, 3);
                        (ends[i], ends[rng.int_in(i + 1, 4)])
                    })
                    .collect();
                let mut kept = est.link_cache.borrow_mut();
                let mut memo = LinkMemo::new(&mut kept);
                let mut fresh = LinkCache::default();
                let mut rebuilt = LinkMemo::new(&mut fresh);
                for &(a, b) in &reads {
                    let (x, y) = (memo.link(&est, a, b, 0.8), rebuilt.link(&est, a, b, 0.8));
                    assert_eq!(format!("{x:?}"), format!("{y:?}"), "history {history} frame {index}");
                    if let End::Joint(c) = a {
                        let (x, y) = (memo.joint(&est, c), rebuilt.joint(&est, c));
                        assert_eq!(format!("{x:?}"), format!("{y:?}"), "history {history} frame {index}");
                    }
                }
                memo.finish();
                for m in kept.cells.values() {
                    assert_eq!(m.len(), est.fits.len());
                }
                for l in kept.links.values() {
                    assert_eq!(
                        (l.per_fit.len(), l.measured),
                        (est.fits.len(), l.per_fit.iter().flatten().count())
                    );
                }
            }
            assert_eq!(est.fits.len(), history);
        }
    }

    #[test]
    fn links_kept_across_frames_match_a_rescan_of_the_kept_fits() {
        let mut cfg = crate::config::Config::default().geometric;
        cfg.history_frames = 4;
        let mut est = GeometricEstimator::new(cfg, [2, 6]);
        let mut links_seen = 0;
        for index in 0..14 {
            // The bend changes frame to frame, so the fits measure different lengths and
            // the oldest leave the history from frame 4 on.
            let pts = bent_arm_seen_from_the_side(30.0 + 4.0 * index as f64);
            observe_on_the_plane(&mut est, index, &pts);
            let kept = est.estimate();
            links_seen = links_seen.max(est.link_cache.borrow().links.len());
            let rescan = GeometricEstimator {
                link_cache: Default::default(),
                ..est.clone()
            };
            assert_eq!(kept.hypotheses, rescan.estimate().hypotheses, "frame {index}");
            for l in est.link_cache.borrow().links.values() {
                assert_eq!(l.per_fit.len(), est.fits.len(), "frame {index}");
            }
        }
        assert!(
            est.fits.len() == 4 && links_seen > 0,
            "{} fits, {links_seen} links",
            est.fits.len()
        );
        let two = est
            .estimate()
            .hypotheses
            .into_iter()
            .find(|h| h.link_count == 2)
            .unwrap();
        assert!(two.links.iter().all(|l| l.sigma_m != ARC_ONLY_SIGMA_M), "{two:?}");
    }

    #[test]
    fn the_tip_is_found_whether_the_last_link_faces_the_camera_or_points_away() {
        let (r, len) = (0.04, 0.5);
        let start = V::new(0.1, -0.2, 2.0);
        let sight = start.normalize();
        let across = sight.cross(&V::x()).normalize();
        // cos of the angle between the link and the line of sight: toward the camera, across
        // it, away from it, and nearly end-on away (past `TIP_END_ON`: no tip is read).
        for (cos, found) in [(-0.6, true), (0.0, true), (0.5, true), (0.8, true), (0.95, false)] {
            let dir = (sight * cos + across * (1.0f64 - cos * cos).sqrt()).normalize();
            let end = start + dir * len;
            let u = dir.cross(&sight).try_normalize(1e-9).unwrap_or(across);
            let v = dir.cross(&u);
            // The capsule's surface points whose normal faces the camera at the origin.
            let mut reach = f64::NEG_INFINITY;
            let mut see = |p: V, n: V| {
                if n.dot(&-p) > 0.0 {
                    reach = reach.max((p - start).dot(&dir));
                }
            };
            for i in 0..=200 {
                for k in 0..72 {
                    let phi = k as f64 * std::f64::consts::TAU / 72.0;
                    let ring = u * phi.cos() + v * phi.sin();
                    see(start + dir * (len * i as f64 / 200.0) + ring * r, ring);
                    let theta = std::f64::consts::FRAC_PI_2 * i as f64 / 200.0;
                    let n = ring * theta.cos() + dir * theta.sin();
                    see(end + n * r, n);
                }
            }
            let axis = Axis {
                point: start,
                dir,
                radius: Some(r),
            };
            match tip_of(&axis, r, reach) {
                Some(tip) => {
                    assert!(found, "cos {cos}: an end-on link shows no tip, got {tip:?}");
                    let err = (tip - end).norm();
                    assert!(err < 0.003, "cos {cos}: tip {err} m from the link's end");
                }
                None => assert!(!found, "cos {cos}: the tip shows but was not read"),
            }
        }
    }

    #[test]
    fn the_geometric_circle_fit_undoes_the_algebraic_pull_toward_the_visible_arc() {
        // The camera-facing third of a 3 cm link's cross-section, with depth noise along
        // the line of sight (y) as a depth camera gives it.
        let (r, centre) = (0.03, (0.004, -0.002));
        let mut state = 99u64;
        let mut gauss = || {
            // Sum of uniforms: near enough to normal for a fit test, and seeded.
            (0..12)
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (state >> 11) as f64 / (1u64 << 53) as f64
                })
                .sum::<f64>()
                - 6.0
        };
        let xy: Vec<(f64, f64)> = (0..400)
            .map(|i| {
                let phi = std::f64::consts::FRAC_PI_2 + (i as f64 / 399.0 - 0.5) * 2.0;
                (centre.0 + r * phi.cos(), centre.1 + r * phi.sin() + 0.004 * gauss())
            })
            .collect();
        let kasa = kasa_circle(&xy).unwrap();
        let fit = refine_circle(&xy, kasa);
        let off = |c: V| ((c.x - centre.0).powi(2) + (c.y - centre.1).powi(2)).sqrt();
        assert!(
            off(fit) < 0.5 * off(kasa),
            "centre {} m off, Kåsa {} m",
            off(fit),
            off(kasa)
        );
        assert!(
            (fit.z - r).abs() < (kasa.z - r).abs(),
            "radius {} against Kåsa {}",
            fit.z,
            kasa.z
        );
        // A start it cannot improve on stays where it was.
        assert_eq!(refine_circle(&[(0.0, 0.0)], kasa), kasa);
    }

    /// A straight centre curve in 1 cm bins whose part past `s = 0.5` turns by `turn`.
    fn hinged_curve(turn: f64, noise: &mut impl crate::rng::Draw, sigma: f64) -> Vec<(f64, V)> {
        (0..100)
            .map(|k| {
                let s = k as f64 * 0.01;
                let r = (s - 0.5).max(0.0);
                let p = V::new(s.min(0.5) + r * turn.cos(), r * turn.sin(), 0.0);
                let jitter = V::new(noise.uniform(-sigma, sigma), noise.uniform(-sigma, sigma), 0.0);
                (s, p + jitter)
            })
            .collect()
    }

    #[test]
    fn motion_begins_at_the_joint_that_turned() {
        let cfg = GeometricConfig::default();
        let mut rng = crate::rng::stream(11, 0);
        let old = hinged_curve(0.3, &mut rng, 0.002);
        let new = hinged_curve(0.3 + 5f64.to_radians(), &mut rng, 0.002);
        let s0 = motion_onset(&cfg, &old, &new).expect("an onset");
        assert!((s0 - 0.5).abs() <= 0.03, "onset at {s0}");
        // Noise alone, or the whole curve displaced alike, is no hinge.
        let again = hinged_curve(0.3, &mut rng, 0.002);
        assert_eq!(motion_onset(&cfg, &old, &again), None);
        let shifted: Vec<_> = old.iter().map(|&(s, p)| (s, p + V::new(0.0, 0.0, 0.03))).collect();
        assert_eq!(motion_onset(&cfg, &old, &shifted), None);
        // A part that came into view past the earlier curve's end is no motion.
        let shorter = &old[..70];
        assert_eq!(motion_onset(&cfg, shorter, &again), None);
        // Nor is a stray last point.
        let mut spike = again.clone();
        if let Some(last) = spike.last_mut() {
            last.1.y += 0.05;
        }
        assert_eq!(motion_onset(&cfg, &old, &spike), None);
    }

    #[test]
    fn frames_of_a_turning_joint_put_their_onsets_in_its_cell() {
        let cfg = GeometricConfig::default();
        let mut g = GeometricEstimator::new(cfg.clone(), [2, 6]);
        let mut rng = crate::rng::stream(12, 0);
        let frames = 10;
        for k in 0..frames {
            let curve = hinged_curve(0.3 + (2.0 * k as f64).to_radians(), &mut rng, 0.001);
            let ev = FrameEvidence {
                arc_max: 0.99,
                spans: vec![[0.0, 0.99]],
                corners: Vec::new(),
                contacts: Vec::new(),
                curve,
                bends: Vec::new(),
            };
            let fit = FrameFit {
                index: k,
                base: None,
                tip: None,
                vertices: Vec::new(),
            };
            g.fold(Some((fit, ev)));
        }
        // Every frame from the lag on compares curves 6° apart.
        let expected = frames - cfg.motion_lag_frames as u32;
        assert_eq!(g.onset_frames, expected);
        let at = |c: usize| g.cells.onsets[c];
        assert_eq!(at(50), expected, "onsets per cell: {:?}", g.cells.onsets);
        assert_eq!(at(20) + at(80), 0);
    }

    #[test]
    fn a_broad_cluster_of_corners_is_one_joint_and_two_strong_ones_are_two() {
        // Joints sit at least 8 cm apart (cells of 1 cm); the spill reach is 13 cells.
        // The most likely count, and its most likely placement.
        let joints = |spill: [f64; 2], corners: &[(usize, u32)]| {
            let cfg = GeometricConfig {
                spill_corner_prior: spill,
                ..GeometricConfig::default()
            };
            let mut g = GeometricEstimator::new(cfg, [2, 6]);
            g.grow_cells(150);
            g.cells.visible.fill(100);
            for &(c, n) in corners {
                g.cells.corners[c] = n;
            }
            let (ratios, excess) = g.cell_log_ratios();
            let ev = g.placement_evidence(&ratios, &excess, 3);
            let n = (0..=3).max_by(|&a, &b| ev[a].total_cmp(&ev[b])).unwrap_or(0);
            (n, g.best_placements(&ratios, &excess, 3)[n].clone())
        };
        // A fold's corners, scattered over 12 cm: each cell counts those within 2.5 cm, a
        // quarter to a third of the frames.
        let broad: Vec<(usize, u32)> = (40..52).map(|c| (c, 25 + (c % 3) as u32 * 5)).collect();
        // A short link: two joints 10 cm apart, each showing a corner in most frames.
        let short = [(40, 80), (41, 30), (50, 75), (51, 25)];
        let spill = GeometricConfig::default().spill_corner_prior;
        let (n, at) = joints(spill, &broad);
        assert_eq!(n, 1);
        assert!(at.is_some_and(|p| (40..52).contains(&p[0])), "inside the cluster");
        // The pair term applies here too (10 cells apart), and the peaks win.
        assert_eq!(joints(spill, &short), (2, Some(vec![40, 50])));
        // Spill-over no likelier than a stray corner (the false-corner prior): the broad
        // cluster reads as two joints, which is what the pair term is for.
        let off = GeometricConfig::default().false_corner_prior;
        assert_eq!(joints(off, &broad).0, 2);
    }

    #[test]
    fn a_dip_between_two_peaks_parts_them_where_a_shoulder_stays_spill_over() {
        let spilled = |dip: f64, rate: &[f64], i: usize| {
            let cfg = GeometricConfig {
                spill_dip: dip,
                ..GeometricConfig::default()
            };
            GeometricEstimator::new(cfg, [2, 6]).overshadowed(rate, i, 13)
        };
        // A short link: a weaker joint 8 cells from a stronger one, no corners between.
        let mut parted = vec![0.0; 30];
        parted[10] = 0.9;
        parted[18] = 0.5;
        // A rounded bend: the same two rates, joined by a run of corners.
        let mut shoulder = parted.clone();
        shoulder[11..18].fill(0.3);
        assert!(!spilled(0.2, &parted, 18), "a dip parts them");
        assert!(spilled(0.2, &shoulder, 18), "corners run on from the stronger cell");
        // Without the exemption the weaker cell is spill-over either way, and the
        // stronger one never is.
        assert!(spilled(0.0, &parted, 18));
        assert!(!spilled(0.2, &parted, 10) && !spilled(0.0, &shoulder, 10));
        // The reach (13 cells) holds on both sides, up to the ends of the record.
        for (strong, weak, within) in [(12, 25, true), (11, 25, false), (38, 25, true), (39, 25, false)] {
            let mut r = vec![0.0; 40];
            (r[strong], r[weak]) = (0.9, 0.5);
            assert_eq!(spilled(0.0, &r, weak), within, "strong {strong}, weak {weak}");
        }
        let mut ends = vec![0.0; 40];
        (ends[0], ends[10], ends[39], ends[30]) = (0.5, 0.9, 0.5, 0.9);
        assert!(spilled(0.0, &ends, 0) && spilled(0.0, &ends, 39));
        assert!(!spilled(0.2, &ends, 0) && !spilled(0.2, &ends, 39));
    }

    #[test]
    fn onsets_that_recur_support_a_joint_and_their_absence_costs_little() {
        let mut g = GeometricEstimator::new(GeometricConfig::default(), [2, 6]);
        g.grow_cells(100);
        g.cells.visible.fill(50);
        let shape_only = g.cell_log_ratios().0;
        g.onset_frames = 40;
        g.cells.onsets[50] = 20;
        let r: Vec<f64> = g
            .cell_log_ratios()
            .0
            .iter()
            .zip(&shape_only)
            .map(|(a, b)| a - b)
            .collect();
        assert!(r[50] > 5.0, "a cell with recurring onsets: {}", r[50]);
        assert!(r[20] < 0.0 && r[20] > -1.0, "a cell without: {}", r[20]);
    }

    #[test]
    fn the_base_is_the_contact_that_stays() {
        let cfg = crate::config::Config::default().geometric;
        let mut est = GeometricEstimator::new(cfg, [2, 6]);
        let base = V::new(0.1, 0.2, 0.0);
        for k in 0..10 {
            // The tip touches the plane in a different place every frame.
            est.contacts.note(&[base, V::new(0.5 + 0.1 * k as f64, 0.0, 0.0)]);
        }
        est.contacts.note(&[V::new(2.0, 0.0, 0.0)]);
        assert!((est.contacts.base().unwrap() - base).norm() < 1e-9);
    }
}
