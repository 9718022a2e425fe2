//! The page at `GET /ui`: the environments, one environment's scene with its model's answers
//! under sliders, C-space slices and planned paths, in a browser.
//!
//! The page is three files compiled into the binary (`crates/service/ui/`: `index.html`,
//! `app.js`, `app.css`; no framework, nothing fetched from elsewhere) and needs no token;
//! everything it shows comes from requests that do:
//!
//! - the contract's own routes (`GET /v1/environments`, `GET /v1/environments/{name}`,
//!   `POST /v1/environments/{name}/query`): the readouts and the slices are the answers any
//!   client gets;
//! - three routes of the page's own under `/ui/api/` (documented in `proto/openapi.yaml` as
//!   UI endpoints, outside the contract), behind the same layers as `/v1` (token, readiness,
//!   body deadline, concurrency permit, request timeout): the geometry to draw
//!   ([`scene`], [`pose`]) and a planned path ([`plan`](plan::plan)).
//!
//! `GET /ui/config` (no token) tells the page whether to ask for one before its first data
//! request, so that no request of an unauthorised page fails.
//!
//! The drawing vocabulary is the spec's: a shape is an object named by its kind (`polygon`
//! for the planar arm's links and obstacles), so that the page draws what the server poses
//! and a robot of another kind brings shapes of other kinds, not another page.

pub mod plan;

use super::error::ApiError;
use super::extract::{ApiJson, EnvName};
use super::AppState;
use crate::registry::{admission, Environment, OracleKind, RegistryError};
use axum::extract::State;
use axum::http::{header, HeaderName, HeaderValue};
use axum::response::{IntoResponse, Response};
use axum::Json;
use clearance_api::query::{QueryMode, QueryRequest};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

const INDEX_HTML: &str = include_str!("../../../ui/index.html");
const APP_JS: &str = include_str!("../../../ui/app.js");
const APP_CSS: &str = include_str!("../../../ui/app.css");

/// What the page may load and reach: its own files and its own origin, nothing else (no
/// inline script, no frames of it elsewhere).
const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; \
     style-src 'self'; img-src 'self' data:; connect-src 'self'; base-uri 'none'; \
     form-action 'none'; frame-ancestors 'none'";

/// The most training samples whose end positions the scene carries (an even stride through
/// the training set beyond it).
pub const MAX_SCENE_SAMPLES: usize = 5000;

fn asset(content_type: &'static str, body: &'static str) -> Response {
    let headers = [
        (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
        (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
        (
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        ),
        (
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(CONTENT_SECURITY_POLICY),
        ),
        (
            HeaderName::from_static("referrer-policy"),
            HeaderValue::from_static("no-referrer"),
        ),
    ];
    (headers, body).into_response()
}

/// `GET /ui`: the page.
pub async fn page() -> Response {
    asset("text/html; charset=utf-8", INDEX_HTML)
}

/// `GET /ui/app.js`: the page's script.
pub async fn script() -> Response {
    asset("text/javascript; charset=utf-8", APP_JS)
}

/// `GET /ui/app.css`: the page's style sheet.
pub async fn style() -> Response {
    asset("text/css; charset=utf-8", APP_CSS)
}

/// `GET /ui/config`: what the page needs before its first data request.
pub async fn config(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(serde_json::json!({
        "token_required": state.api_token().is_some(),
        "max_batch": state.args().max_batch,
        "version": env!("CARGO_PKG_VERSION"),
    }))
}

/// A shape to draw, named by its kind as the spec names obstacles.
#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// A convex polygon's vertices, in order.
    Polygon(Vec<[f64; 2]>),
}

/// The training samples to draw: where each configuration put the arm's end, and its label.
#[derive(Debug, Serialize)]
pub struct SampleTips {
    /// Samples in the training set.
    pub total: usize,
    /// End positions, of at most [`MAX_SCENE_SAMPLES`] samples (an even stride).
    pub tips: Vec<[f64; 2]>,
    /// Their distance labels.
    pub distances: Vec<f64>,
}

/// `GET /ui/api/environments/{name}/scene`'s answer: what stays put while the arm moves.
#[derive(Debug, Serialize)]
pub struct SceneView {
    /// The environment.
    pub name: String,
    /// The version drawn.
    pub model_version: u64,
    /// 2 for the planar arm.
    pub dimensions: u8,
    /// One name per joint.
    pub joints: Vec<String>,
    /// One `[low, high]` per joint.
    pub joint_limits: Vec<(f64, f64)>,
    /// The obstacles.
    pub obstacles: Vec<Shape>,
    /// A box holding everything the arm can reach and every obstacle: `[min, max]`.
    pub extent: [[f64; 2]; 2],
    /// Whether the exact geometry answers (`mode: exact`; a simulated sensor).
    pub exact: bool,
    /// The training set's end positions.
    pub samples: SampleTips,
}

/// `GET /ui/api/environments/{name}/scene`.
pub async fn scene(
    State(state): State<AppState>,
    EnvName(name): EnvName,
) -> Result<Json<SceneView>, ApiError> {
    clearance_api::names::validate_name(&name).map_err(RegistryError::from)?;
    let environment = state.registry().served(&name)?;
    Ok(Json(scene_view(&environment)))
}

fn scene_view(environment: &Environment) -> SceneView {
    let runtime = &environment.runtime;
    let arm = &runtime.arm;
    let obstacles: Vec<Shape> = runtime
        .scene
        .obstacles()
        .iter()
        .map(|o| Shape::Polygon(o.vertices().to_vec()))
        .collect();
    let reach = arm.reach();
    let (mut lo, mut hi) = ([-reach, -reach], [reach, reach]);
    for v in runtime.scene.obstacles().iter().flat_map(|o| o.vertices()) {
        for k in 0..2 {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
        }
    }
    let configurations = environment.model.configurations();
    let labels = environment.model.distances();
    let stride = configurations.len().div_ceil(MAX_SCENE_SAMPLES).max(1);
    let shown: Vec<usize> = (0..configurations.len()).step_by(stride).collect();
    SceneView {
        name: environment.name.clone(),
        model_version: environment.model_version,
        dimensions: 2,
        joints: (1..=arm.dof()).map(|i| format!("q{i}")).collect(),
        joint_limits: arm.joint_limits().to_vec(),
        obstacles,
        extent: [lo, hi],
        exact: runtime.oracle_kind == OracleKind::Simulated,
        samples: SampleTips {
            total: configurations.len(),
            tips: shown
                .iter()
                .map(|&i| arm.end_effector(&configurations[i]))
                .collect(),
            distances: shown.iter().map(|&i| labels[i]).collect(),
        },
    }
}

/// `POST /ui/api/environments/{name}/pose`'s body.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseRequest {
    /// Configurations to pose, 1 to `--max-batch`.
    pub configurations: Vec<Vec<f64>>,
}

/// The nearest link-obstacle pair of a pose (the exact geometry).
#[derive(Debug, Serialize)]
pub struct ClosestView {
    /// Signed distance.
    pub distance: f64,
    /// The link.
    pub link: usize,
    /// The obstacle.
    pub obstacle: usize,
    /// Witness point on the link.
    pub point: [f64; 2],
    /// Unit normal from the link towards the obstacle.
    pub normal: [f64; 2],
}

/// The arm at one configuration.
#[derive(Debug, Serialize)]
pub struct PoseView {
    /// Every link's collision shape, in the world frame.
    pub links: Vec<Shape>,
    /// The end of the last link.
    pub tip: [f64; 2],
    /// The nearest pair, where the exact geometry answers and there are obstacles.
    pub closest: Option<ClosestView>,
}

/// `POST /ui/api/environments/{name}/pose`'s answer, one pose per configuration.
#[derive(Debug, Serialize)]
pub struct PoseAnswer {
    /// The version whose geometry posed them.
    pub model_version: u64,
    /// The poses.
    pub poses: Vec<PoseView>,
}

/// `POST /ui/api/environments/{name}/pose`: the arm's shapes at each configuration, with the
/// nearest pair (as `mode: exact` finds it) for a simulated sensor. Checked and admitted as
/// an exact query of the same configurations.
pub async fn pose(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    ApiJson(request): ApiJson<PoseRequest>,
) -> Result<Json<PoseAnswer>, ApiError> {
    clearance_api::names::validate_name(&name).map_err(RegistryError::from)?;
    let environment = state.registry().served(&name)?;
    let options = state.registry().options();
    let n = request.configurations.len();
    if n == 0 {
        return Err(RegistryError::InvalidConfiguration(
            "configurations must hold at least one configuration".into(),
        )
        .into());
    }
    if n > options.max_batch {
        return Err(RegistryError::BatchTooLarge {
            got: n,
            max: options.max_batch,
        }
        .into());
    }
    environment
        .model
        .check_configurations(&request.configurations)
        .map_err(|e| RegistryError::InvalidConfiguration(e.to_string()))?;
    let exact = environment.runtime.oracle_kind == OracleKind::Simulated;
    let query = QueryRequest::new(request.configurations).mode(QueryMode::Exact);
    if exact {
        admission::check_query_request(&options.admission, &environment, &query)?;
    }
    let configurations = query.configurations;
    let poses = tokio::task::spawn_blocking(move || poses(&environment, &configurations, exact))
        .await
        .map_err(|e| ApiError::Internal(format!("worker failed: {e}")))?;
    Ok(Json(poses))
}

fn poses(environment: &Arc<Environment>, configurations: &[Vec<f64>], exact: bool) -> PoseAnswer {
    let arm = &environment.runtime.arm;
    let scene = &environment.runtime.scene;
    let poses = configurations
        .par_iter()
        .with_min_len(16)
        .map(|q| PoseView {
            links: arm
                .link_poses(q)
                .iter()
                .zip(arm.links())
                .map(|(&(centre, angle), link)| {
                    Shape::Polygon(rectangle(centre, angle, link.length, link.width))
                })
                .collect(),
            tip: arm.end_effector(q),
            closest: exact
                .then(|| scene.closest(q))
                .flatten()
                .map(|c| ClosestView {
                    distance: c.distance,
                    link: c.link,
                    obstacle: c.obstacle,
                    point: c.point_on_link,
                    normal: c.normal,
                }),
        })
        .collect();
    PoseAnswer {
        model_version: environment.model_version,
        poses,
    }
}

/// The corners of a `length` x `width` rectangle centred at `centre`, its long axis at
/// `angle`: the link's collision shape (`clearance_core::geometry::Scene`'s cuboid).
fn rectangle(centre: [f64; 2], angle: f64, length: f64, width: f64) -> Vec<[f64; 2]> {
    let (sin, cos) = angle.sin_cos();
    let (a, b) = (length / 2.0, width / 2.0);
    [(a, b), (-a, b), (-a, -b), (a, -b)]
        .iter()
        .map(|&(u, v)| [centre[0] + u * cos - v * sin, centre[1] + u * sin + v * cos])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_rectangle_has_its_length_along_its_angle() {
        let corners = rectangle([1.0, 0.0], std::f64::consts::FRAC_PI_2, 2.0, 0.2);
        let expected = [[0.9, 1.0], [0.9, -1.0], [1.1, -1.0], [1.1, 1.0]];
        for (c, e) in corners.iter().zip(expected) {
            assert!(
                (c[0] - e[0]).abs() < 1e-12 && (c[1] - e[1]).abs() < 1e-12,
                "{corners:?}"
            );
        }
    }
}
