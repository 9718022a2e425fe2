//! `POST /v1/environments/{name}/query` and `POST /v1/environments/{name}/samples`: the
//! requests and their columnar answers.

use clearance_core::hybrid::Source;
use serde::{Deserialize, Serialize};

/// The most oracle readings averaged per configuration.
pub const MAX_ORACLE_SAMPLES: usize = 1000;

/// Who answers a query (`mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QueryMode {
    /// The model for every configuration.
    #[default]
    Model,
    /// The model where its lower bound clears the threshold, averaged oracle readings elsewhere.
    Hybrid,
    /// Averaged oracle readings for every configuration.
    Oracle,
    /// The noise-free geometric distance (simulated oracle only).
    Exact,
}

impl QueryMode {
    /// Every mode, in the order the contract lists them.
    pub const ALL: [QueryMode; 4] = [
        QueryMode::Model,
        QueryMode::Hybrid,
        QueryMode::Oracle,
        QueryMode::Exact,
    ];

    /// The name used in the API, in metrics and on command lines.
    pub fn as_str(self) -> &'static str {
        match self {
            QueryMode::Model => "model",
            QueryMode::Hybrid => "hybrid",
            QueryMode::Oracle => "oracle",
            QueryMode::Exact => "exact",
        }
    }
}

impl std::fmt::Display for QueryMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for QueryMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| format!("unknown query mode {s:?}: use model, hybrid, oracle or exact"))
    }
}

/// A query: configurations and how to answer them. Only `configurations` is required.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QueryRequest {
    /// The configurations, each of length `dof`.
    #[serde(deserialize_with = "crate::limits::rows")]
    pub configurations: Vec<Vec<f64>>,
    /// Who answers (default `model`).
    #[serde(default)]
    pub mode: QueryMode,
    /// One-sided confidence of the lower bound, in `(0, 1)` (default 0.95).
    #[serde(default = "default_confidence")]
    pub confidence: f64,
    /// Hybrid threshold on the lower bound (default 0).
    #[serde(default)]
    pub threshold: f64,
    /// Readings averaged per oracle answer (default 5).
    #[serde(default = "default_oracle_samples")]
    pub oracle_samples: usize,
    /// Add the gradients of `distance` and of `lower_bound` per configuration.
    #[serde(default)]
    pub gradient: bool,
    /// Answer from this model version (pinned), while the service still holds it; `None`
    /// (the default): the current version.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_version: Option<u64>,
    /// Add `self_distance`, the exact distance between the robot's links checked for
    /// self-collision (API v1.2; robots given by URDF only).
    #[serde(default, skip_serializing_if = "is_false")]
    pub self_distance: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

fn default_confidence() -> f64 {
    0.95
}

fn default_oracle_samples() -> usize {
    5
}

impl QueryRequest {
    /// A `model` query of `configurations` with the contract's defaults.
    pub fn new(configurations: Vec<Vec<f64>>) -> Self {
        Self {
            configurations,
            mode: QueryMode::default(),
            confidence: default_confidence(),
            threshold: 0.0,
            oracle_samples: default_oracle_samples(),
            gradient: false,
            model_version: None,
            self_distance: false,
        }
    }

    /// With `mode`.
    pub fn mode(mut self, mode: QueryMode) -> Self {
        self.mode = mode;
        self
    }

    /// With the lower bound's `confidence`.
    pub fn confidence(mut self, confidence: f64) -> Self {
        self.confidence = confidence;
        self
    }

    /// With the hybrid's `threshold`.
    pub fn threshold(mut self, threshold: f64) -> Self {
        self.threshold = threshold;
        self
    }

    /// With `oracle_samples` readings per oracle answer.
    pub fn oracle_samples(mut self, oracle_samples: usize) -> Self {
        self.oracle_samples = oracle_samples;
        self
    }

    /// With (or without) gradients.
    pub fn gradient(mut self, gradient: bool) -> Self {
        self.gradient = gradient;
        self
    }

    /// With (or without) the robot's self-distance.
    pub fn self_distance(mut self, self_distance: bool) -> Self {
        self.self_distance = self_distance;
        self
    }

    /// Pinned to `model_version` (or, with `None`, the current version).
    pub fn model_version(mut self, model_version: Option<u64>) -> Self {
        self.model_version = model_version;
        self
    }
}

/// Columnar answers, one entry per configuration, from one model version.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct QueryAnswer {
    /// The model version every answer came from.
    pub model_version: u64,
    /// Distance estimates.
    pub distance: Vec<f64>,
    /// Their standard deviations.
    pub std: Vec<f64>,
    /// The calibrated lower bounds at the request's confidence.
    pub lower_bound: Vec<f64>,
    /// `model` or `oracle` per configuration.
    pub source: Vec<Source>,
    /// Gradient of `distance` with respect to the joint angles, when asked for.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub gradient: Option<Vec<Vec<f64>>>,
    /// Gradient of `lower_bound` with respect to the joint angles, when asked for (API v1.1).
    /// For oracle and exact answers it equals `gradient`: their lower bound is the distance
    /// minus a constant.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub lower_bound_gradient: Option<Vec<Vec<f64>>>,
    /// The exact smallest distance between the robot's links checked for self-collision
    /// (negative: the depth of a self-penetration), when asked for (API v1.2). Always exact:
    /// the robot's own geometry is known, never learned.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub self_distance: Option<Vec<f64>>,
}

/// `POST .../samples`: measured samples to append.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplesRequest {
    /// Configurations, one per distance.
    #[serde(deserialize_with = "crate::limits::rows")]
    pub configurations: Vec<Vec<f64>>,
    /// Measured distances.
    #[serde(deserialize_with = "crate::limits::column")]
    pub distances: Vec<f64>,
    /// Fit the hyperparameters again on all kept samples.
    #[serde(default)]
    pub refit: bool,
}

/// `POST .../suggest`: where the model would most like labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuggestRequest {
    /// How many configurations (1 to the server's batch limit).
    pub count: usize,
    /// The clearance that matters: configurations whose 95% lower bound is closest to it are
    /// preferred (absent: the collision boundary, predicted distance 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near: Option<f64>,
}

/// The answer to a [`SuggestRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuggestAnswer {
    /// The model version that chose them.
    pub model_version: u64,
    /// Configurations within the joint limits: the half chosen by the model first, then
    /// uniform draws.
    pub configurations: Vec<Vec<f64>>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_contracts() {
        let r: QueryRequest = serde_json::from_str(r#"{"configurations": [[0.0]]}"#).unwrap();
        assert_eq!(r, QueryRequest::new(vec![vec![0.0]]));
        assert_eq!(r.confidence, 0.95);
        assert_eq!(r.oracle_samples, 5);
        let bad = serde_json::from_str::<QueryRequest>(r#"{"configurations": [], "x": 1}"#);
        assert!(bad.unwrap_err().to_string().contains("unknown field"));
    }

    #[test]
    fn gradients_are_serialized_only_when_present() {
        let mut a = QueryAnswer {
            model_version: 1,
            distance: vec![1.0],
            std: vec![0.1],
            lower_bound: vec![0.8],
            source: vec![Source::Model],
            gradient: None,
            lower_bound_gradient: None,
            self_distance: None,
        };
        let v = serde_json::to_value(&a).unwrap();
        assert!(v.get("gradient").is_none() && v.get("lower_bound_gradient").is_none());
        a.gradient = Some(vec![vec![0.5]]);
        a.lower_bound_gradient = Some(vec![vec![0.25]]);
        let v = serde_json::to_value(&a).unwrap();
        assert_eq!(v["lower_bound_gradient"], serde_json::json!([[0.25]]));
        let back: QueryAnswer = serde_json::from_value(v).unwrap();
        assert_eq!(back, a);
        // a v1 answer (no lower_bound_gradient) still reads
        let old = r#"{"model_version": 1, "distance": [1.0], "std": [0.1],
            "lower_bound": [0.8], "source": ["model"], "gradient": [[0.5]]}"#;
        let old: QueryAnswer = serde_json::from_str(old).unwrap();
        assert_eq!(old.lower_bound_gradient, None);
    }

    #[test]
    fn modes_parse_and_print() {
        for m in QueryMode::ALL {
            assert_eq!(m.as_str().parse::<QueryMode>(), Ok(m));
            assert_eq!(serde_json::to_value(m).unwrap(), m.as_str());
        }
        assert!("fast".parse::<QueryMode>().is_err());
    }
}
