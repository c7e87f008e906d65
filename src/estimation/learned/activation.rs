//! The LSTM's activations in plain f32 without libm calls, shared by the training step (the
//! hand-written backward) and streaming inference, so that a loop over a layer's gates
//! vectorises and both compute the same function. (Validation runs burn's forward, whose
//! activations differ from these by ulps.)

/// `e^x` in f32 without a libm call, so that loops over gates vectorise: Cephes' `expf`
/// (range reduction by ln 2, degree-6 polynomial, about 1 ulp), the input clamped to
/// [-87, 88] so that the result is a normal number.
#[inline(always)]
pub(crate) fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding and removing 1.5·2^23 rounds to the nearest integer in any vector lane.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p =
        ((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 0.166_666_65) * r + 0.5;
    let e = p * r * r + r + 1.0;
    e * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// The logistic function 1 / (1 + e^-x), through [`exp`].
#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// tanh x as 1 - 2 / (1 + e^2x), through [`exp`] (absolute error below 1e-6).
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (1.0 + exp(2.0 * x))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_inlined_exp_tanh_and_sigmoid_match_libm() {
        let mut worst = [0.0f64; 3];
        let xs = (-8700..=8800).map(|k| k as f32 * 0.01);
        for x in xs {
            let rel = |a: f32, b: f32| ((a - b) as f64).abs() / (b as f64).abs();
            worst[0] = worst[0].max(rel(exp(x), x.exp()));
            worst[1] = worst[1].max(((tanh(x) - x.tanh()) as f64).abs());
            worst[2] = worst[2].max(((sigmoid(x) - 1.0 / (1.0 + (-x).exp())) as f64).abs());
        }
        assert!(worst[0] < 1e-6, "exp relative error {}", worst[0]);
        assert!(
            worst[1] < 1e-6 && worst[2] < 1e-6,
            "tanh / sigmoid absolute error {worst:?}"
        );
        // The clamp keeps results normal and finite; beyond it, saturation, not overflow.
        assert!(exp(-1e4).is_normal() && exp(1e4).is_finite());
        assert_eq!(tanh(1e4), 1.0);
        assert_eq!(tanh(-1e4), -1.0);
        assert_eq!(sigmoid(1e4), 1.0);
        assert!(sigmoid(-1e4) < 1e-37);
        assert!(exp(f32::NAN).is_nan());
    }
}
