//! The paper's per-frame input: ordered skeleton centroids, base first, padded with zeros to
//! [`SLOTS`] points × 3 coordinates = [`INPUT_WIDTH`] values, metres.
//!
//! The paper feeds the skeleton points as its simulator records them, in the camera frame;
//! [`FeatureFrame::Camera`] reproduces that and is what the shipped models use.
//! [`FeatureFrame::Base`] subtracts the frame's first centroid (the base) from every point,
//! which makes the input independent of where the arm stands; it is offered for experiments.

use serde::{Deserialize, Serialize};

use crate::estimation::P;

/// Skeleton slots per frame (the paper's 32).
pub const SLOTS: usize = 32;
/// Values per frame.
pub const INPUT_WIDTH: usize = SLOTS * 3;

/// The coordinate frame the skeleton points are given in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FeatureFrame {
    /// Camera optical frame, as recorded (faithful to the paper).
    Camera,
    /// Camera axes, origin at the frame's first (base) centroid.
    Base,
}

/// Writes one frame's features into `out` (`INPUT_WIDTH` values): points beyond [`SLOTS`] are
/// dropped, missing slots are zero, non-finite coordinates become zero.
pub fn frame_features(skeleton: &[P], frame: FeatureFrame, out: &mut [f32]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    let origin = match (frame, skeleton.first()) {
        (FeatureFrame::Base, Some(b)) => *b,
        _ => [0.0; 3],
    };
    for (slot, p) in out.chunks_exact_mut(3).zip(skeleton.iter()) {
        for k in 0..3 {
            let v = p[k] - origin[k];
            slot[k] = if v.is_finite() { v } else { 0.0 };
        }
    }
}
