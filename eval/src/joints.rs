//! Joint figures: MPJPE and PA-MPJPE of the 17 COCO keypoints of a matched person, and the pairwise
//! distance error between the roots of two matched people (docs/eval.md).

use nalgebra::{Matrix3, Vector3};

fn v3(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Mean distance between corresponding joints (cm); `None` when the counts differ or are 0.
pub fn mpjpe_cm(predicted: &[[f32; 3]], truth: &[[f32; 3]]) -> Option<f64> {
    if predicted.len() != truth.len() || truth.is_empty() {
        return None;
    }
    let sum: f64 = predicted
        .iter()
        .zip(truth)
        .map(|(p, t)| (v3(p) - v3(t)).norm())
        .sum();
    Some(100.0 * sum / truth.len() as f64)
}

/// `predicted` moved by the similarity (scale, rotation, translation) that brings it closest to
/// `truth` in the least-squares sense (Umeyama 1991, rotations only: no reflection). `None` when
/// the counts differ, there are fewer than 3 joints or the prediction has no extent.
pub fn procrustes_aligned(predicted: &[[f32; 3]], truth: &[[f32; 3]]) -> Option<Vec<[f32; 3]>> {
    let n = truth.len();
    if predicted.len() != n || n < 3 {
        return None;
    }
    let (x, y): (Vec<_>, Vec<_>) = (
        predicted.iter().map(v3).collect(),
        truth.iter().map(v3).collect(),
    );
    let mean = |v: &[Vector3<f64>]| v.iter().sum::<Vector3<f64>>() / n as f64;
    let (mx, my) = (mean(&x), mean(&y));
    let mut cov = Matrix3::zeros();
    let mut var_x = 0.0;
    for (a, b) in x.iter().zip(&y) {
        cov += (b - my) * (a - mx).transpose();
        var_x += (a - mx).norm_squared();
    }
    if var_x.is_nan() || var_x <= 1e-12 {
        return None;
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let rotation = u * d * v_t;
    let scale = (Matrix3::from_diagonal(&svd.singular_values) * d).trace() / var_x;
    let shift = my - scale * rotation * mx;
    Some(
        x.iter()
            .map(|a| {
                let b = scale * rotation * a + shift;
                [b.x as f32, b.y as f32, b.z as f32]
            })
            .collect(),
    )
}

/// MPJPE after [`procrustes_aligned`] (cm): the error of the pose and proportions alone.
pub fn pa_mpjpe_cm(predicted: &[[f32; 3]], truth: &[[f32; 3]]) -> Option<f64> {
    mpjpe_cm(&procrustes_aligned(predicted, truth)?, truth)
}

/// |predicted - true| / true distance between two people's roots, in %; `None` when the true
/// roots coincide.
pub fn pair_distance_error_pct(predicted: [&[f32; 3]; 2], truth: [&[f32; 3]; 2]) -> Option<f64> {
    let t = (v3(truth[0]) - v3(truth[1])).norm();
    let p = (v3(predicted[0]) - v3(predicted[1])).norm();
    (t > 1e-9).then(|| 100.0 * (p - t).abs() / t)
}

/// The median (the mean of the two middle values for an even count); `None` when empty.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    /// 17 joints spread like a body (metres, camera frame).
    fn joints() -> Vec<[f32; 3]> {
        (0..17)
            .map(|i| {
                let f = i as f32;
                [
                    0.3 * (f * 0.7).sin(),
                    -0.8 + 0.1 * f,
                    3.0 + 0.05 * (f * 1.3).cos(),
                ]
            })
            .collect()
    }

    #[test]
    fn mpjpe_of_a_known_offset() {
        let t = joints();
        let p: Vec<[f32; 3]> = t.iter().map(|q| [q[0] + 0.03, q[1] - 0.04, q[2]]).collect();
        assert!((mpjpe_cm(&p, &t).unwrap() - 5.0).abs() < 1e-4);
        assert_eq!(mpjpe_cm(&t, &t), Some(0.0));
        assert_eq!(mpjpe_cm(&t[..3], &t), None);
    }

    #[test]
    fn pa_mpjpe_ignores_scale_rotation_and_translation() {
        let t = joints();
        let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.9)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), -0.4);
        let p: Vec<[f32; 3]> = t
            .iter()
            .map(|q| {
                let v = 1.3 * (r * v3(q)) + Vector3::new(0.5, -0.2, 1.5);
                [v.x as f32, v.y as f32, v.z as f32]
            })
            .collect();
        assert!(mpjpe_cm(&p, &t).unwrap() > 50.0);
        assert!(
            pa_mpjpe_cm(&p, &t).unwrap() < 1e-3,
            "{:?}",
            pa_mpjpe_cm(&p, &t)
        );
        // A known offset: MPJPE is its length, PA-MPJPE removes it.
        let shifted: Vec<[f32; 3]> = t.iter().map(|q| [q[0] + 0.03, q[1] - 0.04, q[2]]).collect();
        assert!((mpjpe_cm(&shifted, &t).unwrap() - 5.0).abs() < 1e-4);
        assert!(pa_mpjpe_cm(&shifted, &t).unwrap() < 1e-3);
    }

    #[test]
    fn pa_mpjpe_keeps_what_no_similarity_explains() {
        let t = joints();
        // One joint 10 cm off: a similarity cannot remove it, only spread part of it.
        let mut p = t.clone();
        p[4][0] += 0.10;
        let pa = pa_mpjpe_cm(&p, &t).unwrap();
        assert!((mpjpe_cm(&p, &t).unwrap() - 10.0 / 17.0).abs() < 1e-4);
        // The identity is a candidate alignment, so the aligned RMS error is at most the
        // unaligned one, 10 / sqrt(17) cm, and the mean at most that.
        assert!(pa > 0.2 && pa <= 10.0 / 17f64.sqrt(), "{pa}");
        // A mirror image is not a rotation: it is not aligned away.
        let m: Vec<[f32; 3]> = t.iter().map(|q| [-q[0], q[1], q[2]]).collect();
        assert!(pa_mpjpe_cm(&m, &t).unwrap() > 1.0);
    }

    #[test]
    fn pair_distance_errors_and_their_median() {
        let (a, b) = ([0.0, 0.0, 3.0], [1.0, 0.0, 3.0]);
        assert_eq!(pair_distance_error_pct([&a, &b], [&a, &b]), Some(0.0));
        let far = [1.2, 0.0, 3.0];
        assert!((pair_distance_error_pct([&a, &far], [&a, &b]).unwrap() - 20.0).abs() < 1e-4);
        assert_eq!(pair_distance_error_pct([&a, &b], [&a, &a]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
    }
}
