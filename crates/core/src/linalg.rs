//! The small dense linear algebra under the kernels and the GP: a vectorisable dot product and
//! a multiply-add that is fused where the CPU has FMA. Nothing here knows about kernels or
//! models; [`crate::kernel`] and [`crate::gp`] both build on it.

/// `a * b + c`, as one fused instruction where the target has FMA; without FMA, `mul_add`
/// would be a slow library call, so it is not used.
#[inline(always)]
pub fn fma(a: f64, b: f64, c: f64) -> f64 {
    #[cfg(target_feature = "fma")]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(target_feature = "fma"))]
    {
        a * b + c
    }
}

/// A dot product with independent partial sums, so that it vectorises and the multiply-add
/// latency is hidden: four 8-wide accumulators over 32-element chunks, then 8-element chunks,
/// then a short scalar tail.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut wide = [0.0; 32];
    let (ca, cb) = (a.chunks_exact(32), b.chunks_exact(32));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..32 {
            wide[k] = fma(x[k], y[k], wide[k]);
        }
    }
    let mut narrow = [0.0; 8];
    let (ca, cb) = (ra.chunks_exact(8), rb.chunks_exact(8));
    let (ta, tb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            narrow[k] = fma(x[k], y[k], narrow[k]);
        }
    }
    for k in 0..8 {
        narrow[k] += wide[k] + wide[k + 8] + wide[k + 16] + wide[k + 24];
    }
    narrow.iter().sum::<f64>() + ta.iter().zip(tb).map(|(x, y)| x * y).sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dot_matches_the_naive_sum_for_every_length() {
        for n in 0..100 {
            let a: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.11).cos()).collect();
            let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!(
                (dot(&a, &b) - naive).abs() <= 1e-12 * (1.0 + naive.abs()),
                "n = {n}"
            );
        }
        // uneven lengths use the common prefix
        assert_eq!(dot(&[1.0, 2.0, 3.0], &[4.0, 5.0]), 14.0);
    }

    #[test]
    fn fma_is_a_multiply_add() {
        assert_eq!(fma(2.0, 3.0, 4.0), 10.0);
    }
}
