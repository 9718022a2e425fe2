//! Admission by estimated cost: before any work starts, a request's peak memory and its
//! geometric work are estimated from its sizes, and a request over the budget is refused with
//! 413 `too_costly` and a message that says what was estimated and which flag sets the limit.
//!
//! The estimates are deliberately simple upper-bound models of the code's big allocations and
//! loops, not measurements:
//!
//! - a spec: `2 KiB` per obstacle and `128 B` per vertex or point (the parsed JSON, the
//!   validated polygons and the scene's shapes; a point of a cloud or a convex obstacle counts
//!   as a vertex), and for a URDF robot `16 B` per byte of URDF text and of decoded mesh (the
//!   XML tree, the meshes' vertices as the loaders give them, one per face corner, and their
//!   hulls);
//! - a GP fit of `N` samples: `16 N^2` bytes (the kernel matrix, `8 N^2`, and its Cholesky
//!   factor with the blocks' inverses and the solves' scratch, about as much again);
//! - an append of `k` samples to `n`: `16 k (n + k)` bytes (the new kernel rows and factor
//!   rows); when the training set overflows `max_samples` or a refit is asked, a full fit of the
//!   kept samples;
//! - a field fit of `N` samples with `M` boundary points each: `80 N M` bytes (a stencil per
//!   point, the fold bookkeeping);
//! - geometric work: one signed distance per configuration and pair of a robot shape (a link
//!   of the planar arm, a collision shape of a URDF robot) and an obstacle (a point cloud
//!   counted as the depth of its hierarchy), for the simulated sensor's readings (`repeats`
//!   per configuration) and for exact answers, and per checked pair of shapes for
//!   `self_distance`. A hybrid query is counted as if every configuration fell back to the
//!   sensor, its worst case. Before a URDF is read, its shapes are counted as its
//!   `<collision>` elements.

use super::{Environment, OracleKind, RegistryError, Result};
use clearance_api::query::{QueryMode, QueryRequest, SamplesRequest};
use clearance_api::spec::{EnvironmentSpec, OracleSpec};
use clearance_core::model::{Model, ModelKind};

/// A suggestion of `count` configurations ranks a pool of
/// [`pool_size`](clearance_core::active::pool_size)`(count)` configurations by the model's
/// answers: as costly as a query of that many, so the pool may hold at most `max_batch`
/// (the largest query) of them.
pub fn check_suggest(max_batch: usize, count: usize) -> Result<()> {
    let pool = clearance_core::active::pool_size(count);
    let most = max_batch.max(clearance_core::active::MIN_POOL);
    if pool > most {
        let largest = 2 * (most / clearance_core::active::POOL_PER_CHOSEN);
        return Err(RegistryError::TooCostly(format!(
            "a suggestion of {count} configurations ranks {pool} candidates by the model, more \
             than the largest query this server answers ({most} configurations, --max-batch); \
             ask for at most {largest}"
        )));
    }
    Ok(())
}

/// The budgets (`--max-request-memory-mb`, `--max-distance-evaluations`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Admission {
    /// Largest estimated peak memory of one request, in bytes.
    pub max_memory_bytes: u64,
    /// Most signed-distance evaluations (configuration x robot shape x obstacle) of one
    /// request.
    pub max_distance_evaluations: u64,
}

impl Default for Admission {
    fn default() -> Self {
        Self {
            max_memory_bytes: 1 << 30,
            max_distance_evaluations: 20_000_000,
        }
    }
}

/// Bytes per obstacle and per vertex of a spec held in memory.
const OBSTACLE_BYTES: u64 = 2048;
const VERTEX_BYTES: u64 = 128;
/// Bytes per byte of URDF text or of decoded mesh while a URDF robot is read.
const URDF_BYTE_COST: u64 = 16;
/// Bytes per sample and boundary point of a field fit.
const FIELD_POINT_BYTES: u64 = 80;

impl Admission {
    fn memory(&self, bytes: u64, what: impl FnOnce() -> String) -> Result<()> {
        if bytes > self.max_memory_bytes {
            return Err(RegistryError::TooCostly(format!(
                "{} needs about {} MiB, over this server's limit of {} MiB per request \
                 (--max-request-memory-mb)",
                what(),
                bytes.div_ceil(1 << 20),
                self.max_memory_bytes >> 20
            )));
        }
        Ok(())
    }

    fn geometry(&self, evaluations: u64, what: impl FnOnce() -> String) -> Result<()> {
        if evaluations > self.max_distance_evaluations {
            return Err(RegistryError::TooCostly(format!(
                "{} needs {evaluations} shape-obstacle distance evaluations, over this server's \
                 limit of {} per request (--max-distance-evaluations)",
                what(),
                self.max_distance_evaluations
            )));
        }
        Ok(())
    }

    /// A `PUT`'s spec, before anything is built from it: its own size and the labelling of
    /// its training set.
    pub fn check_spec(&self, spec: &EnvironmentSpec) -> Result<()> {
        let obstacles = spec.obstacles.len() as u64;
        let vertices: u64 = spec.obstacles.iter().map(spec_vertices).sum();
        let urdf = urdf_bytes(spec);
        let bytes = obstacles
            .saturating_mul(OBSTACLE_BYTES)
            .saturating_add(vertices.saturating_mul(VERTEX_BYTES))
            .saturating_add(urdf.saturating_mul(URDF_BYTE_COST));
        self.memory(bytes, || {
            format!("a spec of {obstacles} obstacles with {vertices} vertices and {urdf} bytes of URDF and meshes")
        })?;
        let samples = spec.training.samples as u64;
        let shapes = match (&spec.robot.links, &spec.robot.urdf) {
            (Some(links), _) => links.len() as u64,
            (None, Some(text)) => text.matches("<collision").count().max(1) as u64,
            (None, None) => 0,
        };
        let weight: u64 = spec.obstacles.iter().map(spec_weight).sum();
        if matches!(spec.oracle, OracleSpec::Simulated { .. }) {
            let evaluations = samples.saturating_mul(shapes).saturating_mul(weight);
            self.geometry(evaluations, || {
                format!("labelling {samples} training samples against {obstacles} obstacles")
            })?;
        }
        Ok(())
    }

    /// A first fit of `samples` samples (`field_points` boundary points per configuration for
    /// a field).
    pub fn check_fit(&self, kind: ModelKind, samples: usize, field_points: usize) -> Result<()> {
        let samples = samples as u64;
        self.memory(fit_bytes(kind, samples, field_points as u64), || {
            format!("fitting a {} model to {samples} samples", kind.as_str())
        })
    }

    /// An upload of `k` samples to a model of `n` (kept at most `max_samples`), appended or
    /// refitted.
    pub fn check_append(
        &self,
        kind: ModelKind,
        n: usize,
        k: usize,
        max_samples: usize,
        refit: bool,
        field_points: usize,
    ) -> Result<()> {
        let field_points = field_points as u64;
        let (n, k) = (n as u64, k as u64);
        let total = n.saturating_add(k);
        let kept = total.min(max_samples as u64);
        let bytes = if refit || total > max_samples as u64 || kind == ModelKind::Field {
            fit_bytes(kind, kept, field_points)
        } else {
            16u64.saturating_mul(k).saturating_mul(total)
        };
        self.memory(bytes, || {
            let how = if refit { "refitting" } else { "appending" };
            format!("{how} {k} samples to a {} model of {n}", kind.as_str())
        })
    }

    /// A query whose sensor readings or exact distances need `configurations x repeats`
    /// signed distances of `pairs` shape pairs each, and `self_pairs` more per configuration
    /// for its self-distance.
    pub fn check_query(
        &self,
        configurations: usize,
        repeats: usize,
        pairs: u64,
        self_pairs: u64,
    ) -> Result<()> {
        let evaluations = (configurations as u64)
            .saturating_mul(repeats as u64)
            .saturating_mul(pairs)
            .saturating_add((configurations as u64).saturating_mul(self_pairs));
        self.geometry(evaluations, || {
            format!("answering {configurations} configurations")
        })
    }
}

/// An upload to `current`.
pub fn check_upload(
    admission: &Admission,
    current: &Environment,
    request: &SamplesRequest,
) -> Result<()> {
    let field_points = match &*current.model {
        Model::Gp(_) => 0,
        Model::Field(field) => field.points_per_configuration(),
    };
    admission.check_append(
        current.model.kind(),
        current.model.len(),
        request.configurations.len(),
        current.runtime.max_samples,
        request.refit,
        field_points,
    )
}

/// A query to `environment`: the geometry its sensor readings or exact distances need (none
/// for `model` answers or a remote sensor's readings; exact answers are always computed here).
pub fn check_query_request(
    admission: &Admission,
    environment: &Environment,
    request: &QueryRequest,
) -> Result<()> {
    let simulated = environment.runtime.oracle_kind == OracleKind::Simulated;
    let repeats = match request.mode {
        QueryMode::Model => 0,
        QueryMode::Exact => 1,
        QueryMode::Oracle | QueryMode::Hybrid if simulated => request.oracle_samples.max(1),
        QueryMode::Oracle | QueryMode::Hybrid => 0,
    };
    let scene = &environment.runtime.scene;
    let self_pairs = if request.self_distance {
        scene.self_pair_evaluations()
    } else {
        0
    };
    admission.check_query(
        request.configurations.len(),
        repeats,
        scene.pair_evaluations(),
        self_pairs,
    )
}

/// Vertices or points an obstacle of the spec holds.
fn spec_vertices(o: &clearance_api::spec::ObstacleSpec) -> u64 {
    let polygon = o.polygon.as_ref().map_or(0, Vec::len);
    let convex = o.convex.as_ref().map_or(0, |c| c.points.len());
    let cloud = o.points.as_ref().map_or(0, |p| p.positions.len());
    (polygon + convex + cloud) as u64
}

/// An obstacle's pair evaluations per robot shape (a point cloud: the depth of its
/// hierarchy), as [`Scene::pair_evaluations`](clearance_core::geometry::Scene::pair_evaluations)
/// counts them.
fn spec_weight(o: &clearance_api::spec::ObstacleSpec) -> u64 {
    match &o.points {
        Some(p) => 1 + (p.positions.len().max(1) as f64).log2().ceil() as u64,
        None => 1,
    }
}

/// Bytes of URDF text and of decoded meshes in the spec (base64 decodes to 3/4 of its text).
fn urdf_bytes(spec: &EnvironmentSpec) -> u64 {
    let text = spec.robot.urdf.as_ref().map_or(0, String::len) as u64;
    let meshes: u64 = spec
        .robot
        .meshes
        .iter()
        .flatten()
        .map(|(_, data)| (data.len() as u64) / 4 * 3)
        .sum();
    text.saturating_add(meshes)
}

/// Estimated peak bytes of a fit of `samples` samples.
fn fit_bytes(kind: ModelKind, samples: u64, field_points: u64) -> u64 {
    match kind {
        ModelKind::Gp => 16u64.saturating_mul(samples.saturating_mul(samples)),
        ModelKind::Field => FIELD_POINT_BYTES
            .saturating_mul(samples)
            .saturating_mul(field_points),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn spec(samples: usize, obstacles: usize) -> EnvironmentSpec {
        let square = json!({"polygon": [[2.5, -0.5], [3.5, -0.5], [3.5, 0.5], [2.5, 0.5]]});
        let value = json!({
            "robot": {"links": [{"length": 1.0, "width": 0.2}, {"length": 1.0, "width": 0.2}]},
            "obstacles": vec![square; obstacles],
            "oracle": {"kind": "simulated", "noise_std": 0.02, "seed": 1},
            "model": {"kernel": "fk", "hyperparameters": null, "max_samples": 20000},
            "training": {"samples": samples, "seed": 1}
        });
        EnvironmentSpec::parse(&value).expect("valid spec")
    }

    #[test]
    fn the_largest_gp_put_is_refused_under_a_gibibyte_and_small_ones_pass() {
        let admission = Admission::default();
        let err = admission.check_fit(ModelKind::Gp, 20_000, 0).unwrap_err();
        assert!(matches!(err, RegistryError::TooCostly(_)), "{err}");
        assert!(err.to_string().contains("--max-request-memory-mb"), "{err}");
        admission
            .check_fit(ModelKind::Gp, 3000, 0)
            .expect("3000 samples fit");
        admission
            .check_fit(ModelKind::Field, 20_000, 140)
            .expect("a field of 20,000 samples fits");
    }

    #[test]
    fn many_obstacles_cost_memory_and_geometry() {
        let admission = Admission {
            max_memory_bytes: 64 << 20,
            max_distance_evaluations: 1_000_000,
        };
        assert!(admission.check_spec(&spec(0, 200_000)).is_err());
        admission
            .check_spec(&spec(0, 1000))
            .expect("a thousand obstacles");
        assert!(admission.check_query(100, 1, 2 * 200_000, 0).is_err());
        admission.check_query(100, 1, 2 * 1000, 0).expect("small");
        assert!(admission.check_spec(&spec(1000, 1000)).is_err());
    }

    #[test]
    fn appends_cost_their_new_rows_unless_the_model_is_refitted() {
        let admission = Admission::default();
        admission
            .check_append(ModelKind::Gp, 19_000, 500, 20_000, false, 0)
            .expect("500 rows onto 19,000");
        assert!(admission
            .check_append(ModelKind::Gp, 19_000, 500, 20_000, true, 0)
            .is_err());
        assert!(admission
            .check_append(ModelKind::Gp, 19_800, 500, 20_000, false, 0)
            .is_err());
    }
}
