//! Graph files: the raw TOML form ([`GraphFile`], which rejects unknown keys), and the checked form
//! ([`ResolvedGraph`]) that the launcher runs, made by [`load_graph`] (the checks: `file::check`).
//! Every error names the file, the line and what to write.
//!
//! ```toml
//! [[stage]]
//! id = "source"
//! exec = "troupe-source"
//! config = { paths = ["examples/basketball1.png"] }
//!
//! [[stage]]
//! id = "export"
//! exec = "troupe-export"
//! inputs.frames = "source.frames"                              # short form, policy "all", depth 4
//! inputs.meshes = { from = "preprocess.meshes", policy = "latest", depth = 1 }
//! ```
//!
//! A graph may span machines: `[hosts]` names them, and a stage placed on one says `host = "gpu"`
//! (stages without `host` run where `troupe run` runs; `docs/architecture.md`, "Hosts"):
//! ```toml
//! [hosts]
//! gpu = { address = "tcp/192.168.1.20:7447" }    # where `troupe agent --name gpu` listens
//! ```

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;

use serde::Deserialize;
use toml::Spanned;

use crate::describe::Describe;

mod check;

pub use check::{check_graph_bytes, check_graph_text, load_graph};

/// How an input's queue behaves when its stage falls behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QueuePolicy {
    /// Keep only the newest `depth` samples and never slow the producer (live video).
    Latest,
    /// Lose nothing: the producer waits while `depth` samples are unconsumed (offline work).
    All,
}

pub const DEFAULT_DEPTH: usize = 4;
pub const MAX_DEPTH: usize = 64;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphFile {
    /// Optional human-readable name of the graph.
    pub name: Option<String>,
    /// The machines a stage may be placed on, by name (`[hosts] gpu = { address = "tcp/..." }`).
    #[serde(default)]
    pub hosts: BTreeMap<String, Spanned<HostEntry>>,
    #[serde(default)]
    pub stage: Vec<Spanned<StageEntry>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostEntry {
    /// The Zenoh endpoint its `troupe agent` listens on: `tcp/<address>:<port>`.
    pub address: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageEntry {
    pub id: Spanned<String>,
    pub exec: Spanned<String>,
    pub config: Option<Spanned<toml::Table>>,
    #[serde(default)]
    pub inputs: BTreeMap<String, Spanned<InputEntry>>,
    /// The `[hosts]` entry this stage runs on; none: where `troupe run` runs.
    pub host: Option<Spanned<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum InputEntry {
    Short(String),
    Long(InputTable),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputTable {
    pub from: String,
    pub policy: Option<String>,
    pub depth: Option<i64>,
}

/// A problem in a graph file, with where it is and what to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GraphError {
    pub file: PathBuf,
    /// 1-based line, when the problem has one.
    pub line: Option<usize>,
    pub message: String,
}

impl fmt::Display for GraphError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{}: {}", self.file.display(), line, self.message),
            None => write!(f, "{}: {}", self.file.display(), self.message),
        }
    }
}

impl std::error::Error for GraphError {}

/// All problems found in one graph file (checking goes on after the first).
#[derive(Debug, Clone)]
pub struct GraphErrors(pub Vec<GraphError>);

impl fmt::Display for GraphErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for GraphErrors {}

/// One input of a checked stage.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ResolvedInput {
    pub name: String,
    pub from_stage: String,
    pub from_output: String,
    pub schema: String,
    pub policy: QueuePolicy,
    pub depth: usize,
}

/// A checked stage: its executable found, its ports known, its config complete.
#[derive(Debug, Clone)]
pub struct ResolvedStage {
    pub id: String,
    pub exec: PathBuf,
    pub describe: Describe,
    /// This stage's config as JSON: its defaults from `--describe`, the graph file's table and the
    /// `--set` overrides, merged deeply ([`config::merge`](crate::config::merge)).
    pub config: serde_json::Value,
    pub inputs: Vec<ResolvedInput>,
    /// For each output name: the (stage id, input name) pairs it feeds.
    pub consumers: BTreeMap<String, Vec<(String, String)>>,
    /// The host it runs on (a key of [`ResolvedGraph::hosts`]); `None`: the launcher's machine.
    pub host: Option<String>,
}

#[derive(Debug, Clone)]
pub struct ResolvedGraph {
    pub file: PathBuf,
    pub name: String,
    /// In an order where every stage comes after the stages it reads from.
    pub stages: Vec<ResolvedStage>,
    /// Host name -> its agent's Zenoh endpoint (`tcp/<address>:<port>`), as checked.
    pub hosts: BTreeMap<String, String>,
}

impl ResolvedGraph {
    /// The hosts that run at least one stage, with their endpoints.
    pub fn used_hosts(&self) -> BTreeMap<String, String> {
        self.hosts
            .iter()
            .filter(|(name, _)| self.stages.iter().any(|s| s.host.as_ref() == Some(*name)))
            .map(|(n, a)| (n.clone(), a.clone()))
            .collect()
    }
}

/// One `--set stage.key=value` override; `key` may be a dotted path into nested tables
/// (`--set refine.weights.contact=800`).
#[derive(Debug, Clone)]
pub struct Override {
    pub stage: String,
    /// The key as written, e.g. `weights.contact`.
    pub key: String,
    pub value: toml::Value,
}

impl Override {
    /// The key's path through nested tables: `["weights", "contact"]`.
    pub fn path(&self) -> Vec<String> {
        self.key.split('.').map(str::to_string).collect()
    }
}

impl std::str::FromStr for Override {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let expected = || {
            format!("`--set {s}`: expected `--set stage.key=value` (or `stage.table.key=value`)")
        };
        let (lhs, rhs) = s.split_once('=').ok_or_else(expected)?;
        let (stage, key) = lhs.split_once('.').ok_or_else(expected)?;
        if stage.is_empty() || key.split('.').any(str::is_empty) {
            return Err(expected());
        }
        // The value is TOML (`3`, `true`, `[1, 2]`, `"x"`); anything else is taken as a string.
        let value = toml::from_str::<toml::Table>(&format!("v = {rhs}"))
            .ok()
            .filter(|t| t.len() == 1)
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(rhs.to_string()));
        Ok(Self {
            stage: stage.into(),
            key: key.into(),
            value,
        })
    }
}
