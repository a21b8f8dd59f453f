//! The viewer layout (`graph/src/layout.rs`) in a real run's saved recording: `troupe synth` makes
//! a close scene, `troupe run --rerun save` runs source -> preprocess -> contact -> refine -> export
//! on it, and the recording's files are read back with the Python rerun-sdk (`tools/rrd_contents.py`,
//! `.venv` from set-up) and the Rerun CLI. The layout must be in the recording, activated, view for
//! view as `graph/src/layout.rs` defines it, and every rule of every view must name an entity path
//! that some stage logged: a stage that renames what it logs fails here instead of leaving an empty
//! view.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;
use troupe_graph::layout::{ViewKind, LAYOUT_FILE, VIEWS};

/// A program of the project's `.venv` (made by set-up), with the fix when it is missing.
fn venv(program: &str) -> PathBuf {
    let p = repo_root().join(".venv/bin").join(program);
    assert!(
        p.exists(),
        "{} is missing: run the README's set-up command (it installs rerun-sdk==0.36.3 into .venv)",
        p.display()
    );
    p
}

/// `cmd` with the Rerun CLI's settings kept out of the home folder, run to its end.
fn output(mut cmd: Command, xdg: &Path) -> String {
    cmd.env("XDG_CONFIG_HOME", xdg.join("config"))
        .env("XDG_DATA_HOME", xdg.join("data"));
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn class_name(kind: ViewKind) -> &'static str {
    match kind {
        ViewKind::Spatial2D => "2D",
        ViewKind::Spatial3D => "3D",
        ViewKind::TimeSeries => "TimeSeries",
        ViewKind::BarChart => "BarChart",
        ViewKind::TextLog => "TextLog",
    }
}

#[test]
fn a_saved_recording_opens_with_the_layout_and_every_view_shows_what_the_stages_log() {
    let dir = temp();
    let synth = dir.path().join("synth");
    // close pairs: refine refines some, so that its loss is logged
    let made = troupe()
        .args([
            "synth",
            "--category",
            "close",
            "--count",
            "3",
            "--seed",
            "2026",
        ])
        .arg("--out")
        .arg(&synth)
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "troupe synth failed:\n{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let images: Vec<PathBuf> = (0..3)
        .map(|i| synth.join(format!("close_{i:05}/rgb.png")))
        .collect();
    let text = pipeline(
        "layout-test",
        &format!("paths = {images:?}, fov_deg = 60"),
        &[
            stage("preprocess"),
            stage("contact"),
            stage("refine"),
            stage("export"),
        ],
    );
    let out = dir.path().join("out");
    let stderr = run_graph_text(
        &text,
        &dir.path().join("graph.toml"),
        &out,
        &["--rerun", "save"],
    )
    .success();
    let refined = stderr
        .lines()
        .filter(|l| l.starts_with("[refine] info: frame") && !l.contains(" 0 group(s) refined"))
        .count();
    assert!(
        refined > 0,
        "refine refined no group of the close scenes, so it logged no loss: pick other scenes\n{stderr}"
    );

    let files: Vec<PathBuf> = std::fs::read_dir(out.join("rerun"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    let layout_file = out.join("rerun").join(LAYOUT_FILE);
    assert!(
        files.contains(&layout_file),
        "no {LAYOUT_FILE} in {files:?}"
    );
    let mut cmd = Command::new(venv("python"));
    cmd.arg(repo_root().join("tools/rrd_contents.py"))
        .args(&files);
    let contents: serde_json::Value = serde_json::from_str(&output(cmd, dir.path())).unwrap();

    // the layout file: one blueprint store of the application, activated
    let layout = contents
        .as_array()
        .unwrap()
        .iter()
        .find(|f| Path::new(f["path"].as_str().unwrap()) == layout_file)
        .unwrap();
    let stores = layout["stores"].as_array().unwrap();
    assert_eq!(stores.len(), 1, "{stores:?}");
    assert_eq!(stores[0]["kind"], "blueprint", "{stores:?}");
    assert_eq!(stores[0]["application_id"], "troupe", "{stores:?}");
    let mut cmd = Command::new(venv("rerun"));
    cmd.args(["rrd", "print"]).arg(&layout_file);
    let printed = output(cmd, dir.path());
    assert!(
        printed.contains("BlueprintActivationCommand") && printed.contains("make_active: true"),
        "the layout is not made active:\n{printed}"
    );

    // every view as the layout defines it
    let saved = layout["views"].as_array().unwrap();
    assert_eq!(saved.len(), VIEWS.len(), "{saved:#?}");
    for view in VIEWS {
        let s = saved
            .iter()
            .find(|s| s["name"] == view.name)
            .unwrap_or_else(|| panic!("no view {:?} in {saved:#?}", view.name));
        assert_eq!(s["class"], class_name(view.kind), "{s}");
        let origin = format!("/{}", view.origin.trim_start_matches('/'));
        assert_eq!(s["origin"], origin.as_str(), "{s}");
        let rules: Vec<&str> = s["contents"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_str().unwrap())
            .collect();
        assert_eq!(rules, view.contents, "{s}");
    }

    // what the stages logged: one recording, and every rule of every view names some of it
    let mut recordings = BTreeSet::new();
    let mut entities = BTreeSet::new();
    for f in contents.as_array().unwrap() {
        for s in f["stores"].as_array().unwrap() {
            if s["kind"] == "recording" {
                recordings.insert(s["recording_id"].as_str().unwrap().to_string());
            }
        }
        for e in f["entities"].as_array().unwrap() {
            entities.insert(e.as_str().unwrap().trim_start_matches('/').to_string());
        }
    }
    assert_eq!(recordings.len(), 1, "{recordings:?}");
    for view in VIEWS {
        for (include, path, subtree) in view.rules() {
            let named = entities.iter().any(|e| {
                *e == path || (subtree && (path.is_empty() || e.starts_with(&format!("{path}/"))))
            });
            assert!(
                named,
                "view {:?}: its rule `{}{path}{}` names nothing the stages logged; they logged:\n{}",
                view.name,
                if include { "+ " } else { "- " },
                if subtree { "/**" } else { "" },
                entities.iter().cloned().collect::<Vec<_>>().join("\n")
            );
        }
    }
}
