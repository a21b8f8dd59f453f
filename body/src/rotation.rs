//! Small rotation helpers: axis-angle exponential, its left Jacobian, the nearest rotation of a
//! 3x3 matrix (special Procrustes, as Anny computes rest orientations) and its derivative.

use nalgebra::{Matrix3, Vector3};

/// `[v]_x`, the matrix of `w -> v x w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The vector of a skew-symmetric matrix's skew part: `vee(skew(v)) = v`.
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// Rotation matrix of an axis-angle vector (Rodrigues), exact to round-off near zero.
pub fn exp(theta: &Vector3<f64>) -> Matrix3<f64> {
    let angle2 = theta.norm_squared();
    let k = skew(theta);
    let (a, b) = if angle2 < 1e-8 {
        (1.0 - angle2 / 6.0, 0.5 - angle2 / 24.0)
    } else {
        let angle = angle2.sqrt();
        (angle.sin() / angle, (1.0 - angle.cos()) / angle2)
    };
    Matrix3::identity() + k * a + k * k * b
}

/// Left Jacobian of `exp`: `exp(theta + d) = exp(J_l(theta) d) exp(theta)` to first order.
pub fn left_jacobian(theta: &Vector3<f64>) -> Matrix3<f64> {
    let angle2 = theta.norm_squared();
    let k = skew(theta);
    let (b, c) = if angle2 < 1e-8 {
        (0.5 - angle2 / 24.0, 1.0 / 6.0 - angle2 / 120.0)
    } else {
        let angle = angle2.sqrt();
        (
            (1.0 - angle.cos()) / angle2,
            (angle - angle.sin()) / (angle2 * angle),
        )
    };
    Matrix3::identity() + k * b + k * k * c
}

/// The rotation nearest to `m` (Frobenius), `U diag(1, 1, det(U V^T)) V^T` for `m = U S V^T`,
/// returned with `s = R^T m` (symmetric), which the derivative needs.
pub fn special_procrustes(m: &Matrix3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
    // For det(m) > 0 the nearest rotation is the orthogonal polar factor: scaled Newton
    // iterations (Higham) converge quadratically; otherwise, or without convergence, use the SVD.
    if m.determinant() > 0.0 {
        let mut x = *m;
        for _ in 0..40 {
            let Some(inv) = x.try_inverse() else { break };
            let gamma = (inv.norm() / x.norm()).sqrt();
            let next = (x * gamma + inv.transpose() / gamma) * 0.5;
            let change = (next - x).norm();
            x = next;
            // Quadratic convergence: the error after a step is of the order of its size squared.
            if change < 1e-10 {
                let s = x.transpose() * m;
                return (x, 0.5 * (s + s.transpose()));
            }
        }
    }
    let svd = m.svd(true, true);
    // Both factors are requested above, so they are present.
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => (u, v_t),
        _ => return (Matrix3::identity(), *m),
    };
    let mut d = Matrix3::identity();
    d[(2, 2)] = (u * v_t).determinant().signum();
    let r = u * d * v_t;
    let s = r.transpose() * m;
    (r, 0.5 * (s + s.transpose()))
}

/// Derivative of `special_procrustes` along `dm`: `dR = R [x]_x` with
/// `(tr(S) I - S) x = vee(R^T dm - dm^T R)`.
pub fn special_procrustes_derivative(
    r: &Matrix3<f64>,
    s: &Matrix3<f64>,
    dm: &Matrix3<f64>,
) -> Matrix3<f64> {
    let a = r.transpose() * dm;
    let rhs = vee(&(a - a.transpose()));
    let system = Matrix3::identity() * s.trace() - s;
    let x = system
        .try_inverse()
        .map(|inv| inv * rhs)
        .unwrap_or_else(Vector3::zeros);
    r * skew(&x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn left_jacobian_matches_finite_differences() {
        let theta = Vector3::new(0.3, -0.7, 0.45);
        let j = left_jacobian(&theta);
        let r = exp(&theta);
        let h = 1e-6;
        for i in 0..3 {
            let mut d = Vector3::zeros();
            d[i] = h;
            let dr = (exp(&(theta + d)) - exp(&(theta - d))) / (2.0 * h);
            let expected = vee(&(dr * r.transpose()));
            assert!((expected - j.column(i)).norm() < 1e-8, "column {i}");
        }
    }

    #[test]
    fn polar_iteration_matches_the_svd() {
        let cases = [
            Matrix3::new(0.9, 0.2, -0.1, -0.15, 1.1, 0.3, 0.05, -0.25, 0.8),
            Matrix3::new(0.01, 0.0, 0.0, 0.0, 0.02, 0.001, 0.0, -0.001, 0.03),
            exp(&Vector3::new(2.0, -1.0, 0.5)) * 3.0,
        ];
        for m in cases {
            let (r, s) = special_procrustes(&m);
            let svd = m.svd(true, true);
            let (u, v_t) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
            let mut d = Matrix3::identity();
            d[(2, 2)] = (u * v_t).determinant().signum();
            assert!((r - u * d * v_t).norm() < 1e-12, "{m}");
            assert!((r * s - m).norm() < 1e-12);
        }
        // A reflection: the SVD path, det(R) = +1 all the same.
        let (r, _) =
            special_procrustes(&Matrix3::new(-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0));
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn procrustes_derivative_matches_finite_differences() {
        let m = Matrix3::new(0.9, 0.2, -0.1, -0.15, 1.1, 0.3, 0.05, -0.25, 0.8);
        let dm = Matrix3::new(0.3, -0.2, 0.5, 0.1, 0.4, -0.6, 0.2, 0.7, -0.1);
        let (r, s) = special_procrustes(&m);
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
        assert!(r.determinant() > 0.0);
        let h = 1e-6;
        let fd =
            (special_procrustes(&(m + dm * h)).0 - special_procrustes(&(m - dm * h)).0) / (2.0 * h);
        let analytic = special_procrustes_derivative(&r, &s, &dm);
        assert!((fd - analytic).norm() < 1e-8, "{fd} vs {analytic}");
    }
}
