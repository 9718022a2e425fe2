//! The small dense linear algebra under the kernels and the GP: a vectorisable dot product, a
//! multiply-add that is fused where the CPU has FMA, and a safe matrix product. Nothing here knows about kernels or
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

/// `c (m x n) = beta c + alpha a (m x k) b (k x n)` on slices with explicit `(row, column)`
/// strides for `a` and `b` and a row stride for `c` (unit column stride), by `matrixmultiply`.
///
/// # Panics
/// When a stride is negative or a slice is too short for the dimensions and strides.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    (rsa, csa): (isize, isize),
    b: &[f64],
    (rsb, csb): (isize, isize),
    beta: f64,
    c: &mut [f64],
    rsc: isize,
) {
    if m == 0 || n == 0 {
        return;
    }
    let last = |rows: usize, cols: usize, (rs, cs): (isize, isize)| {
        (rows - 1) * rs as usize + (cols.max(1) - 1) * cs as usize
    };
    assert!(rsa >= 0 && csa >= 0 && rsb >= 0 && csb >= 0 && rsc >= 0);
    assert!(k == 0 || (a.len() > last(m, k, (rsa, csa)) && b.len() > last(k, n, (rsb, csb))));
    assert!(c.len() > last(m, n, (rsc, 1)));
    // SAFETY: the assertions above show that every element addressed through the dimensions
    // and (non-negative) strides lies inside its slice; `c` is a distinct `&mut`, so it
    // aliases neither `a` nor `b`.
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            rsc,
            1,
        );
    }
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
    fn gemm_multiplies_with_strides() {
        // a = [[1, 2], [3, 4]], b read transposed from [[5, 6], [7, 8]]
        let (a, b) = ([1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]);
        let mut c = [1.0; 4];
        gemm(2, 2, 2, 1.0, &a, (2, 1), &b, (1, 2), 2.0, &mut c, 2);
        assert_eq!(c, [2.0 + 17.0, 2.0 + 23.0, 2.0 + 39.0, 2.0 + 53.0]);
    }

    #[test]
    fn fma_is_a_multiply_add() {
        assert_eq!(fma(2.0, 3.0, 4.0), 10.0);
    }
}
