//! The oracle on generated scenes: what it sends is the truth (or the disturbed truth), and frames
//! that are not synth scenes are refused with the file named.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

use std::path::{Path, PathBuf};

use troupe_oracle::{MeshChoice, Oracle, OracleConfig};
use troupe_synth::output::write_scene;
use troupe_synth::scene::{Category, Generator, SynthOptions};
use troupe_synth::truth::SceneTruth;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn scene(dir: &Path, c: Category, i: u64) -> (PathBuf, Vec<u8>) {
    let g = Generator::load(
        &root().join("models/body/anny_notoes.safetensors"),
        &root().join("assets/makehuman"),
    )
    .unwrap();
    let s = g
        .generate(
            c,
            5,
            i,
            &SynthOptions {
                width: 160,
                height: 120,
            },
        )
        .unwrap();
    let d = dir.join(format!("{}_{i:05}", c.name()));
    write_scene(&g, &s, &d, 5, i).unwrap();
    let rgb = image::open(d.join("rgb.png")).unwrap().to_rgb8().into_raw();
    (d, rgb)
}

fn oracle(config: OracleConfig) -> Oracle {
    Oracle::load(config, &root()).unwrap()
}

#[test]
fn the_oracle_sends_the_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, rgb) = scene(tmp.path(), Category::Close, 0);
    let image = dir.join("rgb.png");
    let o = oracle(OracleConfig::default());
    let f = o.process(image.to_str().unwrap(), &rgb, 160, 120).unwrap();
    let truth = SceneTruth::load(&dir).unwrap();
    assert_eq!(f.persons.len(), 2);
    let buf = f.people();
    let people = buf.view();
    let info = people.info;
    assert_eq!(info.person_count, 2);
    assert_eq!((info.mask_width, info.mask_height), (160, 120));
    assert_eq!(info.bone_count, 23);
    let instance = image::open(dir.join("instance.png")).unwrap().to_luma8();
    for (k, p) in people.persons.iter().enumerate() {
        let t = truth.people[k].params_camera.translation;
        assert!((0..3).all(|j| (p.translation[j] as f64 - t[j]).abs() < 1e-6));
        // The mask is the instance image's person k.
        let mask = people.mask_of(k).unwrap();
        let want = instance.pixels().filter(|v| v.0[0] == k as u8 + 1).count();
        assert_eq!(mask.iter().filter(|&&m| m == 255).count(), want);
        assert!(want > 50);
        // Most visible projected keypoints fall on the person's box.
        let kp = people.keypoints_2d_of(k);
        let inside = kp
            .iter()
            .filter(|q| {
                q[2] > 0.0
                    && q[0] >= p.bbox[0]
                    && q[0] <= p.bbox[2]
                    && q[1] >= p.bbox[1]
                    && q[1] <= p.bbox[3]
            })
            .count();
        assert!(inside >= 10, "{inside} keypoints in the box");
        assert!(p.height_m > 1.4 && p.height_m < 2.1, "{}", p.height_m);
    }
    // Meshes: the written bodies, labelled.
    let meshes = f.meshes(MeshChoice::Body);
    assert_eq!(meshes.meshes.len(), 2);
    assert_eq!(meshes.meshes[0].vertex_count, 12_272);
    assert_eq!(meshes.vertex_labels.len(), 2 * 12_272);
    // Contacts: one pair, in contact (every close scene of this seed touches).
    let contacts = f.contacts();
    let (pairs, seg, sig) = (&contacts.pairs, &contacts.segmentation, &contacts.signature);
    assert_eq!(pairs.len(), 1);
    assert_eq!(pairs[0].probability, 1.0);
    assert_eq!(seg.len(), 2 * 75);
    assert_eq!(sig.len(), 75 * 75);
    let camera = truth.camera_frame_contacts(&o.model).unwrap();
    let n: usize = camera.iter().map(|c| c.regions.len()).sum();
    assert_eq!(sig.iter().filter(|&&v| v == 1.0).count(), n);
    assert!(n > 0);
    // Logging colours the contact regions.
    assert!(f.contact_colours(0).contains(&troupe_oracle::CONTACT_COLOR));
    // The clothed meshes instead.
    let c = oracle(OracleConfig {
        mesh: MeshChoice::Clothed,
        ..Default::default()
    });
    let fc = c.process(image.to_str().unwrap(), &rgb, 160, 120).unwrap();
    let m = fc.meshes(MeshChoice::Clothed);
    assert_eq!(m.meshes[0].kind, troupe_schemas::MeshKind::Clothed as u32);
    assert!(!m.vertex_colors.is_empty());
}

#[test]
fn noise_is_deterministic_per_scene_and_leaves_contacts_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, rgb) = scene(tmp.path(), Category::Close, 1);
    let image = dir.join("rgb.png");
    let config = OracleConfig {
        pose_noise_rad: 0.1,
        translation_noise_m: 0.02,
        seed: 3,
        ..Default::default()
    };
    let a = oracle(config.clone())
        .process(image.to_str().unwrap(), &rgb, 160, 120)
        .unwrap();
    let b = oracle(config.clone())
        .process(image.to_str().unwrap(), &rgb, 160, 120)
        .unwrap();
    let clean = oracle(OracleConfig::default())
        .process(image.to_str().unwrap(), &rgb, 160, 120)
        .unwrap();
    for k in 0..2 {
        assert_eq!(a.persons[k].params, b.persons[k].params);
        let (p, t) = (&a.persons[k].params, &a.persons[k].truth);
        let diffs: Vec<f64> = p
            .body_pose
            .iter()
            .flatten()
            .zip(t.body_pose.iter().flatten())
            .map(|(x, y)| x - y)
            .collect();
        let sd = (diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64).sqrt();
        assert!(sd > 0.07 && sd < 0.13, "noise sd {sd}");
        assert_ne!(a.persons[k].mesh.positions, clean.persons[k].mesh.positions);
    }
    assert_eq!(a.contacts(), clean.contacts());
    let other = oracle(OracleConfig { seed: 4, ..config })
        .process(image.to_str().unwrap(), &rgb, 160, 120)
        .unwrap();
    assert_ne!(other.persons[0].params, a.persons[0].params);
}

#[test]
fn frames_that_are_not_scenes_and_bad_configs_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let o = oracle(OracleConfig::default());
    let img = tmp.path().join("photo.png");
    image::RgbImage::new(4, 4).save(&img).unwrap();
    let e = o
        .process(img.to_str().unwrap(), &[0; 48], 4, 4)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("photo.png") && e.contains("not a `troupe synth` scene"),
        "{e}"
    );
    let (dir, rgb) = scene(tmp.path(), Category::Single, 0);
    let e = o
        .process(
            dir.join("rgb.png").to_str().unwrap(),
            &rgb[..80 * 60 * 3],
            80,
            60,
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("scene.json") && e.contains("160x120"), "{e}");
    let bad = OracleConfig {
        mesh: MeshChoice::Clothed,
        pose_noise_rad: 0.1,
        ..Default::default()
    };
    let e = Oracle::load(bad, &root()).err().unwrap().to_string();
    assert!(
        e.contains("mesh = \\\"body\\\"") || e.contains("mesh = \"body\""),
        "{e}"
    );
    let missing = OracleConfig {
        body_model: "models/body/none.safetensors".into(),
        ..Default::default()
    };
    let e = Oracle::load(missing, &root()).err().unwrap().to_string();
    assert!(e.contains("none.safetensors"), "{e}");
}
