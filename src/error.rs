//! The library's error type: every failure names what is wrong and where.

use std::path::PathBuf;

/// Result alias used throughout the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in morph's library code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is missing, out of range or inconsistent.
    #[error("invalid configuration: {0}")]
    Config(String),

    /// A chain description is not a valid kinematic chain.
    #[error("invalid chain: {0}")]
    Chain(String),

    /// A chains file could not be read or parsed.
    #[error("chains file {path}: {reason}")]
    ChainsFile {
        /// The file that was read.
        path: PathBuf,
        /// What was wrong with it.
        reason: String,
    },

    /// A corpus shard could not be decoded or fails its own consistency checks.
    #[error("corrupt shard {path}: {reason}")]
    CorruptShard {
        /// The shard file.
        path: PathBuf,
        /// What was wrong with it.
        reason: String,
    },

    /// A corpus directory is unusable for the requested operation.
    #[error("corpus {path}: {reason}")]
    Corpus {
        /// The corpus directory.
        path: PathBuf,
        /// What was wrong with it.
        reason: String,
    },

    /// A file or message in a sensor format (PCD, PLY, PointCloud2, MCAP) is malformed.
    #[error("{format}: {reason}")]
    Format {
        /// The format, e.g. "PCD" or "sensor_msgs/PointCloud2".
        format: &'static str,
        /// What is wrong, naming the field or header line.
        reason: String,
    },

    /// A network operation (opening a Zenoh session, subscribing, publishing) failed; the
    /// message names the endpoint or key expression.
    #[error("network: {0}")]
    Network(String),

    /// A point cloud is unusable (empty, all invalid, wrong shape).
    #[error("invalid point cloud: {0}")]
    Cloud(String),

    /// An external baseline (e.g. the Open3D script) could not be run or gave no figures.
    #[error("baseline: {0}")]
    Baseline(String),

    /// Replaying a recorded sequence did not reproduce it.
    #[error("sequence {sequence} frame {frame}: {reason}")]
    Replay {
        /// Sequence id.
        sequence: u64,
        /// Frame number.
        frame: usize,
        /// What differed.
        reason: String,
    },

    /// A plot could not be drawn.
    #[error("plot {path}: {reason}")]
    Plot {
        /// The file being drawn.
        path: PathBuf,
        /// What failed.
        reason: String,
    },

    /// A learned-model file or checkpoint is unusable: wrong magic, version or architecture,
    /// truncated, or inconsistent; the reason names which.
    #[error("model file {path}: {reason}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What was wrong with it.
        reason: String,
    },

    /// Training could not start or continue (empty corpus, bad options, diverged loss).
    #[error("training: {0}")]
    Training(String),

    /// An I/O operation on a named file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
