//! What a stage binary says about itself when run with `--describe`: its ports, their message types
//! and its config keys with their defaults. The launcher checks graphs against it.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PortDescribe {
    pub name: String,
    /// Schema name, e.g. `"FRAM"` (see `troupe_schemas::SCHEMA_NAMES`).
    pub schema: String,
    /// Inputs only: whether the graph must connect it.
    #[serde(default)]
    pub required: bool,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Describe {
    /// The stage kind, e.g. `"source"`.
    pub stage: String,
    pub about: String,
    pub inputs: Vec<PortDescribe>,
    pub outputs: Vec<PortDescribe>,
    /// Config keys and their defaults, as a JSON object.
    pub config: serde_json::Value,
    /// The config keys (dotted into nested tables) that hold file paths, which the launcher makes
    /// absolute (`StageSpec::paths`).
    #[serde(default)]
    pub paths: Vec<String>,
}

/// Whether `exec` names a Python stage (a `.py` file written with the `troupe-stage` SDK,
/// `python/`), which runs under [`python_interpreter`] rather than as a program of its own.
pub fn is_python_stage(exec: impl AsRef<Path>) -> bool {
    exec.as_ref().extension().is_some_and(|e| e == "py")
}

/// The Python that runs Python stages: `$TROUPE_PYTHON`, else the Troupe home's `.venv/bin/python`
/// (set-up installs `troupe-stage`, iceoryx2 and numpy there: `tools/python-env.sh`), else
/// `python3` on `PATH`.
pub fn python_interpreter() -> PathBuf {
    if let Some(p) = std::env::var_os("TROUPE_PYTHON") {
        return PathBuf::from(p);
    }
    if let Ok(home) = troupe_schemas::home::home() {
        let venv = home.join(".venv/bin/python");
        if venv.is_file() {
            return venv;
        }
    }
    PathBuf::from("python3")
}

/// The command that starts the stage found at `exec` (see [`find_executable`]): the program
/// itself, or for a `.py` file the [`python_interpreter`] with the file as its script.
pub fn stage_command(exec: &Path) -> Command {
    if is_python_stage(exec) {
        let mut cmd = Command::new(python_interpreter());
        cmd.arg(exec);
        cmd
    } else {
        Command::new(exec)
    }
}

/// Finds `exec`: a path (relative to the graph file's folder or the current folder) when it holds a
/// `/`, else a binary beside the running `troupe` executable, else on `PATH`. A `.py` file is a
/// Python stage: it must exist (as a file relative to the graph file's folder or the current
/// folder, or absolute), not be executable.
pub fn find_executable(exec: &str, graph_dir: &Path) -> Result<PathBuf, String> {
    if is_python_stage(exec) {
        let candidates = [graph_dir.join(exec), PathBuf::from(exec)];
        return candidates
            .iter()
            .find(|p| p.is_file())
            .map(|p| std::fs::canonicalize(p).unwrap_or_else(|_| p.clone()))
            .ok_or_else(|| {
                format!(
                    "Python stage `{exec}` not found: no such file relative to the graph file's folder ({}) or the current folder; write the path of a `.py` file that defines a stage with `troupe_stage` (python/README.md)",
                    if graph_dir.as_os_str().is_empty() {
                        Path::new(".").display()
                    } else {
                        graph_dir.display()
                    }
                )
            });
    }
    let candidates: Vec<PathBuf> = if exec.contains('/') {
        vec![graph_dir.join(exec), PathBuf::from(exec)]
    } else {
        let mut v = Vec::new();
        if let Some(dir) = std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
        {
            v.push(dir.join(exec));
            // test binaries live one level below the stage binaries (target/<profile>/deps)
            if dir.ends_with("deps") {
                if let Some(up) = dir.parent() {
                    v.push(up.join(exec));
                }
            }
        }
        if let Some(paths) = std::env::var_os("PATH") {
            v.extend(std::env::split_paths(&paths).map(|d| d.join(exec)));
        }
        v
    };
    candidates
        .into_iter()
        .find(|p| is_executable(p))
        .ok_or_else(|| {
            format!(
                "executable `{exec}` not found (looked beside `troupe`, on PATH{}); write the name of a stage binary such as `troupe-source` or `troupe-export`, or a path to a program that speaks the Troupe stage protocol",
                if exec.contains('/') { " and relative to the graph file" } else { "" }
            )
        })
}

fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p)
        .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        .unwrap_or(false)
}

/// Runs `exec --describe` (at most 10 s) and parses its answer.
pub fn describe_executable(exec: &str, graph_dir: &Path) -> Result<(PathBuf, Describe), String> {
    let path = find_executable(exec, graph_dir)?;
    let mut child = stage_command(&path)
        .arg("--describe")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start `{}`: {e}", path.display()))?;
    let start = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if start.elapsed() > Duration::from_secs(10) => {
                child.kill().ok();
                child.wait().ok();
                return Err(format!(
                    "`{} --describe` did not answer within 10 s; is it a Troupe stage?",
                    path.display()
                ));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => return Err(format!("waiting for `{}`: {e}", path.display())),
        }
    }
    let out = child
        .wait_with_output()
        .map_err(|e| format!("reading `{} --describe`: {e}", path.display()))?;
    if !out.status.success() {
        return Err(format!(
            "`{} --describe` failed ({}): {}",
            path.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let d: Describe = serde_json::from_slice(&out.stdout).map_err(|e| {
        format!(
            "`{} --describe` did not print a stage description ({e}); is it a Troupe stage?",
            path.display()
        )
    })?;
    for p in d.inputs.iter().chain(&d.outputs) {
        if !troupe_schemas::SCHEMA_NAMES.contains(&p.schema.as_str()) {
            return Err(format!(
                "`{}` declares port `{}` with unknown message type `{}`",
                path.display(),
                p.name,
                p.schema
            ));
        }
    }
    Ok((path, d))
}
