//! `troupe run` with the generate stage as a real process: source -> preprocess -> contact ->
//! refine -> generate -> export on `examples/basketball1.png`. Needs the stage binaries built
//! (`cargo build --workspace --bins`).

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

use std::path::Path;

use troupe_geometry::io::read_ply;
use troupe_tests::process::{pipeline, repo_root, run_graph_text, stage};

#[test]
fn basketball1_gets_closed_clothed_meshes_coloured_from_the_photo() {
    let dir = tempfile::tempdir().unwrap();
    let image = repo_root().join("examples/basketball1.png");
    let text = pipeline(
        "generate-test",
        &format!("paths = [{image:?}], fov_deg = 60"),
        &[
            stage("preprocess"),
            stage("contact"),
            stage("refine"),
            stage("generate"),
            stage("export"),
        ],
    );
    let out = dir.path();
    let stderr = run_graph_text(&text, &out.join("graph.toml"), &out.join("run"), &[]).success();
    assert!(
        stderr.contains("[generate] info: frame 0: 2 clothed meshes"),
        "{stderr}"
    );
    let frame = out.join("run/scenes/frame_000000");
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(frame.join("scene.json")).unwrap()).unwrap();
    let people = scene["people"].as_array().unwrap();
    assert_eq!(people.len(), 2, "{scene}");
    for p in people {
        assert_eq!(p["mesh_kind"], "clothed");
        let id = p["person_id"].as_u64().unwrap();
        let mesh = read_ply(frame.join(format!("person_{id}_clothed.ply"))).unwrap();
        assert!(mesh.is_closed(), "person {id}'s clothed mesh is not closed");
        // coloured from the photo: many different colours, not the one display colour
        let colors = mesh.colors.as_ref().unwrap();
        let mut distinct: Vec<[u8; 4]> = colors.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert!(
            distinct.len() > 100,
            "person {id}: {} colours",
            distinct.len()
        );
    }
    // the outlines were found in the photo: the summary names targets for each person
    let line = stderr
        .lines()
        .find(|l| l.contains("[generate] info: frame 0"))
        .unwrap();
    assert!(!line.contains(" 0 outline targets"), "{line}");
    assert!(Path::new(&frame.join("overlay.png")).exists());
}

#[test]
fn a_missing_displacement_network_fails_at_start_with_the_command_that_makes_it() {
    let dir = tempfile::tempdir().unwrap();
    let image = repo_root().join("examples/basketball1.png");
    let missing = dir.path().join("no_such_prior.onnx");
    let text = pipeline(
        "generate-missing-model-test",
        &format!("paths = [{image:?}], fov_deg = 60"),
        &[
            stage("preprocess"),
            stage("generate").config(&format!(r#"prior = "network", prior_model = {missing:?}"#)),
            stage("export"),
        ],
    );
    let out = dir.path();
    let run = run_graph_text(&text, &out.join("graph.toml"), &out.join("run"), &[]);
    assert!(!run.status.success(), "{}", run.stderr);
    assert!(
        run.stderr.contains("no_such_prior.onnx") && run.stderr.contains("tools/train_generate.py"),
        "{}",
        run.stderr
    );
    assert!(!out.join("run/scenes/frame_000000/scene.json").exists());
}
