//! An environment's state, as `GET /v1/environments/{name}` and every write answer it.

use clearance_core::gp::Hyperparameters;
use clearance_core::kernel::KernelKind;
use clearance_core::model::ModelKind;
use serde::{Deserialize, Serialize};

/// The state of an environment.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EnvironmentState {
    /// The name.
    pub name: String,
    /// Number of joints.
    pub dof: usize,
    /// Current model version (starts at 1, +1 with every change of the model).
    pub model_version: u64,
    /// Training-set size.
    pub samples: usize,
    /// The model family (`gp`).
    pub kind: ModelKind,
    /// Kernel name.
    pub kernel: KernelKind,
    /// The four hyperparameters in use.
    pub hyperparameters: Hyperparameters,
    /// `simulated` or `http`.
    pub oracle: String,
    /// Training-set cap.
    pub max_samples: usize,
    /// Whether the model's standard deviation is calibrated (>= 10 samples).
    pub calibrated: bool,
    /// Creation time (RFC 3339, UTC).
    pub created_at: String,
    /// Time of the current model version (RFC 3339, UTC).
    pub updated_at: String,
    /// The spec as given.
    pub spec: serde_json::Value,
}

/// `GET /v1/environments`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EnvironmentList {
    /// Every environment's state, by name.
    pub environments: Vec<EnvironmentState>,
}
