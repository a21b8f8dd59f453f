//! The main job run as a new user would, from a folder of their own: the shipped graph named by its
//! path, a photo named relative to that folder. Model paths resolve against the installation (here
//! the repository the binaries were built in), the graph file's own paths against its folder.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

use std::process::{Command, Stdio};

use troupe_tests::process::{binary, repo_root, wait_with_watchdog, WATCHDOG};

#[test]
fn the_image_graph_runs_from_another_folder_with_a_relative_image_path() {
    let home = tempfile::tempdir().unwrap();
    std::fs::copy(
        repo_root().join("examples/basketball1.png"),
        home.path().join("photo.png"),
    )
    .unwrap();
    let graph = repo_root().join("graph/graphs/image.toml");
    let child = Command::new(binary("troupe"))
        .current_dir(home.path())
        .args([
            "run",
            graph.to_str().unwrap(),
            "--out",
            "out",
            "--rerun",
            "off",
        ])
        .args(["--set", r#"source.paths=["photo.png"]"#])
        .env_remove("TROUPE_HOME")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let run = wait_with_watchdog(child, WATCHDOG);
    assert!(run.status.success(), "{}", run.stderr);
    let scene = home.path().join("out/scenes/frame_000000/scene.json");
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scene).unwrap()).unwrap();
    assert_eq!(scene["people"].as_array().unwrap().len(), 2, "{scene}");
    // the source named the photo as the user gave it, found in their folder
    let source = scene["source"].as_str().unwrap();
    assert!(source.ends_with("photo.png"), "{source}");

    // a misspelt home is refused before anything runs, naming the variable and the fix
    let child = Command::new(binary("troupe"))
        .current_dir(home.path())
        .args(["check", graph.to_str().unwrap()])
        .env("TROUPE_HOME", home.path())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let check = wait_with_watchdog(child, WATCHDOG);
    assert!(!check.status.success(), "{}", check.stderr);
    assert!(
        check.stderr.contains("TROUPE_HOME") && check.stderr.contains("models/"),
        "{}",
        check.stderr
    );
}
