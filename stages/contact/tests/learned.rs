//! The shipped learned estimator (`models/contact/contact_net.onnx`) through ort: batching, and pairs
//! whose window leaves the frame.

mod common;

use common::repo;
use troupe_contact::learned::{LearnedEstimator, PersonView};
use troupe_schemas::REGION_COUNT;

fn estimator() -> LearnedEstimator {
    LearnedEstimator::load(&repo().join("models/contact/contact_net.onnx"), 1)
        .unwrap_or_else(|e| panic!("{e}"))
}

/// A person standing in `bbox` of a `w` x `h` frame: its box filled with region 1's label (the
/// part masks are frame sized) and keypoints down its middle.
fn person(bbox: [f32; 4], w: usize, h: usize) -> (Vec<u8>, [[f32; 3]; 17]) {
    let mut mask = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32 + 0.5, y as f32 + 0.5);
            if fx >= bbox[0] && fx < bbox[2] && fy >= bbox[1] && fy < bbox[3] {
                mask[y * w + x] = 2;
            }
        }
    }
    let kp = std::array::from_fn(|k| {
        let t = k as f32 / 16.0;
        [
            0.5 * (bbox[0] + bbox[2]),
            bbox[1] + t * (bbox[3] - bbox[1]),
            0.9,
        ]
    });
    (mask, kp)
}

#[test]
fn pairs_whose_window_leaves_the_frame_get_finite_probabilities_in_one_batch() {
    let (w, h) = (160usize, 120usize);
    let frame = vec![128u8; w * h * 3];
    // one person cut by the left edge, one by the bottom, one inside: the windows of the pairs
    // reach past the frame on three sides
    let boxes = [
        [-40.0, 10.0, 30.0, 118.0],
        [50.0, 40.0, 110.0, 180.0],
        [120.0, 5.0, 158.0, 100.0],
    ];
    let people: Vec<_> = boxes.iter().map(|&b| (b, person(b, w, h))).collect();
    let views: Vec<(u32, PersonView)> = people
        .iter()
        .enumerate()
        .map(|(i, (bbox, (mask, kp)))| {
            (
                i as u32,
                PersonView {
                    bbox: *bbox,
                    part_mask: mask,
                    keypoints: kp,
                },
            )
        })
        .collect();
    let mut net = estimator();
    let pairs = net.estimate_all(&frame, w, h, &views).unwrap();
    assert_eq!(pairs.len(), 3);
    let ids: Vec<_> = pairs.iter().map(|p| (p.person_a, p.person_b)).collect();
    assert_eq!(ids, [(0, 1), (0, 2), (1, 2)]);
    for p in &pairs {
        assert!((0.0..=1.0).contains(&p.probability), "{p:?}");
        assert_eq!(p.signature.len(), REGION_COUNT * REGION_COUNT);
        assert!(p.signature.iter().all(|v| (0.0..=1.0).contains(v)));
        assert!(p
            .segmentation_a
            .iter()
            .chain(&p.segmentation_b)
            .all(|v| (0.0..=1.0).contains(v)));
    }
    // one pair alone gets what it got in the batch
    let alone = net.estimate_all(&frame, w, h, &views[1..]).unwrap();
    assert_eq!(alone.len(), 1);
    assert!((alone[0].probability - pairs[2].probability).abs() < 1e-4);
}

#[test]
fn one_person_or_none_gives_no_pairs() {
    let (w, h) = (64usize, 64usize);
    let frame = vec![0u8; w * h * 3];
    let (mask, kp) = person([10.0, 10.0, 40.0, 60.0], w, h);
    let one = [(
        7u32,
        PersonView {
            bbox: [10.0, 10.0, 40.0, 60.0],
            part_mask: &mask,
            keypoints: &kp,
        },
    )];
    let mut net = estimator();
    assert!(net.estimate_all(&frame, w, h, &one).unwrap().is_empty());
    assert!(net.estimate_all(&frame, w, h, &[]).unwrap().is_empty());
}
