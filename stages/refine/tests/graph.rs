//! `troupe run` with the refine stage as a real process: source -> preprocess -> contact -> refine
//! -> export on `examples/basketball1.png`, and source -> oracle (noisy truth) -> refine -> export on
//! a generated close scene. Needs the stage binaries built beside this crate's:
//! `cargo build --bins -p troupe-graph -p troupe-source -p troupe-preprocess -p troupe-contact
//! -p troupe-oracle -p troupe-export -p troupe-refine`.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

mod common;

use std::path::Path;

use troupe_synth::scene::Category;
use troupe_tests::process::{pipeline, run_graph_text, stage};

/// Runs `graph_text` (written to `out/graph.toml`) from the repository root into `out/run`;
/// returns stderr.
fn run(graph_text: &str, out: &Path) -> String {
    run_graph_text(graph_text, &out.join("graph.toml"), &out.join("run"), &[]).success()
}

fn scene_json(out: &Path) -> serde_json::Value {
    let path = out.join("run/scenes/frame_000000/scene.json");
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

/// The numbers of "L_opt A -> B" in the refine stage's stderr.
fn l_opt(stderr: &str) -> Option<(f64, f64)> {
    let rest = stderr.split("L_opt ").nth(1)?;
    let mut it = rest.split_whitespace();
    let a = it.next()?.parse().ok()?;
    it.next()?;
    let b = it.next()?.parse().ok()?;
    Some((a, b))
}

#[test]
fn basketball1_through_the_whole_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    // the graph file is written in `dir`: the image by its absolute path
    let image = troupe_tests::process::repo_root().join("examples/basketball1.png");
    let text = pipeline(
        "refine-test",
        &format!("paths = [{image:?}], fov_deg = 60"),
        &[
            stage("preprocess"),
            stage("contact"),
            stage("refine"),
            stage("export"),
        ],
    );
    let stderr = run(&text, dir.path());
    assert!(
        stderr.contains("[refine] info: frame 0: 2 people"),
        "{stderr}"
    );
    let scene = scene_json(dir.path());
    let people = scene["people"].as_array().unwrap();
    assert_eq!(people.len(), 2, "{scene}");
    for p in people {
        assert_eq!(p["vertices"], 12_272);
        assert_eq!(p["mesh_kind"], "body");
    }
}

#[test]
fn noisy_truth_of_a_close_scene_is_refined() {
    let dir = tempfile::tempdir().unwrap();
    let generator = common::generator();
    let truth = common::scene(&generator, Category::Close, 7, 3, dir.path());
    let image = truth.dir.join("rgb.png");
    let text = pipeline(
        "refine-oracle-test",
        &format!(r#"paths = [{image:?}], intrinsics_file = "scene.json", max_side = 4096"#),
        &[
            stage("oracle").config("pose_noise_rad = 0.03, translation_noise_m = 0.03, seed = 5"),
            stage("refine")
                .config("translation = { iterations = 10 }, joint = { iterations = 10 }"),
            stage("export"),
        ],
    );
    let stderr = run(&text, dir.path());
    eprintln!("{stderr}");
    assert!(stderr.contains("1 group(s) refined"), "{stderr}");
    let (before, after) = l_opt(&stderr).unwrap_or_else(|| panic!("no L_opt in\n{stderr}"));
    assert!(after < before, "L_opt {before} -> {after}\n{stderr}");
    assert!(
        dir.path().join("run/rerun/refine.rrd").is_file(),
        "no Rerun recording"
    );
    let scene = scene_json(dir.path());
    assert_eq!(scene["people"].as_array().unwrap().len(), 2, "{scene}");
}
