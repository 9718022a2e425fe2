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
//! for the planar arm's links and obstacles; `solid` and `points` for 3D obstacles), so that
//! the page draws what the server poses and a robot of another kind brings shapes of other
//! kinds, not another page. A robot given by URDF brings its collision shapes once, as
//! triangles in their own frames (the scene's `robot_shapes`: the page needs no geometry of
//! its own), and each pose only places them.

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
use clearance_core::geometry::spatial::{self, Surface};
use clearance_core::geometry::{PlanarScene, Scene, SolidObstacle, SpatialScene};
use clearance_core::robot::spatial::{Kinematics, SpatialRobot};
use clearance_core::robot::{Arm, Robot};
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

/// The most points of one point cloud the scene carries (an even stride through the cloud
/// beyond it): enough to see its shape, few enough to redraw while orbiting.
pub const MAX_SCENE_CLOUD_POINTS: usize = 5000;

/// A shape to draw, named by its kind as the spec names obstacles.
#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// A convex polygon's vertices, in order.
    Polygon(Vec<[f64; 2]>),
    /// A solid obstacle's surface as triangles, in the world frame.
    Solid(SolidView),
    /// A point cloud's spheres.
    Points(PointsView),
}

/// A solid's surface as triangles.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SolidView {
    /// What the spec made it from (`box`, `cylinder`, `sphere`, `capsule`, `convex`).
    pub kind: &'static str,
    /// The surface's vertices.
    pub vertices: Vec<[f64; 3]>,
    /// Three indices into `vertices` per triangle.
    pub triangles: Vec<[u32; 3]>,
}

/// A point cloud: a sphere of `radius` at every position.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PointsView {
    /// Centres in the world frame, of at most [`MAX_SCENE_CLOUD_POINTS`] points (an even
    /// stride).
    pub positions: Vec<[f64; 3]>,
    /// Every sphere's radius.
    pub radius: f64,
    /// Points in the cloud.
    pub total: usize,
}

/// One collision shape of a robot given by URDF, in its own frame: the pose endpoint places
/// it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RobotShapeView {
    /// The link it belongs to.
    pub link: String,
    /// What it was made from (`box`, `cylinder`, `capsule`, `sphere`, `convex_hull`).
    pub kind: &'static str,
    /// The surface's vertices in the shape's frame.
    pub vertices: Vec<[f64; 3]>,
    /// Three indices into `vertices` per triangle.
    pub triangles: Vec<[u32; 3]>,
}

/// Where a shape is: a position and a unit quaternion `[x, y, z, w]` (the spec's
/// convention), from the shape's frame to the world frame.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Placement {
    /// The translation.
    pub position: [f64; 3],
    /// The rotation.
    pub orientation: [f64; 4],
}

/// The training samples to draw: where each configuration put the arm's end, and its label.
#[derive(Debug, Serialize)]
pub struct SampleTips {
    /// Samples in the training set.
    pub total: usize,
    /// End positions (2 or 3 coordinates), of at most [`MAX_SCENE_SAMPLES`] samples (an even
    /// stride).
    pub tips: Vec<Vec<f64>>,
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
    /// 2 for the planar arm, 3 for a robot given by URDF.
    pub dimensions: u8,
    /// One name per joint.
    pub joints: Vec<String>,
    /// One `[low, high]` per joint.
    pub joint_limits: Vec<(f64, f64)>,
    /// The obstacles.
    pub obstacles: Vec<Shape>,
    /// A 3D robot's collision shapes, in the order of the pose endpoint's `shapes` (absent for
    /// the planar arm, whose links the pose endpoint draws).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robot_shapes: Option<Vec<RobotShapeView>>,
    /// A box holding everything the arm can reach and every obstacle: `[min, max]` (2 or 3
    /// coordinates each).
    pub extent: [Vec<f64>; 2],
    /// Whether the exact geometry answers (`mode: exact`; a simulated sensor).
    pub exact: bool,
    /// Whether the page's planner plans for this robot (planar arms only so far).
    pub plannable: bool,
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
    let view = tokio::task::spawn_blocking(move || scene_view(&environment))
        .await
        .map_err(|e| ApiError::Internal(format!("worker failed: {e}")))??;
    Ok(Json(view))
}

/// The robot and scene to draw, of either kind.
enum Drawable<'a> {
    Planar(&'a Arm, &'a PlanarScene),
    Spatial(&'a SpatialRobot, &'a SpatialScene),
}

fn drawable(environment: &Environment) -> Result<Drawable<'_>, ApiError> {
    let runtime = &environment.runtime;
    match (&runtime.robot, &*runtime.scene) {
        (Robot::Planar(arm), Scene::Planar(scene)) => Ok(Drawable::Planar(arm, scene)),
        (Robot::Spatial(robot), Scene::Spatial(scene)) => Ok(Drawable::Spatial(robot, scene)),
        _ => Err(ApiError::Internal(
            "the environment's robot and scene are of different kinds".into(),
        )),
    }
}

/// An even stride through `0..n` of at most `max` indices.
fn stride(n: usize, max: usize) -> Vec<usize> {
    (0..n).step_by(n.div_ceil(max).max(1)).collect()
}

fn scene_view(environment: &Environment) -> Result<SceneView, ApiError> {
    let runtime = &environment.runtime;
    let configurations = environment.model.configurations();
    let labels = environment.model.distances();
    let shown = stride(configurations.len(), MAX_SCENE_SAMPLES);
    let common = |dimensions, joints, obstacles, robot_shapes, extent, tips| SceneView {
        name: environment.name.clone(),
        model_version: environment.model_version,
        dimensions,
        joints,
        joint_limits: runtime.robot.joint_limits().to_vec(),
        obstacles,
        robot_shapes,
        extent,
        exact: runtime.oracle_kind == OracleKind::Simulated,
        plannable: dimensions == 2,
        samples: SampleTips {
            total: configurations.len(),
            tips,
            distances: shown.iter().map(|&i| labels[i]).collect(),
        },
    };
    Ok(match drawable(environment)? {
        Drawable::Planar(arm, scene) => {
            let obstacles: Vec<Shape> = scene
                .obstacles()
                .iter()
                .map(|o| Shape::Polygon(o.vertices().to_vec()))
                .collect();
            let reach = arm.reach();
            let (mut lo, mut hi) = (vec![-reach; 2], vec![reach; 2]);
            for v in scene.obstacles().iter().flat_map(|o| o.vertices()) {
                for k in 0..2 {
                    lo[k] = lo[k].min(v[k]);
                    hi[k] = hi[k].max(v[k]);
                }
            }
            let tips = shown
                .iter()
                .map(|&i| arm.end_effector(&configurations[i]).to_vec())
                .collect();
            let joints = (1..=arm.dof()).map(|i| format!("q{i}")).collect();
            common(2, joints, obstacles, None, [lo, hi], tips)
        }
        Drawable::Spatial(robot, scene) => {
            let obstacles = scene.obstacles().iter().map(solid_view).collect();
            let shapes = robot
                .shapes()
                .iter()
                .map(|s| {
                    let surface = spatial::surface(&*s.shape).ok_or_else(|| {
                        ApiError::Internal(format!("no surface for a {}", s.kind.as_str()))
                    })?;
                    Ok(RobotShapeView {
                        link: robot.links()[s.link].name.clone(),
                        kind: s.kind.as_str(),
                        vertices: surface.vertices,
                        triangles: surface.triangles,
                    })
                })
                .collect::<Result<Vec<_>, ApiError>>()?;
            let reach = robot.reach();
            let (mut lo, mut hi) = (vec![-reach; 3], vec![reach; 3]);
            for o in scene.obstacles() {
                let (min, max) = (o.aabb().mins.to_array(), o.aabb().maxs.to_array());
                for k in 0..3 {
                    lo[k] = lo[k].min(min[k]);
                    hi[k] = hi[k].max(max[k]);
                }
            }
            let tips = shown
                .iter()
                .map(|&i| robot.end_effector(&configurations[i]).to_vec())
                .collect();
            let joints = robot.joint_names().to_vec();
            common(3, joints, obstacles, Some(shapes), [lo, hi], tips)
        }
    })
}

/// A 3D obstacle to draw: its surface, or a point cloud's centres (an even stride).
fn solid_view(obstacle: &SolidObstacle) -> Shape {
    if let Some((centres, radius)) = obstacle.cloud() {
        let total = centres.len();
        return Shape::Points(PointsView {
            positions: stride(total, MAX_SCENE_CLOUD_POINTS)
                .into_iter()
                .map(|i| centres[i])
                .collect(),
            radius,
            total,
        });
    }
    let surface = obstacle.surface().unwrap_or(Surface {
        vertices: Vec::new(),
        triangles: Vec::new(),
    });
    Shape::Solid(SolidView {
        kind: obstacle.kind(),
        vertices: surface.vertices,
        triangles: surface.triangles,
    })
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
    /// A 3D robot's collision shape (an index into the scene's `robot_shapes`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shape: Option<usize>,
    /// The obstacle.
    pub obstacle: usize,
    /// Witness point on the link (2 or 3 coordinates).
    pub point: Vec<f64>,
    /// Unit normal from the link towards the obstacle.
    pub normal: Vec<f64>,
}

/// The arm at one configuration.
#[derive(Debug, Serialize)]
pub struct PoseView {
    /// The planar arm: every link's collision shape, in the world frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub links: Option<Vec<Shape>>,
    /// A 3D robot: where each of the scene's `robot_shapes` is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shapes: Option<Vec<Placement>>,
    /// The end of the last link (the tip link's origin in 3D).
    pub tip: Vec<f64>,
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
        .map_err(|e| ApiError::Internal(format!("worker failed: {e}")))??;
    Ok(Json(poses))
}

fn poses(
    environment: &Arc<Environment>,
    configurations: &[Vec<f64>],
    exact: bool,
) -> Result<PoseAnswer, ApiError> {
    let poses = match drawable(environment)? {
        Drawable::Planar(arm, scene) => configurations
            .par_iter()
            .with_min_len(16)
            .map(|q| planar_pose(arm, scene, q, exact))
            .collect(),
        Drawable::Spatial(robot, scene) => configurations
            .par_iter()
            .with_min_len(16)
            .map_init(
                || Kinematics::new(robot),
                |k, q| spatial_pose(robot, scene, k, q, exact),
            )
            .collect(),
    };
    Ok(PoseAnswer {
        model_version: environment.model_version,
        poses,
    })
}

fn planar_pose(arm: &Arm, scene: &PlanarScene, q: &[f64], exact: bool) -> PoseView {
    PoseView {
        links: Some(
            arm.link_poses(q)
                .iter()
                .zip(arm.links())
                .map(|(&(centre, angle), link)| {
                    Shape::Polygon(rectangle(centre, angle, link.length, link.width))
                })
                .collect(),
        ),
        shapes: None,
        tip: arm.end_effector(q).to_vec(),
        closest: exact
            .then(|| scene.closest(q))
            .flatten()
            .map(|c| ClosestView {
                distance: c.distance,
                link: c.link,
                shape: None,
                obstacle: c.obstacle,
                point: c.point_on_link.to_vec(),
                normal: c.normal.to_vec(),
            }),
    }
}

/// A 3D robot at `q`: every shape's placement, and the nearest pair as the exact query finds
/// it (the same placement and search, so the same distance bit for bit).
fn spatial_pose(
    robot: &SpatialRobot,
    scene: &SpatialScene,
    k: &mut Kinematics,
    q: &[f64],
    exact: bool,
) -> PoseView {
    robot.place(q, k);
    let shapes = k
        .shapes
        .iter()
        .map(|p| Placement {
            position: p.translation.to_array(),
            orientation: p.rotation.to_array(),
        })
        .collect();
    let closest = exact.then(|| scene.nearest(k)).flatten().map(|n| {
        let (point, normal) = spatial::witness_of(scene, k, &n)
            .map_or((Vec::new(), Vec::new()), |(p, v)| (p.to_vec(), v.to_vec()));
        ClosestView {
            distance: n.distance,
            link: robot.shapes()[n.shape].link,
            shape: Some(n.shape),
            obstacle: n.other,
            point,
            normal,
        }
    });
    PoseView {
        links: None,
        shapes: Some(shapes),
        tip: k.links[robot.tip()].translation.to_array().to_vec(),
        closest,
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
