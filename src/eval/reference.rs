//! "skeleton-span": a deliberately weak reference estimator for checking the evaluation.
//!
//! It measures the skeleton polyline's length (mean over the frames with at least two
//! skeleton points), divides by the mean link length the configuration draws from, and
//! believes in a broad Gaussian (σ = 1 link) around that ratio. Lengths are span / n for
//! every count; it locates no joints. It is a real baseline near chance level: any learned
//! or geometric estimator should beat it.

use crate::config::Config;
use crate::estimation::{ArmFrame, Estimate, Estimator, Hypothesis, LinkEstimate};

/// Name of the reference estimator in reports.
pub const SKELETON_SPAN: &str = "skeleton-span";

/// Width of the Gaussian over link counts, links.
const SIGMA_LINKS: f64 = 1.0;

/// The skeleton-span baseline.
#[derive(Debug, Clone)]
pub struct SkeletonSpan {
    min_links: u32,
    max_links: u32,
    mean_link_m: f64,
    span_sum: f64,
    span_frames: u32,
    frames: u32,
}

impl SkeletonSpan {
    /// A baseline for `cfg`'s link-count range and link-length distribution.
    pub fn new(cfg: &Config) -> Self {
        let [lo, hi] = cfg.chain.link_length_m;
        Self {
            min_links: cfg.chain.link_count[0] as u32,
            max_links: cfg.chain.link_count[1] as u32,
            mean_link_m: (0.5 * (lo + hi)).max(1e-6),
            span_sum: 0.0,
            span_frames: 0,
            frames: 0,
        }
    }

    /// Mean skeleton polyline length so far, metres.
    pub fn span(&self) -> Option<f64> {
        (self.span_frames > 0).then(|| self.span_sum / f64::from(self.span_frames))
    }
}

/// Length of the polyline through `points`, metres.
pub fn polyline_length(points: &[[f32; 3]]) -> f64 {
    points
        .windows(2)
        .map(|w| {
            let d: f64 = (0..3).map(|k| (f64::from(w[1][k]) - f64::from(w[0][k])).powi(2)).sum();
            d.sqrt()
        })
        .sum()
}

impl Estimator for SkeletonSpan {
    fn name(&self) -> &str {
        SKELETON_SPAN
    }

    fn observe(&mut self, frame: &ArmFrame<'_>) {
        self.frames += 1;
        if frame.skeleton.len() >= 2 {
            let s = polyline_length(frame.skeleton);
            if s.is_finite() {
                self.span_sum += s;
                self.span_frames += 1;
            }
        }
    }

    fn estimate(&self) -> Estimate {
        let counts: Vec<u32> = (self.min_links..=self.max_links).collect();
        let span = self.span();
        let log_likelihood = match span {
            Some(s) => {
                let ratio = s / self.mean_link_m;
                counts
                    .iter()
                    .map(|&n| -0.5 * ((f64::from(n) - ratio) / SIGMA_LINKS).powi(2))
                    .collect()
            }
            None => vec![0.0; counts.len()],
        };
        let hypotheses = counts
            .iter()
            .map(|&n| Hypothesis {
                link_count: n,
                links: match span {
                    Some(s) => vec![
                        LinkEstimate {
                            length_m: s / f64::from(n),
                            sigma_m: 0.5 * s / f64::from(n),
                        };
                        n as usize
                    ],
                    None => Vec::new(),
                },
                joints: Vec::new(),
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
        self.span_sum = 0.0;
        self.span_frames = 0;
        self.frames = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn span_picks_the_nearest_count() {
        let cfg = Config::default();
        let mut e = SkeletonSpan::new(&cfg);
        let mean = e.mean_link_m;
        let skel = [[0.0, 0.0, 0.0], [0.0, 0.0, (3.0 * mean) as f32]];
        e.observe(&ArmFrame {
            index: 0,
            time_s: 0.0,
            points: &[],
            skeleton: &skel,
            support: None,
        });
        let est = e.estimate();
        let best = est
            .log_likelihood
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| est.min_links + i as u32);
        assert_eq!(best, Some(3));
        e.reset();
        assert!(e.estimate().log_likelihood.iter().all(|&l| l == 0.0));
    }
}
