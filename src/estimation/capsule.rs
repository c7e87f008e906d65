//! Capsule-chain fit: each frame's arm points are fitted, for every link count, by a chain
//! of capsules (the links' own shape: a cylinder with round ends), and a count's evidence is
//! how well its chain fits the surface, less a price per joint.
//!
//! The geometric estimator reads corners off a centre curve, which rounds every bend; a
//! union of capsules is the arm's surface itself, so a straight link split in two fits no
//! better than one, while a joint bent a few degrees moves every point past it.

use std::collections::VecDeque;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use crate::config::{CapsuleConfig, GeometricConfig};
use crate::estimation::geometric::{Contacts, geodesic_from_base, with_failure_share};
use crate::estimation::{ArmFrame, Estimate, Estimator, Hypothesis, JointEstimate, LinkEstimate, P};
use crate::stats::{median_deviation_sorted, quantile_sorted};

type V = Vector3<f64>;
/// The cost pass's arithmetic: twice the lanes of f64 down the arrays. Coordinates are
/// held relative to the cloud's own origin (an arm's length off at most), where f32 rounds
/// to well under a micrometre against the sensor's millimetres; the cost is summed in f64.
type F = f32;

/// The base stands still: a prior of this sigma ties each frame's base to the contact.
const BASE_SIGMA_M: f64 = 0.01;
/// Loose prior on a link's radius: mean and sigma, metres.
const RADIUS_PRIOR_M: f64 = 0.03;
const RADIUS_SIGMA_M: f64 = 0.03;
/// The priors' weights (inverse variances) in the objective.
const BASE_WEIGHT: f64 = 1.0 / (BASE_SIGMA_M * BASE_SIGMA_M);
const RADIUS_WEIGHT: f64 = 1.0 / (RADIUS_SIGMA_M * RADIUS_SIGMA_M);
/// Fits whose link lengths are kept (10 s at 30 Hz): a long watch's memory stays bounded.
const LENGTH_HISTORY: usize = 300;
/// Most centre-curve bins (40 m of arc at the default 2 cm).
const MAX_CURVE_BINS: usize = 2000;
/// Least sigma reported for a link length, metres.
const MIN_LENGTH_SIGMA_M: f64 = 0.001;
/// A chain longer than the walk's reach plus this is held back by a stiff prior, metres: it
/// follows the arm's surface from the base, so it cannot be much longer than that path, and
/// nothing else stops links parked where no point is from folding out metres away.
const REACH_SLACK_M: f64 = 0.1;
/// The weight of that prior (per squared metre past the bound).
const REACH_WEIGHT: f64 = 1.0 / (0.01 * 0.01);
/// Levenberg–Marquardt stops after a step that lowers the objective by less than this,
/// nats (a frame's cost is a few hundred; counts are told apart by several).
const CONVERGED_NATS: f64 = 0.01;
/// A refit must beat what a kept frame recorded by this much to replace it, nats: the walk
/// back stops at the first frame the new chain does not clearly better, rather than run on
/// through frames that gain a rounding's worth (a frame's cost is a few hundred).
const REFIT_GAIN_NATS: f64 = 1.0;

/// One frame's chain for one count: vertices base..tip and a radius per link.
#[derive(Debug, Clone)]
struct Fit {
    verts: Vec<V>,
    radii: Vec<f64>,
    cost: f64,
}

/// One count's record: its last fit (the next frame's start), the summed cost (read only by
/// the debug log), the summed per-frame evidence (a refitted frame's at its refit), the
/// link lengths of the last `LENGTH_HISTORY` fits, its joints and its lag behind the leader.
#[derive(Debug, Clone, Default)]
struct Track {
    last: Option<Fit>,
    cost_sum: f64,
    evidence: f64,
    lengths: VecDeque<Vec<f64>>,
    joints: Vec<JointRecord>,
    /// The leading count when this count was last fitted, and that fit's cost less the
    /// leader's: a frame the count lapses in (under the same leader) records the leader's
    /// cost there plus this.
    lag: Option<(usize, f64)>,
}

/// One joint of a count's chain across the frames it was fitted in.
#[derive(Debug, Clone, Copy)]
struct JointRecord {
    /// The last frame fitted, its centre there and the bend plane's normal.
    frame: u32,
    position: V,
    axis: V,
    /// Smallest and largest bend seen, radians.
    range: [f64; 2],
    frames: u32,
}

/// A frame kept for refitting: its points, what held its fits, and each count's cost there
/// (as scored: a count with no fit carries the next smaller count's, a count that lapsed
/// the leader's plus its lag).
#[derive(Debug, Clone)]
struct KeptFrame {
    index: usize,
    cloud: Cloud,
    base: Option<V>,
    reach: f64,
    costs: Vec<f64>,
}

/// Training-free estimator that fits a capsule chain per count to every frame.
#[derive(Debug, Clone)]
pub struct CapsuleEstimator {
    walk: GeometricConfig,
    cfg: CapsuleConfig,
    min_links: u32,
    max_links: u32,
    frames: u32,
    tracks: Vec<Track>,
    /// Where the arm met the support plane: the base is the contact that stays.
    contacts: Contacts,
    /// Cost-pass buffers kept across frames (sized once, not allocated and filled per fit):
    /// the two a fit swaps between; the merge search, run before its fit, uses the first.
    fit_scratch: [Nearest; 2],
    /// The last `backfill_frames` frames, oldest first: a count that finds a better basin
    /// refits them from its new chain, so that frames its old basin lost are not held
    /// against it for good.
    kept: VecDeque<KeptFrame>,
    /// Each count's last frame's evidence less that frame's best.
    gaps: Vec<f64>,
}

impl CapsuleEstimator {
    /// An estimator choosing among `link_counts[0]..=link_counts[1]` links; `walk` configures
    /// the geodesic walk that orders the points from the base.
    pub fn new(cfg: CapsuleConfig, walk: GeometricConfig, link_counts: [usize; 2]) -> Self {
        let min_links = link_counts[0].max(1) as u32;
        let max_links = link_counts[1].max(link_counts[0]).max(1) as u32;
        Self {
            walk,
            cfg,
            min_links,
            max_links,
            frames: 0,
            tracks: vec![Track::default(); (max_links - min_links + 1) as usize],
            contacts: Contacts::default(),
            fit_scratch: Default::default(),
            kept: VecDeque::new(),
            gaps: Vec::new(),
        }
    }

    /// Refits count `i` on the kept frames, newest first, from its last chain (this frame's),
    /// while each refit beats the cost that frame recorded; each frame it beats is rescored
    /// for every count, and the evidence moves by the difference.
    fn backfill(&mut self, i: usize) {
        let Some(last) = &self.tracks[i].last else { return };
        let (mut verts, mut radii) = (last.verts.clone(), last.radii.clone());
        let (prm, min_links) = (&self.cfg, self.min_links);
        let mut refitted = 0;
        let mut gained = 0.0;
        for kept in self.kept.iter_mut().rev() {
            let fit = refine(
                &kept.cloud,
                verts,
                radii,
                kept.base,
                kept.reach,
                prm,
                &mut self.fit_scratch,
            );
            if fit.cost >= kept.costs[i] - REFIT_GAIN_NATS {
                break;
            }
            gained += kept.costs[i] - fit.cost;
            rescore_kept(&mut self.tracks, kept, i, fit.cost, min_links, prm);
            trace_costs("refit", kept.index, &kept.costs);
            refitted += 1;
            (verts, radii) = (fit.verts, fit.radii);
        }
        tracing::debug!(
            "capsule backfill {} links: {refitted} frames, {gained:.1} nats",
            min_links as usize + i
        );
    }
}

/// Sets count `i`'s cost in `kept` to `cost`, and moves every track's evidence by what that
/// changes in the frame's evidence.
fn rescore_kept(tracks: &mut [Track], kept: &mut KeptFrame, i: usize, cost: f64, min_links: u32, prm: &CapsuleConfig) {
    let before = costs_evidence(&kept.costs, min_links, prm);
    kept.costs[i] = cost;
    let after = costs_evidence(&kept.costs, min_links, prm);
    for ((track, a), b) in tracks.iter_mut().zip(after).zip(before) {
        track.evidence += a - b;
    }
}

/// One frame's evidence for each count from its fits' `costs` (the first for `min_links`):
/// `frame_scores` at the joint price, then `frame_evidence` at the floor.
fn costs_evidence(costs: &[f64], min_links: u32, prm: &CapsuleConfig) -> Vec<f64> {
    frame_evidence(&frame_scores(costs, min_links, prm.joint_penalty), prm.frame_floor_nats)
}

/// Traces a frame's costs per count, for rescoring offline (docs/experiments.md).
fn trace_costs(what: &str, index: usize, costs: &[f64]) {
    if tracing::enabled!(tracing::Level::TRACE) {
        let c: Vec<String> = costs.iter().map(|c| format!("{c:.3}")).collect();
        tracing::trace!("capsule {what} {index} costs {}", c.join(" "));
    }
}

/// Largest incidence the noise model is read at: beyond it the grazing term explodes, and
/// the camera returns nothing past about 82 degrees anyway.
const MAX_INCIDENCE_RAD: f64 = 80.0 * std::f64::consts::PI / 180.0;
/// Its cosine (cos 80°).
const MAX_INCIDENCE_COS: f64 = 0.173_648_177_666_930_4;

/// One point and its sensor noise (NOTES.md's Kinect v2 model, as `sim::render` draws it):
/// the depth's sigma grows where the ray grazes the surface and moves the point along its
/// ray, and the pixel's lateral jitter moves it across the optical axis, so a point on a
/// link's silhouette is several times less sure than one facing the camera.
#[derive(Debug, Clone, Copy)]
struct Sample {
    at: V,
    /// The point's range, metres.
    range: f64,
    /// Along the ray: the sigma head-on and the grazing term's factor (the depth's, scaled
    /// by range over depth); across the optical axis: the lateral sigma; and the least
    /// sigma, metres.
    axial: f64,
    grazing: f64,
    lateral: f64,
    floor: f64,
}

impl Sample {
    /// The point's noise model at depth `at.z` (Fankhauser et al.'s formula, millimetres in,
    /// metres out), all scaled by `scale`.
    fn new(at: V, lateral_rad: f64, floor: f64, scale: f64) -> Self {
        let range = at.norm();
        // Behind or at the camera there is no depth to read: the range stands in.
        let z = if at.z > 1e-6 { at.z } else { range };
        let along = if z > 1e-12 { range / z } else { 1.0 };
        Self {
            at,
            range,
            axial: scale * along * (1.5 - 0.5 * z + 0.3 * z * z) * 1e-3,
            grazing: scale * along * 0.1 * z * z.sqrt() * 1e-3,
            lateral: scale * lateral_rad * z,
            floor: scale * floor,
        }
    }

    /// Sigma of the point's distance along the surface normal `normal` (unit; zero when the
    /// point lies on a link's axis, read as head-on), in the cost pass's arithmetic.
    #[cfg(test)]
    fn sigma(&self, normal: &V) -> f64 {
        let cloud = Cloud::new([*self]);
        let ray = (cloud.ray[0][0], cloud.ray[1][0], cloud.ray[2][0]);
        let u = (normal.x as F, normal.y as F, normal.z as F);
        let noise = [cloud.axial[0], cloud.grazing[0], cloud.lateral[0], cloud.floor[0]];
        f64::from(sigma_along(ray, u, noise))
    }
}

/// Sigma of a point's distance along the unit normal `u` (zero when the point lies on a
/// link's axis, read as head-on), from the unit `ray` from the camera to the point (zero
/// at the camera) and its `Sample` terms `[axial, grazing, lateral, floor]`. Scalar
/// arithmetic, inlined into the cost pass's loop down arrays, which vectorises it.
#[inline(always)]
fn sigma_along(ray: (F, F, F), u: (F, F, F), [axial, grazing, lateral, floor]: [F; 4]) -> F {
    let facing = ray.0 * ray.0 + ray.1 * ray.1 + ray.2 * ray.2 > 0.5 && u.0 * u.0 + u.1 * u.1 + u.2 * u.2 > 0.5;
    let cos = if facing {
        (u.0 * ray.0 + u.1 * ray.1 + u.2 * ray.2).abs().min(1.0)
    } else {
        1.0
    };
    let grazed = cos < MAX_INCIDENCE_COS as F;
    let theta = if grazed { MAX_INCIDENCE_RAD as F } else { acos_unit(cos) };
    let cos = if grazed { MAX_INCIDENCE_COS as F } else { cos };
    // The jitter lies in the image plane: its share of the normal is the normal's part
    // across the optical axis.
    let across = if facing { (1.0 - u.2 * u.2).max(0.0) } else { 0.0 };
    let g = std::f32::consts::FRAC_PI_2 - theta;
    let axial = axial + grazing * theta * theta / (g * g);
    (axial * axial * cos * cos + lateral * lateral * across)
        .sqrt()
        .max(floor)
}

/// `acos` on [0, 1] to 2e-8 rad in exact arithmetic, f32's rounding on top (Abramowitz
/// and Stegun 4.4.46): libm's took a tenth of the frame, read once per point per cost pass.
#[inline]
fn acos_unit(x: F) -> F {
    // The published coefficients, rounded to f32 once.
    const A: [F; 8] = [
        1.570_796_305_0_f64 as F,
        -0.214_598_801_6_f64 as F,
        0.088_978_987_4_f64 as F,
        -0.050_174_304_6_f64 as F,
        0.030_891_881_0_f64 as F,
        -0.017_088_125_6_f64 as F,
        0.006_670_090_1_f64 as F,
        -0.001_262_491_1_f64 as F,
    ];
    let poly = A.iter().rev().fold(0.0, |acc, &a| acc * x + a);
    (1.0 - x).max(0.0).sqrt() * poly
}

/// One frame's score for each count from its fits' `costs` (the first for `min_links`):
/// minus the cost, less `penalty` per joint. More links can always take the shape of fewer
/// (a straight joint anywhere), so a count whose fit came out worse than the next smaller
/// count's failed to find that shape, and is scored as if it had.
fn frame_scores(costs: &[f64], min_links: u32, penalty: f64) -> Vec<f64> {
    let mut nested = f64::INFINITY;
    costs
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            nested = nested.min(c);
            let joints = (min_links as usize + i).saturating_sub(1) as f64;
            -nested - penalty * joints
        })
        .collect()
}

/// One frame's evidence for each count from its `scores` (minus the fit's cost, less the
/// joints' price): a frame in which a count's fit failed (a start that led LM astray) would
/// otherwise outvote a hundred good ones, so each frame is mixed with an outlier that
/// scores every count alike, and can count at most `floor` nats against a count below the
/// frame's best.
fn frame_evidence(scores: &[f64], floor: f64) -> Vec<f64> {
    let best = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // No finite score (an overflowing configuration): the frame says nothing, rather than
    // leave a NaN in every count's evidence for good.
    if !best.is_finite() {
        return vec![0.0; scores.len()];
    }
    scores
        .iter()
        .map(|&s| {
            let d = s - best;
            // log(e^d + e^-floor), the larger term taken out.
            let (hi, lo) = if d > -floor { (d, -floor) } else { (-floor, d) };
            best + hi + (lo - hi).exp().ln_1p()
        })
        .collect()
}

/// Folds one frame's chain into its joints' records (joint j between links j and j + 1).
fn note_joints(records: &mut Vec<JointRecord>, verts: &[V], frame: u32) {
    for j in 1..verts.len().saturating_sub(1) {
        let (a, b) = (verts[j] - verts[j - 1], verts[j + 1] - verts[j]);
        let bend = a.angle(&b);
        let normal = a.cross(&b);
        let i = j - 1;
        if records.len() <= i {
            records.push(JointRecord {
                frame,
                position: verts[j],
                axis: V::zeros(),
                range: [bend, bend],
                frames: 0,
            });
        }
        let r = &mut records[i];
        r.frame = frame;
        r.position = verts[j];
        // A straight joint has no bend plane: the last one seen stands.
        if normal.norm() > 1e-9 {
            r.axis = normal.normalize();
        }
        r.range = [r.range[0].min(bend), r.range[1].max(bend)];
        r.frames += 1;
    }
}

#[cfg(test)]
/// Closest point parameter and distance from `p` to the segment `a`–`b`.
#[inline]
fn seg_closest(p: &V, a: &V, b: &V) -> (f64, V, f64) {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let t = if l2 > 1e-18 {
        ((p - a).dot(&ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let c = a + ab * t;
    let d = (p - c).norm();
    (t, c, d)
}

/// Huber cost and IRLS weight of a normalised residual.
#[inline(always)]
fn huber(x: F, c: F) -> (F, F) {
    let a = x.abs();
    if a <= c {
        (0.5 * x * x, 1.0)
    } else {
        (c * a - 0.5 * c * c, c / a)
    }
}

/// One capsule as the nearest-surface search reads it: its axis from `a` along `ab`, the
/// inverse of its squared length (0 when degenerate) and its radius.
#[derive(Debug, Clone, Copy)]
struct Capsule {
    a: [F; 3],
    ab: [F; 3],
    inv_l2: F,
    r: F,
}

/// The chain's capsules relative to `origin`, computed once per cost pass rather than once
/// per point (into the pass's kept buffer, so no allocation either).
fn capsules<'a>(verts: &'a [V], radii: &'a [f64], origin: V) -> impl Iterator<Item = Capsule> + 'a {
    radii.iter().enumerate().map(move |(k, &r)| {
        let ab = verts[k + 1] - verts[k];
        let l2 = ab.norm_squared();
        let a = verts[k] - origin;
        Capsule {
            a: [a.x as F, a.y as F, a.z as F],
            ab: [ab.x as F, ab.y as F, ab.z as F],
            inv_l2: if l2 > 1e-18 { (1.0 / l2) as F } else { 0.0 },
            r: r as F,
        }
    })
}

/// A frame's samples, laid out one array a field (coordinates relative to `origin`, the
/// unit ray from the camera and the noise terms): the cost pass runs down whole arrays,
/// which the compiler vectorises, rather than point by point.
#[derive(Debug, Clone, Default)]
struct Cloud {
    /// The samples' coordinate-wise median: a far stray point cannot move it.
    origin: V,
    xyz: [Vec<F>; 3],
    ray: [Vec<F>; 3],
    axial: Vec<F>,
    grazing: Vec<F>,
    lateral: Vec<F>,
    floor: Vec<F>,
}

impl Cloud {
    /// `samples`, laid out by field.
    fn new(samples: impl IntoIterator<Item = Sample>) -> Self {
        let samples: Vec<Sample> = samples.into_iter().collect();
        let mut origin = V::zeros();
        if !samples.is_empty() {
            for (a, o) in origin.iter_mut().enumerate() {
                let mut c: Vec<f64> = samples.iter().map(|s| s.at[a]).collect();
                let mid = c.len() / 2;
                *o = *c.select_nth_unstable_by(mid, f64::total_cmp).1;
            }
        }
        let mut cloud = Self {
            origin,
            ..Self::default()
        };
        for s in &samples {
            let rel = s.at - origin;
            let ray = if s.range > 1e-12 { s.at / s.range } else { V::zeros() };
            for a in 0..3 {
                cloud.xyz[a].push(rel[a] as F);
                cloud.ray[a].push(ray[a] as F);
            }
            cloud.axial.push(s.axial as F);
            cloud.grazing.push(s.grazing as F);
            cloud.lateral.push(s.lateral as F);
            cloud.floor.push(s.floor as F);
        }
        cloud
    }

    /// Number of samples.
    fn len(&self) -> usize {
        self.floor.len()
    }

    /// Sample `i`'s position, metres (the camera's frame).
    fn at(&self, i: usize) -> V {
        let [x, y, z] = &self.xyz;
        self.origin + V::new(f64::from(x[i]), f64::from(y[i]), f64::from(z[i]))
    }
}

/// Each point's nearest capsule (the first of equals; `scan`): the parameter of the closest
/// point on its axis, the offset from there out to the point, its length and the signed
/// distance; then each point's unit normal, sigma and Huber cost, down whole arrays.
/// Scratch for one cost pass, kept to spare the allocations.
#[derive(Debug, Clone, Default)]
struct Nearest {
    caps: Vec<Capsule>,
    link: Vec<u32>,
    t: Vec<F>,
    off: [Vec<F>; 3],
    dist: Vec<F>,
    sdf: Vec<F>,
    normal: [Vec<F>; 3],
    sigma: Vec<F>,
    cost: Vec<F>,
}

impl Nearest {
    /// Finds each point's nearest capsule of the chain.
    #[inline(always)]
    fn search(&mut self, cloud: &Cloud, verts: &[V], radii: &[f64]) {
        let m = cloud.len();
        self.caps.clear();
        self.caps.extend(capsules(verts, radii, cloud.origin));
        // Sized, not filled: the scan writes every entry.
        self.link.resize(m, 0);
        for v in [&mut self.t, &mut self.dist, &mut self.sdf]
            .into_iter()
            .chain(&mut self.off)
        {
            v.resize(m, 0.0);
        }
        let [x, y, z] = &cloud.xyz;
        let [ox, oy, oz] = &mut self.off;
        let out = Scan {
            link: &mut self.link[..m],
            t: &mut self.t[..m],
            off: [&mut ox[..m], &mut oy[..m], &mut oz[..m]],
            dist: &mut self.dist[..m],
            sdf: &mut self.sdf[..m],
        };
        let xyz = [&x[..m], &y[..m], &z[..m]];
        // A chain of known length unrolls the capsules' loop inside the points' loop.
        match self.caps.len() {
            1 => scan::<1>(&self.caps, xyz, out),
            2 => scan::<2>(&self.caps, xyz, out),
            3 => scan::<3>(&self.caps, xyz, out),
            4 => scan::<4>(&self.caps, xyz, out),
            5 => scan::<5>(&self.caps, xyz, out),
            6 => scan::<6>(&self.caps, xyz, out),
            7 => scan::<7>(&self.caps, xyz, out),
            8 => scan::<8>(&self.caps, xyz, out),
            _ => scan::<0>(&self.caps, xyz, out),
        }
    }

    /// Each point's unit normal (zero on the axis), its sigma along it (`sigma_along`) and its
    /// Huber cost in that sigma, from the last search.
    #[inline(always)]
    fn score(&mut self, cloud: &Cloud, c: f64) {
        let m = cloud.len();
        let c = c as F;
        // Sized, not filled: the loop writes every entry.
        for v in [&mut self.sigma, &mut self.cost].into_iter().chain(&mut self.normal) {
            v.resize(m, 0.0);
        }
        let [rx, ry, rz] = &cloud.ray;
        let (rx, ry, rz) = (&rx[..m], &ry[..m], &rz[..m]);
        let (axial, grazing) = (&cloud.axial[..m], &cloud.grazing[..m]);
        let (lateral, floor) = (&cloud.lateral[..m], &cloud.floor[..m]);
        let [ox, oy, oz] = &self.off;
        let (ox, oy, oz, dist, sdf) = (&ox[..m], &oy[..m], &oz[..m], &self.dist[..m], &self.sdf[..m]);
        let [nx, ny, nz] = &mut self.normal;
        let (nx, ny, nz) = (&mut nx[..m], &mut ny[..m], &mut nz[..m]);
        let (sigma, cost) = (&mut self.sigma[..m], &mut self.cost[..m]);
        for i in 0..m {
            let d = dist[i];
            // Within a micrometre of the axis (f32's rounding a few metres out) a point has
            // no direction from it: read as head-on.
            let out = d > 1e-6;
            let (ux, uy, uz) = if out {
                (ox[i] / d, oy[i] / d, oz[i] / d)
            } else {
                (0.0, 0.0, 0.0)
            };
            (nx[i], ny[i], nz[i]) = (ux, uy, uz);
            let noise = [axial[i], grazing[i], lateral[i], floor[i]];
            let s = sigma_along((rx[i], ry[i], rz[i]), (ux, uy, uz), noise);
            sigma[i] = s;
            cost[i] = huber(sdf[i] / s, c).0;
        }
    }

    /// Each point's contact from the last pass: its nearest capsule, the parameter of the
    /// closest point on that capsule's axis, the unit direction from there out to the point
    /// (zero on the axis), the signed distance and the point's sigma.
    #[cfg(test)]
    fn contacts(&self) -> impl Iterator<Item = Contact> + '_ {
        let [nx, ny, nz] = &self.normal;
        let normals = (nx.iter().zip(ny).zip(nz)).map(|((x, y), z)| V::new((*x).into(), (*y).into(), (*z).into()));
        self.link
            .iter()
            .zip(&self.t)
            .zip(normals)
            .zip(self.sdf.iter().zip(&self.sigma))
            .map(|(((&link, &t), normal), (&sdf, &sigma))| Contact {
                link: link as usize,
                t: t.into(),
                normal,
                sdf: sdf.into(),
                sigma: sigma.into(),
            })
    }
}

/// Where the nearest-capsule scan writes, one entry per point: the capsule, the parameter
/// of the closest point on its axis, the offset from there out to the point, its length
/// and the signed distance.
struct Scan<'a> {
    link: &'a mut [u32],
    t: &'a mut [F],
    off: [&'a mut [F]; 3],
    dist: &'a mut [F],
    sdf: &'a mut [F],
}

/// Each point's nearest of `caps` (the first of equals), its nearest so far held in
/// registers across the capsules and stored once: selecting into the arrays capsule by
/// capsule compiles to masked stores, which ran at a fraction of the speed on this host.
/// `N` is the number of capsules (0: any), so that the capsules' loop unrolls and the
/// points' loop vectorises.
#[inline(always)]
fn scan<const N: usize>(caps: &[Capsule], [x, y, z]: [&[F]; 3], out: Scan<'_>) {
    let caps = if N > 0 { &caps[..N] } else { caps };
    let Scan {
        link,
        t,
        off: [ox, oy, oz],
        dist,
        sdf,
    } = out;
    let m = link.len();
    let (x, y, z) = (&x[..m], &y[..m], &z[..m]);
    let (t, ox, oy, oz, dist, sdf) = (
        &mut t[..m],
        &mut ox[..m],
        &mut oy[..m],
        &mut oz[..m],
        &mut dist[..m],
        &mut sdf[..m],
    );
    for i in 0..m {
        let (mut bk, mut bt, mut bq, mut bd, mut bs) = (0, 0.0, (0.0, 0.0, 0.0), 0.0, F::INFINITY);
        for (k, cap) in caps.iter().enumerate() {
            let ([ax, ay, az], [bx, by, bz]) = (cap.a, cap.ab);
            let (px, py, pz) = (x[i] - ax, y[i] - ay, z[i] - az);
            let tk = ((px * bx + py * by + pz * bz) * cap.inv_l2).clamp(0.0, 1.0);
            let q = (px - bx * tk, py - by * tk, pz - bz * tk);
            let s = (q.0 * q.0 + q.1 * q.1 + q.2 * q.2).sqrt() - cap.r;
            let take = k == 0 || s < bs;
            bk = if take { k as u32 } else { bk };
            bt = if take { tk } else { bt };
            bq = if take { q } else { bq };
            bd = if take { s + cap.r } else { bd };
            bs = if take { s } else { bs };
        }
        link[i] = bk;
        t[i] = bt;
        (ox[i], oy[i], oz[i]) = bq;
        dist[i] = bd;
        sdf[i] = bs;
    }
}

/// Where a point meets a chain: the nearest capsule, the parameter along its axis, the unit
/// direction out to the point, the signed distance and the point's sigma there (what the
/// tests read back from a pass; the step reads the pass's arrays).
#[cfg(test)]
#[derive(Debug, Clone, Copy)]
struct Contact {
    link: usize,
    t: f64,
    normal: V,
    sdf: f64,
    sigma: f64,
}

/// Data cost of a chain: each point's Huber cost of its signed distance from the union in
/// its own sigma there, plus the log of that sigma (a chain that turns its surfaces edge-on
/// to the camera buys nothing by it). Each point's contact (nearest capsule, normal, sigma)
/// is left in `near`, which the next step's Jacobian reads instead of searching again.
fn chain_cost_into(cloud: &Cloud, verts: &[V], radii: &[f64], c: f64, near: &mut Nearest) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has just been seen to support AVX2, all that the function enables.
        return unsafe { chain_cost_avx2(cloud, verts, radii, c, near) };
    }
    chain_cost_body(cloud, verts, radii, c, near)
}

/// `chain_cost_body` compiled for AVX2: twice the lanes of the baseline's SSE2 down the
/// arrays. The same operations in the same order on each point, and no fused multiply-add,
/// so it returns the same bits as the baseline build.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn chain_cost_avx2(cloud: &Cloud, verts: &[V], radii: &[f64], c: f64, near: &mut Nearest) -> f64 {
    chain_cost_body(cloud, verts, radii, c, near)
}

/// `chain_cost_into` for any CPU.
#[inline(always)]
fn chain_cost_body(cloud: &Cloud, verts: &[V], radii: &[f64], c: f64, near: &mut Nearest) -> f64 {
    near.search(cloud, verts, radii);
    near.score(cloud, c);
    let m = cloud.len();
    let (cost, sigma, floor) = (&near.cost[..m], &near.sigma[..m], &cloud.floor[..m]);
    let (mut huber_sum, mut ln_sum) = (0.0, 0.0);
    // Runs of RUN points, each summed in LANES lanes (which vectorise) and added in f64. The
    // log sigmas are summed as the log of each run's product of ratios (each at least 1;
    // a lane multiplies four in f32 and the lanes multiply in f64, which overflow only for
    // points tens of kilometres off, read one by one): one log a run, not one a point.
    const LANES: usize = 8;
    const RUN: usize = 4 * LANES;
    let whole = m - m % RUN;
    let ratio = |i: usize| f64::from(sigma[i]) / f64::from(floor[i]);
    for r in (0..whole).step_by(RUN) {
        let (h, s, f) = (&cost[r..r + RUN], &sigma[r..r + RUN], &floor[r..r + RUN]);
        let (mut lane_h, mut lane_p) = ([0.0 as F; LANES], [1.0 as F; LANES]);
        for g in 0..RUN / LANES {
            for l in 0..LANES {
                let i = g * LANES + l;
                lane_h[l] += h[i];
                lane_p[l] *= s[i] / f[i];
            }
        }
        huber_sum += lane_h.iter().map(|&x| f64::from(x)).sum::<f64>();
        let product: f64 = lane_p.iter().map(|&x| f64::from(x)).product();
        ln_sum += if product.is_finite() {
            product.ln()
        } else {
            (r..r + RUN).map(|i| ratio(i).ln()).sum()
        };
    }
    for (i, &h) in cost.iter().enumerate().skip(whole) {
        huber_sum += f64::from(h);
        ln_sum += ratio(i).ln();
    }
    huber_sum + ln_sum
}

/// `chain_cost_into` without the contacts.
#[cfg(test)]
fn chain_cost(cloud: &Cloud, verts: &[V], radii: &[f64], c: f64) -> f64 {
    chain_cost_into(cloud, verts, radii, c, &mut Nearest::default())
}

/// The chain's link lengths, base to tip.
fn link_lengths(verts: &[V]) -> impl Iterator<Item = f64> + '_ {
    verts.windows(2).map(|w| (w[1] - w[0]).norm())
}

/// The chain's summed link lengths.
fn chain_length(verts: &[V]) -> f64 {
    link_lengths(verts).sum()
}

/// Levenberg–Marquardt on the vertices and radii, the base held near `base` and the chain's
/// length within `reach`; `scratch` holds the cost passes of the chain as it stands and of
/// the step on trial.
fn refine(
    cloud: &Cloud,
    mut verts: Vec<V>,
    mut radii: Vec<f64>,
    base: Option<V>,
    reach: f64,
    prm: &CapsuleConfig,
    scratch: &mut [Nearest; 2],
) -> Fit {
    let n = radii.len();
    let dim = 3 * (n + 1) + n;
    let c = prm.huber_sigmas;
    // The step is judged on the whole objective, the priors with the data; the evidence
    // reads the data's part alone.
    let prior = |verts: &[V], radii: &[f64]| {
        let on_base = base.map_or(0.0, |b| 0.5 * BASE_WEIGHT * (verts[0] - b).norm_squared());
        let over = (chain_length(verts) - reach).max(0.0);
        on_base
            + 0.5 * REACH_WEIGHT * over * over
            + radii
                .iter()
                .map(|r| 0.5 * RADIUS_WEIGHT * (r - RADIUS_PRIOR_M).powi(2))
                .sum::<f64>()
    };
    let [near, trial] = scratch;
    let mut cost = chain_cost_into(cloud, &verts, &radii, c, near);
    let mut objective = cost + prior(&verts, &radii);
    let mut mu = 1e-3;
    for _ in 0..prm.iterations {
        let (mut h, mut g) = normal_equations(&link_sums(near, c));
        if let Some(b) = base {
            for (a, off) in (verts[0] - b).iter().enumerate() {
                g[a] += BASE_WEIGHT * off;
                h[(a, a)] += BASE_WEIGHT;
            }
        }
        let over = chain_length(&verts) - reach;
        if over > 0.0 {
            // d(length)/d(vertices): each link pulls its far end out along it.
            let mut jac = DVector::<f64>::zeros(dim);
            for k in 0..n {
                let d = verts[k + 1] - verts[k];
                let l = d.norm();
                if l > 1e-12 {
                    for a in 0..3 {
                        jac[3 * (k + 1) + a] += d[a] / l;
                        jac[3 * k + a] -= d[a] / l;
                    }
                }
            }
            g.axpy(REACH_WEIGHT * over, &jac, 1.0);
            h.ger(REACH_WEIGHT, &jac, &jac, 1.0);
        }
        for (k, rk) in radii.iter().enumerate() {
            let i = 3 * (n + 1) + k;
            g[i] += RADIUS_WEIGHT * (rk - RADIUS_PRIOR_M);
            h[(i, i)] += RADIUS_WEIGHT;
        }
        let mut go_on = false;
        for _ in 0..6 {
            let mut a = h.clone();
            for i in 0..dim {
                a[(i, i)] += mu * (h[(i, i)] + 1.0);
            }
            let Some(chol) = a.cholesky() else {
                mu *= 10.0;
                continue;
            };
            let delta = chol.solve(&(-&g));
            let nv: Vec<V> = (0..=n)
                .map(|k| verts[k] + V::new(delta[3 * k], delta[3 * k + 1], delta[3 * k + 2]))
                .collect();
            let nr: Vec<f64> = (0..n)
                .map(|k| (radii[k] + delta[3 * (n + 1) + k]).clamp(0.003, 0.2))
                .collect();
            let nc = chain_cost_into(cloud, &nv, &nr, c, trial);
            let no = nc + prior(&nv, &nr);
            if no < objective {
                verts = nv;
                radii = nr;
                cost = nc;
                std::mem::swap(near, trial);
                // A step that gains almost nothing has converged: the next would only burn
                // its damped trials (a cost pass each) finding no better.
                go_on = objective - no > CONVERGED_NATS;
                objective = no;
                mu = (mu * 0.3).max(1e-7);
                break;
            }
            mu *= 10.0;
        }
        if !go_on {
            break;
        }
    }
    // Nothing pulls the tip back from past the last points when the end cap does not show
    // (a link pointing away, or cut off): it then ends where its farthest point does.
    let (a, b) = (verts[n - 1], verts[n]);
    let axis = b - a;
    let len = axis.norm();
    if len > 1e-9 {
        let u = axis / len;
        // `near` holds the contacts of the chain as it stands.
        let farthest = (near.link.iter().enumerate())
            .filter(|&(_, &link)| link as usize == n - 1)
            .map(|(i, _)| (cloud.at(i) - a).dot(&u))
            .fold(f64::NEG_INFINITY, f64::max);
        if farthest.is_finite() && farthest > 0.0 && farthest < len {
            verts[n] = a + u * farthest;
            cost = chain_cost_into(cloud, &verts, &radii, c, trial);
        }
    }
    Fit { verts, radii, cost }
}

/// Per link, the sums over its points that make up its block of the Gauss–Newton normal
/// equations (`LinkSums`), from the contacts of the last cost pass in `near` (one entry per
/// capsule of the chain that pass searched).
fn link_sums(near: &Nearest, c: f64) -> Vec<LinkSums> {
    let mut sums = vec![[0.0; LINK_SUMS]; near.caps.len()];
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has just been seen to support AVX2, all that the function enables.
        unsafe { link_sums_avx2(near, c, &mut sums) };
        return widened(&sums);
    }
    link_sums_body(near, c, &mut sums);
    widened(&sums)
}

/// The pass's sums in f64, for the normal equations.
fn widened(sums: &[[F; LINK_SUMS]]) -> Vec<LinkSums> {
    sums.iter().map(|s| s.map(f64::from)).collect()
}

/// `link_sums_body` compiled for AVX2: each point's 32 sums are added eight lanes at a time.
/// Every sum still adds its points in order, so the bits are the baseline build's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn link_sums_avx2(near: &Nearest, c: f64, sums: &mut [[F; LINK_SUMS]]) {
    link_sums_body(near, c, sums)
}

/// Number of sums a link's block is built from (`LinkSums`).
const LINK_SUMS: usize = 32;

/// One link's Gauss–Newton sums over its points. A point at parameter `t` along the link,
/// with unit normal `u`, signed distance `d` and sigma `s`, has the residual `d / s` and
/// the Jacobian `(-(1 - t) u, -t u, -1) / s` in (near end, far end, radius); with its Huber
/// weight `w`, `q = w / s²` and `e = q d`, its share of the block is `q (1 - t)² u uᵀ`,
/// `q t (1 - t) u uᵀ` and `q t² u uᵀ` (the end points' blocks), `q (1 - t) u` and `q t u`
/// (against the radius) and `q`, and of the gradient `-e (1 - t) u`, `-e t u` and `-e`.
/// Laid out as: the three `u uᵀ` blocks (xx, xy, xz, yy, yz, zz each), the four vectors
/// (`q (1 - t)`, `q t`, `e (1 - t)`, `e t` times `u`), then `q` and `e`. Summing these per
/// point, rather than a 7 × 7 outer product, takes fewer operations and one division a point
/// where the Jacobian took four.
type LinkSums = [f64; LINK_SUMS];

/// `link_sums` for any CPU.
#[inline(always)]
fn link_sums_body(near: &Nearest, c: f64, sums: &mut [[F; LINK_SUMS]]) {
    let m = near.link.len();
    let c = c as F;
    let (link, t, sdf, sigma) = (&near.link[..m], &near.t[..m], &near.sdf[..m], &near.sigma[..m]);
    let [nx, ny, nz] = &near.normal;
    let (nx, ny, nz) = (&nx[..m], &ny[..m], &nz[..m]);
    for i in 0..m {
        // The sigma is held for the step (iteratively reweighted). Summed in f32: the sums
        // set the step, not the cost it is judged by, and f32's rounding moves the step by
        // far less than a micrometre.
        let inv = 1.0 / sigma[i];
        let (_, w) = huber(sdf[i] * inv, c);
        let q = w * inv * inv;
        let e = q * sdf[i];
        let (t, omt) = (t[i], 1.0 - t[i]);
        let (ux, uy, uz) = (nx[i], ny[i], nz[i]);
        let uu = [ux * ux, ux * uy, ux * uz, uy * uy, uy * uz, uz * uz];
        let (a, b, cc) = (q * omt * omt, q * t * omt, q * t * t);
        let vs = [q * omt, q * t, e * omt, e * t];
        let acc = &mut sums[link[i] as usize];
        for (j, &f) in [a, b, cc].iter().enumerate() {
            for (slot, &x) in acc[6 * j..6 * j + 6].iter_mut().zip(&uu) {
                *slot += f * x;
            }
        }
        for (j, &f) in vs.iter().enumerate() {
            for (slot, x) in acc[18 + 3 * j..21 + 3 * j].iter_mut().zip([ux, uy, uz]) {
                *slot += f * x;
            }
        }
        acc[30] += q;
        acc[31] += e;
    }
}

/// The normal equations' matrix and gradient of the data term (the vertices' coordinates,
/// then the radii) from each link's `LinkSums`.
fn normal_equations(sums: &[LinkSums]) -> (DMatrix<f64>, DVector<f64>) {
    let n = sums.len();
    let dim = 3 * (n + 1) + n;
    let mut h = DMatrix::<f64>::zeros(dim, dim);
    let mut g = DVector::<f64>::zeros(dim);
    // Where (i, j) of a symmetric 3 x 3 block sits in the sums' six.
    const SYM: [[usize; 3]; 3] = [[0, 1, 2], [1, 3, 4], [2, 4, 5]];
    for (k, s) in sums.iter().enumerate() {
        let (a0, a1, rad) = (3 * k, 3 * (k + 1), 3 * (n + 1) + k);
        for i in 0..3 {
            for j in 0..3 {
                let at = SYM[i][j];
                h[(a0 + i, a0 + j)] += s[at];
                h[(a0 + i, a1 + j)] += s[6 + at];
                h[(a1 + i, a0 + j)] += s[6 + at];
                h[(a1 + i, a1 + j)] += s[12 + at];
            }
            h[(a0 + i, rad)] += s[18 + i];
            h[(rad, a0 + i)] += s[18 + i];
            h[(a1 + i, rad)] += s[21 + i];
            h[(rad, a1 + i)] += s[21 + i];
            g[a0 + i] -= s[24 + i];
            g[a1 + i] -= s[27 + i];
        }
        h[(rad, rad)] += s[30];
        g[rad] -= s[31];
    }
    (h, g)
}

/// `fit`'s chain with one joint taken out (its two links joined, their radii averaged):
/// of its joints, the one whose loss raises the data cost least. None for a single link.
fn merged(cloud: &Cloud, fit: &Fit, c: f64, scratch: &mut Nearest) -> Option<(Vec<V>, Vec<f64>)> {
    (1..fit.radii.len())
        .map(|j| {
            let mut verts = fit.verts.clone();
            verts.remove(j);
            let mut radii = fit.radii.clone();
            radii[j - 1] = 0.5 * (radii[j - 1] + radii[j]);
            radii.remove(j);
            let cost = chain_cost_into(cloud, &verts, &radii, c, scratch);
            (cost, verts, radii)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, verts, radii)| (verts, radii))
}

/// Optimal polylines with 1..=max_segs segments through `pts` (in order), vertices on
/// points, first and last fixed: for each count the vertices (as indices).
fn polyline_dp(pts: &[V], max_segs: usize) -> Vec<Option<Vec<usize>>> {
    let m = pts.len();
    let mut s1 = vec![V::zeros(); m + 1];
    let mut s2 = vec![Matrix3::zeros(); m + 1];
    for (i, p) in pts.iter().enumerate() {
        s1[i + 1] = s1[i] + p;
        s2[i + 1] = s2[i] + p * p.transpose();
    }
    let cost = |a: usize, b: usize| -> f64 {
        let (ca, cb) = (pts[a], pts[b]);
        let nn = (b - a + 1) as f64;
        let t1 = s1[b + 1] - s1[a];
        let t2 = s2[b + 1] - s2[a];
        let sq = t2.trace() - 2.0 * ca.dot(&t1) + nn * ca.norm_squared();
        let d = cb - ca;
        let l = d.norm();
        if l < 1e-9 {
            return sq;
        }
        let u = d / l;
        let along = (u.transpose() * t2 * u)[0] - 2.0 * u.dot(&ca) * u.dot(&t1) + nn * u.dot(&ca).powi(2);
        (sq - along).max(0.0)
    };
    let inf = f64::INFINITY;
    let mut best = vec![vec![inf; m]; max_segs + 1];
    let mut from = vec![vec![0usize; m]; max_segs + 1];
    // Every count's layer reads the same segment costs: each is computed once, with the
    // vertices before `b` final in every layer by then, and the layers' cells visited in the
    // same order (rising `a`) as layer by layer.
    for b in 1..m {
        best[1][b] = cost(0, b);
        for a in 1..b {
            let c = cost(a, b);
            for k in 2..=max_segs.min(a + 1) {
                let v = best[k - 1][a] + c;
                if v < best[k][b] {
                    best[k][b] = v;
                    from[k][b] = a;
                }
            }
        }
    }
    (0..=max_segs)
        .map(|k| {
            if k == 0 || best[k][m - 1] == inf {
                return None;
            }
            let mut idx = vec![m - 1];
            let mut b = m - 1;
            for kk in (1..=k).rev() {
                b = if kk == 1 { 0 } else { from[kk][b] };
                idx.push(b);
            }
            idx.reverse();
            Some(idx)
        })
        .collect()
}

impl Estimator for CapsuleEstimator {
    fn name(&self) -> &str {
        "capsule"
    }

    fn observe(&mut self, frame: &ArmFrame<'_>) {
        let Some(support) = frame.support else { return };
        let prm = &self.cfg;
        let stride = frame.points.len().div_ceil(prm.max_points).max(1);
        let raw: Vec<P> = frame
            .points
            .iter()
            .step_by(stride)
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .copied()
            .collect();
        if raw.len() < 32 {
            return;
        }
        let up = V::from(support.normal);
        let height = |p: &P| up.dot(&V::new(p[0] as f64, p[1] as f64, p[2] as f64)) + support.offset;
        let Some((arc, contacts)) = geodesic_from_base(&self.walk, &raw, &height, self.contacts.base()) else {
            return;
        };
        self.contacts.note(&contacts);
        let base = self.contacts.base();
        let pts: Vec<Sample> = raw
            .iter()
            .map(|p| {
                let v = V::new(p[0] as f64, p[1] as f64, p[2] as f64);
                Sample::new(v, prm.lateral_sigma_rad, prm.sigma_floor_m, prm.noise_scale)
            })
            .collect();
        // Centre curve along the walk, for the fresh start.
        let arc_max = arc.iter().copied().filter(|a| a.is_finite()).fold(0.0, f64::max);
        let reach = arc_max + REACH_SLACK_M;
        // A stray far point must not size the curve: bins past MAX_CURVE_BINS share the last.
        let nb = ((arc_max / prm.bin_m) as usize).saturating_add(1).min(MAX_CURVE_BINS);
        let mut sums = vec![(V::zeros(), 0usize); nb];
        for (p, &a) in pts.iter().zip(&arc) {
            if a.is_finite() {
                let b = ((a / prm.bin_m) as usize).min(nb - 1);
                sums[b].0 += p.at;
                sums[b].1 += 1;
            }
        }
        let mut curve: Vec<V> = Vec::new();
        if let Some(b) = base {
            curve.push(b);
        }
        curve.extend(sums.iter().filter(|s| s.1 >= 3).map(|s| s.0 / s.1 as f64));
        if curve.len() < 3 {
            return;
        }
        // The walk joins stray pieces to the arm too; only points it left unreached (none, as
        // a rule) are left out of the fit.
        let reached = Cloud::new(pts.iter().zip(&arc).filter(|(_, a)| a.is_finite()).map(|(p, _)| *p));
        let max_segs = self.max_links as usize;
        let starts = polyline_dp(&curve, max_segs.min(curve.len() - 1));
        // From the most links down: each count starts from its last chain and from the next
        // larger count's less the joint it needs least, so that a shape the larger count
        // found is not lost to the smaller count's search; the polyline start only where
        // one of those two is missing (the most links; the first frame).
        let mut fits: Vec<Option<Fit>> = vec![None; self.tracks.len()];
        let mut escaped = vec![f64::NEG_INFINITY; self.tracks.len()];
        // A count with fewer links than the leader, far behind it, lapses: it is fitted one
        // frame in `lapse_every` (staggered), and the frames between record the leader's
        // cost there plus its last lag. Counts above the leader are fitted every frame:
        // their chains, merged down, are the smaller counts' best starts (letting them
        // lapse cost counts).
        let mut lead = 0;
        for (i, t) in self.tracks.iter().enumerate() {
            if t.evidence > self.tracks[lead].evidence {
                lead = i;
            }
        }
        let lead_evidence = self.tracks[lead].evidence;
        // A lag measured against this leader means the leader was fitted then, so it has a
        // last chain to fit from now, and a cost this frame for the lapse to record.
        let lapsed: Vec<bool> = (self.tracks.iter().enumerate())
            .map(|(i, t)| {
                t.lag.is_some_and(|(l, _)| l == lead)
                    && i < lead
                    && (lead_evidence - t.evidence) / prm.temperature > prm.lapse_gap_nats
                    && !(self.frames as usize + i).is_multiple_of(prm.lapse_every)
            })
            .collect();
        for (i, track) in self.tracks.iter().enumerate().rev() {
            if lapsed[i] {
                continue;
            }
            let n = self.min_links as usize + i;
            let mut starts_n: Vec<Fit> = Vec::new();
            // A count that lapsed this frame lends its last chain instead.
            let above = match fits.get(i + 1) {
                Some(None) if lapsed[i + 1] => self.tracks[i + 1].last.as_ref(),
                f => f.and_then(Option::as_ref),
            };
            if let Some(Some(idx)) = starts.get(n).filter(|_| above.is_none() || track.last.is_none()) {
                let verts: Vec<V> = idx.iter().map(|&j| curve[j]).collect();
                starts_n.push(refine(
                    &reached,
                    verts,
                    vec![RADIUS_PRIOR_M; n],
                    base,
                    reach,
                    prm,
                    &mut self.fit_scratch,
                ));
            }
            let warm_at = starts_n.len();
            if let Some(last) = &track.last {
                starts_n.push(refine(
                    &reached,
                    last.verts.clone(),
                    last.radii.clone(),
                    base,
                    reach,
                    prm,
                    &mut self.fit_scratch,
                ));
            }
            if let Some((verts, radii)) =
                above.and_then(|f| merged(&reached, f, prm.huber_sigmas, &mut self.fit_scratch[0]))
            {
                starts_n.push(refine(&reached, verts, radii, base, reach, prm, &mut self.fit_scratch));
            }
            // How far another start (merged or polyline) beat the last chain's: a jump out
            // of its basin.
            if track.last.is_some() {
                let warm = starts_n[warm_at].cost;
                let other = (starts_n.iter().enumerate())
                    .filter(|(k, _)| *k != warm_at)
                    .map(|(_, f)| f.cost)
                    .fold(f64::INFINITY, f64::min);
                escaped[i] = warm - other;
            }
            // None: too few centre-curve points for this many links.
            fits[i] = starts_n.into_iter().min_by(|a, b| a.cost.total_cmp(&b.cost));
        }
        let lead_cost = fits[lead].as_ref().map(|f| f.cost);
        // What a count that lapsed this frame records: the leader's cost plus its last lag.
        let carried: Vec<Option<f64>> = (self.tracks.iter().zip(&lapsed))
            .map(|(t, &lapse)| t.lag.zip(lead_cost).filter(|_| lapse).map(|((_, l), c)| c + l))
            .collect();
        // A frame the fewest links cannot be fitted to says nothing.
        let Some(mut below) = fits.first().and_then(|f| f.as_ref()).map(|f| f.cost).or(carried[0]) else {
            return;
        };
        self.frames += 1;
        let (keep, jump) = (prm.backfill_frames, prm.backfill_jump_nats);
        // Where a count was fitted this frame, its track's last chain is this frame's.
        let fitted: Vec<bool> = fits.iter().map(Option::is_some).collect();
        let mut costs = Vec::with_capacity(self.tracks.len());
        for ((track, fit), carried) in self.tracks.iter_mut().zip(fits).zip(carried) {
            if let Some(cost) = carried {
                below = cost;
                costs.push(cost);
                continue;
            }
            // A count with too few centre-curve points for its joints fits as well as the
            // largest count that does, and pays for its joints: it scores below that count.
            let Some(best) = fit else {
                costs.push(below);
                continue;
            };
            below = best.cost;
            costs.push(best.cost);
            track.lag = lead_cost.map(|l| (lead, best.cost - l));
            if tracing::enabled!(tracing::Level::TRACE) {
                let f = |v: &mut dyn Iterator<Item = f64>| v.map(|x| format!("{x:.4}")).collect::<Vec<_>>().join(" ");
                let lengths = f(&mut link_lengths(&best.verts));
                let radii = f(&mut best.radii.iter().copied());
                tracing::trace!(
                    "capsule fit {} cost {:.1} lengths {lengths} radii {radii}",
                    best.radii.len(),
                    best.cost
                );
            }
            if track.lengths.len() == LENGTH_HISTORY {
                track.lengths.pop_front();
            }
            track.lengths.push_back(link_lengths(&best.verts).collect());
            note_joints(&mut track.joints, &best.verts, frame.index as u32);
            track.last = Some(best);
        }
        trace_costs("frame", frame.index, &costs);
        let evidence = costs_evidence(&costs, self.min_links, prm);
        for (track, score) in self.tracks.iter_mut().zip(&evidence) {
            track.evidence += score;
        }
        for (track, cost) in self.tracks.iter_mut().zip(&costs) {
            track.cost_sum += cost;
        }
        if keep == 0 {
            return;
        }
        let best = evidence.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let gaps: Vec<f64> = evidence.iter().map(|e| e - best).collect();
        for (i, &fitted) in fitted.iter().enumerate() {
            let rose = gaps[i] - self.gaps.get(i).copied().unwrap_or(0.0);
            if fitted && (rose > jump || escaped[i] > jump) {
                self.backfill(i);
            }
        }
        self.gaps = gaps;
        if self.kept.len() == keep {
            self.kept.pop_front();
        }
        self.kept.push_back(KeptFrame {
            index: frame.index,
            cloud: reached,
            base,
            reach,
            costs,
        });
    }

    fn estimate(&self) -> Estimate {
        let k = self.tracks.len();
        let prm = &self.cfg;
        // No frame: no evidence. Else the frames' summed evidence, tempered and mixed with
        // the share of sequences in which the fit fails wholesale.
        let log_likelihood = if self.frames == 0 {
            vec![0.0; k]
        } else {
            let evidence: Vec<f64> = self.tracks.iter().map(|t| t.evidence / prm.temperature).collect();
            with_failure_share(&evidence, prm.failure_share)
        };
        if tracing::enabled!(tracing::Level::DEBUG) {
            let costs: Vec<String> = self.tracks.iter().map(|t| format!("{:.0}", t.cost_sum)).collect();
            tracing::debug!("capsule {} costs {}", self.frames, costs.join(" "));
        }
        let hypotheses = (0..k)
            .map(|i| {
                let n = self.min_links + i as u32;
                let t = &self.tracks[i];
                let links = (0..n as usize)
                    .map(|j| {
                        let mut ls: Vec<f64> = t.lengths.iter().filter_map(|l| l.get(j).copied()).collect();
                        ls.sort_by(f64::total_cmp);
                        let m = quantile_sorted(&ls, 0.5).unwrap_or(0.0);
                        // The median's sigma from the frames' spread (MAD as a normal sigma;
                        // a median is about 1.25 times as uncertain as a mean).
                        let spread = median_deviation_sorted(&ls, m).unwrap_or(0.0) * 1.4826;
                        LinkEstimate {
                            length_m: m,
                            sigma_m: (1.25 * spread / (ls.len().max(1) as f64).sqrt()).max(MIN_LENGTH_SIGMA_M),
                        }
                    })
                    .collect();
                let joints = t
                    .joints
                    .iter()
                    .enumerate()
                    .map(|(j, r)| JointEstimate {
                        joint: j as u32,
                        frame: r.frame,
                        position: r.position.into(),
                        axis: r.axis.into(),
                        range_rad: r.range,
                        frames: r.frames,
                    })
                    .collect();
                Hypothesis {
                    link_count: n,
                    links,
                    joints,
                }
            })
            .collect();
        Estimate {
            min_links: self.min_links,
            log_likelihood,
            hypotheses,
            frames: self.frames,
        }
    }

    fn reset(&mut self) {
        *self = Self::new(
            self.cfg.clone(),
            self.walk.clone(),
            [self.min_links as usize, self.max_links as usize],
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::estimation::Plane;
    use crate::estimation::fixtures::tube;

    /// The arm's corners in frame `f`: links of `lengths` from the base at (0, 0, 0) up the
    /// z axis, each joint bending about y by `bends` (radians), the last swinging with `f`.
    fn corners(lengths: &[f64], bends: &[f64], f: usize) -> Vec<V> {
        let mut pts = vec![V::new(0.0, 0.0, 0.0)];
        let mut angle: f64 = 0.0;
        for (i, l) in lengths.iter().enumerate() {
            if i > 0 {
                angle += bends[i - 1] + if i == lengths.len() - 1 { 0.05 * f as f64 } else { 0.0 };
            }
            let last = pts[pts.len() - 1];
            pts.push(last + V::new(angle.sin(), 0.0, angle.cos()) * *l);
        }
        pts
    }

    fn estimator() -> CapsuleEstimator {
        let cfg = Config::default();
        CapsuleEstimator::new(cfg.capsule, cfg.geometric, [2, 6])
    }

    fn observe(est: &mut CapsuleEstimator, index: usize, pts: &[P]) {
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

    fn map_count(e: &Estimate) -> u32 {
        let best = (0..e.log_likelihood.len())
            .max_by(|&a, &b| e.log_likelihood[a].total_cmp(&e.log_likelihood[b]))
            .unwrap_or(0);
        e.min_links + best as u32
    }

    #[test]
    fn no_frames_give_no_evidence() {
        let e = estimator().estimate();
        assert_eq!(e.frames, 0);
        assert!(e.log_likelihood.iter().all(|&l| l == 0.0), "{:?}", e.log_likelihood);
    }

    #[test]
    fn the_centre_curve_polyline_breaks_at_its_corner() {
        // An L: 11 points up, then 8 across; two segments must break at the corner (index 10).
        let mut pts: Vec<V> = (0..=10).map(|i| V::new(0.0, 0.0, 0.02 * i as f64)).collect();
        pts.extend((1..=8).map(|i| V::new(0.02 * i as f64, 0.0, 0.2)));
        let best = polyline_dp(&pts, 3);
        assert_eq!(best[1].as_deref(), Some(&[0, 18][..]));
        assert_eq!(best[2].as_deref(), Some(&[0, 10, 18][..]));
        // A third segment buys nothing on exact lines: any split of either leg costs 0.
        let three = best[3].clone().unwrap_or_default();
        assert_eq!((three.len(), three[0], three[3]), (4, 0, 18), "{three:?}");
        assert!(three.contains(&10), "{three:?}");
    }

    /// A sample whose depth and lateral sigmas and floor are all `sigma`, at no grazing.
    fn fixed(at: V, sigma: f64) -> Sample {
        Sample {
            at,
            range: at.norm(),
            axial: sigma,
            grazing: 0.0,
            lateral: sigma,
            floor: sigma,
        }
    }

    /// Points on a tube of radius `r` around `corners`, each of sigma 2 mm whatever its
    /// incidence.
    fn weighted(corners: &[V], r: f64) -> Cloud {
        Cloud::new(
            tube(corners, r)
                .iter()
                .map(|p| fixed(V::new(p[0] as f64, p[1] as f64, p[2] as f64), 0.002)),
        )
    }

    /// `refine` with buffers of its own.
    fn fresh_refine(
        cloud: &Cloud,
        verts: Vec<V>,
        radii: Vec<f64>,
        base: Option<V>,
        reach: f64,
        prm: &CapsuleConfig,
    ) -> Fit {
        refine(cloud, verts, radii, base, reach, prm, &mut Default::default())
    }

    #[test]
    fn levenberg_marquardt_finds_the_chain_from_a_perturbed_start() {
        let truth = [V::new(0.0, 0.0, 0.0), V::new(0.0, 0.0, 0.4), V::new(0.3, 0.0, 0.6)];
        let pts = weighted(&truth, 0.02);
        let cfg = CapsuleConfig {
            iterations: 30,
            ..CapsuleConfig::default()
        };
        let start = vec![
            V::new(0.01, 0.01, 0.0),
            V::new(0.03, -0.02, 0.36),
            V::new(0.27, 0.02, 0.63),
        ];
        let before = chain_cost(&pts, &start, &[0.03, 0.03], cfg.huber_sigmas);
        let fit = fresh_refine(&pts, start, vec![0.03, 0.03], Some(truth[0]), f64::INFINITY, &cfg);
        assert!(fit.cost < 0.01 * before, "{} against {before}", fit.cost);
        for (v, t) in fit.verts.iter().zip(&truth) {
            assert!((v - t).norm() < 0.005, "{:?} against {truth:?}", fit.verts);
        }
        for r in &fit.radii {
            assert!((r - 0.02).abs() < 0.002, "{:?}", fit.radii);
        }
    }

    #[test]
    fn a_merge_takes_out_the_joint_the_chain_needs_least() {
        // An L of two links fitted by three: the extra joint sits on the straight first leg.
        let truth = [V::new(0.0, 0.0, 0.0), V::new(0.0, 0.0, 0.4), V::new(0.3, 0.0, 0.4)];
        let pts = weighted(&truth, 0.03);
        let three = Fit {
            verts: vec![truth[0], V::new(0.0, 0.0, 0.2), truth[1], truth[2]],
            radii: vec![0.02, 0.04, 0.03],
            cost: 0.0,
        };
        let mut scratch = Nearest::default();
        let Some((verts, radii)) = merged(&pts, &three, 2.0, &mut scratch) else {
            panic!("no merge of three links")
        };
        assert_eq!(verts, truth.to_vec());
        // The joined links' radii averaged, the other kept.
        assert_eq!(radii.len(), 2);
        assert!((radii[0] - 0.03).abs() < 1e-12 && radii[1] == 0.03, "{radii:?}");
        // A single link has no joint to take out.
        let one = Fit {
            verts: vec![truth[0], truth[1]],
            radii: vec![0.03],
            cost: 0.0,
        };
        assert!(merged(&pts, &one, 2.0, &mut scratch).is_none());
    }

    #[test]
    fn a_chain_is_held_within_its_reach() {
        // Two links on the points, a third folded out 2 m and back where no point is: the
        // data cost cannot tell, the reach prior pulls the fold in.
        let truth = [V::new(0.0, 0.0, 0.0), V::new(0.0, 0.0, 0.4), V::new(0.3, 0.0, 0.4)];
        let pts = weighted(&truth, 0.03);
        let cfg = CapsuleConfig {
            iterations: 30,
            ..CapsuleConfig::default()
        };
        let start = vec![truth[0], truth[1], V::new(0.0, 2.0, 0.4), truth[1], truth[2]];
        // Free, the fold wanders where the few points at its root push it, but stays out:
        // more than twice the arm's 0.7 m.
        let free = fresh_refine(&pts, start.clone(), vec![0.03; 4], Some(truth[0]), f64::INFINITY, &cfg);
        assert!(chain_length(&free.verts) > 1.4, "{:?}", free.verts);
        let held = fresh_refine(&pts, start, vec![0.03; 4], Some(truth[0]), 0.8, &cfg);
        assert!(chain_length(&held.verts) < 0.85, "{:?}", held.verts);
    }

    #[test]
    fn a_tip_past_the_last_points_is_pulled_back_to_them() {
        let truth = [V::new(0.0, 0.0, 0.0), V::new(0.0, 0.0, 0.4), V::new(0.3, 0.0, 0.4)];
        let pts = weighted(&truth, 0.03);
        let cfg = CapsuleConfig::default();
        // The last link twice as long as the points reach: no point pulls it back.
        let start = vec![truth[0], truth[1], V::new(0.6, 0.0, 0.4)];
        let fit = fresh_refine(&pts, start, vec![0.03, 0.03], Some(truth[0]), f64::INFINITY, &cfg);
        assert!((fit.verts[2] - truth[2]).norm() < 0.01, "{:?}", fit.verts);
    }

    #[test]
    fn a_count_scores_no_worse_than_fewer_links_less_its_joints() {
        // Three links fitted worse than two: they are scored as two, less one more joint.
        let s = frame_scores(&[100.0, 120.0, 90.0], 2, 9.0);
        assert_eq!(s, vec![-109.0, -118.0, -117.0]);
    }

    #[test]
    fn one_frame_counts_at_most_the_floor_against_a_count() {
        let e = frame_evidence(&[-100.0, -5000.0, -110.0], 40.0);
        // The best keeps its score (up to the outlier's e^-40), the failed fit loses 40
        // nats and no more, and a count 10 below stays 10 below.
        assert!((e[0] + 100.0).abs() < 1e-9, "{e:?}");
        assert!((e[1] + 140.0).abs() < 1e-9, "{e:?}");
        assert!((e[2] + 110.0).abs() < 1e-9, "{e:?}");
        // Even: both halves of the mixture alike.
        let e = frame_evidence(&[0.0, -40.0], 40.0);
        assert!((e[1] - (-40.0 + std::f64::consts::LN_2)).abs() < 1e-12, "{e:?}");
        // No finite score: nothing said, no NaN.
        assert_eq!(frame_evidence(&[f64::NEG_INFINITY; 3], 40.0), vec![0.0; 3]);
    }

    #[test]
    fn a_grazing_point_is_less_sure_than_one_facing_the_camera() {
        let p = Sample::new(V::new(0.0, 0.0, 2.0), 0.0022, 0.0015, 1.0);
        // Head-on at 2 m: the axial model's 1.7 mm.
        let head_on = p.sigma(&V::new(0.0, 0.0, -1.0));
        assert!((head_on - 0.0017).abs() < 1e-9, "{head_on}");
        // On the axis (no normal): read as head-on.
        assert_eq!(p.sigma(&V::zeros()), head_on);
        // Normal 60 degrees off the ray: the grazing term and the lateral jitter (4.4 mm at
        // 2 m) both show.
        let tilted = p.sigma(&V::new(60f64.to_radians().sin(), 0.0, -(60f64.to_radians().cos())));
        assert!(tilted > 2.0 * head_on, "{tilted} against {head_on}");
        // Edge-on reads as 80 degrees (beyond it the grazing term would explode), less the
        // lateral jitter's small share along the ray: 5.5 mm either way.
        let edge = p.sigma(&V::new(1.0, 0.0, 0.0));
        let at_80 = p.sigma(&V::new(80f64.to_radians().sin(), 0.0, -(80f64.to_radians().cos())));
        assert!(edge >= at_80 && edge - at_80 < 1e-4, "{edge} against {at_80}");
        assert!((edge - 0.0055).abs() < 0.0002, "{edge}");
    }

    #[test]
    fn the_fast_acos_is_accurate_on_the_unit_interval() {
        // Against acos of the same f32 input: the polynomial's 2e-8 and f32's rounding.
        for i in 0..=10_000 {
            let x = (i as f64 / 10_000.0) as F;
            let err = (f64::from(acos_unit(x)) - f64::from(x).acos()).abs();
            assert!(err < 3e-7, "x {x}: {err}");
        }
    }

    #[test]
    fn the_nearest_capsule_matches_a_search_over_segments() {
        let verts = [
            V::new(0.0, 0.0, 1.5),
            V::new(0.0, 0.0, 1.9),
            V::new(0.3, 0.1, 2.0),
            V::new(0.3, 0.1, 2.0),
        ];
        let radii = [0.03, 0.02, 0.04];
        let points = [
            V::new(0.05, 0.0, 1.7),
            V::new(0.2, 0.1, 2.1),
            V::new(0.3, 0.1, 2.0),
            V::new(-0.1, 0.2, 1.4),
        ];
        assert_nearest_matches_segments(&verts, &radii, &points);
        // Past eight links the scan runs without its unrolled kernel: a zigzag of ten.
        let verts: Vec<V> = (0..11)
            .map(|k| V::new(0.05 * (k % 2) as f64, 0.01 * k as f64, 1.5 + 0.08 * k as f64))
            .collect();
        let radii: Vec<f64> = (0..10).map(|k| 0.02 + 0.002 * k as f64).collect();
        let points: Vec<V> = (0..60)
            .map(|i| V::new(0.1 * (i as f64 * 0.7).sin(), 0.002 * i as f64, 1.45 + 0.015 * i as f64))
            .collect();
        assert_nearest_matches_segments(&verts, &radii, &points);
    }

    /// `Nearest`'s capsule, axis parameter, normal and distance for each of `points` against
    /// a plain search over the chain's segments.
    fn assert_nearest_matches_segments(verts: &[V], radii: &[f64], points: &[V]) {
        // The sigmas play no part in the search.
        let cloud = Cloud::new(points.iter().map(|&p| fixed(p, 0.002)));
        let mut nearest = Nearest::default();
        nearest.search(&cloud, verts, radii);
        nearest.score(&cloud, 2.0);
        for (p, contact) in points.iter().zip(nearest.contacts()) {
            let (k, t, u, sdf) = (contact.link, contact.t, contact.normal, contact.sdf);
            let sdfs: Vec<f64> = (0..radii.len())
                .map(|j| seg_closest(p, &verts[j], &verts[j + 1]).2 - radii[j])
                .collect();
            let best = sdfs.iter().copied().fold(f64::INFINITY, f64::min);
            // f32 relative to the cloud's origin: to a micrometre, so a capsule within that
            // of the nearest may be taken for it.
            assert!(
                (sdf - best).abs() < 1e-6 && (sdfs[k] - best).abs() < 1e-6,
                "{p:?}: {sdfs:?} against {k} {sdf}"
            );
            let (t_ref, c, d) = seg_closest(p, &verts[k], &verts[k + 1]);
            assert!((t - t_ref).abs() < 1e-5, "{t} against {t_ref}");
            // The unit direction out to the point, zero where the point sits on the axis.
            let expected = if d > 1e-6 { (p - c) / d } else { V::zeros() };
            assert!((u - expected).norm() < 1e-4, "{u:?} against {expected:?}");
        }
    }

    /// Points around a bent three-link chain 2 m from the camera, with the Kinect model's
    /// sigmas: on the surface, off it, on an axis and at grazing incidence.
    fn bent_chain_samples() -> (Vec<V>, Vec<f64>, Vec<Sample>) {
        let verts = vec![
            V::new(0.0, -0.3, 2.0),
            V::new(0.05, 0.1, 2.1),
            V::new(0.3, 0.2, 2.05),
            V::new(0.35, 0.5, 1.9),
        ];
        let radii = vec![0.03, 0.025, 0.02];
        use crate::rng::Draw;
        let mut rng = crate::rng::stream(7, 0);
        let samples = (0..333)
            .map(|i| {
                let k = i % 3;
                let t = rng.uniform(-0.1, 1.1);
                let axis = verts[k] + (verts[k + 1] - verts[k]) * t;
                let dir = V::new(rng.normal(), rng.normal(), rng.normal()).normalize();
                let r = if i % 37 == 0 {
                    0.0
                } else {
                    radii[k] + 0.004 * rng.normal()
                };
                Sample::new(axis + dir * r, 0.0022, 0.0015, 1.0)
            })
            .collect();
        (verts, radii, samples)
    }

    #[test]
    fn the_vectorised_pass_returns_the_baseline_builds_bits() {
        // `chain_cost_into` runs the AVX2 build where the CPU has it; the body called here is
        // compiled for the baseline. Same operations per point, so the same bits.
        let (verts, radii, samples) = bent_chain_samples();
        let cloud = Cloud::new(samples);
        let (mut fast, mut plain) = (Nearest::default(), Nearest::default());
        let a = chain_cost_into(&cloud, &verts, &radii, 2.0, &mut fast);
        let b = chain_cost_body(&cloud, &verts, &radii, 2.0, &mut plain);
        assert_eq!(a.to_bits(), b.to_bits(), "{a} against {b}");
        for (x, y) in fast.contacts().zip(plain.contacts()) {
            assert_eq!(x.link, y.link);
            for (u, v) in [(x.t, y.t), (x.sdf, y.sdf), (x.sigma, y.sigma)] {
                assert_eq!(u.to_bits(), v.to_bits());
            }
            assert_eq!(x.normal, y.normal);
        }
    }

    #[test]
    fn the_normal_equations_sum_each_points_weighted_jacobian() {
        // Against the outer products of each point's Jacobian, in a pass of a chain moved off
        // its points so that some residuals pass the Huber corner (their weight below 1).
        let (mut verts, radii, samples) = bent_chain_samples();
        verts[2].x += 0.02;
        let cloud = Cloud::new(samples);
        let c = 2.0;
        let mut near = Nearest::default();
        chain_cost_into(&cloud, &verts, &radii, c, &mut near);
        assert!(near.contacts().any(|p| (p.sdf / p.sigma).abs() > 2.0 * c));
        let n = radii.len();
        let dim = 3 * (n + 1) + n;
        let (h, g) = normal_equations(&link_sums(&near, c));
        let (mut want_h, mut want_g) = (DMatrix::<f64>::zeros(dim, dim), DVector::<f64>::zeros(dim));
        // The gradient's terms cancel; f32 rounds each, so it is held to their summed size.
        let mut g_terms = 0.0;
        for p in near.contacts() {
            let r = p.sdf / p.sigma;
            let w = f64::from(huber(r as F, c as F).1);
            let mut jac = DVector::<f64>::zeros(dim);
            for a in 0..3 {
                jac[3 * p.link + a] = -(1.0 - p.t) * p.normal[a] / p.sigma;
                jac[3 * (p.link + 1) + a] = -p.t * p.normal[a] / p.sigma;
            }
            jac[3 * (n + 1) + p.link] = -1.0 / p.sigma;
            want_h.ger(w, &jac, &jac, 1.0);
            want_g.axpy(w * r, &jac, 1.0);
            g_terms += (w * r).abs() * jac.norm();
        }
        // Summed in f32, so to f32's rounding over the points.
        assert!((&h - &want_h).norm() <= 1e-5 * want_h.norm(), "{h} against {want_h}");
        assert!((&g - &want_g).norm() <= 1e-5 * g_terms, "{g} against {want_g}");
        // The sums the step reads are the baseline build's bits, whichever build ran.
        let mut plain = vec![[0.0; LINK_SUMS]; n];
        link_sums_body(&near, c, &mut plain);
        let bits = |s: &[LinkSums]| s.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&link_sums(&near, c)), bits(&widened(&plain)));
    }

    #[test]
    fn the_pass_reads_each_points_sigma_as_its_sample_does() {
        let (verts, radii, samples) = bent_chain_samples();
        let cloud = Cloud::new(samples.iter().copied());
        let mut near = Nearest::default();
        chain_cost_into(&cloud, &verts, &radii, 2.0, &mut near);
        let (mut on_axis, mut grazing) = (0, 0);
        for (p, contact) in samples.iter().zip(near.contacts()) {
            let expected = p.sigma(&contact.normal);
            assert_eq!(contact.sigma.to_bits(), expected.to_bits(), "{p:?}");
            on_axis += usize::from(contact.normal == V::zeros());
            let cos = contact.normal.dot(&p.at).abs() / p.range;
            grazing += usize::from(cos < MAX_INCIDENCE_COS);
        }
        // The cloud reaches the model's special cases: points on an axis, and past 80 degrees.
        assert!(on_axis > 0 && grazing > 0, "{on_axis} on an axis, {grazing} grazing");
    }

    #[test]
    fn the_cost_pass_sums_each_points_terms() {
        // 40 points (a whole run of 32 and a part) at and around a bent chain, against a
        // point-by-point sum; the run's last 16 so far off that the product of their sigma
        // ratios overflows, read by the per-point fallback.
        let verts = [V::new(0.0, 0.0, 1.5), V::new(0.0, 0.0, 1.9), V::new(0.3, 0.1, 2.0)];
        let radii = [0.03, 0.02];
        let mut samples: Vec<Sample> = (0..40)
            .map(|i| {
                let f = i as f64 / 40.0;
                let at = V::new(0.3 * f + 0.04 * (7.0 * f).sin(), 0.05 * (5.0 * f).cos(), 1.5 + 0.5 * f);
                Sample::new(at, 0.0022, 0.0015, 1.0)
            })
            .collect();
        for (i, s) in samples[16..32].iter_mut().enumerate() {
            *s = Sample::new(V::new(i as f64, 0.0, 2e10), 0.0022, 0.0015, 1.0);
        }
        let reference: f64 = samples
            .iter()
            .map(|p| {
                let (k, sdf) = (0..radii.len())
                    .map(|k| (k, seg_closest(&p.at, &verts[k], &verts[k + 1]).2 - radii[k]))
                    .fold((0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
                let (_, closest, d) = seg_closest(&p.at, &verts[k], &verts[k + 1]);
                let sigma = p.sigma(&((p.at - closest) / d));
                f64::from(huber((sdf / sigma) as F, 2.0).0) + (sigma / p.floor).ln()
            })
            .sum();
        let cost = chain_cost(&Cloud::new(samples), &verts, &radii, 2.0);
        assert!(cost.is_finite(), "{cost}");
        assert!(
            (cost - reference).abs() < 1e-5 * reference.abs(),
            "{cost} against {reference}"
        );
    }

    #[test]
    fn an_off_axis_point_reads_the_depth_sigma_along_its_ray() {
        // 2 m deep, 1 m to the side: the simulator draws the depth's 1.7 mm at z = 2 m and
        // moves the point along its ray by that over cos(ray, optical axis); its lateral
        // jitter (4.4 mm at that depth, in the image plane) shows along a normal that faces
        // the camera as far as that normal leans off the optical axis.
        let at = V::new(1.0, 0.0, 2.0);
        let p = Sample::new(at, 0.0022, 0.0015, 1.0);
        let n = -at.normalize();
        let facing = p.sigma(&n);
        let expected = ((0.0017 * at.norm() / at.z).powi(2) + (0.0044f64).powi(2) * (1.0 - n.z * n.z)).sqrt();
        assert!((facing - expected).abs() < 1e-8, "{facing} against {expected}");
        // The lateral jitter is in the image plane, sized by the depth: 4.4 mm at 2 m for a
        // normal across the optical axis that the ray meets at 80 degrees or more.
        let across = p.sigma(&V::new(0.0, 1.0, 0.0));
        let axial_80 = 0.0017 + 0.1e-3 * 2f64.powf(1.5) * (80f64 / 10.0).powi(2);
        let expected =
            ((axial_80 * at.norm() / at.z * 0.173_648_177_666_930_4).powi(2) + (0.0022 * 2.0f64).powi(2)).sqrt();
        assert!((across - expected).abs() < 1e-6, "{across} against {expected}");
    }

    #[test]
    fn the_jacobian_matches_finite_differences() {
        // d(distance to the segment − r)/d(end points, r), as `refine` accumulates it.
        let (a, b, r) = (V::new(0.0, 0.0, 0.0), V::new(0.0, 0.0, 0.4), 0.03);
        for p in [
            V::new(0.05, 0.01, 0.1),
            V::new(-0.04, 0.02, 0.35),
            V::new(0.02, 0.0, 0.5),
        ] {
            let sdf = |a: &V, b: &V, r: f64| seg_closest(&p, a, b).2 - r;
            let (t, c, d) = seg_closest(&p, &a, &b);
            let u = (p - c) / d;
            let h = 1e-7;
            for axis in 0..3 {
                let mut e = V::zeros();
                e[axis] = h;
                let da = (sdf(&(a + e), &b, r) - sdf(&(a - e), &b, r)) / (2.0 * h);
                let db = (sdf(&a, &(b + e), r) - sdf(&a, &(b - e), r)) / (2.0 * h);
                assert!((da + (1.0 - t) * u[axis]).abs() < 1e-6, "{p:?} a[{axis}]: {da}");
                assert!((db + t * u[axis]).abs() < 1e-6, "{p:?} b[{axis}]: {db}");
            }
            let dr = (sdf(&a, &b, r + h) - sdf(&a, &b, r - h)) / (2.0 * h);
            assert!((dr + 1.0).abs() < 1e-6);
        }
    }

    /// The three-link arm of the refit tests, watched for six frames.
    const REFIT_ARM: ([f64; 3], [f64; 2]) = ([0.4, 0.3, 0.25], [0.8, -0.9]);

    /// `REFIT_ARM` in frame `f`.
    fn refit_arm(f: usize) -> Vec<P> {
        let (lengths, bends) = REFIT_ARM;
        tube(&corners(&lengths, &bends, f), 0.03)
    }

    /// An estimator that watched `REFIT_ARM` for its first `frames` frames.
    fn watched_refit_arm(frames: usize) -> CapsuleEstimator {
        let mut est = estimator();
        for f in 0..frames {
            observe(&mut est, f, &refit_arm(f));
        }
        est
    }

    /// An estimator that watched `REFIT_ARM` for six frames, then lost count `i`'s newest
    /// three kept frames: their costs 500 nats worse and the evidence as they would then
    /// have read. Also the costs it had recorded for `i`.
    fn with_three_frames_lost(i: usize) -> (CapsuleEstimator, Vec<f64>) {
        let mut est = watched_refit_arm(6);
        let (cfg, floor) = (est.cfg.clone(), est.cfg.frame_floor_nats);
        let recorded: Vec<f64> = est.kept.iter().map(|k| k.costs[i]).collect();
        let honest = est.tracks[i].evidence;
        assert_eq!(est.kept.len(), 6);
        for kept in est.kept.iter_mut().skip(3) {
            let lost = kept.costs[i] + 500.0;
            rescore_kept(&mut est.tracks, kept, i, lost, 2, &cfg);
        }
        assert!(est.tracks[i].evidence < honest - 2.0 * floor, "{:?}", est.tracks[i]);
        (est, recorded)
    }

    /// Count `i`'s costs in the lost frames are back within a nat of what they recorded.
    fn assert_lost_frames_refitted(est: &CapsuleEstimator, i: usize, recorded: &[f64]) {
        for (k, (kept, r)) in est.kept.iter().zip(recorded).enumerate().skip(3) {
            assert!(kept.costs[i] < r + 1.0, "frame {k}: {} against {r}", kept.costs[i]);
        }
    }

    /// Every count's evidence in `est` within 3 nats of `honest`'s.
    fn assert_evidence_as(est: &CapsuleEstimator, honest: &CapsuleEstimator) {
        for (t, h) in est.tracks.iter().zip(&honest.tracks) {
            assert!(
                (t.evidence - h.evidence).abs() < 3.0,
                "{} against {}",
                t.evidence,
                h.evidence
            );
        }
    }

    #[test]
    fn frames_lost_to_a_failed_fit_are_refitted_from_the_counts_better_chain() {
        // Three links (the truth), refitted from its own last chain.
        let i = 1;
        let honest = watched_refit_arm(6);
        let (mut est, recorded) = with_three_frames_lost(i);
        est.backfill(i);
        // The walk stops at the first frame it cannot better: older ones stand.
        for (k, (kept, r)) in est.kept.iter().zip(&recorded).enumerate().take(3) {
            assert_eq!(kept.costs[i], *r, "frame {k}");
        }
        assert_lost_frames_refitted(&est, i, &recorded);
        assert_evidence_as(&est, &honest);
    }

    #[test]
    fn a_count_thrown_out_of_its_basin_refits_the_frames_it_lost_when_it_jumps_back() {
        // Three links also lost its chain: its last one now lies 2 m off, so the next
        // frame's merged start beats it, and the frames it lost are refitted from the chain
        // that start finds.
        let i = 1;
        let (mut est, recorded) = with_three_frames_lost(i);
        let honest = watched_refit_arm(7);
        let Some(last) = est.tracks[i].last.as_mut() else {
            panic!("no three-link fit")
        };
        last.verts = (0..4).map(|k| V::new(2.0, 0.5 * k as f64, 0.0)).collect();
        observe(&mut est, 6, &refit_arm(6));
        assert_lost_frames_refitted(&est, i, &recorded);
        // Every count's evidence as if nothing had been lost.
        assert_evidence_as(&est, &honest);
    }

    #[test]
    fn a_count_below_the_leader_far_behind_is_fitted_one_frame_in_lapse_every() {
        // Four links: two counts below the leader trail it, so a lapsed count lends its
        // chain to the one below. No refits, so that every kept cost is as recorded.
        let (lengths, bends) = (vec![0.3, 0.25, 0.3, 0.2], vec![0.7, 0.6, -0.8]);
        let watched = |every: usize| {
            let cfg = Config::default();
            let prm = CapsuleConfig {
                lapse_gap_nats: 1.0,
                lapse_every: every,
                backfill_jump_nats: 1e9,
                ..cfg.capsule
            };
            let mut est = CapsuleEstimator::new(prm, cfg.geometric, [2, 6]);
            for f in 0..24 {
                observe(&mut est, f, &tube(&corners(&lengths, &bends, f), 0.03));
            }
            est
        };
        let (every, each) = (watched(4), watched(1));
        for est in [&every, &each] {
            assert_eq!(map_count(&est.estimate()), 4, "{:?}", est.estimate().log_likelihood);
            // The leader and the counts above it are fitted every frame.
            for t in &est.tracks[2..] {
                assert_eq!(t.lengths.len(), 24);
            }
        }
        for i in 0..2 {
            // Two and three links trail from the first frames: fitted one frame in four
            // after that; fitting every frame fits them every frame.
            let fitted = every.tracks[i].lengths.len();
            assert!((6..=10).contains(&fitted), "count {i}: {fitted} of 24 frames");
            assert_eq!(each.tracks[i].lengths.len(), 24);
            // A lapsed frame records the leader's cost plus the last fit's lag: the lag
            // changes only where the count was fitted.
            let lag: Vec<f64> = every.kept.iter().map(|k| k.costs[i] - k.costs[2]).collect();
            let changes = 1 + lag.windows(2).filter(|w| (w[1] - w[0]).abs() > 1e-6).count();
            assert_eq!(changes, fitted, "count {i}: {lag:?}");
        }
        // The posterior stays where fitting every frame puts it (the trailing counts at the
        // failure share's floor in both).
        let (a, b) = (every.estimate().log_likelihood, each.estimate().log_likelihood);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 0.01, "{a:?} against {b:?}");
        }
    }

    #[test]
    fn recovers_the_count_and_lengths_of_noise_free_chains() {
        for (lengths, bends) in [
            (vec![0.4, 0.35], vec![0.9]),
            (vec![0.4, 0.3, 0.25], vec![0.8, -0.9]),
            (vec![0.3, 0.25, 0.3, 0.2], vec![0.7, 0.6, -0.8]),
        ] {
            let mut est = estimator();
            for f in 0..6 {
                observe(&mut est, f, &tube(&corners(&lengths, &bends, f), 0.03));
            }
            let e = est.estimate();
            let n = map_count(&e);
            assert_eq!(n as usize, lengths.len(), "lengths {lengths:?}: {:?}", e.log_likelihood);
            let h = &e.hypotheses[(n - e.min_links) as usize];
            for (l, t) in h.links.iter().zip(&lengths) {
                assert!((l.length_m - t).abs() < 0.02, "{:?} against {lengths:?}", h.links);
            }
            // Every joint located in the last frame, at the true corner, its axis across the
            // bend plane (y).
            let truth = corners(&lengths, &bends, 5);
            assert_eq!(h.joints.len(), lengths.len() - 1);
            for j in &h.joints {
                let at = V::from(j.position);
                assert_eq!(j.frame, 5);
                assert!(
                    (at - truth[j.joint as usize + 1]).norm() < 0.015,
                    "{j:?} against {truth:?}"
                );
                assert!(V::from(j.axis).y.abs() > 0.99, "{j:?}");
            }
        }
    }
}
