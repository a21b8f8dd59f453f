//! The graph that evaluation drives: its source and export stages ([`GraphPlan`]) and one
//! `troupe run` over the whole data set ([`run_graph`]).

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::{Dataset, EvalError};

/// The stages of a graph that evaluation drives.
#[derive(Debug, Clone)]
pub struct GraphPlan {
    pub file: PathBuf,
    /// The `troupe-source` stage's id.
    pub source: String,
    /// The `troupe-export` stages' ids, in graph order.
    pub exports: Vec<String>,
}

fn exec_name(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

impl GraphPlan {
    /// Loads and checks `file` (as `troupe check` does) and finds its source and export stages.
    pub fn new(file: &Path) -> Result<Self, EvalError> {
        let fail = |why: String| EvalError::Graph {
            path: file.to_path_buf(),
            why,
        };
        if !file.is_file() {
            return Err(fail("no such graph file".into()));
        }
        let graph = troupe_graph::load_graph(file, &[]).map_err(|e| {
            fail(format!(
                "the graph does not check:\n{e}\n(build the stages first: `cargo build --bins`)"
            ))
        })?;
        let sources: Vec<String> = graph
            .stages
            .iter()
            .filter(|s| exec_name(&s.exec) == "troupe-source")
            .map(|s| s.id.clone())
            .collect();
        let exports: Vec<String> = graph
            .stages
            .iter()
            .filter(|s| exec_name(&s.exec) == "troupe-export")
            .map(|s| s.id.clone())
            .collect();
        if sources.len() != 1 {
            return Err(fail(format!(
                "evaluation needs exactly one `troupe-source` stage (its `paths` are set to the data set); found {}",
                sources.len()
            )));
        }
        if exports.is_empty() {
            return Err(fail(
                "no `troupe-export` stage: nothing to evaluate (export the meshes to evaluate)"
                    .into(),
            ));
        }
        Ok(Self {
            file: file.to_path_buf(),
            source: sources[0].clone(),
            exports,
        })
    }
}

/// A TOML basic string.
fn toml_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Folder (under the run's output folder) of export stage `id`'s frames.
pub fn export_dir(run_dir: &Path, id: &str) -> PathBuf {
    run_dir.join("exports").join(id)
}

/// The `troupe` launcher: beside this executable, else on `PATH`.
pub fn troupe_executable() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("troupe")))
        .filter(|p| p.is_file())
        .unwrap_or_else(|| PathBuf::from("troupe"))
}

/// Runs the graph once over every item: the source reads the items' images (and, for synth
/// scenes, each camera from its `scene.json`); every export stage writes into its own folder
/// [`export_dir`] and computes keypoints with `body_model` (the model the truth's keypoints come
/// from, so that the same parameters give the same joints). `extra` are more `--set` overrides;
/// `rerun` is `troupe run`'s `--rerun`.
pub fn run_graph(
    plan: &GraphPlan,
    dataset: &Dataset,
    run_dir: &Path,
    body_model: &Path,
    extra: &[String],
    rerun: &str,
) -> Result<(), EvalError> {
    let paths: Vec<String> = dataset
        .items
        .iter()
        .map(|i| toml_string(&i.image.to_string_lossy()))
        .collect();
    let mut sets = vec![format!("{}.paths=[{}]", plan.source, paths.join(", "))];
    if dataset.has_truth {
        sets.push(format!("{}.intrinsics_file=\"scene.json\"", plan.source));
    }
    for id in &plan.exports {
        sets.push(format!(
            "{id}.dir={}",
            toml_string(&format!("exports/{id}"))
        ));
        // The evaluation reads PLY; OBJ and per-person GLB would only cost time.
        sets.push(format!("{id}.ply=true"));
        sets.push(format!("{id}.obj=false"));
        sets.push(format!("{id}.glb=false"));
        sets.push(format!(
            "{id}.body_model={}",
            toml_string(&body_model.to_string_lossy())
        ));
    }
    sets.extend(extra.iter().cloned());
    let mut cmd = Command::new(troupe_executable());
    cmd.arg("run")
        .arg(&plan.file)
        .arg("--out")
        .arg(run_dir)
        .arg("--rerun")
        .arg(rerun)
        .arg("--quiet");
    for s in &sets {
        cmd.arg("--set").arg(s);
    }
    let output = run_to_end(cmd).map_err(|e| EvalError::Run {
        graph: plan.file.clone(),
        status: format!("cannot start {}: {e}", troupe_executable().display()),
        tail: String::new(),
    })?;
    let log = String::from_utf8_lossy(&output.stderr).into_owned()
        + &String::from_utf8_lossy(&output.stdout);
    std::fs::create_dir_all(run_dir).ok();
    std::fs::write(run_dir.join("run.log"), &log).ok();
    if output.stopped {
        return Err(EvalError::Stopped(format!(
            "the run of {} was stopped and cleaned up (its log: {})",
            plan.file.display(),
            run_dir.join("run.log").display()
        )));
    }
    if !output.status.success() {
        let lines: Vec<&str> = log.lines().collect();
        let tail = lines[lines.len().saturating_sub(25)..].join("\n");
        return Err(EvalError::Run {
            graph: plan.file.clone(),
            status: output.status.to_string(),
            tail,
        });
    }
    Ok(())
}

/// What a `troupe run` left: its exit status, output, and whether a stop request ended it.
struct RunOutput {
    status: std::process::ExitStatus,
    stdout: Vec<u8>,
    stderr: Vec<u8>,
    stopped: bool,
}

/// Runs `cmd` (`troupe run`) to its end. A stop request to this process (SIGINT, SIGTERM: see
/// `troupe_graph::signal`) is passed on as SIGTERM, and the launcher's clean stop (its stages
/// stopped, shared memory removed) is waited for. The launcher has its own process group, so a
/// Ctrl-C reaches it only through here, and it is told to stop if this process dies.
fn run_to_end(mut cmd: Command) -> std::io::Result<RunOutput> {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    troupe_graph::signal::stop_with_this_process(&mut cmd);
    let mut child = cmd.spawn()?;
    let stdout = read_on_a_thread(child.stdout.take());
    let stderr = read_on_a_thread(child.stderr.take());
    let mut stopped = false;
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if !stopped && troupe_graph::signal::stop_requested() {
            stopped = true;
            // SAFETY: kill with a live child's pid.
            unsafe {
                libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    Ok(RunOutput {
        status,
        stdout: stdout.join().unwrap_or_default(),
        stderr: stderr.join().unwrap_or_default(),
        stopped,
    })
}

/// Reads `pipe` to its end on a thread of its own (so that neither pipe of a child fills up).
fn read_on_a_thread<R: Read + Send + 'static>(pipe: Option<R>) -> std::thread::JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut bytes = Vec::new();
        if let Some(mut p) = pipe {
            p.read_to_end(&mut bytes).ok();
        }
        bytes
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_strings_are_escaped() {
        assert_eq!(toml_string("a\"b\\c"), "\"a\\\"b\\\\c\"");
    }
}
