//! `morph eval`: replays a held-out corpus through estimators and scores the fused beliefs
//! against the recorded ground truth (metric definitions in docs/eval.md).
//!
//! **Replay.** Corpora for evaluation are generated without clouds, so every sequence is
//! re-simulated from its record: the recorded chain, camera and scene ([`SequenceRecord::setup`])
//! and the sequence seed drive [`SequenceSim`] exactly as `corpus::generate` did, and each
//! frame's joint positions are checked against the record (a corpus made under another
//! configuration is refused, naming the sequence and frame). The arm's points are taken
//! from the simulation's per-point labels: they stand in for perception's arm segmentation,
//! whose quality issue 3 measured separately, so these figures isolate estimation. The
//! skeleton comes from a per-sequence warm [`Skeletoniser`] fed exactly as the corpus
//! recorder fed it, and the support plane is the world's z = 0 plane in the camera frame.

pub mod metrics;
pub mod outcomes;
pub mod plots;
pub mod reference;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Point3;
use rayon::prelude::*;
use serde::Serialize;

use crate::belief::Belief;
use crate::config::{Config, MotionKind};
use crate::corpus::{Manifest, SequenceRecord, read_shard, shard_paths};
use crate::error::{Error, Result};
use crate::estimation::geometric::GeometricEstimator;
use crate::estimation::{ArmFrame, Estimator, P, Plane};
use crate::perception::Skeletoniser;
use crate::sensor::DepthCamera;
use crate::sim::{Renderer, SequenceSim};

pub use reference::{SKELETON_SPAN, SkeletonSpan};

/// Largest difference allowed between replayed and recorded joint positions.
pub const REPLAY_TOLERANCE: f64 = 1e-6;
/// Posterior probability of the true count that counts as confident.
pub const CONFIDENT: f64 = 0.95;
/// Bins of the expected calibration error.
pub const ECE_BINS: usize = 10;
/// Seeded trials behind `ece_floor`.
const ECE_FLOOR_DRAWS: usize = 1000;
/// Their seed: fixed, so the floor is as reproducible as the rest of the report.
const ECE_FLOOR_SEED: u64 = 0xECE;

/// Ground truth of one frame, camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTruth {
    /// The n + 1 link endpoint vertices, base first (joint j_i is vertex i + 1), metres.
    pub vertices: Vec<[f64; 3]>,
    /// Joint axes (unit), j_0 first.
    pub joint_axes: Vec<[f64; 3]>,
}

/// One replayed frame: what an estimator sees, and the truth behind it.
#[derive(Debug, Clone)]
pub struct ReplayFrame {
    /// Frame number from 0.
    pub index: usize,
    /// Time since the first frame, s.
    pub time_s: f64,
    /// The arm's points (simulation labels), camera frame.
    pub points: Vec<P>,
    /// The skeleton, base first, camera frame.
    pub skeleton: Vec<P>,
    /// The support plane (world z = 0) in the camera frame, normal up.
    pub support: Plane,
    /// Ground truth.
    pub truth: FrameTruth,
}

impl ReplayFrame {
    /// The estimator's view of this frame.
    pub fn arm_frame(&self) -> ArmFrame<'_> {
        ArmFrame {
            index: self.index,
            time_s: self.time_s,
            points: &self.points,
            skeleton: &self.skeleton,
            support: Some(self.support),
        }
    }
}

/// Re-simulates recorded sequences, reusing its renderer and skeletoniser.
pub struct Replayer {
    renderer: Renderer,
    skeletoniser: Skeletoniser,
}

impl Replayer {
    /// A replayer for `cfg`'s camera and skeleton settings (as `corpus::generate::Recorder`).
    pub fn new(cfg: &Config) -> Self {
        let intr = crate::sensor::DepthCamera::from_config(&cfg.camera, nalgebra::Isometry3::identity()).intrinsics;
        Self {
            renderer: Renderer::new(intr),
            skeletoniser: Skeletoniser::new(cfg.skeleton.clone()),
        }
    }

    /// Replays `record` frame by frame, calling `visit` on each; fails naming the
    /// sequence and frame when the simulation does not reproduce the recorded joints.
    pub fn replay(&mut self, cfg: &Config, record: &SequenceRecord, visit: &mut dyn FnMut(&ReplayFrame)) -> Result<()> {
        let bad = |frame: usize, reason: String| Error::Replay {
            sequence: record.id,
            frame,
            reason,
        };
        let setup = record.setup().map_err(|e| bad(0, e.to_string()))?;
        let cam_from_world = setup.camera.world_from_camera.inverse();
        let rot = cam_from_world.rotation;
        let base = base_in_camera(&setup);
        let support = support_plane(&setup.camera);
        if setup.camera.intrinsics != *self.renderer.intrinsics() {
            self.renderer = Renderer::new(setup.camera.intrinsics);
        }
        let mut sim = SequenceSim::new(cfg, setup, record.seed);
        self.skeletoniser.reset();
        for (i, rec) in record.frames.iter().enumerate() {
            let f = sim.step(&mut self.renderer);
            if f.q.len() != rec.joint_positions.len() {
                return Err(bad(
                    i,
                    format!("{} joints replayed, {} recorded", f.q.len(), rec.joint_positions.len()),
                ));
            }
            if let Some((j, (a, b))) = f.q.iter().zip(&rec.joint_positions).enumerate().find(|(_, (a, b))| {
                let d = (*a - *b).abs();
                d.is_nan() || d > REPLAY_TOLERANCE
            }) {
                return Err(bad(
                    i,
                    format!(
                        "joint {j} replays at {a} but was recorded at {b}: the corpus was made with another configuration"
                    ),
                ));
            }
            let points: Vec<P> = f.frame.arm_points().collect();
            let skeleton = self.skeletoniser.skeletonise(points.iter().copied(), Some(base)).points;
            let truth = FrameTruth {
                vertices: f
                    .pose
                    .vertices
                    .iter()
                    .map(|v| (cam_from_world * v).coords.into())
                    .collect(),
                joint_axes: f.pose.joint_axes.iter().map(|a| (rot * a).into()).collect(),
            };
            visit(&ReplayFrame {
                index: f.index,
                time_s: rec.time_s,
                points,
                skeleton,
                support,
                truth,
            });
        }
        Ok(())
    }

    /// Replays `record` and keeps every frame (tests, small sequences).
    pub fn replay_all(&mut self, cfg: &Config, record: &SequenceRecord) -> Result<Vec<ReplayFrame>> {
        let mut out = Vec::with_capacity(record.frames.len());
        self.replay(cfg, record, &mut |f| out.push(f.clone()))?;
        Ok(out)
    }
}

/// Builds a fresh estimator (one per sequence).
pub type EstimatorFactory = Box<dyn Fn() -> Box<dyn Estimator> + Send + Sync>;

/// A named estimator configuration: one or more weighted estimators fused into a belief.
pub struct EstimatorSpec {
    /// Name in reports (a JSON key).
    pub name: String,
    /// Each part's weight (a tempering exponent, see [`Belief::fuse`]) and factory.
    pub parts: Vec<(f64, EstimatorFactory)>,
}

/// The estimators `eval` knows, by name. A name may fuse several with `+`, each with
/// weight 1 or the tempering exponent written after a `^` (`geometric+pipeline^0.5`).
pub const KNOWN_ESTIMATORS: &[&str] = &[GEOMETRIC, CAPSULE, "holistic", "pipeline", SKELETON_SPAN];

/// Where the chain's base stands in `setup`'s camera frame: the hint the skeletoniser
/// orders its centroids from, as perception's tracking would give it.
pub fn base_in_camera(setup: &crate::sim::SequenceSetup) -> P {
    let cam_from_world = setup.camera.world_from_camera.inverse();
    (cam_from_world * Point3::from(setup.chain.base.translation.vector))
        .coords
        .cast::<f32>()
        .into()
}

/// The simulator's support plane (world z = 0) in `camera`'s optical frame, normal up:
/// what perception's plane removal hands the estimators.
pub fn support_plane(camera: &DepthCamera) -> Plane {
    let pose = camera.world_from_camera;
    let n = pose.rotation.to_rotation_matrix().matrix().row(2).transpose();
    Plane {
        normal: [n.x, n.y, n.z],
        offset: pose.translation.z,
    }
}

/// What `morph eval` scores when not told: the service's default (the fused estimator)
/// first, then each part alone and the reference baseline.
#[cfg(feature = "learned")]
pub const DEFAULT_SPECS: &[&str] = &[
    DEFAULT_ESTIMATOR,
    CAPSULE,
    GEOMETRIC,
    "pipeline",
    "holistic",
    SKELETON_SPAN,
];
/// What `morph eval` scores when not told (no learned models in this build).
#[cfg(not(feature = "learned"))]
pub const DEFAULT_SPECS: &[&str] = &[DEFAULT_ESTIMATOR, CAPSULE, GEOMETRIC, SKELETON_SPAN];

/// The estimator the service uses: the best fused one measured (README, "Results"). Each
/// part is calibrated alone; the weights on the geometric and learned parts, fitted on the
/// calibration seeds 7003, 7005 and 7006 (docs/experiments.md, "The noise along the ray, a
/// cheaper fit and a tempered capsule"; the capsule's temperature and share since refitted
/// on paper motion alone), let them outvote a capsule fit whose margin is thin without
/// outvoting a clear one.
#[cfg(feature = "learned")]
pub const DEFAULT_ESTIMATOR: &str = "capsule+geometric^0.5+pipeline^0.5";
/// The estimator the service uses (no learned models in this build): the two training-free
/// parts fused with the default's weight. On paper-motion calibration (7003 + 7005) it errs
/// where the capsule alone does, but is calibrated (ECE 0.032 against 0.071) and says 0.95,
/// which the capsule's share stops it from saying alone.
#[cfg(not(feature = "learned"))]
pub const DEFAULT_ESTIMATOR: &str = "capsule+geometric^0.5";

/// Name of the training-free geometric estimator.
pub const GEOMETRIC: &str = "geometric";
/// Name of the training-free capsule-chain estimator.
pub const CAPSULE: &str = "capsule";

/// Builds specs for `names` (each `a` or `a+b+…`). `models_dir` is where learned
/// estimators will find their weights; the reference estimator needs none.
pub fn estimator_specs(names: &[String], models_dir: Option<&Path>, cfg: &Config) -> Result<Vec<EstimatorSpec>> {
    // Learned models live in `models_dir`, else in the shipped `models/` directory.
    #[cfg_attr(not(feature = "learned"), allow(unused_variables))]
    let models = models_dir
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("models"));
    let mut specs = Vec::with_capacity(names.len());
    for name in names {
        let mut parts: Vec<(f64, EstimatorFactory)> = Vec::new();
        for part in name.split('+').map(str::trim) {
            let (part, weight) = split_weight(part, name)?;
            let factory: EstimatorFactory = match part {
                GEOMETRIC => {
                    let (g, counts) = (cfg.geometric.clone(), cfg.chain.link_count);
                    Box::new(move || Box::new(GeometricEstimator::new(g.clone(), counts)) as Box<dyn Estimator>)
                }
                CAPSULE => {
                    let (c, g, counts) = (cfg.capsule.clone(), cfg.geometric.clone(), cfg.chain.link_count);
                    Box::new(move || {
                        Box::new(crate::estimation::capsule::CapsuleEstimator::new(
                            c.clone(),
                            g.clone(),
                            counts,
                        )) as Box<dyn Estimator>
                    })
                }
                #[cfg(feature = "learned")]
                kind @ ("holistic" | "pipeline") => {
                    let path = models.join(format!("{kind}.morphnn"));
                    let file = std::sync::Arc::new(crate::estimation::learned::ModelFile::read(&path)?);
                    Box::new(move || {
                        Box::new(crate::estimation::learned::LearnedEstimator::from_file(&file)) as Box<dyn Estimator>
                    })
                }
                SKELETON_SPAN => {
                    let cfg = cfg.clone();
                    Box::new(move || Box::new(SkeletonSpan::new(&cfg)) as Box<dyn Estimator>)
                }
                other => {
                    return Err(Error::Config(format!(
                        "unknown estimator {other:?} in {name:?} (known: {})",
                        KNOWN_ESTIMATORS.join(", ")
                    )));
                }
            };
            parts.push((weight, factory));
        }
        specs.push(EstimatorSpec {
            name: name.clone(),
            parts,
        });
    }
    Ok(specs)
}

/// `name` or `name^w`: the estimator's name and its weight (1 when unwritten); a weight
/// that is not a finite positive number is an error naming the spec.
fn split_weight<'a>(part: &'a str, spec: &str) -> Result<(&'a str, f64)> {
    let Some((name, w)) = part.split_once('^') else {
        return Ok((part, 1.0));
    };
    match w.trim().parse::<f64>() {
        Ok(w) if w.is_finite() && w > 0.0 => Ok((name.trim(), w)),
        _ => Err(Error::Config(format!(
            "weight {w:?} of {name:?} in {spec:?}: must be a finite positive number"
        ))),
    }
}

/// Errors of one located joint of a sequence's MAP hypothesis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct JointError {
    /// Which joint of the chain (j_i between links i and i + 1).
    pub joint: u32,
    /// Distance to the true joint centre at the estimate's frame, metres.
    pub position_m: f64,
    /// Angle between estimated and true axis lines, degrees; `None` when the estimated
    /// axis is not a direction (zero or not finite): the position still counts.
    pub axis_deg: Option<f64>,
}

/// One sequence under one spec.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceOutcome {
    /// Sequence id.
    pub id: u64,
    /// True link count.
    pub true_count: u32,
    /// True link lengths, metres.
    pub true_lengths: Vec<f64>,
    /// Whether every joint was observable.
    pub fully_observable: bool,
    /// The smallest range any revolute joint moved through while visible, radians.
    pub least_motion_rad: Option<f64>,
    /// The smallest share of the frames any joint was visible in.
    pub least_visible_share: Option<f64>,
    /// p(true count) after each frame.
    pub p_true: Vec<f64>,
    /// The belief after the last frame.
    pub belief: Belief,
    /// Errors of the MAP hypothesis's joints (only when its count is right).
    pub joint_errors: Vec<JointError>,
}

impl SequenceOutcome {
    /// MAP link count of the final belief.
    pub fn map_count(&self) -> u32 {
        self.belief.map_count().0
    }

    /// Predicted total length (MAP hypothesis), metres; `None` when it carries no lengths.
    pub fn predicted_total_m(&self) -> Option<f64> {
        let h = self.belief.map_hypothesis();
        (!h.links.is_empty()).then(|| h.total_length())
    }

    /// True total length, metres.
    pub fn true_total_m(&self) -> f64 {
        self.true_lengths.iter().sum()
    }
}

/// One spec's estimators and belief while a sequence runs.
struct Running {
    parts: Vec<(f64, Box<dyn Estimator>)>,
    belief: Belief,
    p_true: Vec<f64>,
}

/// Runs every spec over one sequence (one replay feeds them all).
pub fn evaluate_sequence(
    cfg: &Config,
    replayer: &mut Replayer,
    record: &SequenceRecord,
    specs: &[EstimatorSpec],
) -> Result<Vec<SequenceOutcome>> {
    let (min, max) = (cfg.chain.link_count[0] as u32, cfg.chain.link_count[1] as u32);
    let true_count = record.link_count() as u32;
    let mut running: Vec<Running> = specs
        .iter()
        .map(|s| Running {
            parts: s.parts.iter().map(|(w, f)| (*w, f())).collect(),
            belief: Belief::uniform(0, min, max),
            p_true: Vec::with_capacity(record.frames.len()),
        })
        .collect();
    let mut truths: Vec<FrameTruth> = Vec::with_capacity(record.frames.len());
    replayer.replay(cfg, record, &mut |frame| {
        let af = frame.arm_frame();
        for Running { parts, belief, p_true } in running.iter_mut() {
            for (_, e) in parts.iter_mut() {
                e.observe(&af);
            }
            let estimates: Vec<_> = parts
                .iter()
                .map(|(w, e)| (e.name().to_string(), *w, e.estimate()))
                .collect();
            let refs: Vec<(&str, f64, &crate::estimation::Estimate)> =
                estimates.iter().map(|(n, w, e)| (n.as_str(), *w, e)).collect();
            // Each part's evidence per frame, for refitting weights and calibration offline
            // (docs/experiments.md parses these lines).
            if tracing::enabled!(tracing::Level::TRACE) {
                for (name, w, e) in &estimates {
                    let ll: Vec<String> = e.log_likelihood.iter().map(|x| format!("{x:.3}")).collect();
                    tracing::trace!(
                        "part seq {} frame {} {name}^{w} ll {}",
                        record.id,
                        af.index,
                        ll.join(" ")
                    );
                }
            }
            belief.fuse(frame.time_s, &refs);
            p_true.push(belief.probability(true_count));
        }
        truths.push(frame.truth.clone());
    })?;
    let true_lengths: Vec<f64> = record.chain.links.iter().map(|l| l.length_m).collect();
    Ok(running
        .into_iter()
        .map(|Running { belief, p_true, .. }| {
            let joint_errors = if belief.map_count().0 == true_count {
                joint_errors(belief.map_hypothesis(), &truths)
            } else {
                Vec::new()
            };
            SequenceOutcome {
                id: record.id,
                true_count,
                true_lengths: true_lengths.clone(),
                fully_observable: record.fully_observable(),
                least_motion_rad: record.least_revolute_motion_rad(),
                least_visible_share: record.least_visible_share(),
                p_true,
                belief,
                joint_errors,
            }
        })
        .collect())
}

/// Errors of a hypothesis's located joints against per-frame truth (joint i ↔ vertex i + 1,
/// by the estimate's own `joint` number, so a joint left unlocated shifts none of the rest).
pub fn joint_errors(h: &crate::estimation::Hypothesis, truths: &[FrameTruth]) -> Vec<JointError> {
    h.joints
        .iter()
        .filter_map(|j| {
            let i = j.joint as usize;
            let t = truths.get(j.frame as usize)?;
            let centre = *t.vertices.get(i + 1)?;
            let axis = *t.joint_axes.get(i)?;
            Some(JointError {
                joint: j.joint,
                position_m: metrics::distance(j.position, centre),
                axis_deg: metrics::line_angle_deg(j.axis, axis),
            })
        })
        .collect()
}

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Corpus directory.
    pub corpus: PathBuf,
    /// Evaluate only the first `limit` sequences.
    pub limit: Option<usize>,
}

/// The corpus an evaluation ran on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CorpusInfo {
    /// Directory.
    pub dir: PathBuf,
    /// Sequences evaluated.
    pub sequences: usize,
    /// Corpus seed (from the manifest).
    pub seed: u64,
    /// Motion generator.
    pub motion: MotionKind,
    /// Frames per sequence (from the manifest).
    pub frames: u32,
    /// Whether the manifest's configuration equals the one evaluated with.
    pub config_matches_manifest: bool,
}

/// Every metric of one spec (definitions in docs/eval.md); `None` is JSON `null`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpecMetrics {
    /// Sequences scored.
    pub sequences: usize,
    /// Fraction whose final MAP count is the true count.
    pub link_count_accuracy: Option<f64>,
    /// Accuracy per true count (the paper's Fig. 5).
    pub per_count_accuracy: BTreeMap<u32, f64>,
    /// Sequences per true count.
    pub per_count_sequences: BTreeMap<u32, usize>,
    /// Counts of the confusion matrix's rows and columns.
    pub confusion_counts: Vec<u32>,
    /// `confusion[true][pred]`, sequences.
    pub confusion: Vec<Vec<u64>>,
    /// Mean |n̂ − n|, links.
    pub mean_link_count_error: Option<f64>,
    /// |Σ n − Σ n̂| / t, links (the paper's Fig. 4).
    pub paper_link_count_error: Option<f64>,
    /// Median |Σ l̂ − Σ l| over sequences (MAP hypothesis), metres.
    pub total_length_error_median_m: Option<f64>,
    /// Mean of the same, metres.
    pub total_length_error_mean_m: Option<f64>,
    /// 90th percentile of the same, metres.
    pub total_length_error_p90_m: Option<f64>,
    /// The median in the paper's 0.1 mm units.
    pub total_length_error_median_paper_units: Option<f64>,
    /// Sequences whose MAP hypothesis carried lengths.
    pub total_length_sequences: usize,
    /// Median |l̂_i − l_i| over links of sequences with the right MAP count, metres.
    pub link_length_error_median_m: Option<f64>,
    /// Links that median is over.
    pub link_length_links: usize,
    /// Median distance of located joints to the true joint centres, metres.
    pub joint_position_error_median_m: Option<f64>,
    /// Median line angle between located and true joint axes, degrees.
    pub joint_axis_error_median_deg: Option<f64>,
    /// Joints those medians are over.
    pub joints_located: usize,
    /// 90th percentile of the same distances, metres: the median hides a misplaced joint.
    pub joint_position_error_p90_m: Option<f64>,
    /// Fraction of sequences whose MAP count is right and whose every joint is located within
    /// [`JOINT_LOCATED_M`] of its true centre: right for the right reasons (a count can come
    /// out right with one joint missed and a spurious one elsewhere). `null` for a spec that
    /// locates no joints.
    pub chain_located_accuracy: Option<f64>,
    /// The same over the fully observable sequences.
    pub observable_chain_located_accuracy: Option<f64>,
    /// Expected calibration error of the final MAP confidence, 10 bins.
    pub ece: Option<f64>,
    /// The ECE a perfectly calibrated belief would show on the same confidences and number
    /// of sequences (median over seeded trials): the sampling-noise floor under `ece`.
    pub ece_floor: Option<f64>,
    /// Median frames until p(true count) ≥ 0.95 (never = +∞; null if the median is +∞).
    pub frames_to_confident_median: Option<f64>,
    /// Fraction of sequences that ever reached p(true count) ≥ 0.95.
    pub confident_fraction: Option<f64>,
    /// Accuracy on the fully observable sequences.
    pub observable_accuracy: Option<f64>,
    /// Fraction of sequences fully observable: the stated upper bound on accuracy.
    pub observable_fraction: Option<f64>,
    /// `observable_fraction − link_count_accuracy`.
    pub accuracy_gap_to_observable: Option<f64>,
    /// Accuracy on the fully observable sequences by how far their least-moved revolute
    /// joint moved ([`MOTION_BINS_DEG`]): a joint that never turns shows only its shape.
    pub observable_accuracy_by_least_motion: Vec<MotionBin>,
    /// Accuracy on the fully observable sequences by the smallest share of the frames any
    /// joint was visible in ([`VIEW_BINS_SHARE`]): the flag admits a joint seen once.
    pub observable_accuracy_by_least_visible: Vec<ViewBin>,
    /// Accuracy on the fully observable sequences in which every joint was visible in
    /// every frame and the least-moved revolute joint turned at least
    /// [`MOTION_BINS_DEG`]`[1]` (chains with a revolute joint only).
    pub observable_accuracy_in_view_and_moving: SubsetAccuracy,
}

/// How near its true centre a joint must be located to count as found in
/// `chain_located_accuracy`, metres: half the shortest link of the paper's draw (0.1 m), so
/// a joint within it is no nearer any other joint's centre than its own.
pub const JOINT_LOCATED_M: f64 = 0.05;

impl SequenceOutcome {
    /// Whether the MAP count is right and every joint is located within [`JOINT_LOCATED_M`].
    pub fn chain_located(&self) -> bool {
        // Every joint j_0 .. j_{n-2} once, by its number, not merely as many as there are.
        self.map_count() == self.true_count
            && self
                .joint_errors
                .iter()
                .map(|j| j.joint)
                .eq(0..self.true_count.saturating_sub(1))
            && self.joint_errors.iter().all(|j| j.position_m <= JOINT_LOCATED_M)
    }
}

/// Computes a spec's metrics from its outcomes.
pub fn spec_metrics(outcomes: &[SequenceOutcome], min_links: u32, max_links: u32) -> SpecMetrics {
    use metrics::*;
    let pred: Vec<u32> = outcomes.iter().map(SequenceOutcome::map_count).collect();
    let truth: Vec<u32> = outcomes.iter().map(|o| o.true_count).collect();
    let mut per_count_sequences = BTreeMap::new();
    for t in &truth {
        *per_count_sequences.entry(*t).or_insert(0) += 1;
    }
    let total_errors: Vec<f64> = outcomes
        .iter()
        .filter_map(|o| o.predicted_total_m().map(|p| (p - o.true_total_m()).abs()))
        .collect();
    let link_errors: Vec<f64> = outcomes
        .iter()
        .filter(|o| o.map_count() == o.true_count)
        .flat_map(|o| {
            let h = o.belief.map_hypothesis();
            h.links
                .iter()
                .zip(&o.true_lengths)
                .map(|(l, t)| (l.length_m - t).abs())
                .collect::<Vec<_>>()
        })
        .collect();
    let joint_pos: Vec<f64> = outcomes
        .iter()
        .flat_map(|o| o.joint_errors.iter().map(|j| j.position_m))
        .collect();
    let joint_axis: Vec<f64> = outcomes
        .iter()
        .flat_map(|o| o.joint_errors.iter().filter_map(|j| j.axis_deg))
        .collect();
    let conf: Vec<f64> = outcomes.iter().map(|o| o.belief.map_count().1).collect();
    let correct: Vec<bool> = pred.iter().zip(&truth).map(|(p, t)| p == t).collect();
    let to_conf: Vec<Option<usize>> = outcomes
        .iter()
        .map(|o| frames_to_confident(&o.p_true, CONFIDENT))
        .collect();
    let observable = observable_subset(outcomes, |_| true);
    let n = outcomes.len();
    let frac = |k: usize| (n > 0).then(|| k as f64 / n as f64);
    // A spec that never locates a joint has no located chains to speak of; one that locates
    // joints but never with the count right has none located (0, not null).
    let locates_joints = outcomes.iter().any(|o| !o.belief.map_hypothesis().joints.is_empty());
    let located_share = |of: &mut dyn Iterator<Item = &SequenceOutcome>| -> Option<f64> {
        if !locates_joints {
            return None;
        }
        let (mut k, mut m) = (0usize, 0usize);
        for o in of {
            m += 1;
            k += o.chain_located() as usize;
        }
        (m > 0).then(|| k as f64 / m as f64)
    };
    let link_count_accuracy = accuracy(&pred, &truth);
    let observable_fraction = frac(observable.sequences);
    let median_total = finite(median(&total_errors));
    SpecMetrics {
        sequences: n,
        link_count_accuracy,
        per_count_accuracy: per_count_accuracy(&pred, &truth),
        per_count_sequences,
        confusion_counts: (min_links..=max_links).collect(),
        confusion: confusion(&pred, &truth, min_links, max_links),
        mean_link_count_error: mean_link_count_error(&pred, &truth),
        paper_link_count_error: paper_link_count_error(&pred, &truth),
        total_length_error_median_m: median_total,
        total_length_error_mean_m: finite(mean(&total_errors)),
        total_length_error_p90_m: finite(quantile(&total_errors, 0.9)),
        total_length_error_median_paper_units: median_total.map(|m| m / PAPER_UNIT_M),
        total_length_sequences: total_errors.len(),
        link_length_error_median_m: finite(median(&link_errors)),
        link_length_links: link_errors.len(),
        joint_position_error_median_m: finite(median(&joint_pos)),
        joint_axis_error_median_deg: finite(median(&joint_axis)),
        joints_located: joint_pos.len(),
        joint_position_error_p90_m: finite(quantile(&joint_pos, 0.9)),
        chain_located_accuracy: located_share(&mut outcomes.iter()),
        observable_chain_located_accuracy: located_share(&mut outcomes.iter().filter(|o| o.fully_observable)),
        ece: ece(&conf, &correct, ECE_BINS),
        ece_floor: ece_noise_floor(&conf, ECE_BINS, ECE_FLOOR_DRAWS, ECE_FLOOR_SEED),
        frames_to_confident_median: median_frames_to_confident(&to_conf),
        confident_fraction: frac(to_conf.iter().filter(|f| f.is_some()).count()),
        observable_accuracy: observable.accuracy,
        observable_fraction,
        accuracy_gap_to_observable: observable_fraction.zip(link_count_accuracy).map(|(o, a)| o - a),
        observable_accuracy_by_least_motion: accuracy_by_least_motion(outcomes),
        observable_accuracy_by_least_visible: accuracy_by_least_visible(outcomes),
        observable_accuracy_in_view_and_moving: accuracy_in_view_and_moving(outcomes),
    }
}

/// The fully observable outcomes where `keep` holds, and their accuracy.
fn observable_subset(outcomes: &[SequenceOutcome], keep: impl Fn(&SequenceOutcome) -> bool) -> SubsetAccuracy {
    let (pred, truth): (Vec<u32>, Vec<u32>) = (outcomes.iter())
        .filter(|o| o.fully_observable && keep(o))
        .map(|o| (o.map_count(), o.true_count))
        .unzip();
    SubsetAccuracy {
        sequences: truth.len(),
        accuracy: metrics::accuracy(&pred, &truth),
    }
}

/// Per bin of `edges` (the last open above): its edges, and the sequences whose `value`
/// lies in it with their accuracy.
fn binned_accuracy(
    outcomes: &[SequenceOutcome],
    edges: &[f64],
    value: impl Fn(&SequenceOutcome) -> Option<f64>,
) -> Vec<(f64, Option<f64>, SubsetAccuracy)> {
    (0..edges.len())
        .map(|i| {
            let (lo, hi) = (edges[i], edges.get(i + 1).copied());
            let inside = |o: &SequenceOutcome| value(o).is_some_and(|v| v >= lo && hi.is_none_or(|h| v < h));
            (lo, hi, observable_subset(outcomes, inside))
        })
        .collect()
}

/// Edges of the least-visible bins, shares of the frames; the last bin (1) is a joint
/// visible throughout.
pub const VIEW_BINS_SHARE: [f64; 5] = [0.0, 0.1, 0.3, 0.6, 1.0];

/// Accuracy over the sequences whose least-visible joint was visible in a range of shares
/// of the frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViewBin {
    /// Lower edge, share of the frames (inclusive).
    pub from_share: f64,
    /// Upper edge (exclusive); `null` for the last bin, visible throughout.
    pub to_share: Option<f64>,
    /// The bin's sequences and their accuracy (flattened beside the edges in JSON).
    #[serde(flatten)]
    pub of: SubsetAccuracy,
}

/// Accuracy over a subset of the sequences.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SubsetAccuracy {
    /// Sequences in the subset.
    pub sequences: usize,
    /// Fraction of them whose final MAP count is the true count; `null` when empty.
    pub accuracy: Option<f64>,
}

/// Accuracy of the fully observable outcomes binned by [`VIEW_BINS_SHARE`] (sequences
/// without a joint are left out).
pub fn accuracy_by_least_visible(outcomes: &[SequenceOutcome]) -> Vec<ViewBin> {
    binned_accuracy(outcomes, &VIEW_BINS_SHARE, |o| o.least_visible_share)
        .into_iter()
        .map(|(from_share, to_share, of)| ViewBin {
            from_share,
            to_share,
            of,
        })
        .collect()
}

/// Accuracy of the fully observable outcomes whose every joint was visible in every frame
/// and whose least-moved revolute joint turned at least [`MOTION_BINS_DEG`]`[1]` (read in
/// degrees, as the motion bins read it).
pub fn accuracy_in_view_and_moving(outcomes: &[SequenceOutcome]) -> SubsetAccuracy {
    observable_subset(outcomes, |o| {
        o.least_visible_share == Some(1.0)
            && (o.least_motion_rad.map(f64::to_degrees)).is_some_and(|d| d >= MOTION_BINS_DEG[1])
    })
}

/// Edges of the least-motion bins, degrees; the last bin is open above.
pub const MOTION_BINS_DEG: [f64; 5] = [0.0, 5.0, 15.0, 45.0, 90.0];

/// Accuracy over the sequences whose least-moved joint moved within one range.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotionBin {
    /// Lower edge, degrees (inclusive).
    pub from_deg: f64,
    /// Upper edge, degrees (exclusive); `null` for the open last bin.
    pub to_deg: Option<f64>,
    /// The bin's sequences and their accuracy (flattened beside the edges in JSON).
    #[serde(flatten)]
    pub of: SubsetAccuracy,
}

/// Accuracy of the fully observable outcomes binned by [`MOTION_BINS_DEG`] (sequences
/// without a revolute joint are left out).
pub fn accuracy_by_least_motion(outcomes: &[SequenceOutcome]) -> Vec<MotionBin> {
    binned_accuracy(outcomes, &MOTION_BINS_DEG, |o| o.least_motion_rad.map(f64::to_degrees))
        .into_iter()
        .map(|(from_deg, to_deg, of)| MotionBin { from_deg, to_deg, of })
        .collect()
}

/// A finished evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// The corpus.
    pub corpus: CorpusInfo,
    /// Metrics per spec, keyed by spec name (flattened next to `corpus` in JSON).
    #[serde(flatten)]
    pub estimators: BTreeMap<String, SpecMetrics>,
    /// Per spec, every sequence's outcome in sequence order (not serialised here; see
    /// [`outcomes::OutcomesDocument`]).
    #[serde(skip)]
    pub outcomes: BTreeMap<String, Vec<SequenceOutcome>>,
    /// Spec names in the order given.
    #[serde(skip)]
    pub order: Vec<String>,
}

/// Reads up to `limit` sequences of the corpus in `dir`, in id order.
pub fn read_sequences(dir: &Path, limit: Option<usize>) -> Result<Vec<SequenceRecord>> {
    let mut out = Vec::new();
    for p in shard_paths(dir)? {
        if limit.is_some_and(|l| out.len() >= l) {
            break;
        }
        out.extend(read_shard(&p)?.sequences);
    }
    if let Some(l) = limit {
        out.truncate(l);
    }
    Ok(out)
}

/// Evaluates `specs` on the corpus; `progress` gets the number of sequences finished.
pub fn evaluate(
    cfg: &Config,
    opts: &EvalOptions,
    specs: &[EstimatorSpec],
    progress: &(dyn Fn(u64) + Sync),
) -> Result<EvalReport> {
    cfg.validate()?;
    let corpus_err = |reason: String| Error::Corpus {
        path: opts.corpus.clone(),
        reason,
    };
    if specs.is_empty() {
        return Err(corpus_err("no estimators to evaluate".into()));
    }
    let mut seen = std::collections::BTreeSet::new();
    for s in specs {
        if s.name == "corpus" || !seen.insert(s.name.as_str()) {
            return Err(Error::Config(format!(
                "estimator spec name {:?} is reserved or repeated",
                s.name
            )));
        }
        if s.parts.is_empty() {
            return Err(Error::Config(format!("estimator spec {:?} has no parts", s.name)));
        }
    }
    let mut manifest = Manifest::read(&opts.corpus)?;
    // Estimation settings are not recorded in a manifest and may differ freely.
    manifest.config.adopt_estimation(cfg);
    if manifest.config != *cfg {
        tracing::warn!(
            corpus = %opts.corpus.display(),
            "the corpus manifest's configuration differs from the one evaluated with"
        );
    }
    // One shard in memory at a time; sequences within it run in parallel.
    let done = std::sync::atomic::AtomicU64::new(0);
    let mut per_seq: Vec<Vec<SequenceOutcome>> = Vec::new();
    for path in shard_paths(&opts.corpus)? {
        let left = opts.limit.map_or(usize::MAX, |l| l.saturating_sub(per_seq.len()));
        if left == 0 {
            break;
        }
        let mut records = read_shard(&path)?.sequences;
        records.truncate(left);
        // Collect every result before failing, so the error named is the first in
        // sequence order whatever the thread timing.
        let results: Vec<Result<Vec<SequenceOutcome>>> = records
            .par_iter()
            .map_init(
                || Replayer::new(cfg),
                |rp, rec| {
                    let r = evaluate_sequence(cfg, rp, rec, specs);
                    progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
                    r
                },
            )
            .collect();
        for r in results {
            per_seq.push(r?);
        }
    }
    if per_seq.is_empty() {
        return Err(corpus_err("holds no sequences".into()));
    }
    let (min, max) = (cfg.chain.link_count[0] as u32, cfg.chain.link_count[1] as u32);
    let mut outcomes = BTreeMap::new();
    let mut estimators = BTreeMap::new();
    for (k, s) in specs.iter().enumerate() {
        let o: Vec<SequenceOutcome> = per_seq.iter().map(|v| v[k].clone()).collect();
        estimators.insert(s.name.clone(), spec_metrics(&o, min, max));
        outcomes.insert(s.name.clone(), o);
    }
    tracing::info!(sequences = per_seq.len(), specs = specs.len(), "evaluation finished");
    Ok(EvalReport {
        corpus: CorpusInfo {
            dir: opts.corpus.clone(),
            sequences: per_seq.len(),
            seed: manifest.seed,
            motion: manifest.motion,
            frames: manifest.frames,
            config_matches_manifest: manifest.config == *cfg,
        },
        estimators,
        outcomes,
        order: specs.iter().map(|s| s.name.clone()).collect(),
    })
}

fn cell(x: Option<f64>, scale: f64, digits: usize) -> String {
    x.map_or_else(|| "-".into(), |v| format!("{:.*}", digits, v * scale))
}

impl EvalReport {
    /// One row per spec, as text.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{} sequences from {} (seed {}, motion {}); arm points from simulation labels\n\n",
            self.corpus.sequences,
            self.corpus.dir.display(),
            self.corpus.seed,
            self.corpus.motion
        );
        out += &format!(
            "{:<24}{:>8}{:>8}{:>8}{:>8}{:>9}{:>9}{:>9}{:>9}{:>8}{:>7}{:>11}\n",
            "estimator",
            "acc %",
            "obs %",
            "bound %",
            "|Δn|",
            "paper Δn",
            "Σl mm",
            "l_i mm",
            "j_i mm",
            "axis °",
            "ECE",
            "→0.95 (%)"
        );
        for name in &self.order {
            let Some(m) = self.estimators.get(name) else { continue };
            let conf = format!(
                "{} ({})",
                cell(m.frames_to_confident_median, 1.0, 0),
                cell(m.confident_fraction, 100.0, 0)
            );
            out += &format!(
                "{:<24}{:>8}{:>8}{:>8}{:>8}{:>9}{:>9}{:>9}{:>9}{:>8}{:>7}{:>11}\n",
                name,
                cell(m.link_count_accuracy, 100.0, 1),
                cell(m.observable_accuracy, 100.0, 1),
                cell(m.observable_fraction, 100.0, 1),
                cell(m.mean_link_count_error, 1.0, 2),
                cell(m.paper_link_count_error, 1.0, 2),
                cell(m.total_length_error_median_m, 1e3, 1),
                cell(m.link_length_error_median_m, 1e3, 1),
                cell(m.joint_position_error_median_m, 1e3, 1),
                cell(m.joint_axis_error_median_deg, 1.0, 1),
                cell(m.ece, 1.0, 3),
                conf
            );
        }
        for name in &self.order {
            let Some(m) = self.estimators.get(name) else { continue };
            let per: Vec<String> = m
                .per_count_accuracy
                .iter()
                .map(|(n, a)| format!("{n}: {:.1}% of {}", 100.0 * a, m.per_count_sequences[n]))
                .collect();
            out += &format!("\n{name} per count: {}", per.join(", "));
            let by_motion: Vec<String> = m
                .observable_accuracy_by_least_motion
                .iter()
                .filter(|b| b.of.sequences > 0)
                .map(|b| {
                    let range = match b.to_deg {
                        Some(h) => format!("{}–{}°", b.from_deg, h),
                        None => format!("≥ {}°", b.from_deg),
                    };
                    format!("{range}: {} of {}", cell(b.of.accuracy, 100.0, 1), b.of.sequences)
                })
                .collect();
            if !by_motion.is_empty() {
                out += &format!(
                    "\n{name} on observable, by the least-moved joint's range: {} (%)",
                    by_motion.join(", ")
                );
            }
            let by_view: Vec<String> = (m.observable_accuracy_by_least_visible.iter())
                .filter(|b| b.of.sequences > 0)
                .map(|b| {
                    let range = match b.to_share {
                        Some(h) => format!("{:.0}–{:.0}%", 100.0 * b.from_share, 100.0 * h),
                        None => "all".to_string(),
                    };
                    format!("{range}: {} of {}", cell(b.of.accuracy, 100.0, 1), b.of.sequences)
                })
                .collect();
            if !by_view.is_empty() {
                let moving = &m.observable_accuracy_in_view_and_moving;
                out += &format!(
                    "\n{name} on observable, by the frames the least-seen joint was visible in: {} (%); \
                     every joint in view throughout and turning: {} of {}",
                    by_view.join(", "),
                    cell(moving.accuracy, 100.0, 1),
                    moving.sequences
                );
            }
            if let (Some(e), Some(f)) = (m.ece, m.ece_floor) {
                out += &format!(
                    "\n{name} ECE {e:.3}; a perfectly calibrated belief would show {f:.3} on {} sequences",
                    m.sequences
                );
            }
        }
        out.push('\n');
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation::{Hypothesis, JointEstimate};

    #[test]
    fn joint_errors_use_the_estimates_frame_and_vertex_i_plus_one() {
        let truth = |z: f64| FrameTruth {
            vertices: vec![[0.0, 0.0, z], [0.0, 0.0, z + 1.0], [0.0, 0.0, z + 2.0]],
            joint_axes: vec![[1.0, 0.0, 0.0]],
        };
        let truths = vec![truth(0.0), truth(10.0)];
        let h = Hypothesis {
            link_count: 2,
            links: Vec::new(),
            joints: vec![JointEstimate {
                joint: 0,
                frame: 1,
                position: [0.0, 0.1, 11.0],
                axis: [0.0, -1.0, 0.0],
                range_rad: [0.0, 1.0],
                frames: 2,
            }],
        };
        let e = joint_errors(&h, &truths);
        assert_eq!(e.len(), 1);
        assert!((e[0].position_m - 0.1).abs() < 1e-12);
        assert!((e[0].axis_deg.unwrap() - 90.0).abs() < 1e-9);
        // An axis that is no direction loses its angle, not the joint's position.
        let mut h = h;
        h.joints[0].axis = [0.0; 3];
        let e = joint_errors(&h, &truths);
        assert_eq!(e.len(), 1);
        assert!((e[0].position_m - 0.1).abs() < 1e-12);
        assert_eq!(e[0].axis_deg, None);
    }

    #[test]
    fn a_spec_part_carries_its_weight_after_a_caret() {
        let cfg = Config::default();
        let specs = estimator_specs(&["geometric^0.5+skeleton-span".into()], None, &cfg).unwrap();
        let weights: Vec<f64> = specs[0].parts.iter().map(|(w, _)| *w).collect();
        assert_eq!(weights, [0.5, 1.0]);
        for bad in [
            "geometric^0",
            "geometric^-1",
            "geometric^nan",
            "geometric^inf",
            "geometric^",
        ] {
            let err = estimator_specs(&[bad.into()], None, &cfg).err().map(|e| e.to_string());
            assert!(
                err.as_deref()
                    .is_some_and(|e| e.contains("must be a finite positive number")),
                "{bad}: {err:?}"
            );
        }
        let err = estimator_specs(&["geometrik^2".into()], None, &cfg)
            .err()
            .map(|e| e.to_string());
        assert!(
            err.as_deref()
                .is_some_and(|e| e.contains("unknown estimator \"geometrik\"")),
            "{err:?}"
        );
    }

    #[test]
    fn metrics_without_data_are_null_not_nan() {
        let m = spec_metrics(&[], 2, 6);
        let json = serde_json::to_string(&m).unwrap();
        assert!(!json.contains("NaN"), "{json}");
        assert_eq!(m.link_count_accuracy, None);
        assert_eq!(m.ece, None);
        assert_eq!(m.ece_floor, None);
        assert_eq!(m.frames_to_confident_median, None);
        assert_eq!(m.confusion.len(), 5);
    }

    #[test]
    fn spec_metrics_on_hand_made_outcomes() {
        let outcome = |n: u32, belief_n: u32, p_true: Vec<f64>, observable: bool, motion_deg: f64, seen: f64| {
            let mut b = Belief::uniform(0, 2, 4);
            for (i, p) in b.posterior.iter_mut().enumerate() {
                *p = if 2 + i as u32 == belief_n { 0.8 } else { 0.1 };
            }
            b.hypotheses[(belief_n - 2) as usize].links = vec![
                crate::estimation::LinkEstimate {
                    length_m: 0.5,
                    sigma_m: 0.1,
                };
                belief_n as usize
            ];
            SequenceOutcome {
                id: 0,
                true_count: n,
                true_lengths: vec![0.4; n as usize],
                fully_observable: observable,
                least_motion_rad: Some(motion_deg.to_radians()),
                least_visible_share: Some(seen),
                p_true,
                belief: b,
                joint_errors: Vec::new(),
            }
        };
        let o = vec![
            outcome(3, 3, vec![0.5, 0.96], true, 20.0, 1.0),
            outcome(3, 4, vec![0.1, 0.2], false, 20.0, 1.0),
            outcome(4, 3, vec![0.1, 0.2], true, 2.0, 1.0),
            outcome(4, 4, vec![0.1, 0.9], true, 100.0, 0.05),
            outcome(2, 2, vec![0.1, 0.9], true, 90.0, 0.7),
        ];
        let bins = spec_metrics(&o, 2, 4).observable_accuracy_by_least_motion;
        let by_bin: Vec<(usize, Option<f64>)> = bins.iter().map(|b| (b.of.sequences, b.of.accuracy)).collect();
        // The unobservable sequence is left out; 90° opens the last bin.
        assert_eq!(
            by_bin,
            vec![(1, Some(0.0)), (0, None), (1, Some(1.0)), (0, None), (2, Some(1.0))]
        );
        assert_eq!((bins[4].from_deg, bins[4].to_deg), (90.0, None));
        let m = spec_metrics(&o, 2, 4);
        let by_view: Vec<(usize, Option<f64>)> = (m.observable_accuracy_by_least_visible.iter())
            .map(|b| (b.of.sequences, b.of.accuracy))
            .collect();
        // Seen throughout (1) is the last bin of its own.
        assert_eq!(
            by_view,
            vec![(1, Some(1.0)), (0, None), (0, None), (1, Some(1.0)), (2, Some(0.5))]
        );
        // Only the first is in view throughout and turned 5° or more: the third barely
        // moved, the last two were out of view at times.
        let moving = &m.observable_accuracy_in_view_and_moving;
        assert_eq!((moving.sequences, moving.accuracy), (1, Some(1.0)));
        let o = &o[..2];
        let m = spec_metrics(o, 2, 4);
        assert_eq!(m.link_count_accuracy, Some(0.5));
        assert_eq!(m.observable_accuracy, Some(1.0));
        assert_eq!(m.observable_fraction, Some(0.5));
        assert_eq!(m.accuracy_gap_to_observable, Some(0.0));
        // Total length errors: |1.5 − 1.2| = 0.3 and |2.0 − 1.2| = 0.8.
        assert!((m.total_length_error_median_m.unwrap() - 0.55).abs() < 1e-12);
        // Link errors only on the right-count sequence: three links of 0.1.
        assert_eq!(m.link_length_links, 3);
        assert!((m.link_length_error_median_m.unwrap() - 0.1).abs() < 1e-12);
        // Frames to confident: 2 and never → median +∞ → null; half got there.
        assert_eq!(m.frames_to_confident_median, None);
        assert_eq!(m.confident_fraction, Some(0.5));
        assert_eq!(m.confusion[1], vec![0, 1, 1]);
        // No spec here locates a joint: no located chains to speak of.
        assert_eq!(m.chain_located_accuracy, None);
    }

    #[test]
    fn a_chain_is_located_only_with_the_count_right_and_every_joint_near_its_centre() {
        // A sequence of `truth` links believed to have `n`, its MAP hypothesis locating the
        // joints of `errors` (and the errors against the truth only with the count right).
        let believed = |truth: u32, n: u32, errors: &[(u32, f64)], observable: bool| {
            let mut b = Belief::uniform(0, 2, 4);
            for (i, p) in b.posterior.iter_mut().enumerate() {
                *p = if 2 + i as u32 == n { 0.8 } else { 0.1 };
            }
            b.hypotheses[n as usize - 2].joints = errors
                .iter()
                .map(|&(joint, _)| JointEstimate {
                    joint,
                    frame: 0,
                    position: [0.0; 3],
                    axis: [1.0, 0.0, 0.0],
                    range_rad: [0.0, 1.0],
                    frames: 1,
                })
                .collect();
            let errors = if n == truth { errors } else { &[] };
            SequenceOutcome {
                id: 0,
                true_count: truth,
                true_lengths: vec![0.4; truth as usize],
                fully_observable: observable,
                least_motion_rad: None,
                least_visible_share: None,
                p_true: vec![0.8],
                belief: b,
                joint_errors: errors
                    .iter()
                    .map(|&(joint, position_m)| JointError {
                        joint,
                        position_m,
                        axis_deg: Some(1.0),
                    })
                    .collect(),
            }
        };
        let located = |n: u32, errors: &[(u32, f64)], observable: bool| believed(n, n, errors, observable);
        let o = vec![
            // Both joints within 5 cm: located.
            located(3, &[(0, 0.01), (1, 0.049)], true),
            // A joint 12 cm off (a spurious bend standing in for a missed one): not located.
            located(3, &[(0, 0.01), (1, 0.12)], true),
            // j_1 of three not located at all: not located, however near the others are.
            located(4, &[(0, 0.01), (2, 0.01)], false),
            // Two links, one joint, near its centre.
            located(2, &[(0, 0.02)], true),
            // Three links believed four, its joints near where four would put them: the count
            // is wrong, so not located (and the share is of all sequences, not of right counts).
            believed(3, 4, &[(0, 0.01), (1, 0.01), (2, 0.01)], true),
            // As many joints as the chain has, but j_0 twice and j_1 never: not located.
            located(3, &[(0, 0.01), (0, 0.02)], false),
        ];
        let flags: Vec<bool> = o.iter().map(SequenceOutcome::chain_located).collect();
        assert_eq!(flags, [true, false, false, true, false, false]);
        let m = spec_metrics(&o, 2, 4);
        assert_eq!(m.chain_located_accuracy, Some(2.0 / 6.0));
        assert_eq!(m.observable_chain_located_accuracy, Some(2.0 / 4.0));
        assert_eq!(m.joints_located, 9);
        assert!(m.joint_position_error_p90_m.unwrap() > 0.049);
    }

    #[test]
    fn joint_errors_pair_each_joint_by_its_number_when_one_before_it_is_missing() {
        let truths = vec![FrameTruth {
            vertices: vec![[0.0; 3], [0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.0, 0.0, 3.0]],
            joint_axes: vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        }];
        let h = Hypothesis {
            link_count: 3,
            links: Vec::new(),
            // j_0 was not located; j_1 sits exactly at vertex 2 about its own axis.
            joints: vec![JointEstimate {
                joint: 1,
                frame: 0,
                position: [0.0, 0.0, 2.0],
                axis: [0.0, 1.0, 0.0],
                range_rad: [0.0, 1.0],
                frames: 1,
            }],
        };
        let e = joint_errors(&h, &truths);
        assert_eq!(e.len(), 1);
        assert_eq!((e[0].joint, e[0].position_m, e[0].axis_deg), (1, 0.0, Some(0.0)));
    }
}
