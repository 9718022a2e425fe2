//! One immutable model version of a named environment, and the state the API shows of it.

use super::Runtime;
use crate::store::{now_ms, SampleLedger, SampleOrigin, StoredVersion};
use clearance_api::state::{EnvironmentState, EnvironmentStatus, FieldState};
use clearance_core::model::Model;
use std::sync::Arc;

/// One model version of a named environment. Immutable.
#[derive(Debug)]
pub struct Environment {
    /// The name.
    pub name: String,
    /// Validated spec: arm, scene, oracle.
    pub runtime: Arc<Runtime>,
    /// The model of this version.
    pub model: Arc<Model>,
    /// Where each of the model's samples came from, oldest first.
    pub ledger: Arc<SampleLedger>,
    /// Starts at 1, +1 with every change of the model.
    pub model_version: u64,
    /// Creation time, unix ms.
    pub created_at_ms: i64,
    /// Time of this version, unix ms.
    pub updated_at_ms: i64,
}

impl Environment {
    /// A new environment built from a spec (a `PUT`): the next version of `previous` (keeping
    /// its creation time), or version 1.
    pub(super) fn replacing(
        name: String,
        runtime: Runtime,
        model: Model,
        ledger: SampleLedger,
        previous: Option<&Environment>,
    ) -> Self {
        let now = now_ms();
        Environment {
            name,
            model_version: previous.map_or(1, |p| p.model_version + 1),
            created_at_ms: previous.map_or(now, |p| p.created_at_ms),
            updated_at_ms: now,
            runtime: Arc::new(runtime),
            model: Arc::new(model),
            ledger: Arc::new(ledger),
        }
    }

    /// Makes a replacement refused as stale the next version of what the store holds
    /// (`found`; `None`: nothing stored, so version 1 created now).
    pub(super) fn rebase(&mut self, found: Option<&StoredVersion>) {
        self.model_version = found.map_or(1, |f| f.model_version + 1);
        self.created_at_ms = found.map_or(self.updated_at_ms, |f| f.created_at_ms);
    }

    /// The state shown by the API.
    pub fn state(&self) -> EnvironmentState {
        let (kernel, hyperparameters, field, calibrated) = match &*self.model {
            Model::Gp(gp) => (
                Some(gp.kernel_kind()),
                Some(gp.hyperparameters()),
                None,
                !gp.calibration().is_identity(),
            ),
            Model::Field(f) => {
                let params = f.params();
                let state = FieldState {
                    resolution: params.resolution,
                    smoothing: params.smoothing,
                    smoothing_source: params.smoothing_source,
                    calibration_residuals: f.calibration_len(),
                    points_per_configuration: f.points_per_configuration(),
                };
                (None, None, Some(state), f.calibration_len() > 0)
            }
        };
        EnvironmentState {
            name: self.name.clone(),
            status: self.status(),
            dof: self.runtime.robot.dof(),
            joints: self
                .runtime
                .robot
                .as_spatial()
                .map(|r| r.joint_names().to_vec()),
            joint_limits: self
                .runtime
                .robot
                .joint_limits()
                .iter()
                .map(|&(lo, hi)| [lo, hi])
                .collect(),
            urdf: self.runtime.robot.as_spatial().map(|r| urdf_state(r)),
            model_version: self.model_version,
            samples: self.model.len(),
            samples_from_queries: self.ledger.count(SampleOrigin::Query),
            kind: self.model.kind(),
            kernel,
            hyperparameters,
            field,
            oracle: self.runtime.oracle_kind.as_str().to_string(),
            max_samples: self.runtime.max_samples,
            calibrated,
            created_at: rfc3339(self.created_at_ms),
            updated_at: rfc3339(self.updated_at_ms),
            spec: (*self.runtime.spec_json).clone(),
            training: None,
        }
    }

    /// Whether it answers queries: a served version always does.
    pub fn status(&self) -> EnvironmentStatus {
        EnvironmentStatus::Ready
    }
}

/// What the state says of a robot read from URDF.
fn urdf_state(robot: &clearance_core::robot::SpatialRobot) -> clearance_api::state::UrdfState {
    clearance_api::state::UrdfState {
        name: robot.name().to_string(),
        links: robot.links().len(),
        collision_shapes: robot.shapes().len(),
        self_collision_pairs: robot.self_pairs().len(),
        meshes: robot
            .meshes()
            .iter()
            .map(|m| clearance_api::state::MeshState {
                filename: m.filename.clone(),
                link: m.link.clone(),
                used_as: "convex_hull".into(),
                vertices: m.vertices,
                hull_vertices: m.hull_vertices,
            })
            .collect(),
    }
}

/// Unix milliseconds as RFC 3339 in UTC with millisecond precision (times outside jiff's range,
/// which no clock gives, print as the epoch).
pub fn rfc3339(ms: i64) -> String {
    jiff::Timestamp::from_millisecond(ms)
        .unwrap_or(jiff::Timestamp::UNIX_EPOCH)
        .strftime("%Y-%m-%dT%H:%M:%S%.3fZ")
        .to_string()
}
