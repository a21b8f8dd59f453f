//! The `contact` category (procedural contacts from the pose prior, and hard negatives): its
//! scenes touch where they were meant to, its negatives are near but do not touch, nothing
//! interpenetrates, the poses vary, the close templates are not used, and the output is
//! reproducible whatever the number of threads.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

use std::path::Path;

use troupe_synth::output::write_scene;
use troupe_synth::scene::{Category, Generator, PoseSampler, SynthOptions, MAX_PENETRATION};
use troupe_synth::truth::SceneTruth;

mod common;
use common::{files, penetrations, root, square};

/// The generator with the pose prior the contact category draws from.
fn generator() -> Generator {
    let mut g = common::generator();
    g.load_pose_prior(&root().join("models/prior/pose_gmm.safetensors"))
        .expect("prior");
    g
}

fn small() -> SynthOptions {
    square(128)
}

const TEMPLATES: [&str; 7] = [
    "hug",
    "handshake",
    "arm_over_shoulder",
    "holding_hands",
    "back_to_back",
    "high_five",
    "leaning",
];

#[test]
fn contact_scenes_touch_where_intended_and_negatives_are_near_without_contact() {
    let g = generator();
    let tmp = tempfile::tempdir().unwrap();
    let (mut positives, mut negatives, mut intended, mut pairs) = (0, 0, 0, 0);
    let mut three = 0;
    for i in 0..24 {
        let scene = g.generate(Category::Contact, 5, i, &small()).unwrap();
        let dir = tmp.path().join(format!("contact_{i:05}"));
        write_scene(&g, &scene, &dir, 5, i).unwrap();
        let what = format!("{}", dir.display());
        // The layout of every other category, read back by the evaluation's reader.
        let mut names: Vec<String> = files(&dir).into_iter().map(|f| f.0).collect();
        names.retain(|n| !n.starts_with("person"));
        assert_eq!(
            names,
            [
                "depth.png",
                "instance.png",
                "normal.png",
                "parts.png",
                "rgb.png",
                "scene.json"
            ],
            "{what}"
        );
        let truth = SceneTruth::load(&dir).unwrap();
        assert_eq!(truth.category, "contact");
        assert_eq!(truth.people.len(), scene.people.len());
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("scene.json")).unwrap()).unwrap();
        // Not a close template (some kinds share a template's name, e.g. hug, back_to_back, but
        // are composed from prior poses).
        assert_eq!(json["template"], "", "{what}");
        assert!(!TEMPLATES.contains(&scene.template));
        let interaction = scene.interaction.as_ref().unwrap();
        assert_eq!(json["interaction"]["negative"], interaction.negative);
        let n = scene.people.len();
        assert!(n == 2 || n == 3, "{what}");
        three += usize::from(n == 3);
        assert_eq!(interaction.pairs.len(), n - 1, "{what}");
        // Interpenetration: the generator's bound, and an independent measure.
        assert!(
            scene.max_penetration <= MAX_PENETRATION + 1e-6,
            "{what}: {}",
            scene.max_penetration
        );
        for p in penetrations(&g, &scene) {
            assert!(p.max_depth_cm < 0.4, "{what}: {} cm", p.max_depth_cm);
        }
        if interaction.negative {
            negatives += 1;
            assert!(
                scene.contacts.is_empty(),
                "{what}: a negative with contacts"
            );
            assert!(scene.contact_regions.iter().flatten().all(|&x| !x));
            for p in &interaction.pairs {
                // near: a few cm to about 20 cm apart, never touching
                let gap = p.gap_m.unwrap();
                assert!(gap > 0.013 && gap < 0.26, "{what}: gap {gap} m");
                assert!(!p.intended);
            }
        } else {
            positives += 1;
            assert!(!scene.contacts.is_empty(), "{what}: no contact");
            for p in &interaction.pairs {
                pairs += 1;
                let [r, a] = p.people;
                let key = [r.min(a), r.max(a)];
                let found = scene.contacts.iter().find(|c| c.people == key);
                if p.intended {
                    intended += 1;
                    assert!(found.is_some(), "{what}: intended without contact");
                    assert_eq!(p.gap_m, Some(0.0));
                }
                // Body kinds use no hand.
                if ["back_to_back", "side_by_side", "front_to_back"].contains(&p.kind.name()) {
                    assert!(p.hands.is_empty());
                }
            }
        }
    }
    assert!(
        positives >= 12 && negatives >= 3,
        "{positives} / {negatives}"
    );
    assert!(three >= 1, "no scene with three people");
    // Nearly every pair touches as intended (a composition that does not is drawn again).
    assert!(intended * 10 >= pairs * 9, "{intended} of {pairs} pairs");
}

#[test]
fn prior_poses_are_plausible_and_varied() {
    let model =
        troupe_body::BodyModel::load(root().join("models/body/anny_notoes.safetensors")).unwrap();
    let sampler =
        PoseSampler::load(&root().join("models/prior/pose_gmm.safetensors"), &model).unwrap();
    let mut rng = troupe_synth::rng::Rng::new(3);
    let poses: Vec<Vec<f64>> = (0..200)
        .map(|_| sampler.sample(&mut rng).as_flattened().to_vec())
        .collect();
    for p in &poses {
        let (e, _) = sampler.prior().energy(p);
        assert!(e <= troupe_synth::scene::MAX_ENERGY, "energy {e}");
    }
    // Far apart: the mean distance between two draws is many times the templates' noise
    // (0.04 rad per number).
    let mut total = 0.0;
    let mut count = 0;
    for i in 0..poses.len() {
        for j in i + 1..poses.len() {
            let d: f64 = poses[i]
                .iter()
                .zip(&poses[j])
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            assert!(d > 0.05, "two draws almost equal");
            total += d;
            count += 1;
        }
    }
    let mean = total / count as f64;
    assert!(mean > 1.0, "mean distance {mean} rad");
}

#[test]
fn scene_poses_differ_and_the_category_needs_asking_for() {
    let g = generator();
    let mut poses: Vec<Vec<f64>> = Vec::new();
    for i in 0..6 {
        let s = g.generate(Category::Contact, 8, i, &small()).unwrap();
        for p in &s.people {
            let x = p.params.body_pose.as_flattened().to_vec();
            for q in &poses {
                let d: f64 = x
                    .iter()
                    .zip(q)
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f64>()
                    .sqrt();
                assert!(d > 0.3, "scene {i}: a pose repeats ({d} rad)");
            }
            poses.push(x);
        }
    }
    // `all` stays the paper's five; contact is asked for by name.
    assert!(!Category::ALL.contains(&Category::Contact));
    assert_eq!(Category::parse("contact"), Some(Category::Contact));
    // Without the prior, the category says what it needs.
    let bare = Generator::load(
        &root().join("models/body/anny_notoes.safetensors"),
        &root().join("assets/makehuman"),
    )
    .unwrap();
    let err = match bare.generate(Category::Contact, 1, 0, &small()) {
        Ok(_) => panic!("generated without the pose prior"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("pose prior"), "{err}");
}

#[test]
fn same_seed_same_files_whatever_the_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |threads: &str, out: &Path| {
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_troupe-synth"))
            .args([
                "--category",
                "contact",
                "--count",
                "4",
                "--seed",
                "12",
                "--size",
                "96",
                "--threads",
                threads,
                "--out",
            ])
            .arg(out)
            .arg("--model")
            .arg(root().join("models/body/anny_notoes.safetensors"))
            .arg("--assets")
            .arg(root().join("assets/makehuman"))
            .arg("--prior")
            .arg(root().join("models/prior/pose_gmm.safetensors"))
            .output()
            .unwrap();
        assert!(
            status.status.success(),
            "{}",
            String::from_utf8_lossy(&status.stderr)
        );
    };
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    run("1", &a);
    run("2", &b);
    for i in 0..4 {
        let name = format!("contact_{i:05}");
        assert_eq!(files(&a.join(&name)), files(&b.join(&name)), "{name}");
    }
    assert_ne!(
        files(&a.join("contact_00000")),
        files(&a.join("contact_00001"))
    );
}
