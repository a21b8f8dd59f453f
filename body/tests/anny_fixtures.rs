//! Posed vertices, joints and keypoints against Anny's own output (float64 torch) on random
//! shapes and poses written by tools/export_body_model.py.

mod common;
use common::*;
use troupe_body::BodyParams;

/// 0.01 mm.
const TOLERANCE_M: f64 = 1e-5;

#[test]
fn posing_matches_anny_on_fixtures() {
    for topology in TOPOLOGIES {
        let model = model(topology);
        let cases = cases(topology);
        assert!(!cases.is_empty());
        for (i, case) in cases.iter().enumerate() {
            let posed = model
                .pose_all_bones(&case.phenotypes, &case.rotations, case.translation)
                .expect("valid parameters");
            let dv = max_distance(&posed.vertices, &case.vertices);
            let dj = max_distance(&posed.joints, &case.joints);
            let dk = max_distance(&posed.keypoints, &case.keypoints);
            let da = max_distance(&posed.keypoints, &case.keypoints_anny_topology);
            println!(
                "{topology} case {i}: max error vertices {:.2e} mm, joints {:.2e} mm, keypoints {:.2e} mm; keypoints vs Anny's own topology {:.3} mm",
                dv * 1e3, dj * 1e3, dk * 1e3, da * 1e3
            );
            assert!(
                dv < TOLERANCE_M,
                "{topology} case {i}: vertices off by {dv} m"
            );
            assert!(
                dj < TOLERANCE_M,
                "{topology} case {i}: joints off by {dj} m"
            );
            assert!(
                dk < TOLERANCE_M,
                "{topology} case {i}: keypoints off by {dk} m"
            );
            // The regressor transferred to this topology stays within a few mm of Anny's own.
            assert!(
                da < 6e-3,
                "{topology} case {i}: keypoint transfer off by {da} m"
            );
        }
    }
}

/// The fitted parameterisation gives the same result as posing every bone when only fitted
/// bones rotate (the fixtures' first cases).
#[test]
fn fitted_params_agree_with_full_posing() {
    let model = model("notoes_collapse10pc");
    let case = &cases("notoes_collapse10pc")[0];
    let body_pose = model
        .body_bones()
        .iter()
        .map(|&b| case.rotations[b])
        .collect();
    let params = BodyParams {
        shape: case.phenotypes.clone(),
        global_rotation: case.rotations[0],
        body_pose,
        translation: case.translation,
    };
    let posed = model.pose(&params).expect("valid parameters");
    assert!(max_distance(&posed.vertices, &case.vertices) < TOLERANCE_M);
    let rest = model.rest(&params.shape).expect("valid shape");
    let posed_rest = model.pose_rest(&rest, &params).expect("same shape");
    assert!(max_distance(&posed_rest.vertices, &posed.vertices) < 1e-12);
    let keypoints = model.keypoints(&params).expect("valid parameters");
    assert!(max_distance(&keypoints, &posed.keypoints) < 1e-12);
}
