//! Order statistics shared by the estimators, the evaluation and the benchmarks.

/// The `q` quantile (0..=1) by linear interpolation between order statistics; `+∞`
/// entries sort last and a quantile that lands on one is `+∞`. NaN entries are dropped.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return None;
    }
    let (pos, lo, hi) = rank(v.len() - 1, q);
    // Two order statistics are selected, not the whole slice sorted: the estimators take
    // several medians of a few hundred lengths every frame.
    let (_, &mut a, above) = v.select_nth_unstable_by(lo, f64::total_cmp);
    if lo == hi {
        return Some(a);
    }
    let b = above.iter().copied().min_by(f64::total_cmp).unwrap_or(a);
    Some(between(a, b, pos - lo as f64))
}

/// Where the `q` quantile of `last + 1` ordered values sits: its fractional rank and the
/// order statistics either side of it.
fn rank(last: usize, q: f64) -> (f64, usize, usize) {
    let pos = q.clamp(0.0, 1.0) * last as f64;
    (pos, pos.floor() as usize, pos.ceil() as usize)
}

/// The point `frac` of the way from order statistic `a` to the next one, `b`; `b` when
/// either is infinite (an interpolation there would be NaN or hide the infinity).
fn between(a: f64, b: f64, frac: f64) -> f64 {
    if a.is_infinite() || b.is_infinite() {
        b
    } else {
        a + frac * (b - a)
    }
}

/// Median (the 0.5 quantile).
pub fn median(values: &[f64]) -> Option<f64> {
    quantile(values, 0.5)
}

/// `quantile` of values already in `total_cmp` order with no NaN among them, to the bit,
/// without selecting: for a series kept sorted as it changes.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    let (pos, lo, hi) = rank(sorted.len().checked_sub(1)?, q);
    let (a, b) = (sorted[lo], sorted[hi]);
    Some(if lo == hi { a } else { between(a, b, pos - lo as f64) })
}

/// The median of `|x - m|` over values in `total_cmp` order with no NaN (`median` of the
/// deviations, to the bit), read in one walk outward from where `m` sits: deviations
/// shrink toward `m` on its left and grow away from it on its right, so the two runs merge
/// in order and only the first half of them is read.
pub fn median_deviation_sorted(sorted: &[f64], m: f64) -> Option<f64> {
    if m.is_infinite() {
        // Values equal to m deviate by NaN (∞ − ∞), which `median` drops; all others by ∞.
        return sorted.iter().any(|&x| x != m).then_some(f64::INFINITY);
    }
    let (pos, lo, hi) = rank(sorted.len().checked_sub(1)?, 0.5);
    let split = sorted.partition_point(|&x| x < m);
    // The next deviation on each side: left of `l`, and at `r`.
    let (mut l, mut r) = (split, split);
    let mut a = f64::NAN;
    for k in 0..=hi {
        let left = l.checked_sub(1).map(|i| (sorted[i] - m).abs());
        let right = sorted.get(r).map(|&x| (x - m).abs());
        let d = match (left, right) {
            (Some(x), Some(y)) if x.total_cmp(&y).is_le() => {
                l -= 1;
                x
            }
            (_, Some(y)) => {
                r += 1;
                y
            }
            (Some(x), None) => {
                l -= 1;
                x
            }
            (None, None) => return None,
        };
        if k == lo {
            a = d;
        }
        if k == hi {
            return Some(if lo == hi { a } else { between(a, d, pos - lo as f64) });
        }
    }
    None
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
    fn quantiles_and_deviations_of_a_sorted_series_match_selection_to_the_bit() {
        use crate::rng::Draw;
        let mut rng = crate::rng::stream(11, 0);
        for n in [1usize, 2, 3, 4, 7, 10, 101, 300] {
            for round in 0..20 {
                // Few distinct values (ties on both sides of the median), a signed zero, and
                // in some rounds an infinity at either end.
                let mut v: Vec<f64> = (0..n)
                    .map(|_| {
                        let jitter = if round % 2 == 0 { rng.uniform(0.0, 1e-3) } else { 0.0 };
                        (rng.int_in(0, 8) as f64 - 4.0) * 0.013 + jitter
                    })
                    .collect();
                if n > 3 {
                    v[0] = -0.0;
                    v[1] = 0.0;
                    match round % 4 {
                        1 => v[2] = f64::INFINITY,
                        2 => v[2] = f64::NEG_INFINITY,
                        _ => {}
                    }
                }
                let mut sorted = v.clone();
                sorted.sort_by(f64::total_cmp);
                for q in [0.0, 0.25, 0.5, 0.9, 1.0] {
                    let want = quantile(&v, q).map(f64::to_bits);
                    assert_eq!(quantile_sorted(&sorted, q).map(f64::to_bits), want, "n {n} q {q} {v:?}");
                }
                let m = median(&v).unwrap();
                let dev: Vec<f64> = v.iter().map(|x| (x - m).abs()).collect();
                let want = median(&dev).map(f64::to_bits);
                assert_eq!(
                    median_deviation_sorted(&sorted, m).map(f64::to_bits),
                    want,
                    "n {n} {v:?}"
                );
            }
        }
        // Medians at an infinity: its equals deviate by NaN, which the median drops.
        let inf = f64::INFINITY;
        for v in [
            vec![1.0, inf, inf],
            vec![-0.02, inf],
            vec![-inf, -inf, 1.0],
            vec![inf],
            vec![inf, inf],
        ] {
            let m = median(&v).unwrap();
            let dev: Vec<f64> = v.iter().map(|x| (x - m).abs()).collect();
            let want = median(&dev).map(f64::to_bits);
            assert_eq!(median_deviation_sorted(&v, m).map(f64::to_bits), want, "{v:?}");
        }
        assert_eq!(quantile_sorted(&[], 0.5), None);
        assert_eq!(median_deviation_sorted(&[], 0.0), None);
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
