//! Helpers for the end-to-end tests: find the built binaries, write graph files, run `troupe` under a
//! watchdog, and look for what a run left behind.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Child;

pub use troupe_tests::process::*;

/// A graph of two stages: `emit` (`troupe-test-emit`, `config = { emit_config }`) and `id`, run by
/// `exec`, whose further lines (inputs, config) are `lines`.
pub fn emit_and(emit_config: &str, id: &str, exec: &str, lines: &str) -> String {
    format!(
        "[[stage]]\nid = \"emit\"\nexec = \"troupe-test-emit\"\nconfig = {{ {emit_config} }}\n\n\
         [[stage]]\nid = {id:?}\nexec = {exec:?}\n{lines}\n"
    )
}

pub fn write_graph(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write graph");
    p
}

/// A temporary folder for one test's graph files and output.
pub fn temp() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("troupe-test-")
        .tempdir()
        .expect("temp dir")
}

pub fn read_report(out: &Path, stage: &str) -> troupe_tests::CheckReport {
    let p = troupe_tests::report_path(out, stage);
    let text =
        std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("no report {}: {e}", p.display()));
    serde_json::from_str(&text).expect("report")
}

/// A finished run of a graph written into a fresh temporary folder.
pub struct GraphRun {
    pub dir: tempfile::TempDir,
    pub out: PathBuf,
    pub result: Finished,
}

/// Starts `troupe run GRAPH --out OUT` with `extra` arguments, and `--rerun off` unless `extra`
/// names a `--rerun` of its own.
pub fn spawn_graph_file(graph: &Path, out: &Path, extra: &[&str]) -> Child {
    let mut args = vec![
        "run",
        graph.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    if !extra.iter().any(|a| a.starts_with("--rerun")) {
        args.extend(["--rerun", "off"]);
    }
    args.extend_from_slice(extra);
    spawn_troupe(&args)
}

/// Like [`spawn_graph_file`], waited for under [`WATCHDOG`].
pub fn run_graph_file(graph: &Path, out: &Path, extra: &[&str]) -> Finished {
    wait_with_watchdog(spawn_graph_file(graph, out, extra), WATCHDOG)
}

/// Writes `graph` to a temporary folder and runs it there (`--rerun off` unless `extra` says more).
pub fn run_graph(graph: &str, extra: &[&str]) -> GraphRun {
    let dir = temp();
    let path = write_graph(dir.path(), "g.toml", graph);
    let out = dir.path().join("out");
    let result = run_graph_file(&path, &out, extra);
    GraphRun { dir, out, result }
}

/// Like [`run_graph`], and asserts that the run succeeded.
pub fn run_graph_ok(graph: &str, extra: &[&str]) -> GraphRun {
    let run = run_graph(graph, extra);
    assert!(
        run.result.status.success(),
        "run failed:\n{}",
        run.result.stderr
    );
    run
}

/// Asserts that the log of `r` holds each of `texts`.
pub fn assert_logged(r: &Finished, texts: &[&str]) {
    for text in texts {
        assert!(r.stderr.contains(text), "no {text:?} in:\n{}", r.stderr);
    }
}

/// Asserts that run `r` failed with exit status 1 and that its log holds each of `texts`.
pub fn assert_failed(r: &Finished, texts: &[&str]) {
    assert_eq!(r.status.code(), Some(1), "{}", r.stderr);
    assert_logged(r, texts);
}

/// Asserts that run `r` (which wrote into `out`) left nothing behind: no process of it alive, no
/// file of it in shared memory.
pub fn assert_cleaned_up(r: &Finished, out: &Path) {
    for pid in all_pids(out) {
        assert!(!alive(pid), "process {pid} of the run is still alive");
    }
    let left = leftovers(&r.run_id());
    assert!(left.is_empty(), "files of the run remain: {left:?}");
}
