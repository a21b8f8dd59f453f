//! The whole pre-processing on `examples/basketball1.png` (640x480, two men passing a ball; the right
//! one is cut off at the thighs by the frame) with the real models.

mod common;

use common::{open, process, repo};

#[test]
fn basketball_two_people_fitted_in_one_camera_frame() {
    let img = open(&repo().join("examples/basketball1.png"));
    let r = process(&img, 256);
    for p in &r.persons {
        eprintln!(
            "person {} score {:.2} box {:?} height {:.3} m root {:?} median {:.2} px ({} kps) shape {:?} weak {:?}",
            p.person_id, p.score, p.bbox, p.fit.height_m, p.fit.root, p.fit.median_error_px,
            p.fit.used_keypoints, p.fit.params.shape, p.fit.weak_camera
        );
    }
    eprintln!(
        "ground spread {:?} m; timings {:?}",
        r.ground_spread(),
        r.timings
    );
    assert_eq!(r.persons.len(), 2, "{:?}", r.warnings);
}

#[test]
fn debug_details() {
    let img = open(&repo().join("examples/basketball1.png"));
    let r = process(&img, 256);
    for p in &r.persons {
        let up = troupe_preprocess::fit::up_direction(p.fit.params.global_rotation);
        let low = p
            .fit_vertices
            .iter()
            .map(|v| up.x * v[0] as f64 + up.y * v[1] as f64 + up.z * v[2] as f64)
            .fold(f64::INFINITY, f64::min);
        eprintln!(
            "person {} up {:?} low {:.3} ik_shape {:?}",
            p.person_id, up, low, p.fit.ik_params.shape
        );
        eprintln!(
            "  kps2d {:?}",
            p.keypoints_2d
                .iter()
                .map(|k| (k[0] as i32, k[1] as i32, (k[2] * 100.0) as i32))
                .collect::<Vec<_>>()
        );
        eprintln!(
            "  vis {:?}",
            p.landmarks_3d
                .iter()
                .map(|l| (l[3] * 100.0) as i32)
                .collect::<Vec<_>>()
        );
        let lo = p
            .fit_vertices
            .iter()
            .map(|v| v[1])
            .fold(f32::NEG_INFINITY, f32::max);
        let hi = p
            .fit_vertices
            .iter()
            .map(|v| v[1])
            .fold(f32::INFINITY, f32::min);
        eprintln!("  camera-y extent {hi:.3}..{lo:.3}");
        // landmark-derived height: nose to heel
        let l = &p.landmarks_3d;
        eprintln!(
            "  blazepose nose y {:.3} heel y {:.3} {:.3}",
            l[0][1], l[29][1], l[30][1]
        );
    }
}
