//! The `.morphnn` file: a versioned model or training checkpoint.
//!
//! ```text
//! magic    8 bytes  "MORPHNN\0"
//! version  u32 LE   FORMAT_VERSION
//! hlen     u32 LE   length of the header
//! header   hlen     JSON ModelHeader: architecture (kind, layers, hidden, input width,
//!                   count range, feature frame), calibration, training command and seed,
//!                   validation figures, parameter count, checkpoint state
//! weights  4·P      f32 LE, P = header.param_count, layout in `net`
//! adam     8·P      checkpoints only: Adam first then second moments, f32 LE
//! check    8 bytes  FNV-1a 64 of everything before it, LE
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Arch, Calibration};
use crate::error::{Error, Result};

/// First bytes of every model file.
pub const MAGIC: &[u8; 8] = b"MORPHNN\0";
/// Current format version.
pub const FORMAT_VERSION: u32 = 1;
/// Largest header this build reads.
const MAX_HEADER: usize = 1 << 20;

/// How a model was trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingInfo {
    /// The exact command line.
    pub command: String,
    /// Training seed (initial weights, batch order).
    pub seed: u64,
    /// Corpus directory as given.
    pub corpus: String,
    /// Corpus manifest seed.
    pub corpus_seed: u64,
    /// Sequences in the corpus.
    pub corpus_sequences: u64,
    /// Sequences trained on.
    pub train_sequences: usize,
    /// Sequences held out for validation (by sequence id).
    pub val_sequences: usize,
    /// Steps planned.
    pub steps: u64,
    /// Sequences per batch.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
}

/// Validation figures at the last frame of each held-out sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationFigures {
    /// Mean loss over all steps, as trained.
    pub loss: f64,
    /// Fraction of sequences whose link count is predicted exactly.
    pub count_accuracy: f64,
    /// Mean absolute link-count error (links).
    pub count_mae: f64,
    /// Accuracy per true count, min first (absent where no sequence had that count).
    pub count_accuracy_by_count: Vec<Option<f64>>,
    /// Mean absolute per-link length error given the true count, metres.
    pub link_mae_m: Option<f64>,
    /// Mean absolute total-length error, end to end (predicted count's hypothesis), metres.
    pub total_length_mae_m: f64,
    /// Sequences evaluated.
    pub sequences: usize,
}

/// Where an interrupted training run stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointState {
    /// Steps done.
    pub step: u64,
}

/// The header of a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelHeader {
    /// Architecture the weights belong to.
    pub arch: Arch,
    /// Number of f32 weights.
    pub param_count: usize,
    /// σ of counts and lengths from validation residuals.
    pub calibration: Calibration,
    /// How it was trained.
    pub training: TrainingInfo,
    /// Final validation figures (absent in checkpoints).
    pub validation: Option<ValidationFigures>,
    /// Training state (checkpoints only; Adam moments follow the weights).
    pub checkpoint: Option<CheckpointState>,
}

/// A decoded model file.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFile {
    /// The header.
    pub header: ModelHeader,
    /// The weights, flat.
    pub weights: Vec<f32>,
    /// Adam moments `(m, v)` in checkpoints.
    pub adam: Option<(Vec<f32>, Vec<f32>)>,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn push_f32s(out: &mut Vec<u8>, v: &[f32]) {
    out.reserve(4 * v.len());
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

fn read_f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

impl ModelFile {
    /// Encodes the file.
    pub fn encode(&self) -> Vec<u8> {
        // Serializing plain structs of numbers and strings cannot fail.
        let header = serde_json::to_vec(&self.header).unwrap_or_else(|e| panic!("model header encoding: {e}"));
        let mut out = Vec::with_capacity(16 + header.len() + 12 * self.weights.len() + 8);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        out.extend_from_slice(&header);
        push_f32s(&mut out, &self.weights);
        if let Some((m, v)) = &self.adam {
            push_f32s(&mut out, m);
            push_f32s(&mut out, v);
        }
        let check = fnv1a(&out);
        out.extend_from_slice(&check.to_le_bytes());
        out
    }

    /// Decodes and checks a file; the error names what is wrong.
    pub fn decode(bytes: &[u8]) -> std::result::Result<Self, String> {
        if bytes.len() < 16 {
            if MAGIC.starts_with(&bytes[..bytes.len().min(8)]) && !bytes.is_empty() {
                return Err(format!(
                    "truncated: {} bytes, shorter than the 16-byte preamble",
                    bytes.len()
                ));
            }
            return Err(format!(
                "not a morph model file ({} bytes, no MORPHNN magic)",
                bytes.len()
            ));
        }
        if &bytes[..8] != MAGIC {
            return Err("not a morph model file (bad magic, expected MORPHNN)".into());
        }
        let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if version != FORMAT_VERSION {
            return Err(format!(
                "format version {version}, this build reads version {FORMAT_VERSION}"
            ));
        }
        let hlen = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
        if hlen > MAX_HEADER {
            return Err(format!("header length {hlen} exceeds {MAX_HEADER} bytes"));
        }
        if bytes.len() < 16 + hlen {
            return Err(format!(
                "truncated: header needs {hlen} bytes, {} remain",
                bytes.len() - 16
            ));
        }
        let header: ModelHeader =
            serde_json::from_slice(&bytes[16..16 + hlen]).map_err(|e| format!("unreadable header: {e}"))?;
        header.arch.validate().map_err(|e| format!("architecture: {e}"))?;
        header
            .calibration
            .validate(&header.arch)
            .map_err(|e| format!("calibration: {e}"))?;
        let expected = header.arch.param_count();
        if header.param_count != expected {
            return Err(format!(
                "architecture mismatch: header promises {} weights, a {} model of {} layers × {} hidden has {expected}",
                header.param_count,
                header.arch.kind.name(),
                header.arch.layers,
                header.arch.hidden
            ));
        }
        let p = header.param_count;
        let arrays = if header.checkpoint.is_some() { 3 } else { 1 };
        let payload = 4 * p * arrays;
        let body = &bytes[16 + hlen..];
        if body.len() < payload + 8 {
            return Err(format!(
                "truncated: expected {} bytes of weights{} and checksum, found {}",
                payload,
                if arrays == 3 { " and Adam moments" } else { "" },
                body.len()
            ));
        }
        if body.len() > payload + 8 {
            return Err(format!(
                "{} trailing bytes after the checksum",
                body.len() - payload - 8
            ));
        }
        let end = bytes.len() - 8;
        let stored = u64::from_le_bytes(bytes[end..].try_into().map_err(|_| "checksum unreadable".to_string())?);
        if fnv1a(&bytes[..end]) != stored {
            return Err("checksum mismatch: the file is corrupt".into());
        }
        let weights = read_f32s(&body[..4 * p]);
        if weights.iter().any(|w| !w.is_finite()) {
            return Err("non-finite weights".into());
        }
        let adam = (arrays == 3).then(|| (read_f32s(&body[4 * p..8 * p]), read_f32s(&body[8 * p..12 * p])));
        // A resumed run would turn a bad moment into NaN weights at its first step.
        if let Some((m, v)) = &adam {
            if m.iter().any(|x| !x.is_finite()) {
                return Err("non-finite Adam first moments".into());
            }
            if v.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                return Err("Adam second moments negative or non-finite".into());
            }
        }
        Ok(ModelFile { header, weights, adam })
    }

    /// Reads and checks the file at `path`.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::decode(&bytes).map_err(|reason| model_error(path, reason))
    }

    /// Reads a file and checks it holds a model of architecture `arch`.
    pub fn read_expecting(path: &Path, arch: &Arch) -> Result<Self> {
        let f = Self::read(path)?;
        f.check_arch(arch).map_err(|reason| model_error(path, reason))?;
        Ok(f)
    }

    /// Checks the file's architecture equals `arch`; the message names the first difference.
    pub fn check_arch(&self, arch: &Arch) -> std::result::Result<(), String> {
        let a = &self.header.arch;
        let diff = |what: &str, have: String, want: String| {
            Err(format!("architecture mismatch: {what} is {have}, expected {want}"))
        };
        if a.kind != arch.kind {
            return diff("model kind", a.kind.name().into(), arch.kind.name().into());
        }
        if a.layers != arch.layers {
            return diff("layers", a.layers.to_string(), arch.layers.to_string());
        }
        if a.hidden != arch.hidden {
            return diff("hidden", a.hidden.to_string(), arch.hidden.to_string());
        }
        if a.input != arch.input {
            return diff("input width", a.input.to_string(), arch.input.to_string());
        }
        if a != arch {
            return diff("architecture", format!("{a:?}"), format!("{arch:?}"));
        }
        Ok(())
    }

    /// Writes the file atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        crate::store::write_atomic(path, &self.encode())
    }
}

/// The library error for a bad model file.
pub fn model_error(path: &Path, reason: String) -> Error {
    Error::Model {
        path: PathBuf::from(path),
        reason,
    }
}
