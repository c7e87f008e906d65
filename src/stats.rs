//! Order statistics shared by the estimators, the evaluation and the benchmarks.

/// The `q` quantile (0..=1) by linear interpolation between order statistics; `+∞`
/// entries sort last and a quantile that lands on one is `+∞`. NaN entries are dropped.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return None;
    }
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    // Two order statistics are selected, not the whole slice sorted: the estimators take
    // several medians of a few hundred lengths every frame.
    let (_, &mut a, above) = v.select_nth_unstable_by(lo, f64::total_cmp);
    if lo == hi {
        return Some(a);
    }
    let b = above.iter().copied().min_by(f64::total_cmp).unwrap_or(a);
    if a.is_infinite() || b.is_infinite() {
        return Some(b);
    }
    Some(a + (pos - lo as f64) * (b - a))
}

/// Median (the 0.5 quantile).
pub fn median(values: &[f64]) -> Option<f64> {
    quantile(values, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition, by sorting: what the selection must give.
    fn sorted_quantile(values: &[f64], q: f64) -> Option<f64> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
        v.sort_by(f64::total_cmp);
        let pos = q * (v.len().checked_sub(1)?) as f64;
        let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
        let (a, b) = (v[lo], v[hi]);
        Some(match () {
            _ if lo == hi => a,
            _ if a.is_infinite() || b.is_infinite() => b,
            _ => a + (pos - lo as f64) * (b - a),
        })
    }

    #[test]
    fn quantiles_match_the_sorted_definition() {
        use crate::rng::Draw;
        let mut rng = crate::rng::stream(7, 0);
        for n in [1usize, 2, 3, 10, 101, 300] {
            // Duplicates (eight values), both zeros, an infinity and a NaN among them.
            let mut v: Vec<f64> = (0..n).map(|_| rng.int_in(0, 7) as f64).collect();
            if n > 4 {
                v[1] = f64::INFINITY;
                v[2] = f64::NAN;
                v[3] = -0.0;
                v[4] = 0.0;
            }
            for q in [0.0, 0.1, 0.25, 0.5, 0.9, 0.99, 1.0] {
                let (got, want) = (quantile(&v, q), sorted_quantile(&v, q));
                assert_eq!(
                    got.map(f64::to_bits),
                    want.map(f64::to_bits),
                    "n {n}, q {q}: {got:?} vs {want:?}"
                );
            }
        }
        assert_eq!(quantile(&[f64::NAN], 0.5), None);
        assert_eq!(median(&[3.0, 1.0, 2.0, 10.0]), Some(2.5));
    }
}
