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
    /// Whether the environment answers queries (`ready`); see [`EnvironmentStatus`]. Absent
    /// in the answers of servers before it existed, which served only ready environments.
    #[serde(default)]
    pub status: EnvironmentStatus,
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

/// The lifecycle state of an environment.
///
/// Today every environment the server lists is `ready`: a `PUT` answers only once the first
/// model serves. The set is meant to grow (an asynchronous `PUT` will show `training` and
/// `failed`), so a client should treat any value it does not know as "not ready".
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Hash, Default)]
#[serde(rename_all = "snake_case")]
pub enum EnvironmentStatus {
    /// A model serves queries.
    #[default]
    Ready,
}

impl EnvironmentStatus {
    /// Whether queries are answered.
    pub fn is_ready(self) -> bool {
        matches!(self, EnvironmentStatus::Ready)
    }

    /// The name on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            EnvironmentStatus::Ready => "ready",
        }
    }
}

/// `GET /v1/environments`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EnvironmentList {
    /// Every environment's state, by name.
    pub environments: Vec<EnvironmentState>,
}
