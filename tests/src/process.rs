//! Running the workspace's real binaries from tests: find them, start `troupe` from the repository
//! root, and wait under a watchdog so that a hung run fails its test instead of hanging CI. Shared by
//! the end-to-end tests of every crate (a dev-dependency there).

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Folder holding every binary of the workspace (`target/<profile>`): the test executable runs
/// from its `deps/` subfolder.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("path of the test executable");
    let deps = exe.parent().expect("folder of the test executable");
    deps.parent().unwrap_or(deps).to_path_buf()
}

/// The repository root (graph files name models and examples relative to it).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("repo root")
        .to_path_buf()
}

/// Path of a workspace binary; fails with the fix when it has not been built.
pub fn binary(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is missing: build every stage first with `cargo build --workspace --bins` (the README's test command does)",
        p.display()
    );
    p
}

/// `troupe` started from the repository root.
pub fn troupe() -> Command {
    let mut c = Command::new(binary("troupe"));
    c.current_dir(repo_root());
    c
}

/// A finished process: status, both outputs, wall time.
pub struct Finished {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
    pub elapsed: Duration,
}

impl Finished {
    /// The run id the launcher printed (`troupe: run <id> of ...`).
    pub fn run_id(&self) -> String {
        run_id_in(&self.stderr).unwrap_or_else(|| panic!("no run id in:\n{}", self.stderr))
    }

    /// stderr, after asserting that the process succeeded (else the test fails with its log).
    pub fn success(self) -> String {
        assert!(
            self.status.success(),
            "failed ({}):\n{}",
            self.status,
            self.stderr
        );
        self.stderr
    }
}

pub fn run_id_in(stderr: &str) -> Option<String> {
    stderr
        .lines()
        .find_map(|l| l.strip_prefix("troupe: run "))
        .and_then(|rest| rest.split_whitespace().next())
        .map(str::to_string)
}

/// Starts `troupe` with `args` (stdout and stderr captured).
pub fn spawn_troupe(args: &[&str]) -> Child {
    troupe()
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start troupe")
}

/// Waits for `child`, killing it after `watchdog`.
pub fn wait_with_watchdog(mut child: Child, watchdog: Duration) -> Finished {
    let start = Instant::now();
    let mut out = child.stdout.take().expect("stdout");
    let mut err = child.stderr.take().expect("stderr");
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        out.read_to_string(&mut s).ok();
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        err.read_to_string(&mut s).ok();
        s
    });
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > watchdog {
            child.kill().ok();
            let stderr = t_err.join().unwrap_or_default();
            panic!("the process did not finish within {watchdog:?}; its log:\n{stderr}");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let elapsed = start.elapsed();
    Finished {
        status,
        stdout: t_out.join().unwrap_or_default(),
        stderr: t_err.join().unwrap_or_default(),
        elapsed,
    }
}

/// How long a test's `troupe` run may take before it is killed.
pub const WATCHDOG: Duration = Duration::from_secs(180);

/// `troupe` with `args`, waited for under [`WATCHDOG`].
pub fn run_troupe(args: &[&str]) -> Finished {
    wait_with_watchdog(spawn_troupe(args), WATCHDOG)
}

/// `troupe run GRAPH --out OUT` plus `extra` arguments, with `graph_text` written to `graph` first.
pub fn run_graph_text(graph_text: &str, graph: &Path, out: &Path, extra: &[&str]) -> Finished {
    std::fs::write(graph, graph_text).unwrap_or_else(|e| panic!("write {}: {e}", graph.display()));
    run_graph(graph, out, extra)
}

/// `troupe run GRAPH --out OUT` plus `extra` arguments.
pub fn run_graph(graph: &Path, out: &Path, extra: &[&str]) -> Finished {
    let (graph, out) = (
        graph.to_str().expect("UTF-8 path"),
        out.to_str().expect("UTF-8 path"),
    );
    let mut args = vec!["run", graph, "--out", out];
    args.extend_from_slice(extra);
    run_troupe(&args)
}
