//! `troupe run graph/graphs/image.toml` (source -> preprocess -> export) in a temporary folder, and the
//! same graph on an image without people. Needs every stage binary built beside this crate's
//! (`cargo build --workspace --bins`).

mod common;

use std::path::Path;

use common::repo;
use troupe_tests::process::{binary, run_graph};

fn run(graph: &Path, out: &Path) -> (bool, String) {
    for b in ["troupe-source", "troupe-export", "troupe-preprocess"] {
        binary(b);
    }
    let finished = run_graph(graph, out, &["--rerun", "off"]);
    (finished.status.success(), finished.stderr)
}

fn scene(out: &Path) -> serde_json::Value {
    let p = out.join("scenes/frame_000000/scene.json");
    serde_json::from_str(
        &std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .expect("scene.json is JSON")
}

#[test]
fn image_graph_writes_a_scene_of_two_bodies() {
    let out = tempfile::tempdir().unwrap();
    let (ok, stderr) = run(&repo().join("graph/graphs/image.toml"), out.path());
    assert!(ok, "{stderr}");
    let s = scene(out.path());
    let people = s["people"].as_array().expect("people");
    assert_eq!(people.len(), 2, "{s}");
    for p in people {
        assert_eq!(p["mesh_kind"], "body");
        assert_eq!(p["vertices"], 12272);
        let h = p["body"]["height_m"].as_f64().unwrap();
        assert!((1.5..=2.0).contains(&h), "{h}");
    }
    let glb = out.path().join("scenes/frame_000000/scene.glb");
    let (doc, buffers, _) = gltf::import(&glb).unwrap_or_else(|e| panic!("{}: {e}", glb.display()));
    let meshes = doc.meshes().count();
    assert_eq!(meshes, 2, "{} meshes in the scene GLB", meshes);
    assert!(!buffers.is_empty());
}

#[test]
fn an_image_without_people_gives_an_empty_scene_and_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("empty.png");
    let img = image::RgbImage::from_fn(320, 240, |x, y| {
        let v = (80 + x / 4 + y / 8) as u8;
        image::Rgb([v, v, v])
    });
    img.save(&png).unwrap();
    let graph = dir.path().join("empty.toml");
    let text = std::fs::read_to_string(repo().join("graph/graphs/image.toml"))
        .unwrap()
        .replace("../../examples/basketball1.png", png.to_str().unwrap());
    std::fs::write(&graph, text).unwrap();
    let out = dir.path().join("out");
    let (ok, stderr) = run(&graph, &out);
    assert!(ok, "{stderr}");
    assert!(stderr.contains("no person found"), "{stderr}");
    let s = scene(&out);
    assert_eq!(s["people"].as_array().map(|a| a.len()), Some(0), "{s}");
}
