//! The environment spec a client sends with `PUT /v1/environments/{name}`, and its validation
//! into the core's types.
//!
//! Every struct refuses unknown fields, so a misspelt option is an error rather than silently
//! ignored. [`EnvironmentSpec::parse`] checks the shape (objects where the contract has
//! objects); [`EnvironmentSpec::validate`] checks everything that needs no sensor: the links
//! and joint limits, convex obstacles, hyperparameters, the oracle's and the model's ranges.
//! The service then builds the sensor from a valid spec.

use clearance_core::field::FieldSettings;
use clearance_core::geometry::Obstacle;
use clearance_core::gp::Hyperparameters;
use clearance_core::kernel::KernelKind;
use clearance_core::model::ModelKind;
use clearance_core::ranges::{MAX_OBSTACLES, NOISE_STD_RANGE};
use clearance_core::robot::{Arm, Link};
use clearance_core::CoreError;
use serde::{Deserialize, Serialize};

/// The most samples a training set may keep (`model.max_samples`); an exact GP needs
/// `O(N^2)` memory and `O(N^3)` time to refit.
pub const MAX_SAMPLES_LIMIT: usize = 20_000;
/// Default of `model.max_samples`.
pub const DEFAULT_MAX_SAMPLES: usize = 5_000;
/// The longest simulated latency per oracle call.
pub const MAX_LATENCY_MS: u64 = 60_000;
/// The longest timeout of a remote oracle.
pub const MAX_ORACLE_TIMEOUT_MS: u64 = 600_000;

/// Why a spec was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// Not JSON, wrong types, unknown or missing fields, an array where an object belongs.
    #[error("invalid spec: {0}")]
    Shape(String),
    /// The robot is unusable (links, joint limits).
    #[error("invalid spec: {0}")]
    Robot(String),
    /// An obstacle is unusable; `index` is its position in `obstacles`.
    #[error("invalid spec: obstacle {index}: {reason}")]
    Obstacle {
        /// Position of the obstacle in the list (0-based).
        index: usize,
        /// Why (non-convex, degenerate, too few vertices, not finite).
        reason: String,
    },
    /// A value outside its range (oracle, model or training section).
    #[error("invalid spec: {0}")]
    Value(String),
}

impl SpecError {
    /// The spec error for a core error raised while validating the robot, the obstacles or the
    /// hyperparameters.
    fn from_core(e: CoreError) -> Self {
        match e {
            CoreError::InvalidObstacle { index, reason } => SpecError::Obstacle { index, reason },
            CoreError::InvalidRobot(m) => SpecError::Robot(m),
            e @ (CoreError::InvalidHyperparameters(_)
            | CoreError::InvalidConfiguration(_)
            | CoreError::InvalidTrainingData(_)
            | CoreError::InvalidArgument(_)
            | CoreError::NotPositiveDefinite { .. }
            | CoreError::Cancelled
            | CoreError::Oracle(_)) => SpecError::Value(e.to_string()),
        }
    }
}

/// The whole spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    pub fn arm(&self) -> Result<Arm, SpecError> {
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
        Arm::new(links, limits).map_err(SpecError::from_core)
    }
}

/// One link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSpec {
    /// Joint-to-joint length.
    pub length: f64,
    /// Width of the link rectangle.
    pub width: f64,
}

/// One convex obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Vertices, either orientation.
    pub polygon: Vec<[f64; 2]>,
}

/// `oracle`: the distance sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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

/// `model`: the kind of model, its settings and the training-set cap.
///
/// `kernel` and `hyperparameters` belong to `kind: "gp"`, `resolution` and `smoothing` to
/// `kind: "field"`; [`EnvironmentSpec::validate`] refuses a setting of the other kind. `null`
/// and omitted mean the same: the default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// The model family (default `gp`).
    #[serde(default)]
    pub kind: ModelKind,
    /// GP only: the kernel (`None`: `fk`, see [`ModelSpec::kernel`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kernel: Option<KernelKind>,
    /// GP only. `None`: fit by the log marginal likelihood.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hyperparameters: Option<Hyperparameters>,
    /// Field only: the grid spacing of the workspace field in the arm's length unit (`> 0`;
    /// `None`: chosen from the arm's reach).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resolution: Option<f64>,
    /// Field only: the thin-plate penalty weight (`> 0`; `None`: chosen by cross-validation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub smoothing: Option<f64>,
    /// The oldest samples are dropped beyond this many.
    #[serde(default = "default_max_samples")]
    pub max_samples: usize,
    /// The averaged readings that hybrid and oracle queries take become training samples,
    /// appended in the background (see `learn_interval_ms`).
    #[serde(default)]
    pub learn_from_oracle: bool,
    /// With `learn_from_oracle`: at most one append of learned readings per this many
    /// milliseconds (in [`LEARN_INTERVAL_MS_RANGE`]).
    #[serde(default = "default_learn_interval_ms")]
    pub learn_interval_ms: u64,
}

/// The range of `model.learn_interval_ms`.
pub const LEARN_INTERVAL_MS_RANGE: (u64, u64) = (10, 3_600_000);
/// Default of `model.learn_interval_ms`.
pub const DEFAULT_LEARN_INTERVAL_MS: u64 = 1_000;

fn default_learn_interval_ms() -> u64 {
    DEFAULT_LEARN_INTERVAL_MS
}

impl Default for ModelSpec {
    fn default() -> Self {
        Self {
            kind: ModelKind::default(),
            kernel: None,
            hyperparameters: None,
            resolution: None,
            smoothing: None,
            max_samples: DEFAULT_MAX_SAMPLES,
            learn_from_oracle: false,
            learn_interval_ms: DEFAULT_LEARN_INTERVAL_MS,
        }
    }
}

impl ModelSpec {
    /// The GP's kernel: as given, else `fk`.
    pub fn kernel(&self) -> KernelKind {
        self.kernel.unwrap_or_default()
    }

    /// The core's settings of a field model: `resolution` and `smoothing` as given, the rest
    /// at the core's defaults ([`FieldSettings::default`]).
    pub fn field_settings(&self) -> FieldSettings {
        FieldSettings {
            resolution: self.resolution,
            smoothing: self.smoothing,
            ..FieldSettings::default()
        }
    }

    /// Checks that only settings of the spec's kind are given and that they are in range
    /// for `arm`.
    fn validate(&self, arm: &Arm) -> Result<(), SpecError> {
        let foreign: Vec<&str> = match self.kind {
            ModelKind::Gp => [
                ("resolution", self.resolution.is_some()),
                ("smoothing", self.smoothing.is_some()),
            ]
            .iter()
            .filter_map(|(name, given)| given.then_some(*name))
            .collect(),
            ModelKind::Field => [
                ("kernel", self.kernel.is_some()),
                ("hyperparameters", self.hyperparameters.is_some()),
            ]
            .iter()
            .filter_map(|(name, given)| given.then_some(*name))
            .collect(),
        };
        if !foreign.is_empty() {
            let other = match self.kind {
                ModelKind::Gp => ModelKind::Field,
                ModelKind::Field => ModelKind::Gp,
            };
            return Err(SpecError::Value(format!(
                "model.{} belongs to model.kind {:?}, not to {:?}; remove it or change the kind",
                foreign.join(" and model."),
                other.as_str(),
                self.kind.as_str()
            )));
        }
        match self.kind {
            ModelKind::Gp => {
                if let Some(h) = &self.hyperparameters {
                    h.validate().map_err(SpecError::from_core)?;
                }
            }
            ModelKind::Field => {
                for (name, value) in [
                    ("resolution", self.resolution),
                    ("smoothing", self.smoothing),
                ] {
                    if let Some(v) = value.filter(|v| !(v.is_finite() && *v > 0.0)) {
                        return Err(SpecError::Value(format!(
                            "model.{name} must be a finite number > 0 (or null), got {v}"
                        )));
                    }
                }
                self.field_settings().validate(arm).map_err(|e| match e {
                    CoreError::InvalidArgument(m) => SpecError::Value(format!("model: {m}")),
                    e => SpecError::from_core(e),
                })?;
            }
        }
        let (low, high) = LEARN_INTERVAL_MS_RANGE;
        if !(low..=high).contains(&self.learn_interval_ms) {
            return Err(SpecError::Value(format!(
                "model.learn_interval_ms must lie in {low}..={high}, got {}",
                self.learn_interval_ms
            )));
        }
        let max = self.max_samples;
        if !(1..=MAX_SAMPLES_LIMIT).contains(&max) {
            return Err(SpecError::Value(format!(
                "model.max_samples must lie in 1..={MAX_SAMPLES_LIMIT}, got {max}"
            )));
        }
        Ok(())
    }
}

fn default_max_samples() -> usize {
    DEFAULT_MAX_SAMPLES
}

/// `training`: how many configurations to draw and label before the first model.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSpec {
    /// Number of configurations to label before the first model.
    #[serde(default)]
    pub samples: usize,
    /// Seed of the draws (ChaCha8).
    #[serde(default)]
    pub seed: u64,
    /// How the configurations are chosen (default `uniform`).
    #[serde(default)]
    pub strategy: TrainingStrategy,
}

/// `training.strategy`: how the initial training configurations are chosen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainingStrategy {
    /// All drawn uniformly within the joint limits.
    #[default]
    Uniform,
    /// 40% uniform, then four batches chosen by the current model, each half near the
    /// collision boundary and half uniform (see `clearance_core::active`); only the uniform
    /// draws calibrate the bound.
    Active,
}

/// Checks that the parts the contract defines as objects are objects: serde's derived structs
/// also accept an array of the fields in order, which would make `[1, 2, 3, 4]` pass for
/// the hyperparameters.
fn check_objects(spec: &serde_json::Value) -> Result<(), SpecError> {
    use serde_json::Value;
    let fail = |path: &str| Err(SpecError::Shape(format!("{path} must be a JSON object")));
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
    pub fn parse(value: &serde_json::Value) -> Result<Self, SpecError> {
        check_objects(value)?;
        Self::deserialize(value).map_err(|e| SpecError::Shape(e.to_string()))
    }

    /// Parses the spec text a client sent.
    pub fn parse_text(text: &str) -> Result<(Self, serde_json::Value), SpecError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| SpecError::Shape(format!("not JSON: {e}")))?;
        Ok((Self::parse(&value)?, value))
    }

    /// Validates everything but the sensor's reachability: returns the arm and the obstacles.
    pub fn validate(&self) -> Result<(Arm, Vec<Obstacle>), SpecError> {
        let arm = self.robot.arm()?;
        if self.obstacles.len() > MAX_OBSTACLES {
            return Err(SpecError::Value(format!(
                "at most {MAX_OBSTACLES} obstacles, got {}",
                self.obstacles.len()
            )));
        }
        let obstacles = self
            .obstacles
            .iter()
            .enumerate()
            .map(|(i, o)| Obstacle::new(i, o.polygon.clone()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(SpecError::from_core)?;
        let noise_ok = |s: f64| s.is_finite() && s >= 0.0 && s <= NOISE_STD_RANGE.1;
        match &self.oracle {
            OracleSpec::Simulated {
                noise_std,
                latency_ms,
                ..
            } => {
                if obstacles.is_empty() {
                    return Err(SpecError::Value(
                        "a simulated oracle needs at least one obstacle".into(),
                    ));
                }
                if !noise_ok(*noise_std) {
                    return Err(SpecError::Value(format!(
                        "oracle.noise_std must lie in [0, {:e}], got {noise_std}",
                        NOISE_STD_RANGE.1
                    )));
                }
                if *latency_ms > MAX_LATENCY_MS {
                    return Err(SpecError::Value(format!(
                        "oracle.latency_ms must be at most {MAX_LATENCY_MS}, got {latency_ms}"
                    )));
                }
            }
            OracleSpec::Http {
                url,
                timeout_ms,
                noise_std,
            } => {
                if !(url.starts_with("http://") || url.starts_with("https://")) {
                    return Err(SpecError::Value(format!(
                        "oracle.url must start with http:// or https://, got {url:?}"
                    )));
                }
                if !(1..=MAX_ORACLE_TIMEOUT_MS).contains(timeout_ms) {
                    return Err(SpecError::Value(format!(
                        "oracle.timeout_ms must lie in 1..={MAX_ORACLE_TIMEOUT_MS}, got {timeout_ms}"
                    )));
                }
                if let Some(s) = noise_std.filter(|s| !noise_ok(*s)) {
                    return Err(SpecError::Value(format!(
                        "oracle.noise_std must lie in [0, {:e}], got {s}",
                        NOISE_STD_RANGE.1
                    )));
                }
            }
        }
        self.model.validate(&arm)?;
        let max = self.model.max_samples;
        if self.training.samples > max {
            return Err(SpecError::Value(format!(
                "training.samples ({}) exceeds model.max_samples ({max})",
                self.training.samples
            )));
        }
        Ok((arm, obstacles))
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

    fn check(v: serde_json::Value) -> Result<(Arm, Vec<Obstacle>), SpecError> {
        EnvironmentSpec::parse_text(&v.to_string())?.0.validate()
    }

    #[test]
    fn the_contract_example_validates_and_round_trips() {
        let (arm, obstacles) = check(example()).unwrap();
        assert_eq!((arm.dof(), obstacles.len()), (1, 1));
        let (spec, _) = EnvironmentSpec::parse_text(&example().to_string()).unwrap();
        let again = EnvironmentSpec::parse(&serde_json::to_value(&spec).unwrap()).unwrap();
        assert_eq!(spec, again);
    }

    #[test]
    fn defaults_apply() {
        let text = json!({
            "robot": {"links": [{"length": 1.0, "width": 0.2}, {"length": 1.0, "width": 0.2}]},
            "oracle": {"kind": "http", "url": "http://127.0.0.1:9/", "timeout_ms": 100}
        });
        let (spec, _) = EnvironmentSpec::parse_text(&text.to_string()).unwrap();
        assert_eq!(spec.model, ModelSpec::default());
        assert_eq!(spec.training.samples, 0);
        let (arm, _) = spec.validate().unwrap();
        assert_eq!(
            arm.joint_limits()[1],
            (-std::f64::consts::PI, std::f64::consts::PI)
        );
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
            let err = check(spec).unwrap_err();
            assert!(
                !matches!(err, SpecError::Obstacle { .. }),
                "{pointer}: {err:?}"
            );
            assert!(err.to_string().contains(needle), "{pointer}: {err}");
        }
    }

    fn field_example() -> serde_json::Value {
        let mut spec = example();
        spec["model"] = json!({"kind": "field", "resolution": null, "smoothing": null,
                               "max_samples": 5000});
        spec
    }

    #[test]
    fn a_field_spec_validates_with_its_defaults_and_round_trips() {
        check(field_example()).unwrap();
        let (spec, _) = EnvironmentSpec::parse_text(&field_example().to_string()).unwrap();
        assert_eq!(spec.model.kind, ModelKind::Field);
        assert_eq!(spec.model.field_settings(), FieldSettings::default());
        let again = EnvironmentSpec::parse(&serde_json::to_value(&spec).unwrap()).unwrap();
        assert_eq!(spec, again);
        let mut given = field_example();
        given["model"]["resolution"] = json!(0.1);
        given["model"]["smoothing"] = json!(1e-4);
        let (spec, _) = EnvironmentSpec::parse_text(&given.to_string()).unwrap();
        spec.validate().unwrap();
        let settings = spec.model.field_settings();
        assert_eq!(
            (settings.resolution, settings.smoothing),
            (Some(0.1), Some(1e-4))
        );
    }

    #[test]
    fn bad_field_settings_and_settings_of_the_other_kind_are_refused() {
        let hyper = json!({"gamma": 1.0, "amplitude": 1.0, "noise_std": 0.1, "mean": 0.0});
        let cases: Vec<(&str, serde_json::Value, &str)> = vec![
            (
                "resolution",
                json!(0.0),
                "model.resolution must be a finite number > 0",
            ),
            ("resolution", json!(-0.25), "model.resolution"),
            ("resolution", json!(1e-4), "resolution"),
            ("resolution", json!("fine"), "invalid type"),
            (
                "smoothing",
                json!(-1.0),
                "model.smoothing must be a finite number > 0",
            ),
            ("smoothing", json!(0.0), "model.smoothing"),
            (
                "kernel",
                json!("fk"),
                "model.kernel belongs to model.kind \"gp\"",
            ),
            ("hyperparameters", hyper, "model.hyperparameters belongs to"),
            ("folds", json!(3), "unknown field"),
            ("kind", json!("forest"), "unknown variant"),
        ];
        for (key, value, needle) in cases {
            let mut spec = field_example();
            spec["model"][key] = value;
            let err = check(spec).unwrap_err();
            assert!(err.to_string().contains(needle), "{key}: {err}");
        }
        // the grid of a too fine resolution is refused before any fit
        let mut spec = field_example();
        spec["model"]["resolution"] = json!(1e-3);
        assert!(matches!(check(spec), Err(SpecError::Value(_))));
        // field settings on a GP
        for key in ["resolution", "smoothing"] {
            let mut spec = example();
            spec["model"][key] = json!(0.25);
            let err = check(spec).unwrap_err().to_string();
            assert!(
                err.contains(&format!("model.{key} belongs to model.kind \"field\"")),
                "{err}"
            );
        }
    }

    #[test]
    fn a_non_convex_obstacle_is_named() {
        let mut spec = example();
        spec["obstacles"] = json!([
            {"polygon": [[3.0, 0.0], [4.0, 0.0], [4.0, 1.0]]},
            {"polygon": [[0.0, 0.0], [2.0, 0.0], [1.0, 0.2], [2.0, 2.0], [0.0, 2.0]]}
        ]);
        let err = check(spec).unwrap_err();
        assert!(
            matches!(err, SpecError::Obstacle { index: 1, .. }),
            "{err:?}"
        );
        assert!(err.to_string().contains("obstacle 1"), "{err}");
    }
}
