//! Evaluation metrics: pure functions over per-sequence numbers (definitions in docs/eval.md).
//!
//! Every function returns `None` when it has no data, so reports carry `null`, never NaN.

use std::collections::BTreeMap;

pub use crate::stats::{median, quantile};

/// The paper's 0.1 mm length unit, in metres.
pub const PAPER_UNIT_M: f64 = 1e-4;

/// Fraction of `pred[i] == truth[i]`.
pub fn accuracy(pred: &[u32], truth: &[u32]) -> Option<f64> {
    if pred.is_empty() || pred.len() != truth.len() {
        return None;
    }
    let right = pred.iter().zip(truth).filter(|(p, t)| p == t).count();
    Some(right as f64 / pred.len() as f64)
}

/// Accuracy per true count (only counts that occur).
pub fn per_count_accuracy(pred: &[u32], truth: &[u32]) -> BTreeMap<u32, f64> {
    let mut tally: BTreeMap<u32, (u64, u64)> = BTreeMap::new();
    for (p, t) in pred.iter().zip(truth) {
        let e = tally.entry(*t).or_default();
        e.1 += 1;
        if p == t {
            e.0 += 1;
        }
    }
    tally
        .into_iter()
        .map(|(n, (right, all))| (n, right as f64 / all as f64))
        .collect()
}

/// Confusion matrix over counts `min..=max`: `m[true - min][pred - min]`; counts outside
/// the range are clamped into it.
pub fn confusion(pred: &[u32], truth: &[u32], min: u32, max: u32) -> Vec<Vec<u64>> {
    let k = (max.saturating_sub(min) + 1) as usize;
    let mut m = vec![vec![0u64; k]; k];
    let idx = |n: u32| (n.clamp(min, max) - min) as usize;
    for (p, t) in pred.iter().zip(truth) {
        m[idx(*t)][idx(*p)] += 1;
    }
    m
}

/// Mean of |pred − truth|, links.
pub fn mean_link_count_error(pred: &[u32], truth: &[u32]) -> Option<f64> {
    if pred.is_empty() || pred.len() != truth.len() {
        return None;
    }
    let s: f64 = pred.iter().zip(truth).map(|(p, t)| p.abs_diff(*t) as f64).sum();
    Some(s / pred.len() as f64)
}

/// The paper's Fig. 4 error: |Σ truth − Σ pred| / t over t sequences, links.
pub fn paper_link_count_error(pred: &[u32], truth: &[u32]) -> Option<f64> {
    if pred.is_empty() || pred.len() != truth.len() {
        return None;
    }
    let sp: i64 = pred.iter().map(|&p| i64::from(p)).sum();
    let st: i64 = truth.iter().map(|&t| i64::from(t)).sum();
    Some((st - sp).unsigned_abs() as f64 / pred.len() as f64)
}

/// Arithmetic mean of the finite values.
pub fn mean(values: &[f64]) -> Option<f64> {
    let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Expected calibration error: `bins` equal-width confidence bins on [0, 1]; Σ_b (n_b/N)·
/// |accuracy_b − mean confidence_b|. Confidence 1.0 falls in the last bin.
pub fn ece(confidence: &[f64], correct: &[bool], bins: usize) -> Option<f64> {
    if confidence.is_empty() || confidence.len() != correct.len() || bins == 0 {
        return None;
    }
    let mut n = vec![0usize; bins];
    let mut conf = vec![0.0f64; bins];
    let mut right = vec![0usize; bins];
    for (&c, &ok) in confidence.iter().zip(correct) {
        let b = ((c.clamp(0.0, 1.0) * bins as f64) as usize).min(bins - 1);
        n[b] += 1;
        conf[b] += c;
        right[b] += usize::from(ok);
    }
    let total = confidence.len() as f64;
    Some(
        (0..bins)
            .filter(|&b| n[b] > 0)
            .map(|b| {
                let nb = n[b] as f64;
                (nb / total) * (right[b] as f64 / nb - conf[b] / nb).abs()
            })
            .sum(),
    )
}

/// The ECE a perfectly calibrated belief would show on these confidences: the median, over
/// `draws` seeded trials, of the ECE when each sequence is right with probability equal to
/// its confidence. Below a few thousand sequences sampling noise alone gives a few
/// hundredths, so a measured ECE is only meaningful next to this floor.
pub fn ece_noise_floor(confidence: &[f64], bins: usize, draws: usize, seed: u64) -> Option<f64> {
    use crate::rng::Draw;
    if confidence.is_empty() || draws == 0 {
        return None;
    }
    let mut rng = crate::rng::stream(seed, 0);
    let mut correct = vec![false; confidence.len()];
    let trials: Vec<f64> = (0..draws)
        .filter_map(|_| {
            for (ok, &c) in correct.iter_mut().zip(confidence) {
                *ok = rng.unit() < c;
            }
            ece(confidence, &correct, bins)
        })
        .collect();
    median(&trials)
}

/// First frame count (1-based) at which `p_true` reaches `threshold`, if ever.
pub fn frames_to_confident(p_true: &[f64], threshold: f64) -> Option<usize> {
    p_true.iter().position(|&p| p >= threshold).map(|i| i + 1)
}

/// Median of per-sequence frame counts where `None` (never confident) counts as +∞;
/// `None` when there are no sequences or the median is itself +∞.
pub fn median_frames_to_confident(frames: &[Option<usize>]) -> Option<f64> {
    let v: Vec<f64> = frames.iter().map(|f| f.map_or(f64::INFINITY, |n| n as f64)).collect();
    median(&v).filter(|m| m.is_finite())
}

/// Angle between two lines (sign-free), degrees in [0, 90]; `None` for a zero vector.
pub fn line_angle_deg(a: [f64; 3], b: [f64; 3]) -> Option<f64> {
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let na = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let nb = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
    if !(na > 0.0 && nb > 0.0 && dot.is_finite()) {
        return None;
    }
    Some((dot.abs() / (na * nb)).clamp(0.0, 1.0).acos().to_degrees())
}

/// Euclidean distance.
pub fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Keeps a value only if it is finite (for JSON: never NaN or infinity).
pub fn finite(x: Option<f64>) -> Option<f64> {
    x.filter(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accuracy_and_per_count() {
        let pred = [2, 3, 3, 4];
        let truth = [2, 3, 4, 4];
        assert_eq!(accuracy(&pred, &truth), Some(0.75));
        let pc = per_count_accuracy(&pred, &truth);
        assert_eq!(pc[&2], 1.0);
        assert_eq!(pc[&3], 1.0);
        assert_eq!(pc[&4], 0.5);
        assert_eq!(accuracy(&[], &[]), None);
        let m = confusion(&pred, &truth, 2, 4);
        assert_eq!(m, vec![vec![1, 0, 0], vec![0, 1, 0], vec![0, 1, 1]]);
    }

    #[test]
    fn count_errors() {
        // Errors cancel in the paper's formula, not in the mean absolute error.
        let pred = [3, 5];
        let truth = [4, 4];
        assert_eq!(mean_link_count_error(&pred, &truth), Some(1.0));
        assert_eq!(paper_link_count_error(&pred, &truth), Some(0.0));
        assert_eq!(paper_link_count_error(&[5, 5], &truth), Some(1.0));
    }

    #[test]
    fn medians_and_quantiles() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
        assert_eq!(quantile(&[0.0, 10.0], 0.9), Some(9.0));
        assert_eq!(median(&[1.0, f64::INFINITY, f64::INFINITY]), Some(f64::INFINITY));
        assert_eq!(mean(&[1.0, 3.0, f64::INFINITY]), Some(2.0));
    }

    #[test]
    fn ece_known_case() {
        // Bin [0.9, 1.0]: two at 0.9 and 0.95 (mean 0.925), one right: |0.5 − 0.925| = 0.425.
        // Bin [0.6, 0.7): one at 0.6, right: |1 − 0.6| = 0.4. Weighted: (2·0.425 + 0.4)/3.
        let e = ece(&[0.9, 0.95, 0.6], &[true, false, true], 10).unwrap();
        assert!((e - (2.0 * 0.425 + 0.4) / 3.0).abs() < 1e-12, "{e}");
        // Perfect calibration: confidence 1 and always right.
        assert_eq!(ece(&[1.0, 1.0], &[true, true], 10), Some(0.0));
        assert_eq!(ece(&[], &[], 10), None);
    }

    #[test]
    fn the_ece_floor_is_zero_for_certainty_and_shrinks_with_more_sequences() {
        assert_eq!(ece_noise_floor(&[1.0; 50], 10, 200, 7), Some(0.0));
        assert_eq!(ece_noise_floor(&[], 10, 200, 7), None);
        // Confidence 0.5 everywhere: one bin, median |fraction right − 0.5| ≈ 0.67 · 0.5 / √n.
        let small = ece_noise_floor(&[0.5; 100], 10, 2000, 7).unwrap();
        let large = ece_noise_floor(&[0.5; 10_000], 10, 200, 7).unwrap();
        assert!((0.02..0.05).contains(&small), "n = 100: {small}");
        assert!((0.002..0.005).contains(&large), "n = 10 000: {large}");
        assert_eq!(ece_noise_floor(&[0.5; 100], 10, 2000, 7), Some(small), "seeded");
    }

    #[test]
    fn frames_to_confident_counts_never_as_infinity() {
        assert_eq!(frames_to_confident(&[0.2, 0.96, 0.5], 0.95), Some(2));
        assert_eq!(frames_to_confident(&[0.2, 0.5], 0.95), None);
        assert_eq!(median_frames_to_confident(&[Some(2), None, Some(4)]), Some(4.0));
        assert_eq!(median_frames_to_confident(&[Some(2), None, None]), None);
        assert_eq!(median_frames_to_confident(&[]), None);
    }

    #[test]
    fn line_angles_are_sign_free() {
        assert!(line_angle_deg([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]).unwrap().abs() < 1e-9);
        assert!((line_angle_deg([1.0, 0.0, 0.0], [0.0, 2.0, 0.0]).unwrap() - 90.0).abs() < 1e-9);
        assert_eq!(line_angle_deg([0.0; 3], [1.0, 0.0, 0.0]), None);
    }
}
