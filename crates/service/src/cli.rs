//! Command-line pieces shared by `clearance plan` and `clearance-bench planning`: the
//! planner's flags, declared once ([`PlannerFlags`], flattened into both commands).

use clearance_core::planning::rrt::RrtOptions;
use clearance_core::planning::{Formulation, PlanOptions};

/// The planner's flags: the same names, defaults and meaning in `clearance plan` and in
/// `clearance-bench planning`.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct PlannerFlags {
    /// What the optimiser minimises: `clearance` (the shortest end-effector path with
    /// d >= d_min + margin) or `maximize` (exp(-min d) L, same constraints). Default
    /// `clearance`; `clearance-bench planning` runs both when it is not given.
    #[arg(long, value_name = "clearance|maximize")]
    pub objective: Option<Formulation>,
    /// The clearance to keep and to certify along the whole path.
    #[arg(long, default_value_t = 0.2)]
    pub d_min: f64,
    /// Extra clearance the optimiser plans with (d_min + margin); the certificate is for d_min.
    #[arg(long, default_value_t = 0.03)]
    pub margin: f64,
    /// Largest joint step between waypoints (radians, per joint).
    #[arg(long, default_value_t = 0.2)]
    pub dq: f64,
    /// Fewest waypoints, start and goal included (more when the seed needs them at --dq).
    #[arg(long, default_value_t = 40)]
    pub waypoints: usize,
    /// Optimiser constraint points inside every segment (besides the waypoints).
    #[arg(long, default_value_t = 3)]
    pub segment_points: usize,
    /// Most QPs per optimisation.
    #[arg(long, default_value_t = 100)]
    pub max_iterations: usize,
    /// Confidence of the whole path's certificate, in (0, 1). Every single bound is asked at
    /// 1 - (1 - confidence) / (check-points * (repairs + 1)) (Bonferroni).
    #[arg(long, default_value_t = 0.95)]
    pub confidence: f64,
    /// One-sided confidence of the lower bound the optimiser plans on (with --plan-on
    /// lower-bound; also the hybrid's policy). Higher: longer paths that keep further from
    /// where the model is unsure and certify with fewer sensor readings.
    #[arg(long, default_value_t = 0.99)]
    pub plan_confidence: f64,
    /// Most bounds one certificate may compute (check points; a sensor reading where the model
    /// bound was not enough, and every re-reading, count again).
    #[arg(long, default_value_t = 2000)]
    pub check_points: usize,
    /// Most repairs (re-optimisations with constraints where the certificate failed).
    #[arg(long, default_value_t = 8)]
    pub repairs: usize,
    /// Sensor readings averaged per check point the model cannot certify (N_d).
    #[arg(long, default_value_t = 5)]
    pub oracle_samples: usize,
    /// Seed of the RRT.
    #[arg(long, default_value_t = 0)]
    pub rrt_seed: u64,
    /// The RRT gives up after this many nodes (both trees together).
    #[arg(long, default_value_t = 4000)]
    pub rrt_nodes: usize,
    /// RRT extensions per round (one model call for the extensions, two for the connections).
    #[arg(long, default_value_t = 8)]
    pub rrt_batch: usize,
}

impl Default for PlannerFlags {
    fn default() -> Self {
        let o = PlanOptions::default();
        Self {
            objective: None,
            d_min: o.d_min,
            margin: o.margin,
            dq: o.dq,
            waypoints: o.waypoints,
            segment_points: o.segment_points,
            max_iterations: o.max_iterations,
            confidence: o.confidence,
            plan_confidence: o.planning_confidence,
            check_points: o.max_check_points,
            repairs: o.max_repairs,
            oracle_samples: 5,
            rrt_seed: o.rrt.seed,
            rrt_nodes: o.rrt.max_nodes,
            rrt_batch: o.rrt.batch,
        }
    }
}

impl PlannerFlags {
    /// The planner's options for `objective` (the flag's, when given, wins).
    pub fn options(&self, objective: Formulation) -> PlanOptions {
        PlanOptions {
            objective: self.objective.unwrap_or(objective),
            d_min: self.d_min,
            margin: self.margin,
            dq: self.dq,
            waypoints: self.waypoints,
            segment_points: self.segment_points,
            max_iterations: self.max_iterations,
            confidence: self.confidence,
            planning_confidence: self.plan_confidence,
            max_check_points: self.check_points,
            max_repairs: self.repairs,
            rrt: RrtOptions {
                seed: self.rrt_seed,
                max_nodes: self.rrt_nodes,
                batch: self.rrt_batch,
                ..RrtOptions::default()
            },
            ..PlanOptions::default()
        }
    }

    /// The objectives to run: the flag's, or `all` when it is not given.
    pub fn objectives(&self, all: &[Formulation]) -> Vec<Formulation> {
        match self.objective {
            Some(f) => vec![f],
            None => all.to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        flags: PlannerFlags,
    }

    #[test]
    fn defaults_are_the_planners() {
        let cli = Cli::try_parse_from(["x"]).unwrap();
        assert_eq!(cli.flags, PlannerFlags::default());
        let o = cli.flags.options(Formulation::Clearance);
        let d = PlanOptions::default();
        assert_eq!(o.d_min, d.d_min);
        assert_eq!(o, d);
        assert_eq!(o.rrt, d.rrt);
        let cli = Cli::try_parse_from(["x", "--objective", "maximize", "--rrt-seed", "7"]).unwrap();
        let o = cli.flags.options(Formulation::Clearance);
        assert_eq!(o.objective, Formulation::Maximize);
        assert_eq!(o.rrt.seed, 7);
        assert_eq!(
            cli.flags.objectives(&Formulation::ALL),
            vec![Formulation::Maximize]
        );
        assert!(Cli::try_parse_from(["x", "--objective", "fast"]).is_err());
    }
}
