//! Configuration: every tunable range of the simulator, skeletoniser and corpus,
//! with an embedded default (`config/default.toml`) and validation that names the bad key.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The default configuration, embedded so the binary runs with no files around it.
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// How random chains are drawn.
    pub chain: ChainDraw,
    /// How chains move.
    pub motion: MotionConfig,
    /// The depth camera.
    pub camera: CameraConfig,
    /// Where the camera stands relative to the arm.
    pub placement: PlacementConfig,
    /// What else is in view.
    pub scene: SceneConfig,
    /// The k-means skeletoniser.
    pub skeleton: SkeletonConfig,
    /// When a joint counts as observable.
    pub observability: ObservabilityConfig,
    /// Corpus defaults.
    pub corpus: CorpusConfig,
    /// Perception's segmentation.
    pub segmentation: SegmentationConfig,
    /// Perception's arm tracking.
    pub tracking: TrackingConfig,
    /// The geometric chain estimator. Estimation settings do not shape a corpus, so they
    /// are left out of what a corpus manifest records (and a manifest without them reads).
    #[serde(default, skip_serializing)]
    pub geometric: GeometricConfig,
    /// The capsule-chain estimator (left out of corpus manifests, as `geometric` is).
    #[serde(default, skip_serializing)]
    pub capsule: CapsuleConfig,
}

/// Most points the capsule estimator keeps to refit (`CapsuleConfig::backfill_frames` times
/// `max_points`).
pub const MAX_KEPT_POINTS: usize = 1800 * 800;

/// Parameters of the capsule-chain estimator (a chain of capsules fitted to every frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CapsuleConfig {
    /// Points fitted per frame (evenly subsampled).
    pub max_points: usize,
    /// Bin of the centre curve the fresh starts are drawn through, metres.
    pub bin_m: f64,
    /// Residuals beyond this many noise sigmas count linearly (Huber), not squared.
    pub huber_sigmas: f64,
    /// Factor on every sigma of the noise model (axial, grazing, lateral and the floor).
    pub noise_scale: f64,
    /// Least noise sigma, metres.
    pub sigma_floor_m: f64,
    /// Lateral jitter as an angle, radians (pixels over the focal length): it shows along
    /// the surface normal where the ray grazes a link.
    pub lateral_sigma_rad: f64,
    /// Levenberg–Marquardt iterations per start.
    pub iterations: usize,
    /// What each joint costs per frame it is fitted in, nats.
    pub joint_penalty: f64,
    /// The most one frame counts against a count below that frame's best, nats.
    pub frame_floor_nats: f64,
    /// The evidence is divided by this before the failure share is mixed in.
    pub temperature: f64,
    /// Share of sequences in which the fit fails wholesale and says nothing.
    pub failure_share: f64,
    /// Frames kept to refit when a count finds a better basin (0: none kept).
    pub backfill_frames: usize,
    /// How far a count's frame must rise against the frame's best, or its merged or
    /// polyline start beat its last chain's, to refit the frames kept, nats.
    pub backfill_jump_nats: f64,
    /// A count with fewer links than the leading count, whose evidence (over the
    /// temperature) trails the leader's by more than this, is fitted one frame in
    /// `lapse_every`, nats.
    pub lapse_gap_nats: f64,
    /// A count that trails as `lapse_gap_nats` says is fitted one frame in this many
    /// (1: every count every frame; at most `MAX_LAPSE_EVERY`).
    pub lapse_every: usize,
}

/// The most frames `capsule.lapse_every` may space a lapsed count's fits (a second at 30 Hz).
pub const MAX_LAPSE_EVERY: usize = 30;

impl Default for CapsuleConfig {
    fn default() -> Self {
        Config::default().capsule
    }
}

/// Parameters of the geometric (training-free) chain estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometricConfig {
    /// Points kept per frame (evenly subsampled).
    pub max_points: usize,
    /// Neighbours per point in the surface graph.
    pub neighbours: usize,
    /// Longest edge of the surface graph, metres.
    pub max_edge_m: f64,
    /// Points within this height above the support plane seed the walk from the base, metres.
    pub base_band_m: f64,
    /// Arc-length bin of the centre curve, metres.
    pub bin_m: f64,
    /// Fewest points that make a bin.
    pub min_bin_points: usize,
    /// Half-width of the triangular kernel that smooths the centre curve along the arc,
    /// metres: one bin's mean of a few surface points zig-zags across the link.
    pub smooth_m: f64,
    /// Arc length on each side of a candidate corner over which directions are fitted, metres.
    pub window_m: f64,
    /// Smallest bend that counts as a corner, degrees.
    pub min_corner_deg: f64,
    /// Arc distance within which a corner supports a joint cell, metres.
    pub corner_tolerance_m: f64,
    /// Two corners within `fold_span_m` that together turn the centre curve by more than
    /// this are one sharp fold: the earlier is where the walk crossed to the far link, not
    /// a joint, and counts for no cell. Degrees; 180 turns the rule off.
    pub fold_deg: f64,
    /// Arc distance within which two corners can be one fold, metres.
    pub fold_span_m: f64,
    /// In a frame whose centre curve reaches the arm's far end, the last this much of it
    /// is no evidence: the end cap bends the curve there (a corner 4-8 cm before the
    /// end) whatever joint stands near. Metres; 0 turns the rule off.
    pub tip_cut_m: f64,
    /// Arc length kept clear of each corner when fitting a link's axis, metres.
    pub link_margin_m: f64,
    /// Closest two joints (or a joint and the base or tip) may be along the chain, metres.
    pub min_joint_spacing_m: f64,
    /// Longest stretch of the centre curve without points that a run of it still spans,
    /// metres: a link seen at grazing angles or passed in front of keeps its corners.
    pub max_gap_m: f64,
    /// A cell whose corner rate is below this fraction of a stronger cell's within
    /// `spill_reach` × `min_joint_spacing_m` is spill-over from that joint (rounded bends).
    pub spill_ratio: f64,
    /// Reach of the spill-over test, in units of `min_joint_spacing_m`.
    pub spill_reach: f64,
    /// A stronger cell overshadows a weaker one only if the corner rate between them stays
    /// at or above this fraction of the weaker's: a dip between two peaks parts two joints
    /// (a short link). 0 turns the exemption off.
    pub spill_dip: f64,
    /// Beta prior (a, b) over how often a stretch next to a joint (within the spill reach)
    /// shows a corner that belongs to that joint: two joints that close are credited only
    /// the corners such spill-over would not explain.
    pub spill_corner_prior: [f64; 2],
    /// Beta prior (a, b) over how often a stretch of link with no joint shows a corner
    /// anyway (noise, occlusion edges): b > a says rarely.
    pub false_corner_prior: [f64; 2],
    /// Beta prior (a, b) over how often a real joint shows a corner: a > b says joints
    /// mostly show, which is what lets "no corner here" count against a joint.
    pub joint_corner_prior: [f64; 2],
    /// Exponent on each frame's evidence: consecutive frames are far from independent.
    pub evidence_weight: f64,
    /// Fitted frames between the two centre curves compared for a motion onset (where the
    /// still, proximal part of the arm ends and the moving part begins: a joint that moved).
    pub motion_lag_frames: usize,
    /// Displacement between the compared curves that marks a moving part, metres.
    pub onset_moving_m: f64,
    /// Displacement below which a part counts as still, metres.
    pub onset_still_m: f64,
    /// Arc distance within which a curve point is matched to the earlier curve, metres.
    pub onset_window_m: f64,
    /// Beta prior (a, b) over the share of onset frames a joint that moved starts.
    pub joint_onset_prior: [f64; 2],
    /// Beta prior (a, b) over the share of onset frames a stretch with no joint shows an
    /// onset anyway (an occlusion, a walk that ran differently): b > a says rarely.
    pub false_onset_prior: [f64; 2],
    /// Prior probability that a joint moved at all while watched.
    pub joint_moved_prior: f64,
    /// Prior probability that a joint bends too little to show corners (a per-frame bend
    /// under `min_corner_deg`): such a joint is told by a bump in the mean bend instead.
    pub small_bend_share: f64,
    /// Cells whose mean bend would rest on fewer curve bins than this, over all frames
    /// (a cell takes one or two bins a frame), have none.
    pub bend_min_bins: u32,
    /// Half-width of the arc around a cell searched for its mean-bend peak, metres.
    pub bend_peak_m: f64,
    /// Arc distances `[from, to]` either side of a cell over which the background mean
    /// bend is taken, metres: past the bump a joint's own bend makes (`window_m`).
    pub bend_side_m: [f64; 2],
    /// Bump heights (peak mean bend less the higher side's mean) `[low, high]`, degrees,
    /// between which the log-likelihood ratio of "a joint here" rises linearly...
    pub bend_contrast_deg: [f64; 2],
    /// ...from the first to the second of these, holding each beyond its end.
    pub bend_log_ratio: [f64; 2],
    /// Divides the log-likelihoods handed to the belief: calibrated on a held-out corpus so
    /// that stated confidence matches accuracy (see README, "Results").
    pub temperature: f64,
    /// Share of sequences in which the estimator's model of the arm fails wholesale (a fold
    /// the walk crosses, an arm it mostly does not see); its evidence then says nothing, so
    /// the count likelihood is `(1 - share) · softmax(evidence / temperature) + share / K`
    /// over the K counts. Calibrated with `temperature` (see README, "Results").
    pub failure_share: f64,
    /// Arc distance within which a frame's corner is matched to a joint, metres.
    pub match_tolerance_m: f64,
    /// Frames whose fits (joint centres, tip) are kept for the lengths; the corner record
    /// behind the count keeps every frame.
    pub history_frames: usize,
}

/// Arm tracking parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingConfig {
    /// Largest base displacement that continues a track, metres.
    pub gate_m: f64,
    /// Frames a track survives without a matching candidate.
    pub max_missed: usize,
    /// Distance from a removed plane within which a candidate stands on it, metres.
    pub support_contact_m: f64,
    /// Distance within which a fragment off the support joins a standing arm, metres.
    pub attach_m: f64,
}

/// Plane removal and clustering parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentationConfig {
    /// Inlier band in sensor σ at the point's depth.
    pub plane_sigmas: f64,
    /// Added to the inlier band, metres.
    pub plane_floor_m: f64,
    /// Most planes removed.
    pub max_planes: usize,
    /// Smallest plane worth removing, as a fraction of the valid points.
    pub min_plane_fraction: f64,
    /// Smallest plane worth removing, points.
    pub min_plane_points: usize,
    /// Smallest width of a removed plane along its narrower in-plane axis, metres.
    pub min_plane_width_m: f64,
    /// Largest RMS inlier distance, in units of the inlier band, of a real surface.
    pub max_plane_spread: f64,
    /// Points scoring each RANSAC hypothesis.
    pub ransac_sample: usize,
    /// Probability of drawing at least one all-inlier sample.
    pub ransac_confidence: f64,
    /// Iteration cap.
    pub ransac_max_iterations: usize,
    /// Voxel size for clustering, metres.
    pub voxel_m: f64,
    /// Neighbour distance that joins voxels into one cluster, metres.
    pub cluster_tolerance_m: f64,
    /// Smallest cluster kept on its own, points.
    pub min_cluster_points: usize,
    /// Distance within which a smaller piece joins an arm, metres.
    pub attach_m: f64,
    /// Main-axis extent that makes a cluster an arm candidate, metres.
    pub min_arm_extent_m: f64,
    /// Smallest extent of an elongated arm candidate, metres.
    pub short_arm_extent_m: f64,
    /// Main over second extent that makes a short cluster elongated.
    pub min_elongation: f64,
}

/// Ranges random chains are drawn from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainDraw {
    /// Inclusive range of the number of links.
    pub link_count: [usize; 2],
    /// Link length range, metres.
    pub link_length_m: [f64; 2],
    /// Link radius range, metres.
    pub link_radius_m: [f64; 2],
    /// Range of the half-width of each joint's symmetric limits, degrees.
    pub joint_limit_deg: [f64; 2],
    /// How joint axes are drawn.
    pub joint_axis: AxisMode,
}

/// How revolute joint axes are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AxisMode {
    /// Perpendicular to the parent link at a random azimuth.
    Perpendicular,
    /// All parallel to the base link's x axis.
    Planar,
    /// Uniform on the unit sphere.
    Any,
}

/// Which motion generator drives the joints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MotionKind {
    /// The paper's: one joint at a time.
    Paper,
    /// Several joints at once along smooth random trajectories.
    Unscripted,
}

impl std::fmt::Display for MotionKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            MotionKind::Paper => "paper",
            MotionKind::Unscripted => "unscripted",
        })
    }
}

/// Motion generator parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionConfig {
    /// Default generator.
    pub kind: MotionKind,
    /// Joint speed range for paper motion, degrees per second.
    pub speed_deg_s: [f64; 2],
    /// Speed range of prismatic joints, metres per second.
    pub prismatic_speed_m_s: [f64; 2],
    /// Minimum frames one paper move lasts.
    pub min_frames: usize,
    /// Maximum frames one paper move lasts.
    pub max_frames: usize,
    /// Duration range of one unscripted waypoint segment, seconds.
    pub segment_s: [f64; 2],
}

/// Camera frame rates a configuration or a corpus shard may name, Hz: below 0.1 Hz a
/// frame's time step is so long that motion generation stalls.
pub const RATE_HZ: std::ops::RangeInclusive<f64> = 0.1..=10_000.0;

/// Depth camera model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Valid depth range, metres.
    pub range_m: [f64; 2],
    /// Frame rate, hertz.
    pub rate_hz: f64,
    /// Noise model.
    pub noise: NoiseConfig,
}

/// Sensor noise parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    /// Multiplier on the Fankhauser axial σ (0 disables axial noise).
    pub axial_scale: f64,
    /// Lateral jitter σ, pixels.
    pub lateral_px: f64,
    /// Incidence angle where returns start to thin out, degrees.
    pub grazing_fade_deg: f64,
    /// Incidence angle beyond which there is no return, degrees.
    pub grazing_cutoff_deg: f64,
}

/// Camera placement relative to the arm's base.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacementConfig {
    /// Distance gained per metre of total chain length.
    pub distance_per_reach: f64,
    /// Distance added to the reach term, metres.
    pub distance_offset_m: f64,
    /// Uniform jitter on the distance, ± metres.
    pub distance_jitter_m: f64,
    /// Clamp on the distance, metres.
    pub distance_m: [f64; 2],
    /// Azimuth range about the base, degrees.
    pub azimuth_deg: [f64; 2],
    /// Camera height above the support plane, metres.
    pub height_m: [f64; 2],
    /// Look-at height above the base per metre of total chain length.
    pub target_height_per_reach: f64,
}

/// Scene contents besides the arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    /// Render the table top under the arm.
    pub table: bool,
    /// Table size (x, y), metres.
    pub table_size_m: [f64; 2],
    /// Render a wall behind the arm.
    pub wall: bool,
    /// Distance of the wall behind the base, metres.
    pub wall_distance_m: f64,
    /// Wall size (width, height), metres.
    pub wall_size_m: [f64; 2],
    /// Number of distractor blobs on the table.
    pub clutter: usize,
    /// Blob radius range, metres.
    pub clutter_radius_m: [f64; 2],
    /// Minimum distance of a blob from the base, metres.
    pub clutter_keepout_m: f64,
    /// Minimum free space between two blobs, metres.
    pub clutter_gap_m: f64,
}

/// Skeletoniser parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkeletonConfig {
    /// First k the elbow search tries.
    pub k_min: usize,
    /// Largest k allowed.
    pub k_max: usize,
    /// Minimum relative cost reduction that justifies one more centroid.
    pub elbow_gain: f64,
    /// Points kept (evenly subsampled) before clustering.
    pub max_points: usize,
    /// Lloyd iteration cap.
    pub max_iterations: usize,
}

/// Observability thresholds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservabilityConfig {
    /// Pixels each adjacent link must show for a joint to count as visible.
    pub min_link_pixels: usize,
    /// Motion that makes a visible revolute joint observable, degrees.
    pub min_motion_deg: f64,
    /// Motion that makes a visible prismatic joint observable, metres.
    pub min_motion_m: f64,
    /// Bend that makes a visible joint observable, degrees.
    pub min_bend_deg: f64,
}

/// Corpus defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorpusConfig {
    /// Number of sequences.
    pub sequences: usize,
    /// Frames per sequence.
    pub frames: usize,
    /// Sequences per shard file.
    pub shard_size: usize,
}

impl Default for GeometricConfig {
    fn default() -> Self {
        Config::default().geometric
    }
}

impl Default for Config {
    fn default() -> Self {
        // The embedded file is validated by a unit test; failing here is a build defect.
        Self::from_toml_str(DEFAULT_TOML).unwrap_or_else(|e| panic!("embedded default config: {e}"))
    }
}

fn check(ok: bool, msg: impl FnOnce() -> String) -> Result<()> {
    if ok { Ok(()) } else { Err(Error::Config(msg())) }
}

fn check_range(key: &str, r: [f64; 2], min_allowed: f64) -> Result<()> {
    check(r.iter().all(|v| v.is_finite()), || {
        format!("{key} = {r:?}: values must be finite")
    })?;
    check(r[0] <= r[1], || format!("{key} = {r:?}: min exceeds max"))?;
    check(r[0] >= min_allowed, || {
        format!("{key} = {r:?}: values must be at least {min_allowed}")
    })
}

fn check_positive(key: &str, v: &[f64]) -> Result<()> {
    check(v.iter().all(|x| x.is_finite() && *x > 0.0), || {
        format!("{key} = {v:?}: values must be positive")
    })
}

impl Config {
    /// Parses and validates a TOML document.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let cfg: Config = toml::from_str(text).map_err(|e| Error::Config(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads, parses and validates a TOML file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml_str(&text).map_err(|e| match e {
            Error::Config(m) => Error::Config(format!("{}: {m}", path.display())),
            other => other,
        })
    }

    /// The file at `path`, or the embedded default when `None`.
    pub fn load(path: Option<&Path>) -> Result<Self> {
        match path {
            Some(p) => Self::from_file(p),
            None => Self::from_toml_str(DEFAULT_TOML),
        }
    }

    /// Takes `from`'s estimator settings (every section a corpus manifest leaves out), so
    /// that two configurations compare on what shapes a corpus alone.
    pub fn adopt_estimation(&mut self, from: &Config) {
        self.geometric = from.geometric.clone();
        self.capsule = from.capsule.clone();
    }

    /// Checks every range and count; the error names the offending key.
    pub fn validate(&self) -> Result<()> {
        let c = &self.chain;
        check(c.link_count[0] >= 1, || {
            "chain.link_count: a chain has at least one link".into()
        })?;
        check(c.link_count[0] <= c.link_count[1], || {
            format!("chain.link_count = {:?}: min exceeds max", c.link_count)
        })?;
        check(c.link_count[1] <= crate::chain::MAX_LINKS, || {
            format!(
                "chain.link_count = {:?}: at most {} links are supported",
                c.link_count,
                crate::chain::MAX_LINKS
            )
        })?;
        check_range("chain.link_length_m", c.link_length_m, 1e-3)?;
        check_range("chain.link_radius_m", c.link_radius_m, 1e-4)?;
        check_range("chain.joint_limit_deg", c.joint_limit_deg, 0.0)?;
        check(c.joint_limit_deg[1] <= 180.0, || {
            "chain.joint_limit_deg: limits beyond ±180° are not supported".into()
        })?;

        let m = &self.motion;
        check_range("motion.speed_deg_s", m.speed_deg_s, 0.0)?;
        check_range("motion.prismatic_speed_m_s", m.prismatic_speed_m_s, 0.0)?;
        check(m.min_frames >= 1 && m.min_frames <= m.max_frames, || {
            format!(
                "motion.min_frames = {}, motion.max_frames = {}: need 1 <= min <= max",
                m.min_frames, m.max_frames
            )
        })?;
        check_range("motion.segment_s", m.segment_s, 1e-3)?;

        let cam = &self.camera;
        check(cam.width > 0 && cam.height > 0, || {
            "camera.width/height must be positive".into()
        })?;
        check(cam.width.checked_mul(cam.height).is_some_and(|n| n <= 1 << 24), || {
            "camera.width × camera.height exceeds 16 Mpx".into()
        })?;
        for (k, v) in [("fx", cam.fx), ("fy", cam.fy)] {
            check(v.is_finite() && v > 0.0, || {
                format!("camera.{k} = {v}: must be positive")
            })?;
        }
        for (k, v) in [("cx", cam.cx), ("cy", cam.cy)] {
            check(v.is_finite(), || format!("camera.{k} = {v}: must be finite"))?;
        }
        check_range("camera.range_m", cam.range_m, 1e-3)?;
        check(cam.range_m[1] <= 100.0, || "camera.range_m: at most 100 m".into())?;
        check(cam.rate_hz.is_finite() && RATE_HZ.contains(&cam.rate_hz), || {
            format!(
                "camera.rate_hz = {}: must lie in [{}, {}]",
                cam.rate_hz,
                RATE_HZ.start(),
                RATE_HZ.end()
            )
        })?;
        let n = &cam.noise;
        check(n.axial_scale.is_finite() && n.axial_scale >= 0.0, || {
            "camera.noise.axial_scale must be >= 0".into()
        })?;
        check(n.lateral_px.is_finite() && n.lateral_px >= 0.0, || {
            "camera.noise.lateral_px must be >= 0".into()
        })?;
        check_range(
            "camera.noise.grazing_fade_deg..grazing_cutoff_deg",
            [n.grazing_fade_deg, n.grazing_cutoff_deg],
            0.0,
        )?;
        check(n.grazing_cutoff_deg < 90.0, || {
            "camera.noise.grazing_cutoff_deg must be below 90".into()
        })?;

        let p = &self.placement;
        check_range("placement.distance_m", p.distance_m, 0.05)?;
        check_range("placement.azimuth_deg", p.azimuth_deg, -360.0)?;
        check_range("placement.height_m", p.height_m, 0.01)?;
        for (k, v) in [
            ("distance_per_reach", p.distance_per_reach),
            ("distance_offset_m", p.distance_offset_m),
            ("distance_jitter_m", p.distance_jitter_m),
            ("target_height_per_reach", p.target_height_per_reach),
        ] {
            check(v.is_finite() && v >= 0.0, || {
                format!("placement.{k} = {v}: must be >= 0")
            })?;
        }

        let s = &self.scene;
        check_positive("scene.table_size_m", &s.table_size_m)?;
        check_positive("scene.wall_size_m", &s.wall_size_m)?;
        check_range("scene.clutter_radius_m", s.clutter_radius_m, 1e-3)?;
        for (k, v) in [
            ("clutter_keepout_m", s.clutter_keepout_m),
            ("clutter_gap_m", s.clutter_gap_m),
        ] {
            check(v.is_finite() && v >= 0.0, || format!("scene.{k} = {v}: must be >= 0"))?;
        }
        check(s.wall_distance_m.is_finite() && s.wall_distance_m > 0.0, || {
            "scene.wall_distance_m must be positive".into()
        })?;
        check(s.clutter <= crate::sim::scene::MAX_CLUTTER, || {
            format!("scene.clutter: at most {} blobs", crate::sim::scene::MAX_CLUTTER)
        })?;

        let k = &self.skeleton;
        check(k.k_min >= 1 && k.k_min <= k.k_max, || {
            format!(
                "skeleton.k_min = {}, skeleton.k_max = {}: need 1 <= k_min <= k_max",
                k.k_min, k.k_max
            )
        })?;
        check(k.k_max <= 255, || "skeleton.k_max: at most 255".into())?;
        check(k.elbow_gain.is_finite() && (0.0..1.0).contains(&k.elbow_gain), || {
            "skeleton.elbow_gain must lie in [0, 1)".into()
        })?;
        check(k.max_points >= k.k_max, || {
            "skeleton.max_points must be at least skeleton.k_max".into()
        })?;
        check(k.max_iterations >= 1, || "skeleton.max_iterations must be >= 1".into())?;

        let o = &self.observability;
        for (k, v) in [
            ("min_motion_deg", o.min_motion_deg),
            ("min_motion_m", o.min_motion_m),
            ("min_bend_deg", o.min_bend_deg),
        ] {
            check(v.is_finite() && v >= 0.0, || {
                format!("observability.{k} = {v}: must be >= 0")
            })?;
        }

        let g = &self.segmentation;
        for (k, v) in [
            ("plane_sigmas", g.plane_sigmas),
            ("plane_floor_m", g.plane_floor_m),
            ("min_plane_width_m", g.min_plane_width_m),
            ("voxel_m", g.voxel_m),
            ("cluster_tolerance_m", g.cluster_tolerance_m),
            ("attach_m", g.attach_m),
            ("min_arm_extent_m", g.min_arm_extent_m),
            ("short_arm_extent_m", g.short_arm_extent_m),
            ("min_elongation", g.min_elongation),
        ] {
            check(v.is_finite() && v >= 0.0, || {
                format!("segmentation.{k} = {v}: must be >= 0")
            })?;
        }
        check(g.voxel_m > 0.0 && g.attach_m > 0.0, || {
            "segmentation.voxel_m and segmentation.attach_m must be positive".into()
        })?;
        check(g.max_plane_spread.is_finite() && g.max_plane_spread > 0.0, || {
            "segmentation.max_plane_spread must be positive".into()
        })?;
        check((0.0..=1.0).contains(&g.min_plane_fraction), || {
            "segmentation.min_plane_fraction must lie in [0, 1]".into()
        })?;
        check(g.ransac_confidence > 0.0 && g.ransac_confidence < 1.0, || {
            "segmentation.ransac_confidence must lie in (0, 1)".into()
        })?;
        check(g.ransac_sample >= 3 && g.ransac_max_iterations >= 1, || {
            "segmentation.ransac_sample must be >= 3 and ransac_max_iterations >= 1".into()
        })?;

        let t = &self.tracking;
        for (k, v) in [
            ("gate_m", t.gate_m),
            ("support_contact_m", t.support_contact_m),
            ("attach_m", t.attach_m),
        ] {
            check(v.is_finite() && v >= 0.0, || {
                format!("tracking.{k} = {v}: must be >= 0")
            })?;
        }

        let g = &self.geometric;
        for (k, v) in [
            ("base_band_m", g.base_band_m),
            ("max_edge_m", g.max_edge_m),
            ("bin_m", g.bin_m),
            ("window_m", g.window_m),
            ("min_corner_deg", g.min_corner_deg),
            ("corner_tolerance_m", g.corner_tolerance_m),
            ("fold_span_m", g.fold_span_m),
            ("link_margin_m", g.link_margin_m),
            ("min_joint_spacing_m", g.min_joint_spacing_m),
            ("max_gap_m", g.max_gap_m),
            ("spill_reach", g.spill_reach),
            ("evidence_weight", g.evidence_weight),
            ("onset_moving_m", g.onset_moving_m),
            ("onset_still_m", g.onset_still_m),
            ("onset_window_m", g.onset_window_m),
            ("match_tolerance_m", g.match_tolerance_m),
            ("temperature", g.temperature),
        ] {
            check(v.is_finite() && v > 0.0, || format!("geometric.{k} = {v}: must be > 0"))?;
        }
        check(g.tip_cut_m.is_finite() && g.tip_cut_m >= 0.0, || {
            format!("geometric.tip_cut_m = {}: must be >= 0", g.tip_cut_m)
        })?;
        check((0.0..1.0).contains(&g.failure_share), || {
            format!("geometric.failure_share = {}: must lie in [0, 1)", g.failure_share)
        })?;
        check(g.history_frames >= 1, || {
            format!("geometric.history_frames = {}: must be >= 1", g.history_frames)
        })?;
        // Beta priors: ln_beta's series holds for a, b >= 1.
        for (k, v) in [
            ("joint_corner_prior", g.joint_corner_prior),
            ("false_corner_prior", g.false_corner_prior),
            ("spill_corner_prior", g.spill_corner_prior),
            ("joint_onset_prior", g.joint_onset_prior),
            ("false_onset_prior", g.false_onset_prior),
        ] {
            check(v.iter().all(|x| x.is_finite() && *x >= 1.0), || {
                format!("geometric.{k} = {v:?}: both must be >= 1")
            })?;
        }
        check(g.small_bend_share > 0.0 && g.small_bend_share < 1.0, || {
            format!(
                "geometric.small_bend_share = {}: must lie in (0, 1)",
                g.small_bend_share
            )
        })?;
        check(
            g.bend_peak_m.is_finite()
                && g.bend_peak_m >= 0.0
                && g.bend_side_m.iter().all(|x| x.is_finite())
                && g.bend_peak_m < g.bend_side_m[0]
                && g.bend_side_m[0] < g.bend_side_m[1],
            || {
                format!(
                    "geometric.bend_side_m = {:?}: must rise, and start past bend_peak_m = {}",
                    g.bend_side_m, g.bend_peak_m
                )
            },
        )?;
        check(
            g.bend_contrast_deg.iter().all(|x| x.is_finite()) && g.bend_contrast_deg[0] < g.bend_contrast_deg[1],
            || format!("geometric.bend_contrast_deg = {:?}: must rise", g.bend_contrast_deg),
        )?;
        check(g.bend_log_ratio.iter().all(|x| x.is_finite()), || {
            format!("geometric.bend_log_ratio = {:?}: must be finite", g.bend_log_ratio)
        })?;
        check(g.joint_moved_prior > 0.0 && g.joint_moved_prior < 1.0, || {
            format!(
                "geometric.joint_moved_prior = {}: must lie in (0, 1)",
                g.joint_moved_prior
            )
        })?;
        check(
            g.motion_lag_frames >= 1 && g.motion_lag_frames <= g.history_frames,
            || {
                format!(
                    "geometric.motion_lag_frames = {}: must lie in [1, history_frames = {}]",
                    g.motion_lag_frames, g.history_frames
                )
            },
        )?;
        check(g.onset_still_m < g.onset_moving_m, || {
            format!(
                "geometric.onset_still_m = {} must be below onset_moving_m = {}",
                g.onset_still_m, g.onset_moving_m
            )
        })?;
        check(g.fold_deg > 0.0 && g.fold_deg <= 180.0, || {
            format!("geometric.fold_deg = {}: must lie in (0, 180]", g.fold_deg)
        })?;
        check((0.0..=1.0).contains(&g.spill_ratio), || {
            format!("geometric.spill_ratio = {}: must lie in [0, 1]", g.spill_ratio)
        })?;
        check((0.0..1.0).contains(&g.spill_dip), || {
            format!("geometric.spill_dip = {}: must lie in [0, 1)", g.spill_dip)
        })?;
        check(g.smooth_m.is_finite() && g.smooth_m >= 0.0, || {
            format!("geometric.smooth_m = {}: must be >= 0", g.smooth_m)
        })?;
        check(g.max_points >= 16 && g.neighbours >= 2 && g.min_bin_points >= 1, || {
            "geometric: max_points >= 16, neighbours >= 2 and min_bin_points >= 1 are needed".into()
        })?;
        // The walk counts these in bins: a bin under a millimetre, or a span over 10 m,
        // asks for more cells than any arm has (and, far enough, overflows the count).
        check((1e-3..=0.1).contains(&g.bin_m), || {
            format!("geometric.bin_m = {}: must lie in [0.001, 0.1]", g.bin_m)
        })?;
        for (k, v) in [
            ("smooth_m", g.smooth_m),
            ("window_m", g.window_m),
            ("max_gap_m", g.max_gap_m),
            ("onset_window_m", g.onset_window_m),
            (
                "min_joint_spacing_m × spill_reach",
                g.min_joint_spacing_m * g.spill_reach,
            ),
        ] {
            check(v <= 10.0, || format!("geometric.{k} = {v}: must be at most 10 m"))?;
        }
        check(g.window_m >= 2.0 * g.bin_m, || {
            format!(
                "geometric.window_m = {} must span at least two bins of {}",
                g.window_m, g.bin_m
            )
        })?;

        let c = &self.corpus;
        check(c.frames >= 1 && c.frames <= u32::MAX as usize, || {
            "corpus.frames must lie in [1, 2^32)".into()
        })?;
        check(c.shard_size >= 1 && c.shard_size <= u32::MAX as usize, || {
            "corpus.shard_size must lie in [1, 2^32)".into()
        })?;
        let c = &self.capsule;
        for (k, v) in [
            ("bin_m", c.bin_m),
            ("huber_sigmas", c.huber_sigmas),
            ("noise_scale", c.noise_scale),
            ("sigma_floor_m", c.sigma_floor_m),
            ("joint_penalty", c.joint_penalty),
            ("frame_floor_nats", c.frame_floor_nats),
            ("temperature", c.temperature),
            ("lapse_gap_nats", c.lapse_gap_nats),
        ] {
            check(v.is_finite() && v > 0.0, || format!("capsule.{k} = {v}: must be > 0"))?;
        }
        // The fit sums 1/sigma² in f32, which overflows for sigmas under about 1e-19 m; a
        // floor of a nanometre is already far below any sensor's.
        check(c.sigma_floor_m * c.noise_scale >= 1e-9, || {
            format!(
                "capsule.sigma_floor_m × capsule.noise_scale = {}: must be at least 1e-9 m",
                c.sigma_floor_m * c.noise_scale
            )
        })?;
        // No jitter is allowed (the floor keeps every sigma above zero); a tenth of a radian
        // (a pixel over fx = 10) is no camera.
        check((0.0..0.1).contains(&c.lateral_sigma_rad), || {
            format!(
                "capsule.lateral_sigma_rad = {}: must lie in [0, 0.1)",
                c.lateral_sigma_rad
            )
        })?;
        check(c.max_points >= 32 && c.iterations >= 1, || {
            "capsule: max_points >= 32 and iterations >= 1 are needed".into()
        })?;
        check((0.0..1.0).contains(&c.failure_share), || {
            format!("capsule.failure_share = {}: must lie in [0, 1)", c.failure_share)
        })?;
        check(c.backfill_jump_nats.is_finite() && c.backfill_jump_nats >= 0.0, || {
            format!("capsule.backfill_jump_nats = {}: must be >= 0", c.backfill_jump_nats)
        })?;
        check((1..=MAX_LAPSE_EVERY).contains(&c.lapse_every), || {
            format!(
                "capsule.lapse_every = {}: must lie in [1, {MAX_LAPSE_EVERY}]",
                c.lapse_every
            )
        })?;
        // Each kept frame holds max_points points of ten f32 fields.
        check(
            c.backfill_frames.saturating_mul(c.max_points) <= MAX_KEPT_POINTS,
            || {
                format!(
                    "capsule.backfill_frames = {} at max_points = {}: at most {MAX_KEPT_POINTS} points \
                 kept (a minute at 30 Hz of 800, about 58 MB)",
                    c.backfill_frames, c.max_points
                )
            },
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_is_valid_and_paper_scale() {
        let c = Config::from_toml_str(DEFAULT_TOML).unwrap();
        assert_eq!(c.chain.link_count, [2, 6]);
        assert_eq!(c.corpus.sequences, 10049);
        assert_eq!(c.camera.width * c.camera.height, 217_088);
    }

    #[test]
    fn bad_values_name_their_key() {
        let bad = DEFAULT_TOML.replace("link_count = [2, 6]", "link_count = [6, 2]");
        let e = Config::from_toml_str(&bad).unwrap_err().to_string();
        assert!(e.contains("chain.link_count"), "{e}");
        let bad = DEFAULT_TOML.replace("link_length_m = [0.1, 0.75]", "link_length_m = [0.1, nan]");
        let e = Config::from_toml_str(&bad).unwrap_err().to_string();
        assert!(e.contains("chain.link_length_m"), "{e}");
        let bad = DEFAULT_TOML.replace("k_min = 5", "k_min = 50");
        let e = Config::from_toml_str(&bad).unwrap_err().to_string();
        assert!(e.contains("skeleton.k_min"), "{e}");
        for (from, to, key) in [
            ("fold_deg = 130.0", "fold_deg = 200.0", "geometric.fold_deg"),
            ("fold_span_m = 0.15", "fold_span_m = 0.0", "geometric.fold_span_m"),
            ("tip_cut_m = 0.08", "tip_cut_m = -0.08", "geometric.tip_cut_m"),
            ("tip_cut_m = 0.08", "tip_cut_m = nan", "geometric.tip_cut_m"),
            ("failure_share = 0.02", "failure_share = 1.0", "geometric.failure_share"),
            (
                "failure_share = 0.02",
                "failure_share = -0.1",
                "geometric.failure_share",
            ),
            ("failure_share = 0.02", "failure_share = nan", "geometric.failure_share"),
            ("spill_dip = 0.2", "spill_dip = 1.0", "geometric.spill_dip"),
            ("spill_dip = 0.2", "spill_dip = -0.2", "geometric.spill_dip"),
            ("bin_m = 0.01", "bin_m = 1e-9", "geometric.bin_m"),
            ("smooth_m = 0.02", "smooth_m = 1e30", "geometric.smooth_m"),
            ("joint_penalty = 7.0", "joint_penalty = 0.0", "capsule.joint_penalty"),
            (
                "frame_floor_nats = 20.0",
                "frame_floor_nats = -1.0",
                "capsule.frame_floor_nats",
            ),
            (
                "backfill_jump_nats = 5.0",
                "backfill_jump_nats = nan",
                "capsule.backfill_jump_nats",
            ),
            (
                "lapse_gap_nats = 10.0",
                "lapse_gap_nats = inf",
                "capsule.lapse_gap_nats",
            ),
            ("lapse_every = 4", "lapse_every = 0", "capsule.lapse_every"),
            ("lapse_every = 4", "lapse_every = 31", "capsule.lapse_every"),
            (
                "sigma_floor_m = 0.0015",
                "sigma_floor_m = 1e-12",
                "capsule.sigma_floor_m",
            ),
            (
                "backfill_frames = 100",
                "backfill_frames = 100000",
                "capsule.backfill_frames",
            ),
            (
                "lateral_sigma_rad = 0.0022",
                "lateral_sigma_rad = inf",
                "capsule.lateral_sigma_rad",
            ),
            ("huber_sigmas = 2.0", "huber_sigmas = nan", "capsule.huber_sigmas"),
            ("temperature = 20.0", "temperature = 0.0", "capsule.temperature"),
            (
                "failure_share = 0.2\n",
                "failure_share = 1.0\n",
                "capsule.failure_share",
            ),
            ("max_points = 800", "max_points = 4", "capsule: max_points"),
        ] {
            assert!(DEFAULT_TOML.contains(from), "{from}");
            let e = Config::from_toml_str(&DEFAULT_TOML.replace(from, to))
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{e}");
        }
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let bad = DEFAULT_TOML.replace("[corpus]", "[corpus]\nshards = 3");
        let e = Config::from_toml_str(&bad).unwrap_err().to_string();
        assert!(e.contains("shards"), "{e}");
    }
}
