//! The estimator on the truth bodies of generated close scenes (touching, by construction) and on the
//! same bodies moved apart.

mod common;

use common::{close_scenes, TruthBodies};
use troupe_contact::{ContactConfig, ContactEstimator, PersonInput};
use troupe_schemas::REGION_COUNT;

#[test]
fn touching_truth_bodies_get_contact_in_the_truth_regions() {
    let est = ContactEstimator::new(ContactConfig::exact_bodies()).unwrap();
    for index in 0..2 {
        let dir = close_scenes().join(format!("close_{index:05}"));
        let t = TruthBodies::load(&dir);
        let truth = t.truth.signature(0, 1);
        let truth_pairs: Vec<usize> = (0..REGION_COUNT * REGION_COUNT)
            .filter(|&i| truth[i] > 0.5)
            .collect();
        assert!(
            !truth_pairs.is_empty(),
            "{}: a close scene has contacts",
            dir.display()
        );
        let pairs = est
            .estimate_all(&[t.input(0), t.input(1)], t.size())
            .unwrap();
        assert_eq!(pairs.len(), 1);
        let p = &pairs[0];
        assert_eq!((p.person_a, p.person_b), (0, 1));
        assert!(
            p.probability > 0.9,
            "{index}: probability {}",
            p.probability
        );
        // every truth region pair is found, and the prediction stays near them
        for &i in &truth_pairs {
            assert!(
                p.signature[i] >= 0.5,
                "{index}: truth pair {:?} has p = {} (distance {} m)",
                [i / REGION_COUNT, i % REGION_COUNT],
                p.signature[i],
                p.distance[i]
            );
        }
        let predicted = p.region_pairs(0.5);
        assert!(
            predicted.len() <= 4 * truth_pairs.len() + 4,
            "{index}: {} predicted region pairs for {} true ones",
            predicted.len(),
            truth_pairs.len()
        );
        let [seg_a, seg_b] = t.truth.segmentation(0, 1);
        for r in 0..REGION_COUNT {
            if seg_a[r] > 0.5 {
                assert!(p.segmentation_a[r] >= 0.5, "{index}: region {r} of a");
            }
            if seg_b[r] > 0.5 {
                assert!(p.segmentation_b[r] >= 0.5, "{index}: region {r} of b");
            }
        }
    }
}

#[test]
fn people_far_apart_get_a_low_probability_and_an_empty_signature() {
    let t = TruthBodies::load(&close_scenes().join("close_00000"));
    for config in [ContactConfig::exact_bodies(), ContactConfig::default()] {
        let est = ContactEstimator::new(config.clone()).unwrap();
        // b moved 2 m to the side: no 3D proximity (its part mask, still next to a's, is 2D evidence
        // only)
        let moved: Vec<[f32; 3]> = t.positions[1]
            .iter()
            .map(|v| [v[0] + 2.0, v[1], v[2]])
            .collect();
        let b = PersonInput {
            positions: &moved,
            ..t.input(1)
        };
        let pairs = est.estimate_all(&[t.input(0), b], t.size()).unwrap();
        let p = &pairs[0];
        assert!(
            p.probability < 0.05,
            "{config:?}: probability {}",
            p.probability
        );
        assert!(p.signature.iter().all(|&x| x < 0.05));
        assert!(p.region_pairs(0.5).is_empty());
        assert!(p
            .segmentation_a
            .iter()
            .chain(&p.segmentation_b)
            .all(|&x| x < 0.05));
        // 60 cm behind (depth only): no contact either, even with the depth discount
        let behind: Vec<[f32; 3]> = t.positions[1]
            .iter()
            .map(|v| [v[0], v[1], v[2] + 0.6])
            .collect();
        let b = PersonInput {
            positions: &behind,
            ..t.input(1)
        };
        let p = &est.estimate_all(&[t.input(0), b], t.size()).unwrap()[0];
        assert!(
            p.probability < 0.5,
            "{config:?}: probability {} 60 cm behind",
            p.probability
        );
    }
}

#[test]
fn the_pipeline_defaults_find_contact_between_touching_bodies() {
    let est = ContactEstimator::new(ContactConfig::default()).unwrap();
    for index in 0..2 {
        let t = TruthBodies::load(&close_scenes().join(format!("close_{index:05}")));
        let p = &est
            .estimate_all(&[t.input(0), t.input(1)], t.size())
            .unwrap()[0];
        assert!(
            p.probability > 0.9,
            "{index}: probability {}",
            p.probability
        );
        let truth = t.truth.signature(0, 1);
        let hits = (0..REGION_COUNT * REGION_COUNT)
            .filter(|&i| truth[i] > 0.5 && p.signature[i] >= 0.5)
            .count();
        assert!(hits > 0, "{index}: no truth region pair found");
    }
}

#[test]
fn pairs_are_ordered_by_person_id_and_mismatched_inputs_are_errors() {
    let est = ContactEstimator::new(ContactConfig::exact_bodies()).unwrap();
    let t = TruthBodies::load(&close_scenes().join("close_00001"));
    let a = PersonInput {
        person_id: 7,
        ..t.input(0)
    };
    let b = PersonInput {
        person_id: 3,
        ..t.input(1)
    };
    let pairs = est.estimate_all(&[a, b], t.size()).unwrap();
    assert_eq!((pairs[0].person_a, pairs[0].person_b), (3, 7));
    // the signature is transposed with the order: region s of 3 (b's mesh) against region r of 7
    let direct = est
        .estimate_all(&[t.input(0), t.input(1)], t.size())
        .unwrap();
    for r in 0..REGION_COUNT {
        for s in 0..REGION_COUNT {
            assert_eq!(
                pairs[0].signature[s * REGION_COUNT + r],
                direct[0].signature[r * REGION_COUNT + s]
            );
        }
    }
    let short = PersonInput {
        vertex_regions: &t.labels[..100],
        ..t.input(1)
    };
    let e = est
        .estimate_all(&[t.input(0), short], t.size())
        .unwrap_err()
        .to_string();
    assert!(e.contains("vertex region labels of person 1"), "{e}");
}

#[test]
fn contacts_message_of_three_people_round_trips_with_the_right_shape() {
    use troupe_contact::contacts_message;
    use troupe_schemas::{encode_to_vec, Contacts, Decode, MessageHeader};
    let est = ContactEstimator::new(ContactConfig::exact_bodies()).unwrap();
    let t = TruthBodies::load(&close_scenes().join("close_00000"));
    let far: Vec<[f32; 3]> = t.positions[1]
        .iter()
        .map(|v| [v[0] - 3.0, v[1], v[2]])
        .collect();
    let c = PersonInput {
        person_id: 2,
        positions: &far,
        ..t.input(1)
    };
    let pairs = est
        .estimate_all(&[c, t.input(1), t.input(0)], t.size())
        .unwrap();
    let buf = contacts_message(&pairs);
    let mut header = MessageHeader::default();
    let bytes = encode_to_vec(&buf.view(), &mut header);
    let msg = Contacts::decode(&header, bytes.as_slice()).unwrap();
    let ids: Vec<(u32, u32)> = msg.pairs.iter().map(|p| (p.person_a, p.person_b)).collect();
    assert_eq!(ids, [(0, 1), (0, 2), (1, 2)]);
    assert_eq!(msg.segmentation.len(), 3 * 2 * REGION_COUNT);
    assert_eq!(msg.signature.len(), 3 * REGION_COUNT * REGION_COUNT);
    assert!(msg.pairs[0].probability > 0.9);
    assert!(msg.pairs[1].probability < 0.05 && msg.pairs[2].probability < 0.05);
    for (i, p) in msg.pairs.iter().enumerate() {
        let sig = msg.signature_of(i);
        let seg = &msg.segmentation[i * 2 * REGION_COUNT..(i + 1) * 2 * REGION_COUNT];
        let row_max = |r: usize| {
            (0..REGION_COUNT)
                .map(|s| sig[r * REGION_COUNT + s])
                .fold(0.0, f32::max)
        };
        let col_max = |s: usize| {
            (0..REGION_COUNT)
                .map(|r| sig[r * REGION_COUNT + s])
                .fold(0.0, f32::max)
        };
        for r in 0..REGION_COUNT {
            assert_eq!(seg[r], row_max(r));
            assert_eq!(seg[REGION_COUNT + r], col_max(r));
        }
        assert_eq!(p.probability, sig.iter().copied().fold(0.0, f32::max));
    }
}
