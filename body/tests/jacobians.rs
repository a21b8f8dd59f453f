//! Analytic Jacobians against central finite differences.

mod common;
use common::*;
use troupe_body::{BodyModel, BodyParams, Jacobian};

const STEP: f64 = 1e-6;
const MAX_RELATIVE_ERROR: f64 = 1e-4;

/// A small deterministic generator (no dependency needed).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

fn random_params(model: &BodyModel, seed: u64) -> BodyParams {
    let mut rng = Lcg(seed);
    let mut p = model.neutral_params();
    // Keep phenotypes away from the interpolation knots (0, 1/3, 1/2, 2/3, 1), where the
    // shape is only one-sided differentiable.
    for s in p.shape.iter_mut() {
        *s = loop {
            let v = rng.range(0.05, 0.95);
            if [1.0 / 3.0, 0.5, 2.0 / 3.0]
                .iter()
                .all(|k| (v - k).abs() > 0.01)
            {
                break v;
            }
        };
    }
    for r in p.body_pose.iter_mut() {
        *r = [
            rng.range(-0.5, 0.5),
            rng.range(-0.5, 0.5),
            rng.range(-0.5, 0.5),
        ];
    }
    p.global_rotation = [
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
    ];
    p.translation = [
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
        rng.range(2.0, 4.0),
    ];
    p
}

fn flatten(points: &[[f64; 3]]) -> Vec<f64> {
    points.iter().flatten().copied().collect()
}

/// Largest column-wise relative error of `jacobian` against central differences of `f`.
fn check(
    name: &str,
    model: &BodyModel,
    params: &BodyParams,
    jacobian: &Jacobian,
    f: impl Fn(&BodyParams) -> Vec<f64>,
) -> f64 {
    let x = params.to_vector();
    assert_eq!(x.len(), jacobian.cols);
    let n_bones = model.body_bones().len();
    let mut worst: f64 = 0.0;
    for c in 0..x.len() {
        let mut plus = x.clone();
        let mut minus = x.clone();
        plus[c] += STEP;
        minus[c] -= STEP;
        let fp = f(&BodyParams::from_vector(&plus, n_bones, 6).expect("layout"));
        let fm = f(&BodyParams::from_vector(&minus, n_bones, 6).expect("layout"));
        let mut diff2 = 0.0;
        let mut norm2 = 0.0;
        for r in 0..jacobian.rows {
            let fd = (fp[r] - fm[r]) / (2.0 * STEP);
            diff2 += (jacobian.get(r, c) - fd).powi(2);
            norm2 += fd * fd;
        }
        let error = if norm2 > 1e-18 {
            (diff2 / norm2).sqrt()
        } else {
            // A column that should be zero (e.g. a bone that moves none of these points).
            diff2.sqrt()
        };
        assert!(
            error < MAX_RELATIVE_ERROR,
            "{name}: column {c} relative error {error:.2e}"
        );
        worst = worst.max(error);
    }
    println!(
        "{name}: {} columns, worst relative error {worst:.2e}",
        x.len()
    );
    worst
}

#[test]
fn keypoint_jacobian_matches_finite_differences() {
    for topology in TOPOLOGIES {
        let model = model(topology);
        for seed in [1, 2] {
            let params = random_params(&model, seed);
            let jk = model.keypoint_jacobian(&params).expect("valid parameters");
            assert_eq!(jk.jacobian.rows, 3 * model.keypoint_names().len());
            let kp = model.keypoints(&params).expect("valid");
            assert!(max_distance(&kp, &jk.points) < 1e-12);
            check(
                &format!("{topology} keypoints seed {seed}"),
                &model,
                &params,
                &jk.jacobian,
                |p| flatten(&model.keypoints(p).expect("valid")),
            );
        }
    }
}

#[test]
fn vertex_subset_jacobian_matches_finite_differences() {
    let model = model("notoes");
    let params = random_params(&model, 3);
    // Every 97th vertex plus one whole region (the left hand's first).
    let hand = model
        .regions()
        .iter()
        .find(|r| r.name == "hand.L.1")
        .expect("region exists");
    let mut subset: Vec<u32> = (0..model.vertex_count() as u32).step_by(97).collect();
    subset.extend_from_slice(&hand.vertices);
    let jv = model
        .vertex_jacobian(&params, Some(&subset))
        .expect("valid");
    assert_eq!(jv.jacobian.rows, 3 * subset.len());
    check("notoes vertex subset", &model, &params, &jv.jacobian, |p| {
        let posed = model.pose(p).expect("valid");
        subset
            .iter()
            .flat_map(|&v| posed.vertices[v as usize])
            .collect()
    });
}

#[test]
fn full_vertex_jacobian_matches_finite_differences_and_subsets() {
    let model = model("notoes_collapse10pc");
    let params = random_params(&model, 4);
    let full = model.vertex_jacobian(&params, None).expect("valid");
    assert_eq!(full.jacobian.rows, 3 * model.vertex_count());
    let posed = model.pose(&params).expect("valid");
    assert!(max_distance(&posed.vertices, &full.points) < 1e-12);
    check(
        "collapse10pc all vertices",
        &model,
        &params,
        &full.jacobian,
        |p| flatten(&model.pose(p).expect("valid").vertices),
    );
    let subset = [5u32, 700, 3, 1228];
    let part = model
        .vertex_jacobian(&params, Some(&subset))
        .expect("valid");
    for (i, &v) in subset.iter().enumerate() {
        assert_eq!(part.jacobian.point(i), full.jacobian.point(v as usize));
    }
    assert!(model.vertex_jacobian(&params, Some(&[1229])).is_err());
}

#[test]
fn the_root_joint_moves_with_the_translation_through_root_from_translation() {
    for topology in TOPOLOGIES {
        let model = model(topology);
        let m = model.root_from_translation();
        // a rotation: People records carry the root joint and stages invert m by its transpose
        assert!((m.transpose() * m - nalgebra::Matrix3::identity()).norm() < 1e-12);
        for seed in 0..3 {
            let mut p = random_params(&model, seed);
            p.translation = [0.3 * seed as f64 - 0.2, -0.4, 2.0 + seed as f64];
            let root = model.pose(&p).unwrap().joints[0];
            let want = m * nalgebra::Vector3::from(p.translation);
            for k in 0..3 {
                assert!(
                    (root[k] - want[k]).abs() < 1e-9,
                    "{topology}: {root:?} vs {want:?}"
                );
            }
        }
    }
}
