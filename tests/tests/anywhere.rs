//! The main job run as a new user would, from a folder of their own: the shipped graph named by its
//! path, a photo named relative to that folder. Model paths resolve against the installation (here
//! the repository the binaries were built in), the graph file's own paths against its folder.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

use std::path::Path;
use std::process::{Command, Stdio};

use troupe_tests::process::{binary, repo_root, wait_with_watchdog, Finished, WATCHDOG};

/// `troupe ARGS` started in `dir`, with `TROUPE_HOME` set to `home` or unset.
fn troupe_in(dir: &Path, args: &[&str], home: Option<&Path>) -> Finished {
    let mut troupe = Command::new(binary("troupe"));
    troupe.current_dir(dir).args(args);
    match home {
        Some(h) => troupe.env("TROUPE_HOME", h),
        None => troupe.env_remove("TROUPE_HOME"),
    };
    let child = troupe
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_with_watchdog(child, WATCHDOG)
}

#[test]
fn the_image_graph_runs_from_another_folder_with_a_relative_image_path() {
    let home = tempfile::tempdir().unwrap();
    std::fs::copy(
        repo_root().join("examples/basketball1.png"),
        home.path().join("photo.png"),
    )
    .unwrap();
    let graph = repo_root().join("graph/graphs/image.toml");
    let graph = graph.to_str().unwrap();
    let set = r#"source.paths=["photo.png"]"#;
    let args = ["run", graph, "--out", "out", "--rerun", "off", "--set", set];
    let run = troupe_in(home.path(), &args, None);
    assert!(run.status.success(), "{}", run.stderr);
    let scene = home.path().join("out/scenes/frame_000000/scene.json");
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scene).unwrap()).unwrap();
    assert_eq!(scene["people"].as_array().unwrap().len(), 2, "{scene}");
    // the source named the photo as the user gave it, found in their folder
    let source = scene["source"].as_str().unwrap();
    assert!(source.ends_with("photo.png"), "{source}");

    // a misspelt home is refused before anything runs, naming the variable and the fix
    let check = troupe_in(home.path(), &["check", graph], Some(home.path()));
    assert!(!check.status.success(), "{}", check.stderr);
    assert!(
        check.stderr.contains("TROUPE_HOME") && check.stderr.contains("models/"),
        "{}",
        check.stderr
    );
}
