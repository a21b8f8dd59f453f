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

/// Every file or folder in `/dev/shm` and `/tmp/iceoryx2` that belongs to run `run_id`.
pub fn leftovers(run_id: &str) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        if let Ok(entries) = std::fs::read_dir(dir) {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().contains(run_id) {
                    found.push(e.path());
                }
            }
        }
    }
    found
}

/// Whether a process with this pid still exists (zombies count as gone).
pub fn alive(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => {
            // field 3 is the state; Z = zombie, X = dead
            let state = stat
                .rsplit_once(')')
                .and_then(|(_, rest)| rest.split_whitespace().next())
                .unwrap_or("");
            state != "Z" && state != "X"
        }
        Err(_) => false,
    }
}

/// Waits (at most `timeout`) for `<out>/pids/<stage>.pid` and returns the pid in it.
pub fn wait_for_pid(out: &Path, stage: &str, timeout: Duration) -> i32 {
    let path = out.join("pids").join(format!("{stage}.pid"));
    let start = Instant::now();
    loop {
        if let Ok(s) = std::fs::read_to_string(&path) {
            if let Ok(pid) = s.trim().parse() {
                return pid;
            }
        }
        assert!(
            start.elapsed() < timeout,
            "stage `{stage}` never wrote {}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

pub fn all_pids(out: &Path) -> Vec<i32> {
    std::fs::read_dir(out.join("pids"))
        .map(|d| {
            d.flatten()
                .filter_map(|e| std::fs::read_to_string(e.path()).ok())
                .filter_map(|s| s.trim().parse().ok())
                .collect()
        })
        .unwrap_or_default()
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

/// A stage of a [`pipeline`]: its id, its executable (`troupe-<id>` unless [`Stage::exec`] says
/// otherwise) and its config (the inside of an inline table; none when empty).
pub struct Stage {
    id: String,
    exec: String,
    config: String,
}

/// The stage `id` run by `troupe-<id>`, without config.
pub fn stage(id: &str) -> Stage {
    Stage {
        id: id.to_string(),
        exec: format!("troupe-{id}"),
        config: String::new(),
    }
}

impl Stage {
    /// Runs the stage by `exec` instead of `troupe-<id>`.
    pub fn exec(mut self, exec: &str) -> Self {
        self.exec = exec.to_string();
        self
    }

    /// Configures the stage: `config` is the inside of an inline table (`key = value, ...`).
    pub fn config(mut self, config: &str) -> Self {
        self.config = config.to_string();
        self
    }
}

/// The text of a graph file named `name` that runs a `troupe-source` stage `source` (configured
/// with `source_config`) and then `stages` in order, each wired by its executable to the latest
/// stage before it that makes what it takes:
/// - `troupe-preprocess`, `troupe-oracle`: frames from the source; they make people and meshes
///   (the oracle contacts too);
/// - `troupe-contact`: frames from the source, people and meshes; it makes contacts;
/// - `troupe-refine`: people and contacts; it makes people and meshes;
/// - `troupe-generate`: frames from the source, people and meshes; it makes (clothed) meshes;
/// - `troupe-export`: frames from the source, people and meshes (the clothed ones when a
///   generate stage came before).
///
/// Asserts first that `troupe` and every stage's binary are built (naming the fix when not).
pub fn pipeline(name: &str, source_config: &str, stages: &[Stage]) -> String {
    binary("troupe");
    binary("troupe-source");
    let mut text = format!("name = {name:?}\n");
    text += &stage_text("source", "troupe-source", &[], source_config);
    let (mut bodies, mut contacts): (Option<&str>, Option<&str>) = (None, None);
    let mut clothed: Option<&str> = None;
    for s in stages {
        binary(&s.exec);
        let made_by = |what: &str, by: Option<&str>| {
            let by =
                by.unwrap_or_else(|| panic!("pipeline: no stage before `{}` makes {what}", s.id));
            format!("{by}.{what}")
        };
        let inputs: Vec<(&str, String)> = match s.exec.as_str() {
            "troupe-preprocess" | "troupe-oracle" => vec![("frames", "source.frames".into())],
            "troupe-contact" | "troupe-generate" => vec![
                ("frames", "source.frames".into()),
                ("people", made_by("people", bodies)),
                ("meshes", made_by("meshes", bodies)),
            ],
            "troupe-export" => vec![
                ("frames", "source.frames".into()),
                ("people", made_by("people", bodies)),
                ("meshes", made_by("meshes", clothed.or(bodies))),
            ],
            "troupe-refine" => vec![
                ("people", made_by("people", bodies)),
                ("contacts", made_by("contacts", contacts)),
            ],
            other => panic!("pipeline: no wiring for `{other}`"),
        };
        text += &stage_text(&s.id, &s.exec, &inputs, &s.config);
        match s.exec.as_str() {
            "troupe-preprocess" | "troupe-refine" => bodies = Some(s.id.as_str()),
            "troupe-oracle" => (bodies, contacts) = (Some(s.id.as_str()), Some(s.id.as_str())),
            "troupe-contact" => contacts = Some(s.id.as_str()),
            "troupe-generate" => clothed = Some(s.id.as_str()),
            _ => {}
        }
    }
    text
}

/// One `[[stage]]` table: `inputs` are (input, `stage.output`) pairs, `config` the inside of an
/// inline table (none when empty).
fn stage_text(id: &str, exec: &str, inputs: &[(&str, String)], config: &str) -> String {
    let mut text = format!("\n[[stage]]\nid = {id:?}\nexec = {exec:?}\n");
    for (input, from) in inputs {
        text += &format!("inputs.{input} = {from:?}\n");
    }
    if !config.is_empty() {
        text += &format!("config = {{ {config} }}\n");
    }
    text
}
