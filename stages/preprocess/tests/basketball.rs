//! The whole pre-processing on `examples/basketball1.png` (640x480, grey, two men passing a ball; the
//! right one is cut off at the hips by the frame) with the real models, at the camera the source stage
//! gives it in `graph/graphs/image.toml` (60 degrees across).

mod common;

use common::{open, process, repo};
use troupe_schemas::{encode_to_vec, Decode, MessageHeader, People};

fn result() -> troupe_preprocess::FrameResult {
    process(&open(&repo().join("examples/basketball1.png")), 256)
}

#[test]
fn two_people_whose_bodies_project_onto_their_keypoints() {
    let r = result();
    assert_eq!(r.persons.len(), 2, "{:?}", r.warnings);
    let mut distances = Vec::new();
    for p in &r.persons {
        eprintln!(
            "person {}: score {:.2}, height {:.3} m, root {:?}, median {:.2} px over {} keypoints",
            p.person_id,
            p.score,
            p.fit.height_m,
            p.fit.root,
            p.fit.median_error_px,
            p.fit.used_keypoints
        );
        for (k, kp) in p.keypoints_2d.iter().enumerate() {
            if kp[2] > 0.3 {
                let q = p.fit.projected[k];
                distances
                    .push(((q[0] - kp[0] as f64).powi(2) + (q[1] - kp[1] as f64).powi(2)).sqrt());
            }
        }
    }
    distances.sort_by(f64::total_cmp);
    let median = distances[distances.len() / 2];
    eprintln!(
        "median distance {median:.2} px over {} keypoints (score > 0.3)",
        distances.len()
    );
    assert!(
        distances.len() >= 17,
        "{} keypoints above 0.3",
        distances.len()
    );
    assert!(median < 8.0, "median {median} px");
}

#[test]
fn heights_and_one_ground_plane() {
    let r = result();
    assert_eq!(r.persons.len(), 2);
    for p in &r.persons {
        assert!(
            (1.5..=2.0).contains(&p.fit.height_m),
            "person {} is {} m tall",
            p.person_id,
            p.fit.height_m
        );
        // in front of the camera, at a distance the image supports (a few metres)
        assert!(
            p.fit.root[2] > 0.5 && p.fit.root[2] < 10.0,
            "{:?}",
            p.fit.root
        );
    }
    let spread = r.ground_spread().expect("two people");
    eprintln!(
        "lowest points {:.3} m apart along the common up direction",
        spread
    );
    assert!(spread < 0.20, "{spread} m");
    // the left man (x 30..170) stands to the left of the right one in the camera frame, further away
    let (left, right) = if r.persons[0].bbox.x0 < r.persons[1].bbox.x0 {
        (&r.persons[0], &r.persons[1])
    } else {
        (&r.persons[1], &r.persons[0])
    };
    assert!(left.fit.root[0] < right.fit.root[0]);
    assert!(
        left.fit.root[2] > right.fit.root[2],
        "the cut man is nearer the camera"
    );
}

#[test]
fn both_are_placed_in_one_scene_of_a_roughly_level_camera() {
    let r = result();
    let scene = r.scene.as_ref().expect("the scene step is on by default");
    assert_eq!(scene.scales.len(), 2);
    for s in &scene.scales {
        assert!((0.8..1.25).contains(s), "scale {s}");
    }
    // the photo is taken at about head height, looking straight: up within 15 degrees of -y
    let up = nalgebra::Vector3::new(0.0, -1.0, 0.0);
    let angle = scene.up.angle(&up).to_degrees();
    assert!(
        angle < 15.0,
        "up {:?}, {angle} degrees from the camera's",
        scene.up
    );
    // only the left man's feet are seen (the right one is cut at the hips): the ground is his
    assert!(
        scene
            .camera_height_m
            .is_some_and(|h| (0.5..3.0).contains(&h)),
        "{scene:?}"
    );
}

#[test]
fn the_person_cut_by_the_border_uses_only_keypoints_inside_the_image() {
    let r = result();
    let right = r
        .persons
        .iter()
        .max_by(|a, b| a.bbox.x1.total_cmp(&b.bbox.x1))
        .unwrap();
    let left = r
        .persons
        .iter()
        .min_by(|a, b| a.bbox.x0.total_cmp(&b.bbox.x0))
        .unwrap();
    // the left man is seen whole; the right one's legs are outside the frame or low-scored
    assert_eq!(left.fit.used_keypoints, 17);
    assert!(
        right.fit.used_keypoints < 12,
        "{}",
        right.fit.used_keypoints
    );
    for k in 13..17 {
        let kp = right.keypoints_2d[k];
        assert!(
            kp[2] < 0.3 || kp[1] >= r.height as f32,
            "knee/ankle {k} {kp:?} would be used"
        );
    }
}

#[test]
fn people_message_holds_masks_part_masks_heatmaps_and_crops() {
    let r = result();
    let buf = r.people(23);
    let people = buf.view();
    let mut header = MessageHeader::default();
    let payload = encode_to_vec(&people, &mut header);
    let back = People::decode(&header, payload.as_slice()).expect("a valid People message");
    assert_eq!(back.info.person_count, 2);
    assert_eq!(back.info.keypoint_3d_count, 33);
    assert_eq!(back.info.bone_count, 23);
    let n = r.width * r.height;
    for (i, p) in r.persons.iter().enumerate() {
        let rec = back.persons[i];
        assert!(rec.height_m > 1.0 && rec.weak_camera[0] > 0.0 && rec.translation[2] > 0.0);
        let mask = back.mask_of(i).unwrap();
        let area = mask.iter().filter(|&&m| m == 255).count();
        // the mask covers a good part of the person's box and stays near it
        let box_area = (p.bbox.width() * p.bbox.height()) as usize;
        assert!(
            area > box_area / 5 && area < box_area,
            "mask {area} px, box {box_area} px"
        );
        // masks of different people never share a pixel
        let other = &r.persons[1 - i].mask;
        assert!(mask.iter().zip(other).all(|(&a, &b)| a == 0 || b == 0));
        // part mask: many regions, only where this body is visible, labels 1..=75
        let part = &back.part_masks[i * n..(i + 1) * n];
        let mut regions = std::collections::BTreeSet::new();
        for &v in part.iter().filter(|&&v| v > 0) {
            assert!(v as usize <= troupe_schemas::REGION_COUNT);
            regions.insert(v);
        }
        assert!(regions.len() > 20, "{} regions visible", regions.len());
        // the rendered body and the person's mask overlap well
        let both = part
            .iter()
            .zip(mask)
            .filter(|(&a, &b)| a > 0 && b > 0)
            .count();
        let rendered = part.iter().filter(|&&a| a > 0).count();
        assert!(
            both * 2 > rendered.min(area),
            "overlap {both} of {rendered} rendered / {area} masked"
        );
        // heatmaps: a peak of 1 near each confident keypoint, empty maps for the others
        let hs = r.heatmap_size;
        let maps = &p.heatmaps;
        for k in 0..17 {
            let m = &maps[k * hs * hs..(k + 1) * hs * hs];
            let peak = m.iter().copied().fold(0.0f32, f32::max);
            if p.keypoints_2d[k][2] >= 0.3 {
                assert!(peak > 0.5, "keypoint {k} peak {peak}");
            } else {
                assert_eq!(peak, 0.0);
            }
        }
        assert_eq!(p.crop.len(), 256 * 256 * 3);
        assert!(p.crop.iter().any(|&v| v > 30));
    }
}

#[test]
fn the_two_people_occlude_correctly_in_the_part_masks() {
    // every pixel shows at most one person's body
    let r = result();
    let (a, b) = (&r.persons[0].part_mask, &r.persons[1].part_mask);
    assert!(a.iter().zip(b).all(|(&x, &y)| x == 0 || y == 0));
}
