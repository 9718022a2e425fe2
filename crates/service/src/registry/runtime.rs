//! What an environment is served with: its spec (the wire type of
//! [`clearance_api::spec`]), validated, with the sensor built from it.
//!
//! [`Runtime::from_text`] parses and validates the text a client sent with
//! `PUT /v1/environments/{name}` and builds the oracle: the built-in simulated sensor or a
//! remote one over HTTP.

use super::RegistryError;
use crate::sensor::{OracleAllowlist, RemoteOracle};
use clearance_api::spec::{EnvironmentSpec, OracleSpec, SpecError, TrainingSpec};
use clearance_core::field::FieldSettings;
use clearance_core::geometry::Scene;
use clearance_core::gp::Hyperparameters;
use clearance_core::kernel::KernelKind;
use clearance_core::model::ModelKind;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::robot::Arm;
use std::sync::Arc;
use std::time::Duration;

/// Which kind of oracle an environment has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OracleKind {
    /// [`SimulatedOracle`].
    Simulated,
    /// [`RemoteOracle`].
    Http,
}

impl OracleKind {
    /// The name used in the API and in metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            OracleKind::Simulated => "simulated",
            OracleKind::Http => "http",
        }
    }
}

/// What an environment is served with, validated; shared by all its model versions.
pub struct Runtime {
    /// The spec text exactly as the client sent it (what the store keeps).
    pub spec_text: Arc<str>,
    /// The spec JSON as given.
    pub spec_json: Arc<serde_json::Value>,
    /// The arm.
    pub arm: Arc<Arm>,
    /// Arm and obstacles.
    pub scene: Arc<Scene>,
    /// The sensor (its noise sequence continues across model versions).
    pub oracle: Arc<dyn Oracle>,
    /// Which sensor.
    pub oracle_kind: OracleKind,
    /// The model family of every model of this environment.
    pub kind: ModelKind,
    /// GP: the kernel of every model.
    pub kernel: KernelKind,
    /// GP: the hyperparameters from the spec (`None`: fitted).
    pub hyperparameters: Option<Hyperparameters>,
    /// Field: the settings every fit starts from (resolution and smoothing from the spec).
    pub field_settings: FieldSettings,
    /// Training-set cap.
    pub max_samples: usize,
    /// The initial training set.
    pub training: TrainingSpec,
    /// Readings taken by hybrid and oracle queries become training samples.
    pub learn_from_oracle: bool,
    /// At most one append of learned readings per this long.
    pub learn_interval: Duration,
    /// Unique to this runtime within the process (a replaced environment gets a new one):
    /// what tells readings taken under an older spec apart.
    pub generation: u64,
}

/// The next [`Runtime::generation`].
static GENERATIONS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

impl std::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runtime")
            .field("dof", &self.arm.dof())
            .field("obstacles", &self.scene.obstacles().len())
            .field("oracle_kind", &self.oracle_kind)
            .field("kind", &self.kind)
            .field("kernel", &self.kernel)
            .field("max_samples", &self.max_samples)
            .finish()
    }
}

impl Runtime {
    /// The noise of one oracle reading, when known.
    pub fn noise_std(&self) -> Option<f64> {
        self.oracle.noise_std()
    }

    /// Field: boundary points per configuration of a fit (what its memory grows with); 0 for
    /// a GP or settings a fit would refuse.
    pub fn field_points(&self) -> usize {
        match self.kind {
            ModelKind::Gp => 0,
            ModelKind::Field => self
                .field_settings
                .points_per_configuration(&self.arm)
                .unwrap_or(0),
        }
    }

    /// Hyperparameters for a model without a search: those of the spec or the defaults for
    /// the kernel, the arm and the sensor noise.
    pub fn default_hyperparameters(&self) -> Hyperparameters {
        self.hyperparameters.unwrap_or_else(|| {
            Hyperparameters::default_for(self.kernel, &self.arm, self.noise_std().unwrap_or(0.0))
        })
    }
}

impl Runtime {
    /// Parses and validates the spec text a client sent, and builds its sensor.
    pub fn from_text(text: &str, allow: &Arc<OracleAllowlist>) -> Result<Runtime, RegistryError> {
        let (spec, value) = EnvironmentSpec::parse_text(text)?;
        Self::build(&spec, Arc::new(value), Arc::from(text), allow)
    }

    /// Parses and validates the spec JSON a client sent, and builds its sensor; a remote
    /// sensor must be on `allow` (a stored spec, read back by [`Runtime::from_text`], is
    /// checked at each sensor call instead, so it still loads after the list changes).
    pub fn from_value(
        value: serde_json::Value,
        allow: &Arc<OracleAllowlist>,
    ) -> Result<Runtime, RegistryError> {
        Self::from_value_admitted(value, allow, |_| Ok(()))
    }

    /// [`Runtime::from_value`], with `admit` deciding on the parsed spec before anything is
    /// built from it (the cost admission of a `PUT`).
    pub fn from_value_admitted(
        value: serde_json::Value,
        allow: &Arc<OracleAllowlist>,
        admit: impl FnOnce(&EnvironmentSpec) -> Result<(), RegistryError>,
    ) -> Result<Runtime, RegistryError> {
        let spec = EnvironmentSpec::parse(&value)?;
        admit(&spec)?;
        if let OracleSpec::Http { url, .. } = &spec.oracle {
            allow
                .check(url)
                .map_err(|m| RegistryError::Spec(SpecError::Value(m)))?;
        }
        let text = value.to_string();
        Self::build(&spec, Arc::new(value), Arc::from(text), allow)
    }

    /// The runtime of a parsed spec (validated here); a remote sensor calls only while `allow`
    /// permits it.
    pub fn build(
        spec: &EnvironmentSpec,
        spec_json: Arc<serde_json::Value>,
        spec_text: Arc<str>,
        allow: &Arc<OracleAllowlist>,
    ) -> Result<Runtime, RegistryError> {
        let (arm, obstacles) = spec.validate()?;
        let scene = Arc::new(Scene::new(arm.clone(), obstacles));
        let (oracle, oracle_kind): (Arc<dyn Oracle>, _) = match &spec.oracle {
            OracleSpec::Simulated {
                noise_std,
                seed,
                latency_ms,
            } => {
                let oracle = SimulatedOracle::new(
                    scene.clone(),
                    *noise_std,
                    *seed,
                    Duration::from_millis(*latency_ms),
                )
                .map_err(|e| RegistryError::Spec(SpecError::Value(e.to_string())))?;
                (Arc::new(oracle), OracleKind::Simulated)
            }
            OracleSpec::Http {
                url,
                timeout_ms,
                noise_std,
            } => {
                let oracle = RemoteOracle::new(
                    url.clone(),
                    Duration::from_millis(*timeout_ms),
                    *noise_std,
                    allow.clone(),
                );
                (Arc::new(oracle), OracleKind::Http)
            }
        };
        Ok(Runtime {
            spec_text,
            spec_json,
            arm: Arc::new(arm),
            scene,
            oracle,
            oracle_kind,
            kind: spec.model.kind,
            kernel: spec.model.kernel(),
            hyperparameters: spec.model.hyperparameters,
            field_settings: spec.model.field_settings(),
            max_samples: spec.model.max_samples,
            training: spec.training,
            learn_from_oracle: spec.model.learn_from_oracle,
            learn_interval: Duration::from_millis(spec.model.learn_interval_ms),
            generation: GENERATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn example() -> serde_json::Value {
        json!({
            "robot": {"links": [{"length": 1.0, "width": 0.2}],
                      "joint_limits": [[-3.0, 3.0]]},
            "obstacles": [{"polygon": [[3.0, 0.0], [4.0, 0.0], [4.0, 1.0], [3.0, 1.0]]}],
            "oracle": {"kind": "simulated", "noise_std": 0.05, "seed": 1},
            "model": {"kernel": "fk", "hyperparameters": null, "max_samples": 5000},
            "training": {"samples": 500, "seed": 7}
        })
    }

    fn build(v: serde_json::Value) -> Result<Runtime, RegistryError> {
        Runtime::from_text(&v.to_string(), &Arc::new(OracleAllowlist::any()))
    }

    #[test]
    fn the_contract_example_builds() {
        let r = build(example()).unwrap();
        assert_eq!(r.arm.dof(), 1);
        assert_eq!(r.oracle_kind, OracleKind::Simulated);
        assert_eq!(r.max_samples, 5000);
        assert_eq!(r.training.samples, 500);
        assert_eq!(r.noise_std(), Some(0.05));
    }

    #[test]
    fn defaults_apply() {
        let r = build(json!({
            "robot": {"links": [{"length": 1.0, "width": 0.2}, {"length": 1.0, "width": 0.2}]},
            "oracle": {"kind": "http", "url": "http://127.0.0.1:9/", "timeout_ms": 100}
        }))
        .unwrap();
        assert_eq!(r.kernel, KernelKind::Fk);
        assert_eq!(r.max_samples, clearance_api::spec::DEFAULT_MAX_SAMPLES);
        assert_eq!(r.training.samples, 0);
        assert_eq!(
            r.arm.joint_limits()[1],
            (-std::f64::consts::PI, std::f64::consts::PI)
        );
        assert_eq!(r.default_hyperparameters().noise_std, 0.1);
    }

    #[test]
    fn spec_errors_keep_their_structure() {
        let mut spec = example();
        spec["obstacles"] = json!([{"polygon": [[0.0, 0.0], [1.0, 0.0]]}]);
        let err = build(spec).unwrap_err();
        assert!(
            matches!(
                err,
                RegistryError::Spec(clearance_api::spec::SpecError::Obstacle { index: 0, .. })
            ),
            "{err:?}"
        );
    }
}
