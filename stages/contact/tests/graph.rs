//! `troupe run` of source -> preprocess -> contact (real processes, real models) on a generated close
//! scene and on `examples/basketball1.png`, and of source -> oracle -> contact on a close scene; the
//! stage's JSON output is checked. Needs the stage binaries built beside this crate's (`cargo build
//! --bins -p troupe-graph -p troupe-source -p troupe-preprocess -p troupe-oracle -p troupe-contact`).

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

mod common;

use std::path::Path;

use common::{close_scenes, repo};
use troupe_contact::FrameJson;
use troupe_tests::process::{pipeline, run_graph_text, stage};

/// Runs source -> preprocess -> contact on `image` with `fov_deg`; returns frame 0's contacts and
/// the launcher's stderr.
fn run(image: &Path, fov_deg: f32, out: &Path) -> (FrameJson, String) {
    let source = format!("paths = [{image:?}], fov_deg = {fov_deg}");
    let text = pipeline(
        "contact-test",
        &source,
        &[stage("preprocess"), stage("contact")],
    );
    run_graph(&text, out)
}

fn run_graph(text: &str, out: &Path) -> (FrameJson, String) {
    let stderr =
        run_graph_text(text, &out.join("contact.toml"), out, &["--rerun", "save"]).success();
    let p = out.join("contacts/frame_000000.json");
    let json =
        std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}\n{stderr}", p.display()));
    (serde_json::from_str(&json).expect("contacts JSON"), stderr)
}

fn check_shape(c: &FrameJson, people: usize) {
    assert_eq!(c.format, "troupe-contacts/1");
    assert_eq!(c.pairs.len(), people * (people - 1) / 2, "{:?}", c.pairs);
    for p in &c.pairs {
        assert!(p.person_a < p.person_b);
        assert!((0.0..=1.0).contains(&p.probability));
        assert!(p.regions.iter().all(|r| r[0] < 75 && r[1] < 75));
        // segmentations are the row and column maxima of the signature
        for r in &p.regions {
            assert!(p.segmentation_a.contains(&r[0]) && p.segmentation_b.contains(&r[1]));
        }
        assert_eq!(p.probability >= c.threshold, !p.regions.is_empty());
    }
}

fn people_in(stderr: &str) -> usize {
    // "info: frame 0: N people, ..." from the contact stage
    let line = stderr
        .lines()
        .find(|l| l.contains("[contact]") && l.contains("people,"))
        .unwrap_or_else(|| panic!("no contact summary in\n{stderr}"));
    let after = line.split("frame 0: ").nth(1).expect("summary");
    after
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .expect("people count")
}

#[test]
fn graph_on_a_close_synthetic_scene_emits_contacts_and_a_recording() {
    let scene = close_scenes().join("close_00000");
    let truth = troupe_synth::truth::SceneTruth::load(&scene).unwrap();
    let c = truth.camera;
    let fov = 2.0
        * (0.5 * c.width.max(c.height) as f32 / c.fx)
            .atan()
            .to_degrees();
    let out = tempfile::tempdir().unwrap();
    let (json, stderr) = run(&scene.join("rgb.png"), fov, out.path());
    let n = people_in(&stderr);
    assert!(n >= 1, "{stderr}");
    check_shape(&json, n);
    let rrd = out.path().join("rerun/contact.rrd");
    let len = std::fs::metadata(&rrd).map(|m| m.len()).unwrap_or(0);
    assert!(len > 10_000, "{} is {len} bytes", rrd.display());
}

#[test]
fn graph_on_basketball1_emits_one_pair() {
    let out = tempfile::tempdir().unwrap();
    let (json, stderr) = run(&repo().join("examples/basketball1.png"), 60.0, out.path());
    assert_eq!(people_in(&stderr), 2, "{stderr}");
    check_shape(&json, 2);
}

#[test]
fn graph_fed_by_the_oracle_finds_the_truth_contacts() {
    // source -> oracle (truth bodies and part masks of the scene) -> contact with the exact preset
    let scene = close_scenes().join("close_00001");
    let out = tempfile::tempdir().unwrap();
    let source = format!(
        r#"paths = [{:?}], intrinsics_file = "scene.json", max_side = 4096"#,
        scene.join("rgb.png")
    );
    let text = pipeline(
        "contact-oracle-test",
        &source,
        &[
            stage("oracle"),
            stage("contact").config(
                "contact_distance_m = 0.015, depth_discount = 1.0, offset_tolerance_m = 0.0",
            ),
        ],
    );
    let (json, stderr) = run_graph(&text, out.path());
    check_shape(&json, 2);
    let truth = troupe_synth::truth::SceneTruth::load(&scene).unwrap();
    // the truth in the camera frame, as the oracle sends it (docs/eval.md)
    let contacts = truth.camera_frame_contacts(common::model()).unwrap();
    let sig = troupe_synth::truth::signature_of(&contacts, 0, 1);
    let p = &json.pairs[0];
    assert!(p.probability > 0.9, "{stderr}");
    for i in (0..75 * 75).filter(|&i| sig[i] > 0.5) {
        assert!(
            p.regions.contains(&[i / 75, i % 75]),
            "truth pair {:?} not found in {:?}",
            [i / 75, i % 75],
            p.regions
        );
    }
}

/// source -> preprocess -> contact with `method = "learned"` and `extra` config on `image`.
fn run_learned(image: &Path, extra: &str, out: &Path) -> troupe_tests::process::Finished {
    let source = format!("paths = [{image:?}], fov_deg = 60");
    let config = format!(r#"method = "learned"{extra}"#);
    let text = pipeline(
        "contact-learned-test",
        &source,
        &[stage("preprocess"), stage("contact").config(&config)],
    );
    run_graph_text(&text, &out.join("contact.toml"), out, &[])
}

#[test]
fn learned_method_on_basketball1_finds_no_contact() {
    // two players apart: the shipped network must not invent a contact
    let out = tempfile::tempdir().unwrap();
    let stderr = run_learned(&repo().join("examples/basketball1.png"), "", out.path()).success();
    let p = out.path().join("contacts/frame_000000.json");
    let json: FrameJson = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    assert_eq!(json.pairs.len(), 1, "{stderr}");
    let pair = &json.pairs[0];
    assert!(
        pair.probability < json.threshold,
        "false contact: {pair:?}\n{stderr}"
    );
}

#[test]
fn learned_method_without_its_model_fails_at_start_with_the_command_that_makes_it() {
    let out = tempfile::tempdir().unwrap();
    let missing = out.path().join("no_such_contact_net.onnx");
    let run = run_learned(
        &repo().join("examples/basketball1.png"),
        &format!(", model = {missing:?}"),
        out.path(),
    );
    assert!(!run.status.success(), "{}", run.stderr);
    assert!(
        run.stderr.contains("no_such_contact_net.onnx")
            && run.stderr.contains("tools/train_contact.py"),
        "{}",
        run.stderr
    );
    assert!(!out.path().join("contacts/frame_000000.json").exists());
}
