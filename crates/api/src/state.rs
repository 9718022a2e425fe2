//! An environment's state, as `GET /v1/environments/{name}` and every write answer it.

use clearance_core::field::SmoothingSource;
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
    /// Names of the joints, in configuration order (robots given by URDF; API v1.2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<Vec<String>>,
    /// `[low, high]` per joint, as in use (API v1.2).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub joint_limits: Vec<[f64; 2]>,
    /// How a robot given by URDF was read: its collision shapes, the link pairs checked for
    /// self-collision and every mesh (API v1.2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub urdf: Option<UrdfState>,
    /// Current model version (starts at 1, +1 with every change of the model).
    pub model_version: u64,
    /// Training-set size.
    pub samples: usize,
    /// How many of `samples` are readings learned from queries (`model.learn_from_oracle`).
    #[serde(default)]
    pub samples_from_queries: usize,
    /// The model family (`gp` or `field`).
    pub kind: ModelKind,
    /// GP: the kernel name (absent for a field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kernel: Option<KernelKind>,
    /// GP: the four hyperparameters in use (absent for a field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hyperparameters: Option<Hyperparameters>,
    /// Field: the settings in use (absent for a GP).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<FieldState>,
    /// `simulated` or `http`.
    pub oracle: String,
    /// Training-set cap.
    pub max_samples: usize,
    /// GP: whether the model's standard deviation is calibrated (>= 10 samples). Field:
    /// whether it holds calibration residuals (a lower bound exists at some confidence; see
    /// [`FieldState::calibration_residuals`]).
    pub calibrated: bool,
    /// Creation time (RFC 3339, UTC).
    pub created_at: String,
    /// Time of the current model version (RFC 3339, UTC).
    pub updated_at: String,
    /// The spec as given.
    pub spec: serde_json::Value,
    /// A replacement accepted with `Prefer: respond-async`: while it trains (`status`
    /// `training`) or after it failed (`failed`), the version above still serves. Absent
    /// otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<TrainingProgress>,
}

/// What the service made of a robot's URDF.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct UrdfState {
    /// The `<robot name>`.
    pub name: String,
    /// Links of the tree.
    pub links: usize,
    /// Collision shapes over all links.
    pub collision_shapes: usize,
    /// Link pairs checked for self-collision (all pairs but adjacent ones, those that never
    /// move relative to each other and `allowed_collisions`).
    pub self_collision_pairs: usize,
    /// Every mesh, and how it was used.
    pub meshes: Vec<MeshState>,
}

/// One mesh of a URDF and how it was used.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MeshState {
    /// The filename exactly as the URDF writes it.
    pub filename: String,
    /// The link whose collision element names it.
    pub link: String,
    /// How it was used: `convex_hull` (the distance is to the hull of its vertices).
    pub used_as: String,
    /// Distinct vertices of its faces.
    pub vertices: usize,
    /// Vertices of the hull.
    pub hull_vertices: usize,
}

/// An asynchronous training's progress.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainingProgress {
    /// When the `PUT` was accepted (RFC 3339, UTC).
    pub accepted_at: String,
    /// It waits for one of the server's training slots (`--max-trainings`): accepted and
    /// stored, not computing yet. Absent (false) once it computes.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub queued: bool,
    /// Why it failed (`failed` only): the error the synchronous `PUT` would have answered.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<crate::error::ErrorDetail>,
}

/// An environment known only by its asynchronous training: no version serves yet. The
/// answer of a `PUT` with `Prefer: respond-async` (202), and of `GET` until the training
/// commits (then the [`EnvironmentState`], `ready`) or fails (`failed`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainingState {
    /// The name.
    pub name: String,
    /// [`EnvironmentStatus::Training`] or [`EnvironmentStatus::Failed`].
    pub status: EnvironmentStatus,
    /// Since when, and why it failed.
    pub training: TrainingProgress,
    /// The spec as given.
    pub spec: serde_json::Value,
}

/// The settings a field model is served with, as resolved by its fit.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FieldState {
    /// Grid spacing of the workspace field, in the arm's length unit.
    pub resolution: f64,
    /// The thin-plate penalty weight in use.
    pub smoothing: f64,
    /// Where `smoothing` came from: `given` (the spec), `cross_validated`, or `default` (too
    /// few samples to cross-validate: the smoothest candidate).
    pub smoothing_source: SmoothingSource,
    /// Out-of-fold residuals behind the conformal lower bound. A bound at confidence `P`
    /// needs at least the smallest `n` with `ceil((n + 1) P) <= n` (19 at 0.95, 99 at 0.99);
    /// a query asking more gets a 422.
    pub calibration_residuals: usize,
    /// Points on the links' boundaries at which the field is evaluated per configuration.
    pub points_per_configuration: usize,
}

/// The lifecycle state of an environment.
///
/// A synchronous `PUT` answers once the first model serves (`ready`); an asynchronous one
/// (`Prefer: respond-async`) shows `training`, then `ready` or `failed`. The set may grow, so
/// a client should treat any value it does not know as "not ready".
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Hash, Default)]
#[serde(rename_all = "snake_case")]
pub enum EnvironmentStatus {
    /// A model serves queries.
    #[default]
    Ready,
    /// Stored, but its stored state could not be loaded at start: not served (every request
    /// to it answers 409 `environment_quarantined`) until it is replaced or deleted. Listed
    /// in [`EnvironmentList::quarantined`].
    Quarantined,
    /// An asynchronous `PUT` is training: no version serves yet ([`TrainingState`]), or a
    /// replacement trains while the current version serves ([`EnvironmentState::training`]).
    Training,
    /// An asynchronous `PUT` failed (nothing was stored); shown until the next `PUT` or
    /// `DELETE` of the name.
    Failed,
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
            EnvironmentStatus::Quarantined => "quarantined",
            EnvironmentStatus::Training => "training",
            EnvironmentStatus::Failed => "failed",
        }
    }
}

/// `GET /v1/environments`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EnvironmentList {
    /// Every served environment's state, by name.
    pub environments: Vec<EnvironmentState>,
    /// Environments stored but quarantined (their stored state could not be loaded), by
    /// name; absent when there are none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub quarantined: Vec<QuarantinedEnvironment>,
    /// Environments with no served version whose asynchronous training runs or failed, by
    /// name; absent when there are none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub training: Vec<TrainingState>,
}

/// A stored environment that is not served: why, and what to do about it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct QuarantinedEnvironment {
    /// The name.
    pub name: String,
    /// Always [`EnvironmentStatus::Quarantined`].
    pub status: EnvironmentStatus,
    /// Why its stored state could not be loaded. `PUT` replaces it, `DELETE` removes it.
    pub reason: String,
}
