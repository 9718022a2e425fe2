//! The cross-conformal lower bound.
//!
//! Calibration residuals `r_i = mu_oof(q_i) - y_i` (positive: the model over-predicts, the
//! unsafe side) come from models that did not see sample `i`. At confidence `P` the bound is
//! `lower_bound(q) = mu(q) - Q`, with `Q` the `k`-th smallest residual, `k = ceil((n + 1) P)`
//! (the split-conformal rank: for a query exchangeable with the calibration samples,
//! `P(y >= mu - Q) >= P`). When `k > n` no finite quantile exists and the request is an error
//! (never a silent `-inf`). `Q` is never taken below 0, so the bound never exceeds the mean.
//!
//! Optionally the residuals are split into bands of predicted distance ("Mondrian" conformal):
//! bands on the out-of-fold prediction, merged upwards with their neighbour until each holds at
//! least `max(min_per_band, ceil(1 / (1 - P)))` residuals (the last band merged downwards), and
//! a query uses the quantile of the band its prediction falls in. Every band keeps the
//! guarantee on its own; the bound then steps where the band changes.

use crate::error::{CoreError, Result};

/// The rank `k = ceil((n + 1) P)` of the conformal quantile among `n` sorted residuals, or
/// `None` when `k > n`.
pub(crate) fn rank(n: usize, confidence: f64) -> Option<usize> {
    let k = ((n as f64 + 1.0) * confidence).ceil();
    (k >= 1.0 && k <= n as f64).then_some(k as usize)
}

/// The fewest residuals for which [`rank`] exists at `confidence`.
pub(crate) fn residuals_needed(confidence: f64) -> usize {
    if !(confidence > 0.0 && confidence < 1.0) {
        return usize::MAX;
    }
    let guess = (confidence / (1.0 - confidence)).floor();
    if guess > 1e15 {
        return usize::MAX;
    }
    // the exact answer is within a step of the guess; search upwards from below it
    let mut n = (guess as usize).saturating_sub(2).max(1);
    while rank(n, confidence).is_none() {
        n += 1;
    }
    n
}

/// Checks that `confidence` lies in `(0, 1)`.
pub(crate) fn check_confidence(confidence: f64) -> Result<()> {
    if confidence > 0.0 && confidence < 1.0 {
        Ok(())
    } else {
        Err(CoreError::InvalidArgument(format!(
            "confidence must lie strictly between 0 and 1, got {confidence}"
        )))
    }
}

/// The residuals, sorted within every contiguous range of bands so that a quantile at any
/// confidence is one index lookup.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Conformal {
    edges: Vec<f64>,
    min_per_band: usize,
    counts: Vec<usize>,
    /// Sorted residuals of bands `a..=b` at `a * bands + b`.
    sorted: Vec<Vec<f64>>,
    /// Root mean square of the residuals of bands `a..=b`.
    rms: Vec<f64>,
}

/// The quantile per merged band at one confidence.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Plan {
    /// Merged band of every original band.
    merged_of: Vec<usize>,
    /// The offset `Q >= 0` subtracted from the mean, per merged band.
    pub offset: Vec<f64>,
    /// Root mean square of the residuals, per merged band.
    pub rms: Vec<f64>,
    edges: Vec<f64>,
}

impl Plan {
    /// The merged band of a prediction `mu`.
    #[inline]
    pub fn band(&self, mu: f64) -> usize {
        self.merged_of[self.edges.partition_point(|&e| e <= mu)]
    }
}

impl Conformal {
    /// Calibration from out-of-fold `predictions` and `residuals` (same length, finite), with
    /// band `edges` (strictly increasing; empty for one band) and the least residuals a band
    /// should hold.
    pub fn new(predictions: &[f64], residuals: &[f64], edges: &[f64], min_per_band: usize) -> Self {
        let bands = edges.len() + 1;
        let band_of = |mu: f64| edges.partition_point(|&e| e <= mu);
        let mut per_band: Vec<Vec<f64>> = vec![Vec::new(); bands];
        for (&mu, &r) in predictions.iter().zip(residuals) {
            per_band[band_of(mu)].push(r);
        }
        let counts = per_band.iter().map(Vec::len).collect();
        let mut sorted = vec![Vec::new(); bands * bands];
        let mut rms = vec![0.0; bands * bands];
        for a in 0..bands {
            let mut acc: Vec<f64> = Vec::new();
            for b in a..bands {
                acc.extend_from_slice(&per_band[b]);
                let mut s = acc.clone();
                s.sort_by(f64::total_cmp);
                rms[a * bands + b] = if s.is_empty() {
                    0.0
                } else {
                    (s.iter().map(|r| r * r).sum::<f64>() / s.len() as f64).sqrt()
                };
                sorted[a * bands + b] = s;
            }
        }
        Self {
            edges: edges.to_vec(),
            min_per_band,
            counts,
            sorted,
            rms,
        }
    }

    /// Number of residuals.
    pub fn len(&self) -> usize {
        self.counts.iter().sum()
    }

    /// The quantile of every merged band at `confidence`.
    ///
    /// Errors when `confidence` is outside `(0, 1)` or too high for the residuals available
    /// (fewer than [`residuals_needed`]), naming both numbers.
    pub fn plan(&self, confidence: f64) -> Result<Plan> {
        check_confidence(confidence)?;
        let need = residuals_needed(confidence);
        let n = self.len();
        if n < need {
            return Err(CoreError::InvalidArgument(format!(
                "confidence {confidence} needs at least {need} calibration residuals \
                 (conformal rank ceil((n + 1) * {confidence}) <= n), but the model has {n}; \
                 lower the confidence or add samples"
            )));
        }
        let least = self.min_per_band.max(need);
        // merge upwards: a band too small absorbs the next one
        let mut ranges: Vec<(usize, usize, usize)> = Vec::new(); // (first, last, count)
        for (b, &count) in self.counts.iter().enumerate() {
            match ranges.last_mut() {
                Some(last) if last.2 < least => {
                    last.1 = b;
                    last.2 += count;
                }
                _ => ranges.push((b, b, count)),
            }
        }
        if ranges.len() > 1 && ranges.last().is_some_and(|r| r.2 < least) {
            let last = ranges.pop().expect("at least two ranges");
            let prev = ranges.last_mut().expect("at least one range");
            prev.1 = last.1;
            prev.2 += last.2;
        }
        let bands = self.counts.len();
        let mut merged_of = vec![0; bands];
        let mut offset = Vec::with_capacity(ranges.len());
        let mut rms = Vec::with_capacity(ranges.len());
        for (m, &(a, b, count)) in ranges.iter().enumerate() {
            merged_of[a..=b].iter_mut().for_each(|x| *x = m);
            let sorted = &self.sorted[a * bands + b];
            let k = rank(count, confidence).ok_or_else(|| {
                CoreError::InvalidArgument(format!(
                    "confidence {confidence} needs at least {need} calibration residuals per \
                     band, but a band has {count}"
                ))
            })?;
            offset.push(sorted[k - 1].max(0.0));
            rms.push(self.rms[a * bands + b]);
        }
        Ok(Plan {
            merged_of,
            offset,
            rms,
            edges: self.edges.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_follow_the_split_conformal_rule() {
        // ceil(20 * 0.95) = 19 of 19
        assert_eq!(rank(19, 0.95), Some(19));
        assert_eq!(rank(18, 0.95), None);
        assert_eq!(rank(9, 0.9), Some(9));
        assert_eq!(rank(100, 0.9), Some(91));
        assert_eq!(rank(0, 0.5), None);
        assert_eq!(residuals_needed(0.95), 19);
        assert_eq!(residuals_needed(0.9), 9);
        assert_eq!(residuals_needed(0.99), 99);
        assert_eq!(residuals_needed(0.5), 1);
        assert_eq!(residuals_needed(0.01), 1);
    }

    #[test]
    fn quantile_of_a_small_hand_made_set() {
        // residuals 1..=10 in a scrambled order, one band
        let r: Vec<f64> = [7, 3, 10, 1, 5, 9, 2, 8, 4, 6]
            .iter()
            .map(|&x| x as f64)
            .collect();
        let mu = vec![1.0; 10];
        let c = Conformal::new(&mu, &r, &[], 1);
        // P = 0.9: k = ceil(11 * 0.9) = 10 -> the largest
        assert_eq!(c.plan(0.9).unwrap().offset, vec![10.0]);
        // P = 0.5: k = ceil(5.5) = 6
        assert_eq!(c.plan(0.5).unwrap().offset, vec![6.0]);
        // P = 0.95 needs 19 residuals: an error naming both numbers
        let e = c.plan(0.95).unwrap_err().to_string();
        assert!(
            e.contains("0.95") && e.contains("19") && e.contains("has 10"),
            "{e}"
        );
        assert!(c.plan(1.0).is_err() && c.plan(0.0).is_err() && c.plan(f64::NAN).is_err());
        // negative quantiles are clamped: the bound never exceeds the mean
        let neg: Vec<f64> = r.iter().map(|x| -x).collect();
        assert_eq!(
            Conformal::new(&mu, &neg, &[], 1).plan(0.5).unwrap().offset,
            vec![0.0]
        );
    }

    #[test]
    fn bands_merge_until_they_are_large_enough() {
        // band 0 (mu < 0.5): 5 residuals of 1; band 1: 30 residuals of 0.1; band 2: 50 of 0.2
        let mut mu = vec![0.2; 5];
        let mut r = vec![1.0; 5];
        mu.extend(vec![1.0; 30]);
        r.extend(vec![0.1; 30]);
        mu.extend(vec![3.0; 50]);
        r.extend(vec![0.2; 50]);
        let c = Conformal::new(&mu, &r, &[0.5, 1.5], 10);
        let p = c.plan(0.9).unwrap();
        // band 0 is too small and absorbs band 1; band 2 stands alone
        assert_eq!(p.offset.len(), 2);
        assert_eq!((p.band(0.1), p.band(1.0), p.band(2.0)), (0, 0, 1));
        assert_eq!(p.offset, vec![1.0, 0.2]);
        // at 0.99 every band needs 99: all merge into one, which has 85: an error
        assert!(c.plan(0.99).is_err());
        // a small last band merges downwards
        let mut mu = vec![1.0; 30];
        let mut r = vec![0.1; 30];
        mu.extend(vec![2.0; 50]);
        r.extend(vec![0.2; 50]);
        mu.extend(vec![3.0; 3]);
        r.extend(vec![5.0; 3]);
        let c = Conformal::new(&mu, &r, &[0.5, 1.5, 2.5], 10);
        let p = c.plan(0.9).unwrap();
        assert_eq!(p.offset, vec![0.1, 0.2]);
        assert_eq!((p.band(0.0), p.band(2.0), p.band(3.0)), (0, 1, 1));
        let rms = ((50.0 * 0.04 + 3.0 * 25.0) / 53.0f64).sqrt();
        assert!((p.rms[1] - rms).abs() < 1e-12);
    }
}
