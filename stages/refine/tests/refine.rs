//! The optimiser on synthetic close scenes (real body model, `troupe_synth` scenes): gradients
//! against finite differences, the must-show on disturbed scenes, separated people left
//! untouched bit for bit.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

mod common;

use troupe_body::{BodyModel, BodyParams};
use troupe_refine::{
    refine_group, FrameOutput, Objective, PairSignature, Phase, PoseEnergy, RefineConfig, Refiner,
    SignatureEntry, Topology, Weights,
};
use troupe_schemas::{
    Contacts, PairRecord, People, PeopleInfo, PersonRecord, PinholeCamera, REGION_COUNT,
};
use troupe_synth::scene::Category;
use troupe_synth::truth::SceneTruth;

/// A quadratic "prior" (0.5 sum c_i x_i^2) to check L_gmm's wiring and gradient.
struct Quadratic;
impl PoseEnergy for Quadratic {
    fn dim(&self) -> usize {
        69
    }
    fn energy(&self, pose: &[f64]) -> (f64, Vec<f64>) {
        let c = |i: usize| 1.0 + (i % 5) as f64;
        let e = pose
            .iter()
            .enumerate()
            .map(|(i, x)| 0.5 * c(i) * x * x)
            .sum();
        (e, pose.iter().enumerate().map(|(i, x)| c(i) * x).collect())
    }
}

fn weights(contact: f64, penetration: f64, prior: f64, regularisation: f64) -> Weights {
    Weights {
        contact,
        penetration,
        prior,
        regularisation,
        shape_regularisation: 3.0,
        translation_regularisation: 2.0,
    }
}

/// The notoes body model and its topology.
fn notoes() -> (BodyModel, Topology) {
    let model = BodyModel::load(common::notoes_path()).unwrap();
    let topology = Topology::new(&model);
    (model, topology)
}

/// The truth of close scene `index` of `seed`, generated into a temporary folder that lives as long
/// as the returned guard.
fn close_scene(seed: u64, index: u64) -> (SceneTruth, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let truth = common::scene(
        &common::generator(),
        Category::Close,
        seed,
        index,
        dir.path(),
    );
    (truth, dir)
}

/// The gradient of every term, each alone, against central differences of the exact terms, for
/// a sample of columns of both people (global rotation, body bones, shape, translation).
#[test]
fn gradients_match_finite_differences() {
    let (model, topology) = notoes();
    let (truth, _dir) = close_scene(7, 3);
    // Disturbed into each other: both contact and penetration terms are active. (Disturbance 4
    // puts a vertex where the other body self-intersects: its inside test flips under a 1e-6 m
    // shift, a jump of L_penet, not a gradient error; README "Not done / limits". With 5 a term
    // is 0.)
    let params = common::disturbed(&truth, 0.08, 0.05, 6);
    let mut initial = params.clone();
    for p in &mut initial {
        p.body_pose[3][0] -= 0.1;
        p.shape[1] -= 0.05;
        p.translation[2] += 0.02;
    }
    let sig = common::truth_signature(&truth, 0, 1);
    assert!(!sig.entries.is_empty());
    let prior = Quadratic;
    // 73: the phenotype the initial differs in (L_reg's shape part is not 0 there).
    let columns = [0usize, 2, 10, 31, 50, 70, 72, 73, 75, 78, 79, 80];
    let mut mean_sig = sig.clone();
    troupe_refine::normalise_by_faces(&model, &mut mean_sig.entries);
    // each term alone
    let contact = weights(1.0, 0.0, 0.0, 0.0);
    let penet = weights(0.0, 1.0, 0.0, 0.0);
    let gmm = weights(0.0, 0.0, 1.0, 0.0);
    let reg = weights(0.0, 0.0, 0.0, 1.0);
    // (name, weights, hinge tolerance, share of face centres, closest weight, signature); the
    // penetration direction below
    #[rustfmt::skip]
    let cases = [
        ("L_contact (paper: no hinge)", contact, 0.0, 1.0, 0.0, &sig),
        ("L_contact (1 cm hinge)", contact, 0.01, 1.0, 0.0, &sig),
        ("L_contact (mean, 1 cm hinge)", contact, 0.01, 1.0, 0.0, &mean_sig),
        ("L_contact (mean, 2 cm hinge, closest 30 %)", contact, 0.02, 0.3, 0.0, &mean_sig),
        ("L_contact (mean, 1 cm hinge, closest distance x3)", contact, 0.01, 1.0, 3.0, &mean_sig),
        ("L_penet", penet, 0.01, 1.0, 0.0, &sig),
        ("L_penet (along normals)", penet, 0.01, 1.0, 0.0, &sig),
        ("L_gmm", gmm, 0.01, 1.0, 0.0, &sig),
        ("L_reg", reg, 0.01, 1.0, 0.0, &sig),
    ];
    for (name, w, tolerance, share, closest, signature) in cases {
        let objective = Objective::new(
            &model,
            &topology,
            Some(&prior),
            initial.clone(),
            vec![signature.clone()],
            w,
        )
        .with_contact_tolerance(tolerance)
        .with_contact_share(share)
        .with_contact_closest(closest)
        .with_penetration_along_normal(name.contains("along normals"));
        let (terms, gradient) = objective.value_and_gradient(&params).unwrap();
        let value = |p: &[BodyParams]| objective.terms(p).unwrap().total(&w);
        assert!(terms.total(&w) > 0.0, "{name} is 0 at the test point");
        for person in 0..2 {
            for &c in &columns {
                let h = 1e-6;
                let shift = |d: f64| {
                    let mut p = params.clone();
                    let mut x = p[person].to_vector();
                    x[c] += d;
                    p[person] = BodyParams::from_vector(&x, 23, 6).unwrap();
                    p
                };
                let fd = (value(&shift(h)) - value(&shift(-h))) / (2.0 * h);
                let g = gradient[person][c];
                let scale = gradient[person].iter().map(|x| x.abs()).fold(0.0, f64::max);
                assert!(
                    (fd - g).abs() <= 2e-3 * scale + 1e-6,
                    "{name}: person {person} column {c}: analytic {g}, finite differences {fd} (largest component {scale})"
                );
            }
        }
    }
}

/// The must-show on disturbed close scenes with the truth signature (the stage's
/// defaults): penetration share (> 5 mm, measured independently with troupe_geometry) after <= a
/// tenth of before, every truth contact region pair within 2 cm after, L_opt never increased
/// (every accepted step lowers the phase's objective, the final L_opt <= the initial).
fn must_show(seed: u64, scenes: &[u64]) {
    let (model, topology) = notoes();
    let generator = common::generator();
    let dir = tempfile::tempdir().unwrap();
    let config = common::measured_config();
    for &index in scenes {
        let truth = common::scene(&generator, Category::Close, seed, index, dir.path());
        let initial = common::disturbed(&truth, 0.08, 0.05, index + 1);
        let before = common::deep_share(&model, &initial, 0.005);
        // Seed 7 scene 4's disturbance leaves no penetration: there the share must stay 0.
        let objective =
            common::truth_objective(&model, &topology, &truth, initial.clone(), &config);
        let r = refine_group(&objective, &config.solve).unwrap();
        let after = common::deep_share(&model, &r.params, 0.005);
        let gap = common::worst_truth_gap(&model, &truth, &r.params);
        eprintln!(
            "seed {seed} scene {index}: share {before:.4} -> {after:.4}, worst truth gap {:.2} cm, L_opt {:.1} -> {:.1}, {} iterations, {:.0} ms",
            gap * 100.0,
            r.l_opt_before,
            r.l_opt_after,
            r.iterations.len(),
            r.timings.total_ms
        );
        assert!(
            !r.kept_initial,
            "seed {seed} scene {index}: optimisation kept the input"
        );
        assert!(
            after <= before / 10.0,
            "seed {seed} scene {index}: share {before} -> {after}"
        );
        assert!(
            gap <= 0.02,
            "seed {seed} scene {index}: truth contact regions {gap} m apart"
        );
        assert!(r.l_opt_after <= r.l_opt_before);
        let exact = objective.terms(&r.params).unwrap().total(&config.weights);
        assert!((exact - r.l_opt_after).abs() <= 1e-9 * exact.abs().max(1.0));
        let mut last = [f64::INFINITY; 2];
        for it in &r.iterations {
            let k = (it.phase == Phase::Joint) as usize;
            assert!(
                it.objective < last[k],
                "seed {seed} scene {index}: phase objective rose at {it:?}"
            );
            last[k] = it.objective;
        }
    }
}

/// The optimiser's final terms are the objective's exact value: a fresh objective (no snapshots
/// of earlier evaluations, every vertex queried) gives the same L_penet. Seed 7 scene 3 is where
/// skipping vertices by the distance bound alone under-counted it by 15 % (README).
#[test]
fn reported_terms_equal_a_fresh_evaluation() {
    let (model, topology) = notoes();
    let config = common::measured_config();
    let (truth, _dir) = close_scene(7, 3);
    let initial = common::disturbed(&truth, 0.08, 0.05, 4);
    let make = || common::truth_objective(&model, &topology, &truth, initial.clone(), &config);
    let objective = make();
    let r = refine_group(&objective, &config.solve).unwrap();
    let fresh = make().terms(&r.params).unwrap();
    assert!(r.after.penetration > 0.0 || fresh.penetration == 0.0);
    assert!(
        (fresh.penetration - r.after.penetration).abs() <= 1e-9 * fresh.penetration.max(1.0),
        "reported L_penet {} but a fresh evaluation gives {}",
        r.after.penetration,
        fresh.penetration
    );
    assert!((fresh.contact - r.after.contact).abs() <= 1e-12 * fresh.contact.max(1.0));
}

/// Seed 7 (a tuning seed), synthetic data of the adult-stature generator: scenes 0-4 meet the
/// must-show with the defaults; 5 does not (README).
#[test]
fn disturbed_close_scenes_are_pulled_apart_into_contact_seed7() {
    must_show(7, &[0, 1, 2, 3, 4]);
}

/// Seed 11 (a tuning seed): every scene meets the must-show with the defaults (README).
#[test]
fn disturbed_close_scenes_are_pulled_apart_into_contact_seed11() {
    must_show(11, &[0, 1, 2, 3, 4, 5]);
}

/// Persons `a` and `b` predicted to touch with `probability`.
fn pair(a: u32, b: u32, probability: f32) -> PairRecord {
    PairRecord {
        person_a: a,
        person_b: b,
        probability,
        reserved: 0,
    }
}

/// The Contacts message of `pairs`, with their `segmentation` and `signature`.
fn contacts_of<'a>(
    pairs: &'a [PairRecord],
    segmentation: &'a [f32],
    signature: &'a [f32],
) -> Contacts<'a> {
    Contacts {
        pairs,
        segmentation,
        signature,
    }
}

fn record(id: u32, refiner: &Refiner, p: &BodyParams) -> PersonRecord {
    let mut r = PersonRecord {
        person_id: id,
        score: 0.9,
        bbox: [0.0, 0.0, 10.0, 10.0],
        weak_camera: [1.0, 0.0, 0.0],
        translation: [0.0; 3],
        global_rotation: [0.0; 3],
        shape: [0.5; 6],
        height_m: 1.7,
        reserved: [0; 2],
    };
    r = refiner.record_of(&r, p);
    r
}

/// A frame of three people: 0 and 1 touching (truth signature, disturbed), 2 far away, and pairs
/// (0, 2) and (1, 2) below the probability threshold. Person 2 comes out bit for bit as it came
/// in; a frame whose only pair is predicted not to touch comes out unchanged entirely.
#[test]
fn separated_people_are_untouched() {
    let (truth, _dir) = close_scene(7, 3);
    let mut config = common::measured_config();
    config.solve.joint.iterations = 5;
    config.solve.translation.iterations = 5;
    let refiner = Refiner::new(config, &common::repo_root(), None).unwrap();
    let mut params = common::disturbed(&truth, 0.06, 0.03, 9);
    let mut far = params[0].clone();
    far.translation[0] += 3.0;
    params.push(far);
    let frame = Frame::new(&refiner, &params);
    let (persons, bones, people) = (&frame.persons, &frame.bones, frame.people());
    let sig = truth.signature(0, 1);
    let mut signature = sig.clone();
    signature.extend(vec![1.0f32; 2 * REGION_COUNT * REGION_COUNT]);
    let pairs = [pair(10, 11, 0.9), pair(10, 12, 0.2), pair(11, 12, 0.49)];
    let segmentation = vec![0.0f32; 3 * 2 * REGION_COUNT];
    let contacts = contacts_of(&pairs, &segmentation, &signature);
    let out = refiner.refine(&people, &contacts).unwrap();
    assert_eq!(out.groups.len(), 1);
    assert_eq!(out.groups[0].group.members, vec![0, 1]);
    assert_eq!(out.persons[2], persons[2]);
    assert_eq!(out.bone_rotations[2 * 69..], bones[2 * 69..]);
    assert_eq!(out.vertices_after[2], out.vertices_before[2]);
    assert_ne!(
        out.persons[0], persons[0],
        "the touching pair was not refined"
    );
    // Meshes: three notoes bodies labelled by region.
    let meshes = refiner.meshes(&out.persons, &out.vertices_after);
    assert_eq!(meshes.meshes.len(), 3);
    assert_eq!(meshes.positions.len(), 3 * 12_272);
    assert_eq!(meshes.vertex_labels.len(), 3 * 12_272);

    // Only the pair predicted not to touch: everything comes out as it came in.
    let lone = [PairRecord {
        probability: 0.1,
        ..pairs[0]
    }];
    let contacts = contacts_of(&lone, &segmentation[..2 * REGION_COUNT], &sig);
    let out = refiner.refine(&people, &contacts).unwrap();
    assert!(out.groups.is_empty());
    assert_eq!(&out.persons, persons);
    assert_eq!(&out.bone_rotations, bones);
    assert_eq!(out.vertices_after, out.vertices_before);
}

/// Three touching people form one group optimised jointly; a pair naming an unknown person is an
/// error that names it.
#[test]
fn groups_join_touching_pairs() {
    // The paper's sum (weights stay C = 1); `contact_mean` (default) divides them by the regions'
    // face counts, checked at the end.
    let config = RefineConfig {
        contact_mean: false,
        ..RefineConfig::default()
    };
    let refiner = Refiner::new(config, &common::repo_root(), None).unwrap();
    let model = &refiner.model;
    let p = model.neutral_params();
    let persons: Vec<PersonRecord> = (0..4).map(|i| record(i, &refiner, &p)).collect();
    let mut signature = vec![0.0f32; 3 * REGION_COUNT * REGION_COUNT];
    signature[5] = 0.8; // pair 0: region 0 of a, region 5 of b
    signature[REGION_COUNT * REGION_COUNT + 7] = 0.3; // pair 1: below the signature threshold
    signature[2 * REGION_COUNT * REGION_COUNT + 1] = 0.9;
    let pairs = [pair(0, 1, 0.9), pair(2, 3, 0.9), pair(1, 2, 0.7)];
    let seg = vec![0.0f32; 3 * 2 * REGION_COUNT];
    let groups = refiner
        .groups(&persons, &contacts_of(&pairs, &seg, &signature))
        .unwrap();
    assert_eq!(groups.len(), 1);
    assert_eq!(groups[0].members, vec![0, 1, 2]);
    assert_eq!(
        groups[0].pairs,
        vec![
            PairSignature {
                a: 0,
                b: 1,
                entries: vec![SignatureEntry {
                    region_a: 0,
                    region_b: 5,
                    weight: 1.0
                }]
            },
            PairSignature {
                a: 1,
                b: 2,
                entries: vec![SignatureEntry {
                    region_a: 0,
                    region_b: 1,
                    weight: 1.0
                }]
            }
        ]
    );
    let bad = [PairRecord {
        person_b: 99,
        ..pairs[0]
    }];
    let bad = contacts_of(
        &bad,
        &seg[..2 * REGION_COUNT],
        &signature[..REGION_COUNT * REGION_COUNT],
    );
    let e = refiner.groups(&persons, &bad).unwrap_err().to_string();
    assert!(e.contains("99"), "{e}");

    // The default mean D: C divided by |faces of r1| + |faces of r2|.
    let mean = Refiner::new(RefineConfig::default(), &common::repo_root(), None).unwrap();
    let groups = mean
        .groups(&persons, &contacts_of(&pairs, &seg, &signature))
        .unwrap();
    let regions = mean.model.regions();
    let faces = (regions[0].faces.len() + regions[5].faces.len()) as f64;
    assert_eq!(groups[0].pairs[0].entries[0].weight, 1.0 / faces);
}

/// The error of a refiner that cannot be built from `config`.
fn construction_error(config: RefineConfig) -> String {
    Refiner::new(config, &common::repo_root(), None)
        .err()
        .expect("an error")
        .to_string()
}

/// A missing body model file is an error naming the file and the fix.
#[test]
fn missing_model_is_a_clear_error() {
    let config = RefineConfig {
        body_model: "models/body/nope.safetensors".into(),
        ..RefineConfig::default()
    };
    let e = construction_error(config);
    assert!(e.contains("nope.safetensors") && e.contains("Fix"), "{e}");
}

/// The shipped GMM pose prior (`models/prior/pose_gmm.safetensors`) is picked up from the config:
/// L_gmm is positive on a disturbed pose and its gradient matches finite differences.
#[test]
fn shipped_pose_prior_drives_l_gmm() {
    let mut notes = Vec::new();
    let refiner = Refiner::load(RefineConfig::default(), &common::repo_root(), &mut notes).unwrap();
    assert!(notes.is_empty(), "{notes:?}");
    let prior = refiner.prior.as_deref().expect("prior loaded");
    let model = &refiner.model;
    let mut p = model.neutral_params();
    for (b, r) in p.body_pose.iter_mut().enumerate() {
        r[b % 3] = 0.1 + 0.01 * b as f64;
    }
    let w = weights(0.0, 0.0, 1.0, 0.0);
    let objective = Objective::new(
        model,
        &refiner.topology,
        Some(prior),
        vec![p.clone()],
        vec![],
        w,
    );
    let (terms, gradient) = objective
        .value_and_gradient(std::slice::from_ref(&p))
        .unwrap();
    assert!(terms.prior > 0.0 && terms.prior.is_finite(), "{terms:?}");
    for c in [3usize, 20, 40, 71] {
        let h = 1e-6;
        let mut x = p.to_vector();
        x[c] += h;
        let plus = BodyParams::from_vector(&x, 23, 6).unwrap();
        x[c] -= 2.0 * h;
        let minus = BodyParams::from_vector(&x, 23, 6).unwrap();
        let fd = (objective.terms(&[plus]).unwrap().prior
            - objective.terms(&[minus]).unwrap().prior)
            / (2.0 * h);
        assert!(
            (fd - gradient[0][c]).abs() <= 1e-4 * fd.abs().max(1.0),
            "column {c}: analytic {}, finite differences {fd}",
            gradient[0][c]
        );
    }
}

/// Three people in one group (pairs (0, 1) and (2, 1)) are optimised jointly: every one of them
/// moves, L_opt goes down, and the final L_opt is the exact objective at the result.
#[test]
fn three_people_are_optimised_jointly() {
    let (model, topology) = notoes();
    let (truth, _dir) = close_scene(7, 3);
    let mut params = common::disturbed(&truth, 0.04, 0.03, 2);
    let mut third = params[0].clone();
    third.translation[0] += 0.4;
    params.push(third);
    let sig = common::truth_signature(&truth, 0, 1);
    let other = PairSignature {
        a: 2,
        b: 1,
        entries: sig.entries.clone(),
    };
    let mut config = common::measured_config();
    config.solve.joint.iterations = 8;
    config.solve.translation.iterations = 8;
    let objective = common::objective(&model, &topology, params.clone(), vec![sig, other], &config);
    let r = refine_group(&objective, &config.solve).unwrap();
    assert!(!r.kept_initial);
    assert!(
        r.l_opt_after < r.l_opt_before,
        "{} -> {}",
        r.l_opt_before,
        r.l_opt_after
    );
    let exact = objective.terms(&r.params).unwrap().total(&config.weights);
    assert!((exact - r.l_opt_after).abs() <= 1e-9 * exact.abs().max(1.0));
    for (k, (after, before)) in r.params.iter().zip(&params).enumerate() {
        assert_ne!(after, before, "person {k} did not move");
    }
}

/// The People message of `params` (records and bone rotations, no images), person ids from 10.
struct Frame {
    persons: Vec<PersonRecord>,
    bones: Vec<f32>,
}

impl Frame {
    fn new(refiner: &Refiner, params: &[BodyParams]) -> Self {
        Self {
            persons: params
                .iter()
                .enumerate()
                .map(|(i, p)| record(10 + i as u32, refiner, p))
                .collect(),
            bones: params
                .iter()
                .flat_map(|p| p.body_pose.iter().flatten().map(|&v| v as f32))
                .collect(),
        }
    }

    fn people(&self) -> People<'_> {
        People {
            info: PeopleInfo {
                person_count: self.persons.len() as u32,
                keypoint_2d_count: 0,
                keypoint_3d_count: 0,
                bone_count: 23,
                mask_width: 0,
                mask_height: 0,
                heatmap_size: 0,
                crop_size: 0,
                camera: PinholeCamera::from_fov(512, 512, 60.0),
            },
            persons: &self.persons,
            keypoints_2d: &[],
            keypoints_3d: &[],
            bone_rotations: &self.bones,
            masks: &[],
            part_masks: &[],
            heatmaps: &[],
            crops: &[],
        }
    }
}

/// Refines a frame of two people with `signature` (75 x 75, person 0's regions first) predicted at
/// probability 0.9.
fn refine_pair(refiner: &Refiner, params: &[BodyParams], signature: Vec<f32>) -> FrameOutput {
    let frame = Frame::new(refiner, params);
    let pairs = [pair(10, 11, 0.9)];
    let segmentation = vec![0.0f32; 2 * REGION_COUNT];
    refiner
        .refine(
            &frame.people(),
            &contacts_of(&pairs, &segmentation, &signature),
        )
        .unwrap()
}

/// `translation_body_model`: phase 1 runs on the 1,229-vertex body and phase 2 on the 12k body
/// (seed 11 scene 1, which meets the must-show this way in the bench); a missing file is a clear
/// error.
#[test]
fn phase_one_on_a_coarser_body() {
    let (truth, _dir) = close_scene(11, 1);
    let initial = common::disturbed(&truth, 0.08, 0.05, 2);
    let coarse = "models/body/anny_notoes_collapse10pc.safetensors";
    let config = RefineConfig {
        translation_body_model: Some(coarse.into()),
        ..common::measured_config()
    };
    let refiner = Refiner::new(config, &common::repo_root(), None).unwrap();
    let (model, _) = refiner.translation_body.as_ref().expect("loaded");
    assert_eq!(model.vertex_count(), 1229);
    let out = refine_pair(&refiner, &initial, truth.signature(0, 1));
    let r = &out.groups[0].result;
    assert!(r.iterations.iter().any(|it| it.phase == Phase::Translation));
    assert!(r.iterations.iter().any(|it| it.phase == Phase::Joint));
    assert!(!r.kept_initial && r.l_opt_after < r.l_opt_before);
    let model = BodyModel::load(common::notoes_path()).unwrap();
    let refined: Vec<BodyParams> = (0..2)
        .map(|i| {
            let bones = &out.bone_rotations[i * 69..(i + 1) * 69];
            refiner.params_of(
                &out.persons[i],
                &bones
                    .chunks(3)
                    .map(|b| [b[0], b[1], b[2]])
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    let before = common::deep_share(&model, &initial, 0.005);
    let after = common::deep_share(&model, &refined, 0.005);
    assert!(after <= before / 10.0, "share {before} -> {after}");
    assert!(common::worst_truth_gap(&model, &truth, &refined) <= 0.02);

    let missing = RefineConfig {
        translation_body_model: Some("models/body/nope.safetensors".into()),
        ..common::measured_config()
    };
    let e = construction_error(missing);
    assert!(e.contains("nope.safetensors") && e.contains("Fix"), "{e}");
}
