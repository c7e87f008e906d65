//! morph: robots learning each other's bodies by watching.
//!
//! Data flows one way, and the modules follow it:
//!
//! ```text
//! chain (the body model, shared)
//! sim ──> sensor ──> perception ──> estimation ──> belief ──> (network ──> planner)
//!  │                     │
//!  └──────> corpus <─────┘   recorded sequences for training and evaluation
//! ```
//!
//! - [`chain`]: kinematic chains, forward kinematics, random draws.
//! - [`sim`]: motion, scenes and depth rendering of a moving chain.
//! - [`sensor`]: the camera and noise model, and the point clouds it yields.
//! - [`perception`]: from clouds to skeletons.
//! - [`estimation`]: from observed arm frames to chain hypotheses.
//! - [`belief`]: the fused, calibrated posterior over an arm's chain (CBOR on the wire).
//! - [`eval`]: replaying a held-out corpus through estimators and scoring them.
//! - [`corpus`]: the versioned on-disk corpus (CBOR shards) and its generator.
//! - [`stats`], [`spatial`]: order statistics and neighbourhood queries used along the flow.
//!
//! SI units (metres, radians) throughout; the paper's 0.1 mm units appear only in reports.

pub mod baseline;
pub mod belief;
pub mod bench;
pub mod chain;
pub mod config;
pub mod corpus;
pub mod error;
pub mod estimation;
pub mod eval;
pub mod observe;
pub mod perception;
pub mod rng;
pub mod sensor;
pub mod sim;
pub mod spatial;
pub mod stats;
pub mod store;

pub use error::{Error, Result};
