//! A real run (`troupe-source` -> `troupe-oracle` -> `troupe-export` over a short synthetic video
//! made by `troupe-synth --video`): export writes the stream's `tracks.json` and `animation.glb`
//! when the frames end, and both load. Needs every stage binary built beside this crate's
//! (`cargo build --workspace --bins`).

#![allow(clippy::unwrap_used)] // test: a failed unwrap fails the test

use std::path::Path;
use std::process::Command;

use troupe_schemas::tracks_file::TRACKS_FILE_FORMAT;
use troupe_schemas::TracksFile;
use troupe_tests::process::{binary, repo_root, run_graph_text};

const FRAMES: usize = 6;

#[test]
fn a_run_writes_tracks_json_and_an_animated_gltf_that_load() {
    for b in ["troupe", "troupe-source", "troupe-oracle", "troupe-export"] {
        binary(b);
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synth");
    let made = Command::new(binary("troupe-synth"))
        .current_dir(repo_root())
        .args(["--video", "--count", "1", "--seed", "11", "--size", "96"])
        .args([
            "--frames",
            &FRAMES.to_string(),
            "--out",
            data.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let frames: Vec<String> = (0..FRAMES)
        .map(|k| {
            format!(
                "{:?}",
                data.join(format!("video_00000/frame_{k:05}/rgb.png"))
            )
        })
        .collect();
    let graph = std::fs::read_to_string(repo_root().join("graph/graphs/oracle.toml"))
        .unwrap()
        .replace("paths = []", &format!("paths = [{}]", frames.join(", ")))
        .replace(
            "exec = \"troupe-export\"\n",
            "exec = \"troupe-export\"\nconfig = { obj = false, ply = false, overlay = false, tracks = true, animation = true }\n",
        );
    let out = dir.path().join("out");
    let run = run_graph_text(
        &graph,
        &dir.path().join("g.toml"),
        &out,
        &["--rerun", "off"],
    );
    assert!(run.status.success(), "{}", run.stderr);
    let scenes = out.join("scenes");
    let tracks: TracksFile =
        serde_json::from_slice(&std::fs::read(scenes.join("tracks.json")).unwrap()).unwrap();
    assert_eq!(tracks.format, TRACKS_FILE_FORMAT);
    assert_eq!(tracks.frames.len(), FRAMES);
    assert!(!tracks.tracks.is_empty());
    assert_eq!(tracks.bone_names.len(), 23);
    // every person of every scene.json is in its track, with the same parameters
    for f in &tracks.frames {
        let scene: troupe_schemas::SceneFile = serde_json::from_slice(
            &std::fs::read(scenes.join(format!("frame_{:06}/scene.json", f.frame_index))).unwrap(),
        )
        .unwrap();
        assert_eq!(scene.time_s, Some(f.time_s));
        for p in &scene.people {
            let body = p.body.as_ref().unwrap();
            let t = tracks.track(p.person_id).unwrap();
            let tf = t
                .frames
                .iter()
                .find(|x| x.frame_index == f.frame_index)
                .unwrap();
            assert_eq!(tf.translation_m, body.translation_m);
            assert_eq!(tf.bone_rotations_axis_angle, body.bone_rotations_axis_angle);
        }
    }
    let glb = scenes.join("animation.glb");
    let (doc, _, _) = gltf::import(&glb).unwrap_or_else(|e| panic!("{}: {e}", glb.display()));
    assert_eq!(doc.skins().count(), tracks.tracks.len());
    assert_eq!(doc.meshes().count(), tracks.tracks.len());
    let animation = doc.animations().next().unwrap();
    // per track: 24 rotations, the root's translation, the visibility
    assert_eq!(animation.channels().count(), 26 * tracks.tracks.len());
    assert!(
        run.stderr.contains("animated tracks"),
        "no log line of the animation in:\n{}",
        run.stderr
    );
    assert!(no_temporaries(&scenes));
}

fn no_temporaries(dir: &Path) -> bool {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .all(|e| !e.file_name().to_string_lossy().contains(".tmp-"))
}
