//! The environment spec a client sends with `PUT /v1/environments/{name}`, and its validation
//! into the core's types.
//!
//! Every struct refuses unknown fields, so a misspelt option is an error rather than silently
//! ignored. [`EnvironmentSpec::build`] checks everything the core checks (links, joint limits,
//! convex obstacles, hyperparameters) plus the service's own limits, and returns a
//! [`Runtime`]: the arm, the scene and the oracle an environment is served with.

use super::RegistryError;
use crate::sensor::RemoteOracle;
use clearance_core::error::CoreError;
use clearance_core::geometry::{Obstacle, Scene};
use clearance_core::gp::Hyperparameters;
use clearance_core::kernel::KernelKind;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::robot::{Arm, Link};
use serde::Deserialize;
use std::sync::Arc;
use std::time::Duration;

/// The most samples a training set may keep (`model.max_samples`); an exact GP needs
/// `O(N^2)` memory and `O(N^3)` time to refit.
pub const MAX_SAMPLES_LIMIT: usize = 20_000;
/// Default of `model.max_samples`.
pub const DEFAULT_MAX_SAMPLES: usize = 5_000;
/// The longest simulated latency per oracle call.
pub const MAX_LATENCY_MS: u64 = 60_000;
/// The longest timeout of a remote oracle.
pub const MAX_ORACLE_TIMEOUT_MS: u64 = 600_000;

/// The whole spec.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentSpec {
    /// The arm.
    pub robot: RobotSpec,
    /// Convex obstacles (may be empty for a remote oracle).
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
    /// The distance sensor.
    pub oracle: OracleSpec,
    /// Kernel, hyperparameters, training-set cap.
    #[serde(default)]
    pub model: ModelSpec,
    /// The initial training set (default: none, the model is the prior).
    #[serde(default)]
    pub training: TrainingSpec,
}

/// `robot`: the links and optional joint limits.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Links from the base outwards.
    pub links: Vec<LinkSpec>,
    /// `[low, high]` per joint; default `[-pi, pi]`.
    #[serde(default)]
    pub joint_limits: Option<Vec<[f64; 2]>>,
}

impl RobotSpec {
    /// The arm this describes (validated by [`Arm::new`]).
    pub fn arm(&self) -> Result<Arm, clearance_core::CoreError> {
        let links = self
            .links
            .iter()
            .map(|l| Link {
                length: l.length,
                width: l.width,
            })
            .collect();
        let limits = self
            .joint_limits
            .as_ref()
            .map(|l| l.iter().map(|p| (p[0], p[1])).collect());
        Arm::new(links, limits)
    }
}

/// One link.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSpec {
    /// Joint-to-joint length.
    pub length: f64,
    /// Width of the link rectangle.
    pub width: f64,
}

/// One convex obstacle.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Vertices, either orientation.
    pub polygon: Vec<[f64; 2]>,
}

/// `oracle`: the distance sensor.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum OracleSpec {
    /// The built-in sensor: geometric signed distance plus seeded Gaussian noise.
    Simulated {
        /// Standard deviation of one reading (`>= 0`).
        noise_std: f64,
        /// Seed of the noise.
        seed: u64,
        /// Sleep per oracle call, to mimic a real sensor's cost.
        #[serde(default)]
        latency_ms: u64,
    },
    /// A remote sensor over HTTP.
    Http {
        /// Where to POST `{"configurations": ...}`.
        url: String,
        /// Timeout of one call.
        timeout_ms: u64,
        /// Standard deviation of one reading, when known (used for default hyperparameters
        /// and for the `std` of oracle answers).
        #[serde(default)]
        noise_std: Option<f64>,
    },
}

/// `model`: kernel, hyperparameters and training-set cap.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Kernel (default `fk`).
    #[serde(default)]
    pub kernel: KernelKind,
    /// `None`: fit by the log marginal likelihood.
    #[serde(default)]
    pub hyperparameters: Option<Hyperparameters>,
    /// The oldest samples are dropped beyond this many.
    #[serde(default = "default_max_samples")]
    pub max_samples: usize,
}

impl Default for ModelSpec {
    fn default() -> Self {
        Self {
            kernel: KernelKind::default(),
            hyperparameters: None,
            max_samples: DEFAULT_MAX_SAMPLES,
        }
    }
}

fn default_max_samples() -> usize {
    DEFAULT_MAX_SAMPLES
}

/// `training`: how many configurations to draw and label before the first model.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSpec {
    /// Number of configurations drawn uniformly within the joint limits.
    #[serde(default)]
    pub samples: usize,
    /// Seed of the draw (ChaCha8).
    #[serde(default)]
    pub seed: u64,
}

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
    /// Kernel of every model of this environment.
    pub kernel: KernelKind,
    /// Hyperparameters from the spec (`None`: fitted).
    pub hyperparameters: Option<Hyperparameters>,
    /// Training-set cap.
    pub max_samples: usize,
    /// The initial training set.
    pub training: TrainingSpec,
}

impl std::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runtime")
            .field("dof", &self.arm.dof())
            .field("obstacles", &self.scene.obstacles().len())
            .field("oracle_kind", &self.oracle_kind)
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

    /// Hyperparameters for a model without a search: those of the spec or the defaults for
    /// the kernel, the arm and the sensor noise.
    pub fn default_hyperparameters(&self) -> Hyperparameters {
        self.hyperparameters.unwrap_or_else(|| {
            Hyperparameters::default_for(self.kernel, &self.arm, self.noise_std().unwrap_or(0.0))
        })
    }
}

fn spec_error(e: CoreError) -> RegistryError {
    match e {
        CoreError::InvalidObstacle { .. } => RegistryError::InvalidObstacle(e.to_string()),
        e => RegistryError::InvalidSpec(e.to_string()),
    }
}

/// Checks that the parts the contract defines as objects are objects: serde's derived structs
/// also accept an array of the fields in order, which would make `[1, 2, 3, 4]` pass for
/// the hyperparameters.
fn check_objects(spec: &serde_json::Value) -> Result<(), RegistryError> {
    use serde_json::Value;
    let fail = |path: &str| {
        Err(RegistryError::InvalidSpec(format!(
            "{path} must be a JSON object"
        )))
    };
    let Some(top) = spec.as_object() else {
        return fail("the spec");
    };
    let object_or_absent = |v: Option<&Value>| v.is_none_or(Value::is_object);
    for key in ["robot", "oracle", "model", "training"] {
        if !object_or_absent(top.get(key)) {
            return fail(key);
        }
    }
    let items_are_objects = |v: Option<&Value>| {
        v.and_then(Value::as_array)
            .is_none_or(|a| a.iter().all(Value::is_object))
    };
    if !items_are_objects(spec.pointer("/robot/links")) {
        return fail("every item of robot.links");
    }
    if !items_are_objects(top.get("obstacles")) {
        return fail("every item of obstacles");
    }
    if !spec
        .pointer("/model/hyperparameters")
        .is_none_or(|h| h.is_null() || h.is_object())
    {
        return fail("model.hyperparameters (or null)");
    }
    Ok(())
}

impl EnvironmentSpec {
    /// Parses the spec JSON (unknown fields refused, objects must be objects).
    pub fn parse(value: &serde_json::Value) -> Result<Self, RegistryError> {
        check_objects(value)?;
        Self::deserialize(value).map_err(|e| RegistryError::InvalidSpec(e.to_string()))
    }

    /// Parses and validates the spec text a client sent.
    pub fn runtime_from_text(text: &str) -> Result<Runtime, RegistryError> {
        let value: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| RegistryError::InvalidSpec(format!("not JSON: {e}")))?;
        Self::parse(&value)?.build(Arc::new(value), Arc::from(text))
    }

    /// Validates the spec into the arm, scene and oracle it describes.
    pub fn build(
        &self,
        spec_json: Arc<serde_json::Value>,
        spec_text: Arc<str>,
    ) -> Result<Runtime, RegistryError> {
        let arm = self.robot.arm().map_err(spec_error)?;
        let obstacles = self
            .obstacles
            .iter()
            .enumerate()
            .map(|(i, o)| Obstacle::new(i, o.polygon.clone()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(spec_error)?;
        let scene = Arc::new(Scene::new(arm.clone(), obstacles));
        let (oracle, oracle_kind): (Arc<dyn Oracle>, _) = match &self.oracle {
            OracleSpec::Simulated {
                noise_std,
                seed,
                latency_ms,
            } => {
                if scene.obstacles().is_empty() {
                    return Err(RegistryError::InvalidSpec(
                        "a simulated oracle needs at least one obstacle".into(),
                    ));
                }
                if !(noise_std.is_finite() && *noise_std >= 0.0) {
                    return Err(RegistryError::InvalidSpec(format!(
                        "oracle.noise_std must be finite and >= 0, got {noise_std}"
                    )));
                }
                if *latency_ms > MAX_LATENCY_MS {
                    return Err(RegistryError::InvalidSpec(format!(
                        "oracle.latency_ms must be at most {MAX_LATENCY_MS}, got {latency_ms}"
                    )));
                }
                let oracle = SimulatedOracle::new(
                    scene.clone(),
                    *noise_std,
                    *seed,
                    Duration::from_millis(*latency_ms),
                )
                .map_err(|e| RegistryError::InvalidSpec(e.to_string()))?;
                (Arc::new(oracle), OracleKind::Simulated)
            }
            OracleSpec::Http {
                url,
                timeout_ms,
                noise_std,
            } => {
                if !(url.starts_with("http://") || url.starts_with("https://")) {
                    return Err(RegistryError::InvalidSpec(format!(
                        "oracle.url must start with http:// or https://, got {url:?}"
                    )));
                }
                if !(1..=MAX_ORACLE_TIMEOUT_MS).contains(timeout_ms) {
                    return Err(RegistryError::InvalidSpec(format!(
                        "oracle.timeout_ms must lie in 1..={MAX_ORACLE_TIMEOUT_MS}, got {timeout_ms}"
                    )));
                }
                if let Some(s) = noise_std.filter(|s| !(s.is_finite() && *s >= 0.0)) {
                    return Err(RegistryError::InvalidSpec(format!(
                        "oracle.noise_std must be finite and >= 0, got {s}"
                    )));
                }
                let oracle =
                    RemoteOracle::new(url.clone(), Duration::from_millis(*timeout_ms), *noise_std);
                (Arc::new(oracle), OracleKind::Http)
            }
        };
        if let Some(h) = &self.model.hyperparameters {
            h.validate().map_err(spec_error)?;
        }
        let max = self.model.max_samples;
        if !(1..=MAX_SAMPLES_LIMIT).contains(&max) {
            return Err(RegistryError::InvalidSpec(format!(
                "model.max_samples must lie in 1..={MAX_SAMPLES_LIMIT}, got {max}"
            )));
        }
        if self.training.samples > max {
            return Err(RegistryError::InvalidSpec(format!(
                "training.samples ({}) exceeds model.max_samples ({max})",
                self.training.samples
            )));
        }
        Ok(Runtime {
            spec_text,
            spec_json,
            arm: Arc::new(arm),
            scene,
            oracle,
            oracle_kind,
            kernel: self.model.kernel,
            hyperparameters: self.model.hyperparameters,
            max_samples: max,
            training: self.training,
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
        EnvironmentSpec::runtime_from_text(&v.to_string())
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
        assert_eq!(r.max_samples, DEFAULT_MAX_SAMPLES);
        assert_eq!(r.training.samples, 0);
        assert_eq!(
            r.arm.joint_limits()[1],
            (-std::f64::consts::PI, std::f64::consts::PI)
        );
        assert_eq!(r.default_hyperparameters().noise_std, 0.1);
    }

    #[test]
    fn bad_specs_are_refused_with_the_reason() {
        let cases: Vec<(&str, serde_json::Value, &str)> = vec![
            ("/robot/extra", json!(1), "unknown field"),
            ("/oracle/colour", json!("red"), "unknown field"),
            ("/oracle/kind", json!("lidar"), "unknown variant"),
            ("/robot/links", json!([]), "1 to 32 links"),
            ("/robot/links/0/length", json!(-1.0), "link 0"),
            ("/robot/joint_limits", json!([[1.0, 0.0]]), "joint 0"),
            ("/model/kernel", json!("linear"), "unknown variant"),
            ("/model/max_samples", json!(0), "max_samples"),
            ("/training/samples", json!(6000), "exceeds"),
            ("/oracle/noise_std", json!(-0.1), "noise_std"),
            (
                "/model/hyperparameters",
                json!({"gamma": 0.0, "amplitude": 1.0, "noise_std": 0.1, "mean": 0.0}),
                "gamma",
            ),
            ("/obstacles", json!([]), "at least one obstacle"),
            (
                "/model/hyperparameters",
                json!([1.0, 1.0, 0.1, 0.0]),
                "must be a JSON object",
            ),
            ("/robot/links", json!([[1.0, 0.2]]), "must be a JSON object"),
            (
                "/obstacles",
                json!([[[3.0, 0.0], [4.0, 0.0], [4.0, 1.0]]]),
                "must be a JSON object",
            ),
            ("/training", json!([10, 7]), "must be a JSON object"),
        ];
        for (pointer, value, needle) in cases {
            let mut spec = example();
            let (parent, key) = pointer.rsplit_once('/').unwrap();
            spec.pointer_mut(parent).unwrap()[key] = value;
            let err = build(spec).unwrap_err();
            assert!(
                matches!(err, RegistryError::InvalidSpec(_)),
                "{pointer}: {err:?}"
            );
            assert!(err.to_string().contains(needle), "{pointer}: {err}");
        }
    }

    #[test]
    fn a_non_convex_obstacle_is_named() {
        let mut spec = example();
        spec["obstacles"] = json!([
            {"polygon": [[3.0, 0.0], [4.0, 0.0], [4.0, 1.0]]},
            {"polygon": [[0.0, 0.0], [2.0, 0.0], [1.0, 0.2], [2.0, 2.0], [0.0, 2.0]]}
        ]);
        let err = build(spec).unwrap_err();
        assert!(matches!(err, RegistryError::InvalidObstacle(_)), "{err:?}");
        assert!(err.to_string().contains("obstacle 1"), "{err}");
    }
}
