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
