//! Per-sequence outcomes of an evaluation (`morph eval --outcomes FILE`): what each spec
//! believed about each sequence, beside the truth, so that errors can be looked up one
//! sequence at a time rather than only as totals. Schema in docs/eval.md.

use serde::{Deserialize, Serialize};

use super::metrics::frames_to_confident;
use super::{CONFIDENT, EvalReport};
use crate::error::{Error, Result};

/// Schema name of the outcomes document.
pub const SCHEMA: &str = "morph.eval.outcomes";
/// Version of the outcomes document's layout.
pub const VERSION: u32 = 3;

/// Every sequence's outcome under every spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutcomesDocument {
    /// Always [`SCHEMA`].
    pub schema: String,
    /// Always [`VERSION`] for documents this build writes.
    pub version: u32,
    /// Seed of the corpus evaluated.
    pub corpus_seed: u64,
    /// Spec names, in the order each sequence's `estimates` lists them.
    pub specs: Vec<String>,
    /// One row per sequence, in sequence order.
    pub sequences: Vec<SequenceRow>,
}

/// One sequence: its truth and what each spec made of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceRow {
    /// Sequence id within the corpus.
    pub id: u64,
    /// True number of links.
    pub true_count: u32,
    /// True link lengths, metres, base first.
    pub true_lengths_m: Vec<f64>,
    /// Whether every joint was observable (the corpus's flags).
    pub fully_observable: bool,
    /// Per spec, in the order of the document's `specs`.
    pub estimates: Vec<RowEstimate>,
}

/// One spec's final belief about one sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RowEstimate {
    /// Most probable number of links.
    pub map_count: u32,
    /// Its posterior probability.
    pub map_probability: f64,
    /// Posterior probability of the true count after the last frame (0 for a sequence
    /// without frames).
    pub p_true: f64,
    /// First frame (counting from 1) after which the true count's posterior reached
    /// [`CONFIDENT`]; `null` when it never did.
    pub frames_to_confident: Option<usize>,
    /// Link lengths of the most probable hypothesis, metres; empty when it carries none.
    pub link_lengths_m: Vec<f64>,
    /// Smallest link count the posterior covers.
    pub min_links: u32,
    /// Final posterior over the link count, from `min_links` up: enough to refit how
    /// estimators are weighted or tempered without replaying the corpus.
    pub posterior: Vec<f64>,
    /// Where the MAP count is right: per joint j_0.., the distance of the located joint
    /// from its true centre, metres (`null` where the joint was not located); empty when
    /// the count is wrong or no joint was located.
    pub joint_position_errors_m: Vec<Option<f64>>,
}

impl OutcomesDocument {
    /// The outcomes of `report`, sequence by sequence; an error when a spec's outcomes are
    /// missing or do not cover the same sequences as the first spec's.
    pub fn from_report(report: &EvalReport) -> Result<Self> {
        let per_spec = report
            .order
            .iter()
            .map(|n| {
                report
                    .outcomes
                    .get(n)
                    .ok_or_else(|| outcomes_err(format!("the report holds no outcomes for spec {n:?}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let first = per_spec.first().map_or(&[][..], |o| o.as_slice());
        if let Some((k, o)) = per_spec.iter().enumerate().find(|(_, o)| o.len() != first.len()) {
            return Err(outcomes_err(format!(
                "spec {:?} has {} outcomes, the first spec {}",
                report.order[k],
                o.len(),
                first.len()
            )));
        }
        let sequences = first
            .iter()
            .enumerate()
            .map(|(i, o)| SequenceRow {
                id: o.id,
                true_count: o.true_count,
                true_lengths_m: o.true_lengths.clone(),
                fully_observable: o.fully_observable,
                estimates: per_spec
                    .iter()
                    .map(|outcomes| {
                        let s = &outcomes[i];
                        let (map_count, map_probability) = s.belief.map_count();
                        RowEstimate {
                            map_count,
                            map_probability,
                            p_true: s.p_true.last().copied().unwrap_or(0.0),
                            frames_to_confident: frames_to_confident(&s.p_true, CONFIDENT),
                            link_lengths_m: s.belief.map_hypothesis().links.iter().map(|l| l.length_m).collect(),
                            min_links: s.belief.min_links,
                            posterior: s.belief.posterior.clone(),
                            joint_position_errors_m: if s.joint_errors.is_empty() {
                                Vec::new()
                            } else {
                                (0..s.true_count.saturating_sub(1))
                                    .map(|j| s.joint_errors.iter().find(|e| e.joint == j).map(|e| e.position_m))
                                    .collect()
                            },
                        }
                    })
                    .collect(),
            })
            .collect();
        Ok(Self {
            schema: SCHEMA.into(),
            version: VERSION,
            corpus_seed: report.corpus.seed,
            specs: report.order.clone(),
            sequences,
        })
    }

    /// Pretty JSON, as `morph eval --outcomes` writes it.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self).map_err(|e| outcomes_err(format!("cannot encode: {e}")))
    }

    /// Reads a document back, refusing another schema, another version, or rows whose
    /// estimates do not match the spec list.
    pub fn from_json(text: &str) -> Result<Self> {
        // Schema and version first, on their own: a document of another version has another
        // shape, and should be refused for its version, not for the first field that differs.
        #[derive(Deserialize)]
        struct Header {
            schema: String,
            version: u32,
        }
        let head: Header =
            serde_json::from_str(text).map_err(|e| outcomes_err(format!("not an outcomes document: {e}")))?;
        if head.schema != SCHEMA {
            return Err(outcomes_err(format!(
                "schema is {:?}, expected {SCHEMA:?}",
                head.schema
            )));
        }
        if head.version != VERSION {
            return Err(outcomes_err(format!(
                "version {} is not the supported {VERSION}",
                head.version
            )));
        }
        let doc: Self =
            serde_json::from_str(text).map_err(|e| outcomes_err(format!("not an outcomes document: {e}")))?;
        if let Some(row) = doc.sequences.iter().find(|r| r.estimates.len() != doc.specs.len()) {
            return Err(outcomes_err(format!(
                "sequence {} has {} estimates for {} specs",
                row.id,
                row.estimates.len(),
                doc.specs.len()
            )));
        }
        for row in &doc.sequences {
            for (spec, e) in doc.specs.iter().zip(&row.estimates) {
                let sum: f64 = e.posterior.iter().sum();
                if e.posterior.iter().any(|p| !(0.0..=1.0).contains(p)) || (sum - 1.0).abs() > 1e-6 {
                    return Err(outcomes_err(format!(
                        "sequence {}, spec {spec:?}: posterior {:?} is not a distribution",
                        row.id, e.posterior
                    )));
                }
                // Joint errors: none, or one a joint of the true chain where the count is right.
                let errors = &e.joint_position_errors_m;
                let joints = row.true_count.saturating_sub(1) as usize;
                if !errors.is_empty() && (e.map_count != row.true_count || errors.len() != joints) {
                    return Err(outcomes_err(format!(
                        "sequence {}, spec {spec:?}: {} joint errors for a chain of {} links believed {}",
                        row.id,
                        errors.len(),
                        row.true_count,
                        e.map_count
                    )));
                }
                if let Some(d) = errors.iter().flatten().find(|d| !(d.is_finite() && **d >= 0.0)) {
                    return Err(outcomes_err(format!(
                        "sequence {}, spec {spec:?}: joint error {d} is not a distance",
                        row.id
                    )));
                }
            }
        }
        Ok(doc)
    }
}

fn outcomes_err(reason: String) -> Error {
    Error::Format {
        format: "eval outcomes",
        reason,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc() -> OutcomesDocument {
        OutcomesDocument {
            schema: SCHEMA.into(),
            version: VERSION,
            corpus_seed: 9001,
            specs: vec!["geometric".into()],
            sequences: vec![SequenceRow {
                id: 3,
                true_count: 3,
                true_lengths_m: vec![0.3, 0.25, 0.4],
                fully_observable: true,
                estimates: vec![RowEstimate {
                    map_count: 3,
                    map_probability: 0.875,
                    p_true: 0.875,
                    frames_to_confident: None,
                    link_lengths_m: vec![0.31, 0.24, 0.41],
                    min_links: 2,
                    posterior: vec![0.1, 0.875, 0.025, 0.0, 0.0],
                    joint_position_errors_m: vec![Some(0.012), None],
                }],
            }],
        }
    }

    #[test]
    fn joint_errors_sit_at_their_joints_number_and_only_where_the_count_is_right() {
        use crate::belief::Belief;
        use crate::eval::{CorpusInfo, JointError, SequenceOutcome};
        // Three links, believed three (posterior 0.8 on it), or believed two.
        let outcome = |map: u32, joint_errors: Vec<JointError>| {
            let mut belief = Belief::uniform(0, 2, 4);
            for (i, p) in belief.posterior.iter_mut().enumerate() {
                *p = if 2 + i as u32 == map { 0.8 } else { 0.1 };
            }
            SequenceOutcome {
                id: map as u64,
                true_count: 3,
                true_lengths: vec![0.3; 3],
                fully_observable: true,
                least_motion_rad: None,
                least_visible_share: None,
                p_true: vec![0.8],
                belief,
                joint_errors,
            }
        };
        // j_0 not located, j_1 2 cm off.
        let located = vec![JointError {
            joint: 1,
            position_m: 0.02,
            axis_deg: None,
        }];
        let report = EvalReport {
            corpus: CorpusInfo {
                dir: "corpus".into(),
                sequences: 2,
                seed: 1,
                motion: crate::config::MotionKind::Paper,
                frames: 1,
                config_matches_manifest: true,
            },
            estimators: Default::default(),
            outcomes: [(
                "geometric".to_string(),
                vec![outcome(3, located), outcome(2, Vec::new())],
            )]
            .into(),
            order: vec!["geometric".into()],
        };
        let d = OutcomesDocument::from_report(&report).unwrap();
        let errors: Vec<_> = d
            .sequences
            .iter()
            .map(|r| r.estimates[0].joint_position_errors_m.clone())
            .collect();
        assert_eq!(errors, [vec![None, Some(0.02)], vec![]]);
        assert_eq!(OutcomesDocument::from_json(&d.to_json().unwrap()).unwrap(), d);
    }

    #[test]
    fn round_trips_through_json() {
        let d = doc();
        assert_eq!(OutcomesDocument::from_json(&d.to_json().unwrap()).unwrap(), d);
    }

    #[test]
    fn garbage_another_schema_or_version_and_ragged_rows_are_refused() {
        let err = |text: &str| OutcomesDocument::from_json(text).unwrap_err().to_string();
        assert!(err("{\"schema\": 1").contains("not an outcomes document"));
        let mut d = doc();
        d.schema = "morph.corpus.manifest".into();
        assert!(err(&d.to_json().unwrap()).contains("schema is \"morph.corpus.manifest\""));
        let mut d = doc();
        d.version = 2;
        assert!(err(&d.to_json().unwrap()).contains("version 2 is not the supported 3"));
        let mut d = doc();
        d.sequences[0].estimates[0].posterior[1] = 0.5;
        assert!(err(&d.to_json().unwrap()).contains("sequence 3, spec \"geometric\": posterior"));
        let mut d = doc();
        d.specs.push("pipeline".into());
        assert!(err(&d.to_json().unwrap()).contains("sequence 3 has 1 estimates for 2 specs"));
        let text = doc().to_json().unwrap().replace("\"corpus_seed\"", "\"seed\"");
        assert!(err(&text).contains("unknown field"));
        // A version-2 document (no joint errors) is refused for its version.
        let mut v2: serde_json::Value = serde_json::from_str(&doc().to_json().unwrap()).unwrap();
        v2["version"] = 2.into();
        if let Some(e) = v2["sequences"][0]["estimates"][0].as_object_mut() {
            e.remove("joint_position_errors_m");
        }
        assert!(err(&v2.to_string()).contains("version 2 is not the supported 3"));
        // Joint errors only where the count is right, one a joint, each a distance.
        let mut d = doc();
        d.sequences[0].estimates[0].joint_position_errors_m.push(Some(0.01));
        assert!(err(&d.to_json().unwrap()).contains("3 joint errors for a chain of 3 links believed 3"));
        let mut d = doc();
        d.sequences[0].estimates[0].map_count = 4;
        assert!(err(&d.to_json().unwrap()).contains("2 joint errors for a chain of 3 links believed 4"));
        let mut d = doc();
        d.sequences[0].estimates[0].joint_position_errors_m[0] = Some(-0.01);
        assert!(err(&d.to_json().unwrap()).contains("joint error -0.01 is not a distance"));
    }
}
