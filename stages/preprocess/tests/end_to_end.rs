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
fn image_graph_writes_a_scene_of_two_clothed_people() {
    let out = tempfile::tempdir().unwrap();
    let (ok, stderr) = run(&repo().join("graph/graphs/image.toml"), out.path());
    assert!(ok, "{stderr}");
    let s = scene(out.path());
    let people = s["people"].as_array().expect("people");
    assert_eq!(people.len(), 2, "{s}");
    for p in people {
        // generate dresses the bodies: the body's topology, displaced
        assert_eq!(p["mesh_kind"], "clothed");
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

/// Two seconds of the Sports2D clip (examples/sports2d_demo.mp4, frames 39-98) through
/// graph/graphs/video.toml: the man walking along the bottom of the frame keeps one track id, one
/// stature, one body shape and a smooth path, while the man on the box beside him is another track.
#[test]
fn video_graph_tracks_the_walking_man_with_one_id_one_shape_and_a_smooth_path() {
    for b in ["troupe-contact", "troupe-refine"] {
        binary(b);
    }
    let out = tempfile::tempdir().unwrap();
    let finished = run_graph(
        &repo().join("graph/graphs/video.toml"),
        out.path(),
        &[
            "--rerun",
            "off",
            "--set",
            "source.start_s=1.3",
            "--set",
            "source.duration_s=2",
        ],
    );
    assert!(finished.status.success(), "{}", finished.stderr);
    let mut walker = Vec::new();
    let mut frames = 0;
    for i in 0.. {
        let p = out.path().join(format!("scenes/frame_{i:06}/scene.json"));
        let Ok(text) = std::fs::read_to_string(&p) else {
            break;
        };
        frames += 1;
        let s: serde_json::Value = serde_json::from_str(&text).unwrap();
        let t = s["time_s"].as_f64().unwrap();
        assert!(
            (t - (1.3 + i as f64 / 30.0)).abs() < 0.02,
            "frame {i} at {t} s"
        );
        let frame_height = s["camera"]["height"].as_f64().unwrap();
        for p in s["people"].as_array().unwrap() {
            let b = &p["body"];
            // the walker's box reaches the bottom fifth of the frame
            if b["bbox_xyxy"][3].as_f64().unwrap() > 0.8 * frame_height {
                let tr: Vec<f64> = b["translation_m"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                let shape: Vec<f64> = b["shape"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                walker.push((
                    p["person_id"].as_u64().unwrap(),
                    b["height_m"].as_f64().unwrap(),
                    tr,
                    shape,
                ));
            }
        }
    }
    assert_eq!(frames, 60, "{}", finished.stderr);
    assert!(
        walker.len() >= 55,
        "the walker was found in {} of 60 frames",
        walker.len()
    );
    let id = walker[0].0;
    assert!(
        walker.iter().all(|w| w.0 == id),
        "ids {:?}",
        walker.iter().map(|w| w.0).collect::<Vec<_>>()
    );
    let heights: Vec<f64> = walker[5..].iter().map(|w| w.1).collect();
    let (lo, hi) = heights
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &h| (a.min(h), b.max(h)));
    assert!(hi - lo < 0.03, "stature {lo:.3}-{hi:.3} m");
    // one body shape: the girth phenotypes (gender, muscle, weight, proportions) are the track's
    // median, which moves by little from frame to frame (frame by frame, the proportions went
    // 0.06-0.60 and jumped by up to 0.26 between frames)
    for q in [0, 2, 3, 5] {
        let values: Vec<f64> = walker[5..].iter().map(|w| w.3[q]).collect();
        let step = values
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max);
        let (lo, hi) = values
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        assert!(
            step < 0.05 && hi - lo < 0.2,
            "phenotype {q}: {lo:.3}-{hi:.3}, steps up to {step:.3}"
        );
    }
    let mut jumps: Vec<f64> = walker
        .windows(2)
        .map(|w| {
            (0..3)
                .map(|a| (w[1].2[a] - w[0].2[a]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    jumps.sort_by(f64::total_cmp);
    let median = jumps[jumps.len() / 2];
    // he walks about 4 cm a frame; untracked, his pelvis jumped 14 cm a frame (median)
    assert!(
        median < 0.08,
        "pelvis moves {:.1} cm a frame (median)",
        median * 100.0
    );
}

/// Ctrl-C in the middle of the Sports2D clip through graph/graphs/video.toml, recording on: status
/// 130, every scene written complete, tracks.json and animation.glb of the frames done, a recording
/// that `rerun rrd verify` accepts, and no shared memory of the run left.
#[test]
fn ctrl_c_in_the_middle_of_a_video_leaves_complete_files_and_a_valid_recording() {
    use troupe_tests::process::{leftovers, run_id_in, spawn_troupe, wait_with_watchdog};
    for b in [
        "troupe-source",
        "troupe-preprocess",
        "troupe-contact",
        "troupe-refine",
        "troupe-export",
    ] {
        binary(b);
    }
    let out = tempfile::tempdir().unwrap();
    let graph = repo().join("graph/graphs/video.toml");
    let child = spawn_troupe(&[
        "run",
        graph.to_str().unwrap(),
        "--out",
        out.path().to_str().unwrap(),
        "--rerun",
        "save",
    ]);
    // interrupted once ten frames are exported
    let tenth = out.path().join("scenes/frame_000010/scene.json");
    let start = std::time::Instant::now();
    while !tenth.exists() {
        assert!(
            start.elapsed().as_secs() < 120,
            "no tenth frame within 2 minutes"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let finished = wait_with_watchdog(child, std::time::Duration::from_secs(60));
    assert_eq!(finished.status.code(), Some(130), "{}", finished.stderr);
    let scenes = out.path().join("scenes");
    let mut frames = 0;
    for e in std::fs::read_dir(&scenes).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        assert!(
            !name.contains(".tmp") && !name.starts_with('.'),
            "left behind: {name}"
        );
        if name.starts_with("frame_") {
            frames += 1;
            let json = std::fs::read_to_string(e.path().join("scene.json")).unwrap();
            let s: serde_json::Value = serde_json::from_str(&json).unwrap();
            assert!(e.path().join("scene.glb").exists(), "{name}");
            assert!(s["people"].is_array());
        }
    }
    let tracks: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(scenes.join("tracks.json")).unwrap())
            .unwrap();
    let in_tracks = tracks["frames"].as_array().map_or(0, Vec::len);
    assert_eq!(
        in_tracks, frames,
        "tracks.json lists {in_tracks} frames, {frames} were exported"
    );
    gltf::import(scenes.join("animation.glb")).expect("animation.glb loads");
    let rrds: Vec<_> = std::fs::read_dir(out.path().join("rerun"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert!(!rrds.is_empty());
    let xdg = tempfile::tempdir().unwrap();
    let verify = std::process::Command::new(repo().join(".venv/bin/rerun"))
        .env("XDG_CONFIG_HOME", xdg.path().join("config"))
        .env("XDG_DATA_HOME", xdg.path().join("data"))
        .args(["rrd", "verify"])
        .args(&rrds)
        .output()
        .expect("the Rerun CLI of .venv (set-up installs it)");
    assert!(
        verify.status.success(),
        "{}",
        String::from_utf8_lossy(&verify.stderr)
    );
    let run_id = run_id_in(&finished.stderr).expect("run id");
    assert!(leftovers(&run_id).is_empty(), "{:?}", leftovers(&run_id));
}
