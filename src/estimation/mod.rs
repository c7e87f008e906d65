//! Estimation: from one arm's observed frames to hypotheses about its kinematic chain.
//!
//! Perception hands over one [`ArmFrame`] per arm per frame; every [`Estimator`] folds it
//! into its own state and can be asked, at any frame, for an [`Estimate`]: a log-likelihood
//! per link count and, per count, the chain it believes in. The belief ([`crate::belief`])
//! fuses estimates into a posterior.

pub mod capsule;
pub mod geometric;
pub mod learned;

use serde::{Deserialize, Serialize};

/// A point in the camera's optical frame, metres.
pub type P = [f32; 3];

/// A plane `normal · x + offset = 0` in the camera frame; `normal` is a unit vector that
/// points to the side the arm stands on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal, pointing up (toward the arm).
    pub normal: [f64; 3],
    /// Offset, metres.
    pub offset: f64,
}

/// What perception saw of one arm in one frame (camera frame; the camera sits at the origin).
#[derive(Debug, Clone, Copy)]
pub struct ArmFrame<'a> {
    /// Frame number from the start of the observation.
    pub index: usize,
    /// Time since the first frame, s.
    pub time_s: f64,
    /// The arm's points.
    pub points: &'a [P],
    /// Ordered skeleton centroids, base first (the paper's features).
    pub skeleton: &'a [P],
    /// The support plane the arm stands on, when perception found it.
    pub support: Option<Plane>,
}

/// One link as an estimator believes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkEstimate {
    /// Length between the link's joint centres (or base, or tip), metres.
    pub length_m: f64,
    /// One standard deviation of `length_m`, metres.
    pub sigma_m: f64,
}

/// One joint as an estimator believes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointEstimate {
    /// Which joint of its hypothesis's chain this is: j_i sits between links i and i + 1.
    pub joint: u32,
    /// Frame the position and axis refer to (the last one the joint was located in).
    pub frame: u32,
    /// Joint centre in the camera frame at `frame`, metres.
    pub position: [f64; 3],
    /// Unit axis in the camera frame at `frame` (a line: its sign carries no meaning).
    pub axis: [f64; 3],
    /// Observed range of the bend between the joint's two links, radians `[min, max]`.
    pub range_rad: [f64; 2],
    /// Frames the joint was located in.
    pub frames: u32,
}

/// The chain an estimator believes in, given a link count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hypothesis {
    /// Number of links.
    pub link_count: u32,
    /// Links, base first (`link_count` of them).
    pub links: Vec<LinkEstimate>,
    /// The joints located, by increasing `joint` (at most `link_count - 1`: one the estimator
    /// could not locate is left out, and `joint` says which each one is; empty when the
    /// estimator does not locate joints).
    pub joints: Vec<JointEstimate>,
}

impl Hypothesis {
    /// Sum of the link lengths, metres.
    pub fn total_length(&self) -> f64 {
        self.links.iter().map(|l| l.length_m).sum()
    }
}

/// An estimator's answer after some frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// First link count of `log_likelihood` (the configured range's lower end).
    pub min_links: u32,
    /// Log-likelihood of everything seen so far under each link count, up to a constant;
    /// all zeros when the estimator has no evidence, -inf for a count it rules out.
    pub log_likelihood: Vec<f64>,
    /// One hypothesis per link count, in the same order.
    pub hypotheses: Vec<Hypothesis>,
    /// Frames the estimate rests on.
    pub frames: u32,
}

/// Something that infers a chain from a stream of arm frames.
pub trait Estimator: Send {
    /// Short stable name used in reports and on the wire (e.g. "geometric").
    fn name(&self) -> &str;
    /// Folds one frame into the estimator's state.
    fn observe(&mut self, frame: &ArmFrame<'_>);
    /// The estimate over everything observed since the last reset.
    fn estimate(&self) -> Estimate;
    /// Forgets everything (a new arm, or the arm was lost).
    fn reset(&mut self);
}

/// Synthetic arms shared by the estimators' tests.
#[cfg(test)]
pub(crate) mod fixtures {
    use super::P;
    use nalgebra::Vector3;

    type V = Vector3<f64>;

    /// Surface points of a tube of radius `r` along the polyline `corners` (z ≥ 0 only).
    pub(crate) fn tube(corners: &[V], r: f64) -> Vec<P> {
        let mut pts = Vec::new();
        for w in corners.windows(2) {
            let (a, b) = (w[0], w[1]);
            let d = (b - a).normalize();
            let u = if d.z.abs() > 0.9 { V::x() } else { V::z() }.cross(&d).normalize();
            let v = d.cross(&u);
            let steps = ((b - a).norm() / 0.005) as usize;
            for k in 0..=steps {
                for m in 0..16 {
                    let phi = m as f64 * std::f64::consts::TAU / 16.0;
                    let p = a + (b - a) * (k as f64 / steps as f64) + (u * phi.cos() + v * phi.sin()) * r;
                    if p.z >= 0.0 {
                        pts.push([p.x as f32, p.y as f32, p.z as f32]);
                    }
                }
            }
        }
        pts
    }
}
