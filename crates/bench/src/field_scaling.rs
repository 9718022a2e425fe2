//! The workspace field's part of `clearance bench scaling`: its training cost and its query
//! cost against the training-set size N (the query should not depend on N), and the helpers
//! the obstacles table uses for its field columns.

use super::measure::{best_time, micros_per, sig, Table};
use super::workload::{one_thread, paper_samples, BATCH};
use super::BenchError;
use clearance_core::field::{FieldModel, FieldSettings};
use clearance_core::robot::Arm;
use clearance_core::sampling::uniform_configurations;
use std::sync::Arc;
use std::time::Duration;

/// The smoothing of the fits with a given smoothing (the value cross-validation picks on the
/// paper's protocol at N = 500 lies between 1e-5 and 1e-4).
pub const GIVEN_SMOOTHING: f64 = 1e-4;
/// The confidence of the timed lower bounds.
pub const CONFIDENCE: f64 = 0.95;

/// Settings with the smoothing given, everything else at its default.
fn given() -> FieldSettings {
    FieldSettings {
        smoothing: Some(GIVEN_SMOOTHING),
        ..FieldSettings::default()
    }
}

/// A field fitted with [`GIVEN_SMOOTHING`] (the calibration's fold fits included).
pub fn fit_given(
    arm: &Arc<Arm>,
    qs: Vec<Vec<f64>>,
    ys: Vec<f64>,
) -> Result<FieldModel, BenchError> {
    Ok(FieldModel::fit(arm.clone(), &given(), qs, ys)?)
}

/// The fastest batch times of the mean and of mean + lower bound (at [`CONFIDENCE`]) of
/// `test` in `pool`.
pub fn query_times(
    pool: &rayon::ThreadPool,
    model: &FieldModel,
    test: &[Vec<f64>],
    budget: Duration,
) -> Result<(Duration, Duration), BenchError> {
    model.predict(test, CONFIDENCE)?; // fails early if the bound does not exist
    let mean = best_time(budget, 50, || {
        std::hint::black_box(pool.install(|| model.predict_mean(test)));
    });
    let full = best_time(budget, 50, || {
        let answers = pool.install(|| model.predict(test, CONFIDENCE));
        std::hint::black_box(answers.map(|p| p.lower_bound.len()).unwrap_or(0));
    });
    Ok((mean, full))
}

/// Training and query cost of the field against N on the paper's environment 0.
pub fn field_table(sizes: &[usize], budget: Duration) -> Result<Table, BenchError> {
    let mut t = Table::new(
        "Workspace field: training and query cost against the training-set size N",
        &[
            "N",
            "fit, smoothing given (s)",
            "fit, smoothing cross-validated (s)",
            "append 100 (s)",
            "mean 1T (us)",
            "mean+bound 1T (us)",
            "mean+bound / mean",
            "calibration residuals",
        ],
    );
    let one = one_thread()?;
    for &n in sizes {
        let (scene, mut qs, mut ys) = paper_samples(n + 100, 5)?;
        let arm = scene.arm().expect("a planar scene").clone();
        let (extra_q, extra_y) = (qs.split_off(n), ys.split_off(n));
        // from N = 2000 on, one repetition of each training figure
        let train_budget = if n >= 2000 { Duration::ZERO } else { budget };
        let mut fitted = None;
        let fit = best_time(train_budget, 3, || {
            fitted = Some(fit_given(&arm, qs.clone(), ys.clone()));
        });
        let model = fitted.ok_or("no fit ran")??;
        let cv = best_time(Duration::ZERO, 1, || {
            let m = FieldModel::fit(
                arm.clone(),
                &FieldSettings::default(),
                qs.clone(),
                ys.clone(),
            );
            std::hint::black_box(m.map(|m| m.len()).unwrap_or(0));
        });
        let append = best_time(train_budget, 3, || {
            let m = model.append(extra_q.clone(), extra_y.clone(), None);
            std::hint::black_box(m.map(|m| m.len()).unwrap_or(0));
        });
        let test = uniform_configurations(&arm, BATCH, 6);
        let (mean, full) = query_times(&one, &model, &test, budget)?;
        let s = |d: Duration| d.as_secs_f64();
        t.row(vec![
            n.to_string(),
            sig(s(fit), 3),
            sig(s(cv), 3),
            sig(s(append), 3),
            sig(micros_per(mean, BATCH), 3),
            sig(micros_per(full, BATCH), 3),
            sig(s(full) / s(mean), 3),
            model.calibration_len().to_string(),
        ]);
        eprintln!("field: N = {n} done");
    }
    t.notes.push(format!(
        "Paper's environment 0, 7-DOF arm, noisy labels (eta 0.05), default resolution (0.25) and \
         boundary points (140 per configuration). fit = `FieldModel::fit` with smoothing {} \
         (the 5 fold fits of the calibration and the final fit); cross-validated = default \
         settings (5 candidates x 5 folds, then the final fit), one run; append 100 = the \
         warm-started `append` of 100 samples to the model of N (what an upload does). Query \
         columns: us per configuration, batch {BATCH}, `predict_mean` / `predict` at P = {} in a \
         one-thread rayon pool. Fits run on all cores. From N = 2000 the training figures are \
         one run each.",
        GIVEN_SMOOTHING, CONFIDENCE
    ));
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_field_table_has_finite_figures() {
        let t = field_table(&[40, 60], Duration::from_millis(1)).unwrap();
        assert_eq!(t.rows.len(), 2);
        for row in &t.rows {
            assert_eq!(row.len(), t.headers.len());
            for cell in &row[1..] {
                let x: f64 = cell.parse().unwrap();
                assert!(x.is_finite() && x > 0.0, "{cell}");
            }
        }
        assert_eq!(t.rows[1][7], "60");
    }
}
