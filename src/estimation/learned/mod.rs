//! Learned estimators: the seed paper's LSTM models (sections IV–V), trained with burn on the
//! CPU and run frame by frame in plain f32 arithmetic.
//!
//! - [`features`]: the paper's per-frame input, skeleton centroids padded to 32 slots × 3.
//! - [`net`]: the fused LSTM (one input projection matmul for all time steps, one fused
//!   gate matmul per step) over a flat parameter vector, and burn's stock `nn::Lstm` for
//!   the speed comparison.
//! - [`bptt`]: the fused LSTM's backward through time written by hand (what training runs;
//!   burn's autodiff is left the head and the loss).
//! - [`format`]: the versioned `.morphnn` model and checkpoint file.
//! - [`train`]: the seeded, resumable training loop (own Adam, atomic checkpoints).
//! - [`infer`]: [`LearnedEstimator`], the streaming [`crate::estimation::Estimator`].
//! - [`bench`]: one training step of stock vs fused LSTM, through autodiff and by hand.
//!
//! Two models, as in the paper: `holistic` (one network, output `[n, l_0..l_5]`, L2 loss) and
//! `pipeline` (a link-count classifier over 2..6 links, then one length regressor per count
//! trained only on sequences of that count). Lengths are metres throughout.
#![cfg(feature = "learned")]

mod activation;
pub mod bench;
pub mod bptt;
pub mod features;
pub mod format;
pub mod infer;
pub mod net;
pub mod train;

use serde::{Deserialize, Serialize};

pub use format::{ModelFile, ModelHeader};
pub use infer::LearnedEstimator;
pub use train::{TrainOptions, TrainReport, train};

/// Smallest link count the models know (the paper's range 2..6).
pub const MIN_LINKS: u32 = 2;
/// Largest link count the models know.
pub const MAX_LINKS: u32 = 6;
/// Number of link counts (classes of the pipeline classifier).
pub const COUNTS: usize = (MAX_LINKS - MIN_LINKS + 1) as usize;

/// Which of the paper's two models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[derive(clap::ValueEnum)]
pub enum ModelKind {
    /// One network, output `[n, l_0..l_5]`, L2 loss.
    Holistic,
    /// Link-count classifier plus one length regressor per count.
    Pipeline,
}

impl ModelKind {
    /// The estimator name ("holistic" or "pipeline").
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Holistic => "holistic",
            ModelKind::Pipeline => "pipeline",
        }
    }
}

/// Shape of one LSTM network: stacked fused LSTM layers, then a linear head on ReLU(h).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetShape {
    /// Input width per frame.
    pub input: usize,
    /// Hidden width of every layer.
    pub hidden: usize,
    /// Number of stacked LSTM layers.
    pub layers: usize,
    /// Output width of the head.
    pub outputs: usize,
}

impl NetShape {
    /// Number of f32 parameters.
    pub fn param_count(&self) -> usize {
        self.blocks().last().map_or(0, |r| r.end)
    }

    /// Where each tensor sits in the flat parameter vector, in order: per layer `w_ih`,
    /// `w_hh`, `b`, then `w_out`, `b_out` (see [`net`]).
    pub fn blocks(&self) -> Vec<std::ops::Range<usize>> {
        let g = 4 * self.hidden;
        let mut sizes = Vec::with_capacity(3 * self.layers + 2);
        for l in 0..self.layers {
            let d = if l == 0 { self.input } else { self.hidden };
            sizes.extend([d * g, self.hidden * g, g]);
        }
        sizes.extend([self.hidden * self.outputs, self.outputs]);
        let mut at = 0;
        sizes
            .into_iter()
            .map(|n| {
                at += n;
                at - n..at
            })
            .collect()
    }
}

/// The architecture of a model: what the file header promises and the weights must match.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arch {
    /// Holistic or pipeline.
    pub kind: ModelKind,
    /// Input width per frame (32 slots × 3 = 96).
    pub input: usize,
    /// LSTM layers of every network (the paper: 3).
    pub layers: usize,
    /// Hidden width of the holistic network or the pipeline's classifier (the paper: 140).
    pub hidden: usize,
    /// Hidden width of each pipeline length regressor (unused by holistic).
    pub regressor_hidden: usize,
    /// Smallest link count.
    pub min_links: u32,
    /// Largest link count.
    pub max_links: u32,
    /// How skeleton points are expressed before they enter the network.
    pub features: features::FeatureFrame,
}

impl Arch {
    /// The paper's architecture (3 × 140) for `kind`; pipeline regressors are 3 × 64 so the
    /// file stays under 5 MB.
    pub fn paper(kind: ModelKind) -> Self {
        Arch {
            kind,
            input: features::INPUT_WIDTH,
            layers: 3,
            hidden: 140,
            regressor_hidden: 64,
            min_links: MIN_LINKS,
            max_links: MAX_LINKS,
            features: features::FeatureFrame::Camera,
        }
    }

    /// Number of link counts.
    pub fn counts(&self) -> usize {
        (self.max_links - self.min_links + 1) as usize
    }

    /// The networks, in parameter order: holistic `[net]`; pipeline `[classifier, reg_min..reg_max]`.
    pub fn nets(&self) -> Vec<NetShape> {
        match self.kind {
            ModelKind::Holistic => vec![NetShape {
                input: self.input,
                hidden: self.hidden,
                layers: self.layers,
                outputs: 1 + self.max_links as usize,
            }],
            ModelKind::Pipeline => {
                let mut v = vec![NetShape {
                    input: self.input,
                    hidden: self.hidden,
                    layers: self.layers,
                    outputs: self.counts(),
                }];
                for c in self.min_links..=self.max_links {
                    v.push(NetShape {
                        input: self.input,
                        hidden: self.regressor_hidden,
                        layers: self.layers,
                        outputs: c as usize,
                    });
                }
                v
            }
        }
    }

    /// Total f32 parameters over all networks.
    pub fn param_count(&self) -> usize {
        self.nets().iter().map(NetShape::param_count).sum()
    }

    /// Checks the numbers are usable; the message names the field.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.input == 0 || self.input > 4096 {
            return Err(format!("input width {} out of range 1..=4096", self.input));
        }
        if self.layers == 0 || self.layers > 16 {
            return Err(format!("layers {} out of range 1..=16", self.layers));
        }
        if self.hidden == 0 || self.hidden > 4096 {
            return Err(format!("hidden {} out of range 1..=4096", self.hidden));
        }
        if self.kind == ModelKind::Pipeline && (self.regressor_hidden == 0 || self.regressor_hidden > 4096) {
            return Err(format!(
                "regressor hidden {} out of range 1..=4096",
                self.regressor_hidden
            ));
        }
        if self.min_links < 1 || self.max_links < self.min_links || self.max_links > 64 {
            return Err(format!(
                "link count range {}..{} unusable",
                self.min_links, self.max_links
            ));
        }
        Ok(())
    }
}

/// Calibration from validation residuals at the last frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Holistic: RMS residual of the `n` output (links); pipeline: unused (1.0).
    pub count_sigma: f64,
    /// Per link count (min first), per link: RMS length residual, metres.
    pub link_sigma_m: Vec<Vec<f64>>,
}

impl Calibration {
    /// A neutral calibration (σ_n = 1 link, 0.1 m per link) for untrained or uncalibrated models.
    pub fn neutral(arch: &Arch) -> Self {
        Calibration {
            count_sigma: 1.0,
            link_sigma_m: (arch.min_links..=arch.max_links)
                .map(|c| vec![0.1; c as usize])
                .collect(),
        }
    }

    /// Checks the shape against `arch` (one row a count, one σ a link) and that every σ is
    /// finite and positive: a σ of 0 would read as certainty.
    pub fn validate(&self, arch: &Arch) -> Result<(), String> {
        if !(self.count_sigma.is_finite() && self.count_sigma > 0.0) {
            return Err(format!("count_sigma {} is not a positive number", self.count_sigma));
        }
        let counts = arch.min_links..=arch.max_links;
        if self.link_sigma_m.len() != counts.clone().count() {
            return Err(format!(
                "link_sigma_m has {} rows for link counts {}..={}",
                self.link_sigma_m.len(),
                arch.min_links,
                arch.max_links
            ));
        }
        for (c, row) in counts.zip(&self.link_sigma_m) {
            if row.len() != c as usize {
                return Err(format!("link_sigma_m for {c} links has {} entries", row.len()));
            }
            if let Some(s) = row.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
                return Err(format!("link_sigma_m for {c} links holds {s}, not a positive number"));
            }
        }
        Ok(())
    }
}
