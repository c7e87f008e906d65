//! Belief: a posterior over an arm's link count and, per count, its chain, fused from
//! estimators frame by frame. This is what the peer service publishes (CBOR, versioned).
//!
//! Schema (CBOR map, field names as below; see docs/belief-schema.md):
//! `version` (u32, [`BELIEF_VERSION`]), `arm` (u32 track id), `frames` (u32, frames the
//! belief rests on), `time_s` (f64), `min_links`/`max_links` (u32), `posterior` (f64 per
//! count from `min_links`, sums to 1), `hypotheses` (one [`Hypothesis`] per count),
//! `estimators` (names fused).

use serde::{Deserialize, Serialize};

use crate::estimation::{Estimate, Hypothesis, LinkEstimate};

/// Version of the belief wire format.
/// Version 2 numbers each joint (`joint`), so a chain with a joint left unlocated still
/// says which link each located one bends.
pub const BELIEF_VERSION: u32 = 2;

/// Errors decoding or building a belief.
#[derive(Debug, thiserror::Error)]
pub enum BeliefError {
    /// The bytes are not a CBOR belief.
    #[error("belief: malformed CBOR: {0}")]
    Cbor(String),
    /// The belief decoded but is not self-consistent.
    #[error("belief: {0}")]
    Invalid(String),
}

/// A posterior over one arm's kinematic chain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Belief {
    /// Wire format version.
    pub version: u32,
    /// Track id of the arm.
    pub arm: u32,
    /// Frames the belief rests on.
    pub frames: u32,
    /// Time of the last frame folded in, s.
    pub time_s: f64,
    /// Smallest link count considered.
    pub min_links: u32,
    /// Largest link count considered.
    pub max_links: u32,
    /// Posterior probability of each count from `min_links` to `max_links`.
    pub posterior: Vec<f64>,
    /// The believed chain for each count, same order.
    pub hypotheses: Vec<Hypothesis>,
    /// Names of the estimators fused into this belief.
    pub estimators: Vec<String>,
}

impl Belief {
    /// The belief before any evidence: uniform over `[min_links, max_links]`.
    pub fn uniform(arm: u32, min_links: u32, max_links: u32) -> Self {
        let k = (max_links.saturating_sub(min_links) + 1) as usize;
        Self {
            version: BELIEF_VERSION,
            arm,
            frames: 0,
            time_s: 0.0,
            min_links,
            max_links: min_links + k as u32 - 1,
            posterior: vec![1.0 / k as f64; k],
            hypotheses: (0..k as u32)
                .map(|i| Hypothesis {
                    link_count: min_links + i,
                    links: Vec::new(),
                    joints: Vec::new(),
                })
                .collect(),
            estimators: Vec::new(),
        }
    }

    /// Replaces the belief with the fusion of `estimates`, each with its weight (a
    /// tempering exponent on its likelihood): posterior ∝ uniform prior × Π exp(w·logL).
    /// A count an estimate gives -inf is ruled out; NaN or +inf says nothing about it and
    /// takes that estimate's average likelihood over the counts it does score. An
    /// estimate that rules out every count it covers is degenerate and is skipped, as is
    /// one whose weight is not a finite positive number; if the estimates together rule
    /// out every count the posterior is uniform. Per count, link lengths are fused by
    /// inverse variance; joints come from the first estimate that locates them.
    pub fn fuse(&mut self, time_s: f64, estimates: &[(&str, f64, &Estimate)]) {
        let k = self.posterior.len();
        let mut log_post = vec![0.0f64; k];
        let mut frames = 0;
        // One estimate's term per count: Some(w·logL), or None where it says nothing.
        let mut terms: Vec<Option<f64>> = Vec::with_capacity(k);
        for (_, w, e) in estimates {
            frames = frames.max(e.frames);
            if !(w.is_finite() && *w > 0.0) {
                continue;
            }
            terms.clear();
            terms.extend((0..k).map(|i| {
                let n = self.min_links + i as u32;
                let ll = *n
                    .checked_sub(e.min_links)
                    .and_then(|j| e.log_likelihood.get(j as usize))?;
                if ll == f64::NEG_INFINITY {
                    return Some(ll);
                }
                // Finite evidence that overflows once weighted says nothing either.
                Some(w * ll).filter(|x| x.is_finite())
            }));
            // Folded over the reused `terms` buffer: this runs every frame.
            let said = terms.iter().flatten();
            let (n_said, top) = said
                .clone()
                .fold((0usize, f64::NEG_INFINITY), |(n, m), &x| (n + 1, m.max(x)));
            if n_said > 0 && top == f64::NEG_INFINITY {
                continue;
            }
            // A count it says nothing about takes its average likelihood over the counts it
            // does speak to (log-mean-exp): neutral, where 0 would be the best score of a
            // normalised likelihood and so favour the count it could not score.
            let neutral = if n_said == 0 {
                0.0
            } else {
                top + (said.map(|x| (x - top).exp()).sum::<f64>() / n_said as f64).ln()
            };
            for (lp, t) in log_post.iter_mut().zip(&terms) {
                *lp += t.unwrap_or(neutral);
            }
        }
        if log_post.iter().all(|&l| l == f64::NEG_INFINITY) {
            log_post.fill(0.0);
        }
        let max = log_post.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let z: f64 = log_post.iter().map(|l| (l - max).exp()).sum();
        for (p, l) in self.posterior.iter_mut().zip(&log_post) {
            *p = (l - max).exp() / z;
        }
        for (i, h) in self.hypotheses.iter_mut().enumerate() {
            let n = self.min_links + i as u32;
            let found: Vec<&Hypothesis> = estimates
                .iter()
                .filter_map(|(_, _, e)| {
                    e.hypotheses
                        .iter()
                        .find(|h| h.link_count == n && h.links.len() == n as usize)
                })
                .collect();
            h.links = (0..n as usize)
                .map(|l| {
                    let (mut sw, mut swx) = (0.0, 0.0);
                    for f in &found {
                        let le = f.links[l];
                        let w = 1.0 / le.sigma_m.max(1e-4).powi(2);
                        sw += w;
                        swx += w * le.length_m;
                    }
                    LinkEstimate {
                        length_m: if sw > 0.0 { swx / sw } else { 0.0 },
                        sigma_m: if sw > 0.0 { sw.sqrt().recip() } else { f64::INFINITY },
                    }
                })
                .filter(|l| l.sigma_m.is_finite())
                .collect();
            h.joints = found
                .iter()
                .find(|f| !f.joints.is_empty())
                .map(|f| f.joints.clone())
                .unwrap_or_default();
        }
        self.frames = frames;
        self.time_s = time_s;
        self.estimators = estimates.iter().map(|(n, _, _)| n.to_string()).collect();
    }

    /// Posterior probability that the arm has `n` links.
    pub fn probability(&self, n: u32) -> f64 {
        n.checked_sub(self.min_links)
            .and_then(|i| self.posterior.get(i as usize))
            .copied()
            .unwrap_or(0.0)
    }

    /// The most probable link count and its probability.
    pub fn map_count(&self) -> (u32, f64) {
        let (i, p) = self
            .posterior
            .iter()
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |a, (i, &p)| if p > a.1 { (i, p) } else { a });
        (self.min_links + i as u32, p)
    }

    /// The hypothesis for the most probable count.
    pub fn map_hypothesis(&self) -> &Hypothesis {
        let (n, _) = self.map_count();
        &self.hypotheses[(n - self.min_links) as usize]
    }

    /// Encodes as CBOR.
    pub fn to_cbor(&self) -> Vec<u8> {
        let mut out = Vec::new();
        // Writing into a Vec cannot fail, and every field is serialisable.
        ciborium::into_writer(self, &mut out).expect("a belief always encodes");
        out
    }

    /// Decodes CBOR, rejecting other versions and inconsistent beliefs.
    pub fn from_cbor(bytes: &[u8]) -> Result<Self, BeliefError> {
        // The version first, on its own: a belief of another version has another shape, and
        // should be refused for its version, not for the first field that differs.
        #[derive(Deserialize)]
        struct Versioned {
            version: u32,
        }
        let v: Versioned = ciborium::from_reader(bytes).map_err(|e| BeliefError::Cbor(e.to_string()))?;
        check_version(v.version)?;
        let mut rest = bytes;
        let b: Belief = ciborium::from_reader(&mut rest).map_err(|e| BeliefError::Cbor(e.to_string()))?;
        // One payload, one belief: bytes after it are a framing error, not something to drop.
        if !rest.is_empty() {
            return Err(BeliefError::Cbor(format!(
                "{} trailing bytes after the belief",
                rest.len()
            )));
        }
        b.check()?;
        Ok(b)
    }

    /// Checks that the belief is self-consistent.
    pub fn check(&self) -> Result<(), BeliefError> {
        let bad = |m: String| Err(BeliefError::Invalid(m));
        check_version(self.version)?;
        if self.max_links < self.min_links || self.max_links > crate::chain::MAX_LINKS as u32 {
            return bad(format!("link range [{}, {}]", self.min_links, self.max_links));
        }
        let k = (self.max_links - self.min_links + 1) as usize;
        if self.posterior.len() != k {
            return bad(format!("posterior has {} entries for {k} counts", self.posterior.len()));
        }
        if let Some(p) = self.posterior.iter().find(|p| !(p.is_finite() && **p >= 0.0)) {
            return bad(format!("posterior entry {p} is not a probability"));
        }
        let s: f64 = self.posterior.iter().sum();
        if (s - 1.0).abs() > 1e-6 {
            return bad(format!("posterior sums to {s}"));
        }
        if self.hypotheses.len() != k {
            return bad(format!("{} hypotheses for {k} counts", self.hypotheses.len()));
        }
        for (i, h) in self.hypotheses.iter().enumerate() {
            let n = self.min_links + i as u32;
            if h.link_count != n {
                return bad(format!("hypothesis {i} has link_count {} (expected {n})", h.link_count));
            }
            if !h.links.is_empty() && h.links.len() != n as usize {
                return bad(format!("hypothesis for {n} links has {} links", h.links.len()));
            }
            if h.joints.len() > n.saturating_sub(1) as usize {
                return bad(format!("hypothesis for {n} links has {} joints", h.joints.len()));
            }
            // Joint numbers rise strictly and name joints the chain has (j_0 .. j_{n-2}).
            let mut next = 0;
            for j in &h.joints {
                // (`joint` comes off the wire: no arithmetic on it that could overflow.)
                if j.joint < next || j.joint >= n.saturating_sub(1) {
                    return bad(format!(
                        "hypothesis for {n} links has joint {} out of order or range",
                        j.joint
                    ));
                }
                next = j.joint + 1;
                let finite = |x: &[f64]| x.iter().all(|v| v.is_finite());
                if !(finite(&j.position) && finite(&j.axis) && finite(&j.range_rad)) {
                    return bad(format!(
                        "hypothesis for {n} links has joint {} with a non-finite position, axis or range",
                        j.joint
                    ));
                }
            }
            if h.links
                .iter()
                .any(|l| !(l.length_m.is_finite() && l.length_m >= 0.0 && l.sigma_m >= 0.0))
            {
                return bad(format!("hypothesis for {n} links has a non-finite or negative length"));
            }
        }
        if !self.time_s.is_finite() {
            return bad("time_s is not finite".into());
        }
        Ok(())
    }
}

/// Refuses a wire version this build does not read.
fn check_version(version: u32) -> Result<(), BeliefError> {
    if version == BELIEF_VERSION {
        Ok(())
    } else {
        Err(BeliefError::Invalid(format!(
            "version {version} (this build reads {BELIEF_VERSION})"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An estimate over counts 2..=4 with these log-likelihoods and no hypotheses.
    fn estimate(log_likelihood: Vec<f64>) -> Estimate {
        Estimate {
            min_links: 2,
            log_likelihood,
            hypotheses: Vec::new(),
            frames: 1,
        }
    }

    /// Whether the posterior is uniform over its counts.
    fn uniform(b: &Belief) -> bool {
        let n = b.posterior.len() as f64;
        b.posterior.iter().all(|p| (p - 1.0 / n).abs() < 1e-12)
    }

    #[test]
    fn minus_infinity_rules_a_count_out_and_nan_or_plus_infinity_says_nothing() {
        let mut b = Belief::uniform(0, 2, 4);
        let inf = f64::NEG_INFINITY;
        let e = 1f64.exp();
        b.fuse(0.0, &[("a", 1.0, &estimate(vec![0.0, inf, 1.0]))]);
        assert_eq!(b.posterior[1], 0.0);
        assert!((b.posterior[2] - e / (1.0 + e)).abs() < 1e-12, "{:?}", b.posterior);
        // NaN from one estimator leaves that count to the others; +inf says nothing either.
        let others = estimate(vec![2.0, 2.0, 2.0]);
        b.fuse(
            0.0,
            &[("a", 1.0, &estimate(vec![f64::NAN, 0.0, 0.0])), ("b", 1.0, &others)],
        );
        assert!(uniform(&b), "{:?}", b.posterior);
        b.fuse(0.0, &[("a", 1.0, &estimate(vec![f64::INFINITY, 0.0, 0.0]))]);
        assert!(uniform(&b), "{:?}", b.posterior);
        // Saying nothing is not the best score: a NaN beside normalised log-likelihoods
        // takes their average, so it neither wins nor loses.
        b.fuse(0.0, &[("a", 1.0, &estimate(vec![f64::NAN, -5.0, -5.0]))]);
        assert!(uniform(&b), "{:?}", b.posterior);
        b.fuse(0.0, &[("a", 1.0, &estimate(vec![f64::NAN, 1f64.ln(), 3f64.ln()]))]);
        assert!((b.posterior[0] - 2.0 / 6.0).abs() < 1e-12, "{:?}", b.posterior);
        // An estimate that rules out every count is skipped, not let erase the others.
        let others = estimate(vec![0.0, 0.0, 1.0]);
        b.fuse(0.0, &[("a", 1.0, &estimate(vec![inf; 3])), ("b", 1.0, &others)]);
        assert!((b.posterior[2] - e / (2.0 + e)).abs() < 1e-12, "{:?}", b.posterior);
        // Two that rule out complementary counts leave nothing: uniform.
        let others = estimate(vec![0.0, 0.0, inf]);
        b.fuse(0.0, &[("a", 1.0, &estimate(vec![inf, inf, 0.0])), ("b", 1.0, &others)]);
        assert!(uniform(&b), "{:?}", b.posterior);
        // Weights that are no tempering exponent take nothing, not even a veto; evidence
        // that overflows once weighted says nothing.
        for w in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            b.fuse(0.0, &[("a", w, &estimate(vec![0.0, 1.0, inf]))]);
            assert!(uniform(&b), "weight {w}: {:?}", b.posterior);
        }
        b.fuse(0.0, &[("a", 10.0, &estimate(vec![f64::MAX, 0.0, 0.0]))]);
        assert!(uniform(&b), "{:?}", b.posterior);
        assert!(b.check().is_ok());
    }
}
