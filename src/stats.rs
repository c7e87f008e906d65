//! Order statistics shared by the estimators, the evaluation and the benchmarks.

/// The `q` quantile (0..=1) by linear interpolation between order statistics; `+∞`
/// entries sort last and a quantile that lands on one is `+∞`. NaN entries are dropped.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    if lo == hi {
        return Some(v[lo]);
    }
    let (a, b) = (v[lo], v[hi]);
    if a.is_infinite() || b.is_infinite() {
        return Some(b);
    }
    Some(a + (pos - lo as f64) * (b - a))
}

/// Median (the 0.5 quantile).
pub fn median(values: &[f64]) -> Option<f64> {
    quantile(values, 0.5)
}
