//! The geometric estimator and the belief, end to end on simulated sequences.

use morph::belief::{BELIEF_VERSION, Belief};
use morph::chain::{ChainTemplate, Link};
use morph::config::{Config, MotionKind};
use morph::estimation::geometric::GeometricEstimator;
use morph::estimation::{ArmFrame, Estimator};
use morph::eval::support_plane;
use morph::sim::{Renderer, SequenceSetup, SequenceSim};

/// Runs the geometric estimator over `frames` frames and returns the belief after each.
fn watch(cfg: &Config, setup: SequenceSetup, seed: u64, frames: usize) -> Vec<Belief> {
    let plane = support_plane(&setup.camera);
    let mut renderer = Renderer::new(setup.camera.intrinsics);
    let mut sim = SequenceSim::new(cfg, setup, seed);
    let mut est = GeometricEstimator::new(cfg.geometric.clone(), cfg.chain.link_count);
    let [lo, hi] = cfg.chain.link_count;
    let mut belief = Belief::uniform(1, lo as u32, hi as u32);
    let mut out = Vec::new();
    for f in 0..frames {
        let sf = sim.step(&mut renderer);
        let pts: Vec<[f32; 3]> = sf.frame.arm_points().collect();
        est.observe(&ArmFrame {
            index: f,
            time_s: f as f64 / 30.0,
            points: &pts,
            skeleton: &[],
            support: Some(plane),
        });
        belief.fuse(f as f64 / 30.0, &[("geometric", 1.0, &est.estimate())]);
        out.push(belief.clone());
    }
    out
}

fn noise_free() -> Config {
    let mut cfg = Config::default();
    cfg.camera.noise.axial_scale = 0.0;
    cfg.camera.noise.lateral_px = 0.0;
    cfg
}

/// Noise-free clouds of a known 3-link chain seen from eight seeded viewpoints: the count
/// must come out right in at least six, the lengths to within a centimetre (median), and
/// the total length too.
/// (Not all eight: a joint that never bends in view, or a tip that always points away,
/// is not recoverable from these frames; the figures in the README say how often.)
#[test]
fn recovers_a_chain_from_noise_free_clouds() {
    let cfg = noise_free();
    let lengths = [0.45, 0.35, 0.3];
    let template = ChainTemplate {
        links: lengths.iter().map(|&length| Link { length, radius: 0.03 }).collect(),
        joints: None,
    };
    let (mut right, mut both_joints) = (0, 0);
    let (mut errors, mut totals) = (Vec::new(), Vec::new());
    for seed in 1u64..=8 {
        let setup = SequenceSetup::draw(&cfg, seed, Some(&template), MotionKind::Paper).unwrap();
        let beliefs = watch(&cfg, setup, seed, 100);
        let last = beliefs.last().unwrap();
        assert_eq!(last.frames, 100);
        let (n, _) = last.map_count();
        if n == 3 {
            right += 1;
            let h = last.map_hypothesis();
            // Each located joint says which one it is, in order (the belief's own check).
            last.check().unwrap();
            let numbers: Vec<u32> = h.joints.iter().map(|j| j.joint).collect();
            assert!(
                numbers.windows(2).all(|w| w[0] < w[1]) && numbers.iter().all(|&j| j < 2),
                "{numbers:?}"
            );
            both_joints += (numbers == [0, 1]) as usize;
            errors.extend(h.links.iter().zip(lengths).map(|(e, t)| (e.length_m - t).abs()));
            totals.push((h.total_length() - lengths.iter().sum::<f64>()).abs());
        }
    }
    errors.sort_by(f64::total_cmp);
    totals.sort_by(f64::total_cmp);
    assert!(right >= 6, "count right in {right} of 8");
    // Noise-free, a right count locates both joints (7 of 7 when written): at most one miss.
    assert!(
        both_joints + 1 >= right,
        "both joints located in {both_joints} of {right}"
    );
    let median = errors[errors.len() / 2];
    assert!(median < 0.01, "median link error {median} m");
    // The total rests on the tip. These read 11 mm (median) and 21 mm (worst): the last
    // link comes out short by about its radius, as the sampled points fall short of the
    // apex the tip rule subtracts. With no tip read once the last link points away from the
    // camera (the rule before the rim correction), the worst is 75 mm.
    let (median, worst) = (totals[totals.len() / 2], totals[totals.len() - 1]);
    assert!(
        median < 0.015 && worst < 0.04,
        "total length error: median {median} m, worst {worst} m"
    );
}

#[test]
fn posterior_is_uniform_without_evidence_and_concentrates_with_it() {
    let cfg = noise_free();
    let est = GeometricEstimator::new(cfg.geometric.clone(), [2, 6]);
    let mut b = Belief::uniform(7, 2, 6);
    b.fuse(0.0, &[("geometric", 1.0, &est.estimate())]);
    for p in &b.posterior {
        assert!((p - 0.2).abs() < 1e-12, "{:?}", b.posterior);
    }
    // Frames with nothing in them are no evidence either.
    let mut est = GeometricEstimator::new(cfg.geometric.clone(), [2, 6]);
    for i in 0..10 {
        est.observe(&ArmFrame {
            index: i,
            time_s: 0.0,
            points: &[],
            skeleton: &[],
            support: None,
        });
    }
    b.fuse(0.3, &[("geometric", 1.0, &est.estimate())]);
    assert!(b.posterior.iter().all(|p| (p - 0.2).abs() < 1e-12), "{:?}", b.posterior);

    let template = ChainTemplate {
        links: [0.4, 0.4].iter().map(|&length| Link { length, radius: 0.03 }).collect(),
        joints: None,
    };
    let setup = SequenceSetup::draw(&cfg, 5, Some(&template), MotionKind::Paper).unwrap();
    let beliefs = watch(&cfg, setup, 5, 100);
    let early = beliefs[0].probability(2);
    let late = beliefs.last().unwrap().probability(2);
    // The calibrated (tempered) posterior sharpens slowly; it must still move well away
    // from uniform toward the truth.
    assert!(late > 0.8 && late > early + 0.3, "p(2) {early} -> {late}");
}

#[test]
fn a_belief_round_trips_through_cbor_and_garbage_is_refused() {
    let cfg = noise_free();
    let template = ChainTemplate {
        links: [0.4, 0.3].iter().map(|&length| Link { length, radius: 0.03 }).collect(),
        joints: None,
    };
    let setup = SequenceSetup::draw(&cfg, 2, Some(&template), MotionKind::Paper).unwrap();
    let b = watch(&cfg, setup, 2, 20).pop().unwrap();
    let bytes = b.to_cbor();
    assert_eq!(Belief::from_cbor(&bytes).unwrap(), b);
    assert_eq!(b.version, BELIEF_VERSION);

    let err = Belief::from_cbor(&bytes[..bytes.len() / 2]).unwrap_err().to_string();
    assert!(err.contains("malformed CBOR"), "{err}");
    let err = Belief::from_cbor(b"\xff\x00garbage").unwrap_err().to_string();
    assert!(err.contains("malformed CBOR"), "{err}");
    let mut twice = bytes.clone();
    twice.extend_from_slice(&bytes);
    let err = Belief::from_cbor(&twice).unwrap_err().to_string();
    assert!(
        err.contains(&format!("{} trailing bytes after the belief", bytes.len())),
        "{err}"
    );

    let mut bad = b.clone();
    bad.posterior[0] += 0.5;
    let err = Belief::from_cbor(&bad.to_cbor()).unwrap_err().to_string();
    assert!(err.contains("sums to"), "{err}");
    let mut bad = b.clone();
    bad.version = 99;
    let err = Belief::from_cbor(&bad.to_cbor()).unwrap_err().to_string();
    assert!(err.contains("version 99"), "{err}");
    // Joints name which joint they are: a number past the chain's, or out of order, is refused.
    let joint = |joint: u32| morph::estimation::JointEstimate {
        joint,
        frame: 0,
        position: [0.0, 0.0, 1.0],
        axis: [1.0, 0.0, 0.0],
        range_rad: [0.0, 0.5],
        frames: 1,
    };
    let three = (3 - b.min_links) as usize;
    let mut ok = b.clone();
    ok.hypotheses[three].joints = vec![joint(1)];
    assert_eq!(Belief::from_cbor(&ok.to_cbor()).unwrap(), ok);
    for joints in [
        vec![joint(2)],
        vec![joint(1), joint(0)],
        vec![joint(0), joint(0)],
        vec![joint(u32::MAX)],
    ] {
        let mut bad = b.clone();
        bad.hypotheses[three].joints = joints;
        let err = Belief::from_cbor(&bad.to_cbor()).unwrap_err().to_string();
        assert!(err.contains("out of order or range"), "{err}");
    }
    // A version-1 belief, whose joints carried no number, is refused for its version, not
    // for the field it lacks.
    let mut v1: ciborium::Value = ciborium::from_reader(&ok.to_cbor()[..]).unwrap();
    as_version_1(&mut v1);
    let mut bytes = Vec::new();
    ciborium::into_writer(&v1, &mut bytes).unwrap();
    let err = Belief::from_cbor(&bytes).unwrap_err().to_string();
    assert!(err.contains("version 1 (this build reads 2)"), "{err}");
    let mut bad = b;
    bad.hypotheses.pop();
    let err = Belief::from_cbor(&bad.to_cbor()).unwrap_err().to_string();
    assert!(err.contains("hypotheses"), "{err}");
}

/// Rewrites an encoded belief into version 1's shape: version 1, joints without `joint`.
fn as_version_1(v: &mut ciborium::Value) {
    use ciborium::Value;
    match v {
        Value::Map(entries) => {
            entries.retain(|(k, _)| k.as_text() != Some("joint"));
            for (k, val) in entries.iter_mut() {
                if k.as_text() == Some("version") {
                    *val = Value::Integer(1.into());
                } else {
                    as_version_1(val);
                }
            }
        }
        Value::Array(items) => items.iter_mut().for_each(as_version_1),
        _ => {}
    }
}

#[test]
fn the_estimate_bench_times_the_spec_it_is_given_and_names_a_bad_one() {
    // Structure only: timings are for `morph bench estimate`, never asserted in a test.
    let cfg = Config::default();
    let b = morph::bench::run_estimate(&cfg, 30, [100, 0], "geometric", None).unwrap();
    assert_eq!((b.estimators.as_str(), b.frames, b.sequences), ("geometric", 30, 1));
    assert!(b.points_mean > 100.0, "{b:?}");
    assert!(b.frame_ms_median.is_finite() && b.frame_ms_median > 0.0, "{b:?}");
    // Each frame's observe and estimate are parts of its whole, so the medians keep that
    // order.
    assert!(
        b.observe_ms_median <= b.frame_ms_median && b.frame_ms_median <= b.frame_ms_p90,
        "{b:?}"
    );
    assert!(
        b.estimate_ms_median > 0.0 && b.estimate_ms_median <= b.frame_ms_median,
        "{b:?}"
    );
    // A fused spec with a weight, one part reading the k-means skeleton the bench makes.
    // Sequences of 6 frames, the first 2 untimed: 10 frames time three of them (4, 4 and 2).
    let fused = morph::bench::run_estimate(&cfg, 10, [6, 2], "geometric^0.5+skeleton-span", None).unwrap();
    assert_eq!(fused.estimators, "geometric^0.5+skeleton-span");
    assert_eq!((fused.sequence_frames, fused.settle_frames, fused.sequences), (6, 2, 3));
    assert!(
        fused.frame_ms_median.is_finite() && fused.fuse_us_median.is_finite(),
        "{fused:?}"
    );
    // Settling that leaves nothing to time is refused, by name.
    let err = morph::bench::run_estimate(&cfg, 10, [4, 4], "geometric", None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("settling"), "{err}");
    let err = morph::bench::run_estimate(&cfg, 5, [100, 0], "geometric+nonsense", None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("nonsense"), "{err}");
    // The arms are drawn under the configuration given (`morph bench estimate --config`):
    // links twice as thick show more points than the same seeds' default ones.
    let mut thick = cfg.clone();
    thick.chain.link_radius_m = [0.04, 0.08];
    let t = morph::bench::run_estimate(&thick, 30, [100, 0], "geometric", None).unwrap();
    assert!(
        t.points_mean > 1.3 * b.points_mean,
        "{} against {}",
        t.points_mean,
        b.points_mean
    );
}
