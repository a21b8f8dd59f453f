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

/// Finds `exec`: a path (relative to the graph file's folder or the current folder) when it holds a
/// `/`, else a binary beside the running `troupe` executable, else on `PATH`.
pub fn find_executable(exec: &str, graph_dir: &Path) -> Result<PathBuf, String> {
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
    let mut child = Command::new(&path)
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
