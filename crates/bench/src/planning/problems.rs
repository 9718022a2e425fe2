//! What a planning run is asked (the flags of `clearance-bench planning`) and how its problems
//! are drawn: a module of its own so that the narrow passage and the HTTP comparison use them
//! without importing the run that calls them.

use clearance::cli::PlannerFlags;
use clearance_core::geometry::Scene;
use clearance_core::planning::edge_points;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

/// Flags of `clearance-bench planning`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlanningArgs {
    /// Number of random problems (each with its own scene and training set).
    #[arg(long, default_value_t = 20)]
    pub problems: usize,
    /// Where the tables (markdown and JSON) and the figure go.
    #[arg(long, default_value = "bench-results/planning")]
    pub out: PathBuf,
    /// Scene seed of the first problem.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Noisy training samples per problem.
    #[arg(long, default_value_t = 500)]
    pub samples: usize,
    /// Sensor noise standard deviation.
    #[arg(long, default_value_t = 0.05)]
    pub noise: f64,
    /// Only these rows (comma separated keys, see the report); all by default.
    #[arg(long, value_delimiter = ',')]
    pub rows: Vec<String>,
    /// Skip the narrow passage.
    #[arg(long)]
    pub skip_narrow: bool,
    /// Also plan the README example and variants through a local `clearance serve` (this
    /// executable's hidden `serve`) and in-process on the same model, side by side.
    #[arg(long)]
    pub http: bool,
    /// The planner's settings (shared with `clearance plan`).
    #[command(flatten)]
    pub planner: PlannerFlags,
}

/// Picks start and goal: free by `clear` on the truth, end effectors at least 2 from the base
/// and 0.4 to 1.5 rad either side of the obstacle's direction, the straight line between them
/// violating `d_min`.
pub(crate) fn start_and_goal(
    scene: &Scene,
    rng: &mut ChaCha8Rng,
    d_min: f64,
) -> (Vec<f64>, Vec<f64>) {
    let arm = scene.arm().expect("a planar scene");
    let vertices = scene.as_planar().expect("a planar scene").obstacles()[0].vertices();
    let cx = vertices.iter().map(|v| v[0]).sum::<f64>() / vertices.len() as f64;
    let cy = vertices.iter().map(|v| v[1]).sum::<f64>() / vertices.len() as f64;
    let direction = cy.atan2(cx);
    let side = |q: &[f64]| {
        let p = arm.end_effector(q);
        let r = p[0].hypot(p[1]);
        let mut a = p[1].atan2(p[0]) - direction;
        while a > std::f64::consts::PI {
            a -= std::f64::consts::TAU;
        }
        while a < -std::f64::consts::PI {
            a += std::f64::consts::TAU;
        }
        (r, a)
    };
    let draw = |sign: f64, rng: &mut ChaCha8Rng| loop {
        let q = arm.sample_uniform(rng);
        let (r, a) = side(&q);
        if r >= 2.0
            && (0.4..=1.5).contains(&(sign * a))
            && scene.signed_distance(&q) >= d_min + 0.15
        {
            return q;
        }
    };
    let mut fallback = None;
    for _ in 0..200 {
        let (start, goal) = (draw(-1.0, rng), draw(1.0, rng));
        let blocked = edge_points(&start, &goal, 0.02)
            .iter()
            .any(|q| scene.signed_distance(q) < d_min);
        if blocked {
            return (start, goal);
        }
        fallback.get_or_insert((start, goal));
    }
    fallback.expect("200 draws")
}
