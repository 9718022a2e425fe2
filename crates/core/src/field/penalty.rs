//! The thin-plate penalty `c' P c` on the coefficient grid, applied matrix-free.
//!
//! With second differences of the coefficient table
//! `d_xx(i, j) = c[i-1, j] - 2 c[i, j] + c[i+1, j]`, `d_yy` likewise along `j`, and the mixed
//! `d_xy(i, j) = c[i+1, j+1] - c[i+1, j] - c[i, j+1] + c[i, j]`,
//!
//! `c' P c = (sum d_xx^2 + sum d_yy^2 + 2 sum d_xy^2) / h^2`.
//!
//! Coefficients approximate field values, so a second difference is about `h^2 g''` and the sum
//! approximates the thin-plate energy `integral g_xx^2 + g_yy^2 + 2 g_xy^2`, independent of the
//! resolution. Its null space is the affine fields: where the data say nothing, the fitted field
//! continues linearly, as a distance field does.

/// `c' P c` and, when `grad` is given, `grad += scale * d(c' P c)/dc = scale * 2 P c`.
///
/// `c` is the row-major `size x size` table. Serial and in a fixed order, so the result is
/// bit-reproducible.
pub(crate) fn thin_plate(
    c: &[f64],
    size: usize,
    spacing: f64,
    mut grad: Option<(&mut [f64], f64)>,
) -> f64 {
    debug_assert_eq!(c.len(), size * size);
    let k = size;
    let inv_h2 = 1.0 / (spacing * spacing);
    let mut total = 0.0;
    // d_xx along the rows' index i
    for i in 1..k - 1 {
        for j in 0..k {
            let d = c[(i - 1) * k + j] - 2.0 * c[i * k + j] + c[(i + 1) * k + j];
            total += d * d;
            if let Some((g, s)) = grad.as_mut() {
                let f = 2.0 * *s * inv_h2 * d;
                g[(i - 1) * k + j] += f;
                g[i * k + j] -= 2.0 * f;
                g[(i + 1) * k + j] += f;
            }
        }
    }
    // d_yy along j
    for i in 0..k {
        for j in 1..k - 1 {
            let d = c[i * k + j - 1] - 2.0 * c[i * k + j] + c[i * k + j + 1];
            total += d * d;
            if let Some((g, s)) = grad.as_mut() {
                let f = 2.0 * *s * inv_h2 * d;
                g[i * k + j - 1] += f;
                g[i * k + j] -= 2.0 * f;
                g[i * k + j + 1] += f;
            }
        }
    }
    // 2 d_xy^2
    for i in 0..k - 1 {
        for j in 0..k - 1 {
            let d = c[(i + 1) * k + j + 1] - c[(i + 1) * k + j] - c[i * k + j + 1] + c[i * k + j];
            total += 2.0 * d * d;
            if let Some((g, s)) = grad.as_mut() {
                let f = 4.0 * *s * inv_h2 * d;
                g[(i + 1) * k + j + 1] += f;
                g[(i + 1) * k + j] -= f;
                g[i * k + j + 1] -= f;
                g[i * k + j] += f;
            }
        }
    }
    total * inv_h2
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const K: usize = 9;
    const H: f64 = 0.4;

    fn table(f: impl Fn(f64, f64) -> f64) -> Vec<f64> {
        let mut c = vec![0.0; K * K];
        for i in 0..K {
            for j in 0..K {
                c[i * K + j] = f(i as f64 * H, j as f64 * H);
            }
        }
        c
    }

    #[test]
    fn affine_fields_have_zero_penalty_and_zero_gradient() {
        let c = table(|x, y| 1.5 - 2.0 * x + 0.25 * y);
        let mut g = vec![0.0; K * K];
        let p = thin_plate(&c, K, H, Some((&mut g, 1.0)));
        assert!(p.abs() < 1e-20, "{p}");
        assert!(g.iter().all(|x| x.abs() < 1e-9));
    }

    #[test]
    fn a_bump_and_a_saddle_are_penalised() {
        let bump = table(|x, y| (-((x - 1.6).powi(2) + (y - 1.6).powi(2))).exp());
        assert!(thin_plate(&bump, K, H, None) > 0.1);
        // x y has no pure second derivatives: only the mixed term sees it
        let saddle = table(|x, y| x * y);
        let p = thin_plate(&saddle, K, H, None);
        // the interior sum approximates 2 * area * (g_xy)^2 = 2 * (8 H)^2
        assert_relative_eq!(p, 2.0 * (8.0 * H) * (8.0 * H), max_relative = 1e-12);
    }

    #[test]
    fn approximates_the_thin_plate_energy_independently_of_h() {
        // g = x^2 / 2 on [0, 1]^2: energy integral of g_xx^2 = 1
        let energy = |k: usize| {
            let h = 1.0 / (k - 1) as f64;
            let mut c = vec![0.0; k * k];
            for i in 0..k {
                for j in 0..k {
                    c[i * k + j] = 0.5 * (i as f64 * h).powi(2);
                }
            }
            thin_plate(&c, k, h, None)
        };
        assert_relative_eq!(energy(41), 1.0, max_relative = 0.06);
        assert_relative_eq!(energy(81), 1.0, max_relative = 0.03);
    }

    #[test]
    fn gradient_matches_central_differences() {
        let c: Vec<f64> = (0..K * K).map(|k| ((k * 37) % 17) as f64 / 7.0).collect();
        let mut g = vec![0.0; K * K];
        thin_plate(&c, K, H, Some((&mut g, 0.5)));
        let e = 1e-5;
        for k in [0, 1, 10, 40, 80] {
            let (mut a, mut b) = (c.clone(), c.clone());
            a[k] += e;
            b[k] -= e;
            let fd = 0.5 * (thin_plate(&a, K, H, None) - thin_plate(&b, K, H, None)) / (2.0 * e);
            assert_relative_eq!(g[k], fd, max_relative = 1e-6, epsilon = 1e-8);
        }
        // the gradient is 2 P c, so c' (2 P c) = 2 c' P c
        let mut g1 = vec![0.0; K * K];
        let p = thin_plate(&c, K, H, Some((&mut g1, 1.0)));
        let cpc: f64 = c.iter().zip(&g1).map(|(a, b)| a * b).sum();
        assert_relative_eq!(cpc, 2.0 * p, max_relative = 1e-12);
    }
}
