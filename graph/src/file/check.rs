//! Checking a graph file ([`load_graph`]): parse it, then its stage ids and the `--set`
//! overrides' stages, each executable's `--describe`, each stage's inputs (queue settings,
//! sources, types, required inputs) and config, and the flow (no cycles). All problems are
//! reported at once, in line order.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use super::{
    GraphError, GraphErrors, GraphFile, InputEntry, Override, QueuePolicy, ResolvedGraph,
    ResolvedInput, ResolvedStage, StageEntry, DEFAULT_DEPTH, MAX_DEPTH,
};
use crate::config::{self, KeyProblem};
use crate::describe::{describe_executable, Describe};

/// Finds a stage's executable and asks it for its `--describe` (in a real run,
/// [`describe_executable`]).
type Describer<'a> = dyn FnMut(&str, &Path) -> Result<(PathBuf, Describe), String> + 'a;

/// Reads and checks a graph file: parses it, finds each executable, asks it for `--describe`, and
/// checks ids, inputs, types, queue settings, config keys and cycles.
pub fn load_graph(path: &Path, overrides: &[Override]) -> Result<ResolvedGraph, GraphErrors> {
    let bytes = std::fs::read(path).map_err(|e| {
        GraphErrors(vec![GraphError {
            file: path.into(),
            line: None,
            message: format!("cannot read the graph file: {e}"),
        }])
    })?;
    check_graph_bytes(path, &bytes, overrides, &mut describe_executable)
}

/// [`load_graph`] on the file's bytes: text that is not UTF-8 is refused with the line where it
/// stops being UTF-8.
pub fn check_graph_bytes(
    path: &Path,
    bytes: &[u8],
    overrides: &[Override],
    describe: &mut Describer<'_>,
) -> Result<ResolvedGraph, GraphErrors> {
    match std::str::from_utf8(bytes) {
        Ok(text) => check_graph_text(path, text, overrides, describe),
        Err(e) => {
            let valid = &bytes[..e.valid_up_to()];
            let line = 1 + valid.iter().filter(|&&b| b == b'\n').count();
            Err(GraphErrors(vec![GraphError {
                file: path.into(),
                line: Some(line),
                message: format!(
                    "the graph file is not UTF-8 text (byte {} is not); save it as UTF-8",
                    e.valid_up_to() + 1
                ),
            }]))
        }
    }
}

/// [`load_graph`] on text already read; `describe` finds an executable and returns its ports.
pub fn check_graph_text(
    path: &Path,
    text: &str,
    overrides: &[Override],
    describe: &mut Describer<'_>,
) -> Result<ResolvedGraph, GraphErrors> {
    let mut check = Checker {
        path,
        lines: Lines::new(text),
        errors: Vec::new(),
    };
    let raw = check.parse(text)?;
    if raw.stage.is_empty() {
        check.report(
            None,
            "the graph has no stages; add `[[stage]]` tables with `id` and `exec`".into(),
        );
    }
    let first_line = check.stage_ids(&raw);
    check.override_stages(overrides, &first_line);
    let known = Known {
        described: check.describe_stages(&raw, describe),
        first_line,
    };
    let hosts = check.hosts(&raw);
    let key_offsets = config_key_offsets(text);
    let mut stages = Vec::new();
    for (stage_index, s) in raw.stage.iter().enumerate() {
        let st = s.get_ref();
        let id = st.id.get_ref();
        let inputs = check.inputs(st, &known);
        check.required_inputs(st, &known);
        let config = check.config(st, stage_index, &known, overrides, &key_offsets);
        let host = check.stage_host(st, &hosts);
        if let Some((exec, d)) = known.described.get(id) {
            stages.push(ResolvedStage {
                id: id.clone(),
                exec: exec.clone(),
                describe: d.clone(),
                config,
                inputs,
                consumers: BTreeMap::new(),
                host,
            });
        }
    }
    let order = check.flow_order(&raw, &stages);
    check.finish()?;
    Ok(ResolvedGraph {
        file: path.into(),
        name: raw.name.unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "graph".into())
        }),
        stages: in_flow_order(&stages, order),
        hosts,
    })
}

/// The checks of one graph file: where it is, its lines, and the problems found so far.
struct Checker<'a> {
    path: &'a Path,
    lines: Lines,
    errors: Vec<GraphError>,
}

/// What the graph's stages are: the line of each id's first use, and each stage that described
/// itself (by id: its executable and `--describe`).
struct Known {
    first_line: HashMap<String, usize>,
    described: HashMap<String, (PathBuf, Describe)>,
}

impl Known {
    /// The `--describe` of stage `id`, when it gave one.
    fn describe(&self, id: &str) -> Option<&Describe> {
        self.described.get(id).map(|(_, d)| d)
    }
}

impl Checker<'_> {
    /// A problem at byte `offset` of the text (`None`: the graph as a whole).
    fn error(&self, offset: Option<usize>, message: String) -> GraphError {
        GraphError {
            file: self.path.into(),
            line: offset.map(|o| self.lines.line(o)),
            message,
        }
    }

    /// Notes a problem; checking goes on.
    fn report(&mut self, offset: Option<usize>, message: String) {
        let e = self.error(offset, message);
        self.errors.push(e);
    }

    /// The raw form; a graph that does not parse is refused at once, with what to write.
    fn parse(&self, text: &str) -> Result<GraphFile, GraphErrors> {
        toml::from_str(text).map_err(|e| {
            let mut message = e.message().to_string();
            if message.contains("unknown field") {
                message.push_str(
                    "; a graph file has `name`, `[hosts]` (name = { address = \"tcp/<address>:<port>\" }) and `[[stage]]` tables with `id`, `exec`, `config`, `inputs` and `host`",
                );
            }
            if message.contains("did not match any variant") {
                message = "an input is written `name = \"stage.output\"` or `name = { from = \"stage.output\", policy = \"all\" | \"latest\", depth = 4 }`".into();
            }
            GraphErrors(vec![self.error(e.span().map(|s| s.start), message)])
        })
    }

    /// ids: present, well-formed, unique. Returns the line of each id's first use.
    fn stage_ids(&mut self, raw: &GraphFile) -> HashMap<String, usize> {
        let mut first_line: HashMap<String, usize> = HashMap::new();
        for s in &raw.stage {
            let id = s.get_ref().id.get_ref();
            let at = s.get_ref().id.span().start;
            if id.is_empty()
                || !id
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                self.report(
                    Some(at),
                    format!("stage id `{id}` may only hold letters, digits, `_` and `-`; write e.g. `id = \"preprocess\"`"),
                );
            }
            if let Some(line) = first_line.get(id) {
                self.report(
                    Some(at),
                    format!("duplicate stage id `{id}` (first used on line {line}); give every stage its own id"),
                );
            } else {
                first_line.insert(id.clone(), self.lines.line(at));
            }
        }
        first_line
    }

    /// `[hosts]`: each name well-formed, each address a Zenoh TCP endpoint `tcp/<address>:<port>`.
    fn hosts(&mut self, raw: &GraphFile) -> BTreeMap<String, String> {
        let mut hosts = BTreeMap::new();
        for (name, entry) in &raw.hosts {
            let at = Some(entry.span().start);
            if !crate::remote::valid_host_name(name) {
                self.report(at, format!(
                    "host name `{name}` may only hold lower-case letters, digits, `_` and `-` (at most 32); write e.g. `gpu = {{ address = \"tcp/192.168.1.20:7447\" }}`"
                ));
                continue;
            }
            let address = entry.get_ref().address.get_ref();
            match crate::remote::parse_endpoint(address) {
                Ok(_) => {
                    hosts.insert(name.clone(), address.clone());
                }
                Err(why) => self.report(
                    Some(entry.get_ref().address.span().start),
                    format!("host `{name}`: {why}"),
                ),
            }
        }
        hosts
    }

    /// A stage's `host`: one of `[hosts]`.
    fn stage_host(&mut self, st: &StageEntry, hosts: &BTreeMap<String, String>) -> Option<String> {
        let host = st.host.as_ref()?;
        let name = host.get_ref();
        if hosts.contains_key(name) {
            return Some(name.clone());
        }
        let known = if hosts.is_empty() {
            "the file has no `[hosts]` table; add one, e.g. `[hosts]` then `gpu = { address = \"tcp/192.168.1.20:7447\" }`".to_string()
        } else {
            format!(
                "hosts are: {}",
                hosts.keys().cloned().collect::<Vec<_>>().join(", ")
            )
        };
        self.report(
            Some(host.span().start),
            format!("stage `{}`: no host `{name}`; {known}", st.id.get_ref()),
        );
        None
    }

    /// Every `--set` names a stage of the graph.
    fn override_stages(&mut self, overrides: &[Override], first_line: &HashMap<String, usize>) {
        for o in overrides {
            if !first_line.contains_key(&o.stage) {
                self.report(
                    None,
                    format!(
                        "`--set {}.{}`: no stage `{}`; stages are: {}",
                        o.stage,
                        o.key,
                        o.stage,
                        sorted_keys(first_line)
                    ),
                );
            }
        }
    }

    /// Executables and their ports: each stage's `--describe`, by id.
    fn describe_stages(
        &mut self,
        raw: &GraphFile,
        describe: &mut Describer<'_>,
    ) -> HashMap<String, (PathBuf, Describe)> {
        let mut described: HashMap<String, (PathBuf, Describe)> = HashMap::new();
        let graph_dir = self.path.parent().unwrap_or(Path::new("."));
        for s in &raw.stage {
            let st = s.get_ref();
            match describe(st.exec.get_ref(), graph_dir) {
                Ok(d) => {
                    described.insert(st.id.get_ref().clone(), d);
                }
                Err(why) => self.report(
                    Some(st.exec.span().start),
                    format!("stage `{}`: {why}", st.id.get_ref()),
                ),
            }
        }
        described
    }

    /// A stage's inputs, those that resolve.
    fn inputs(&mut self, st: &StageEntry, known: &Known) -> Vec<ResolvedInput> {
        let mut inputs = Vec::new();
        for (name, entry) in &st.inputs {
            if let Some(input) = self.input(st, name, entry, known) {
                inputs.push(input);
            }
        }
        inputs
    }

    /// One input: its queue settings, then `stage.output` form, the input's name, the stage and
    /// output it reads, and matching types.
    fn input(
        &mut self,
        st: &StageEntry,
        name: &str,
        entry: &toml::Spanned<InputEntry>,
        known: &Known,
    ) -> Option<ResolvedInput> {
        let id = st.id.get_ref();
        let desc = known.describe(id);
        let at = Some(entry.span().start);
        let (from, policy, depth) = match entry.get_ref() {
            InputEntry::Short(f) => (f.clone(), None, None),
            InputEntry::Long(t) => (t.from.clone(), t.policy.clone(), t.depth),
        };
        let (policy, depth) = self.queue(id, name, at, policy.as_deref(), depth);
        let Some((from_stage, from_output)) = from.split_once('.') else {
            self.report(at, format!(
                "stage `{id}`, input `{name}`: `{from}` is not of the form `stage.output`; write e.g. `{name} = \"source.frames\"`"
            ));
            return None;
        };
        if let Some(d) = desc {
            if !d.inputs.iter().any(|p| p.name == *name) {
                self.report(
                    at,
                    format!(
                        "stage `{id}` ({}) has no input `{name}`; its inputs are: {}",
                        st.exec.get_ref(),
                        port_list(&d.inputs)
                    ),
                );
                return None;
            }
        }
        let Some((_, from_desc)) = known.described.get(from_stage) else {
            if !known.first_line.contains_key(from_stage) {
                self.report(
                    at,
                    format!(
                        "stage `{id}`, input `{name}`: no stage `{from_stage}`; stages are: {}",
                        sorted_keys(&known.first_line)
                    ),
                );
            }
            return None;
        };
        let Some(out) = from_desc.outputs.iter().find(|p| p.name == from_output) else {
            self.report(at, format!(
                "stage `{id}`, input `{name}`: stage `{from_stage}` has no output `{from_output}`; its outputs are: {}",
                port_list(&from_desc.outputs)
            ));
            return None;
        };
        if let Some(inp) = desc.and_then(|d| d.inputs.iter().find(|p| p.name == *name)) {
            if inp.schema != out.schema {
                self.report(at, format!(
                    "stage `{id}`, input `{name}` takes {} messages but `{from_stage}.{from_output}` sends {}; connect an output of type {}{}",
                    troupe_schemas::schema_title(&inp.schema),
                    troupe_schemas::schema_title(&out.schema),
                    troupe_schemas::schema_title(&inp.schema),
                    suggest_outputs(&known.described, &inp.schema, id),
                ));
                return None;
            }
        }
        Some(ResolvedInput {
            name: name.to_string(),
            from_stage: from_stage.into(),
            from_output: from_output.into(),
            schema: out.schema.clone(),
            policy,
            depth,
        })
    }

    /// An input's queue policy (`all` | `latest`, default `all`) and depth (1..=[`MAX_DEPTH`],
    /// default [`DEFAULT_DEPTH`]); a wrong one is reported and its default used.
    fn queue(
        &mut self,
        id: &str,
        name: &str,
        at: Option<usize>,
        policy: Option<&str>,
        depth: Option<i64>,
    ) -> (QueuePolicy, usize) {
        let policy = match policy {
            None | Some("all") => QueuePolicy::All,
            Some("latest") => QueuePolicy::Latest,
            Some(other) => {
                self.report(at, format!(
                    "stage `{id}`, input `{name}`: unknown queue policy `{other}`; write `policy = \"all\"` (lose nothing, offline) or `policy = \"latest\"` (keep the newest, live video)"
                ));
                QueuePolicy::All
            }
        };
        let depth = match depth {
            None => DEFAULT_DEPTH,
            Some(d) if (1..=MAX_DEPTH as i64).contains(&d) => d as usize,
            Some(d) => {
                self.report(at, format!(
                    "stage `{id}`, input `{name}`: queue depth {d} is out of range; write a depth from 1 to {MAX_DEPTH}"
                ));
                DEFAULT_DEPTH
            }
        };
        (policy, depth)
    }

    /// Every required input of the stage is connected.
    fn required_inputs(&mut self, st: &StageEntry, known: &Known) {
        let id = st.id.get_ref();
        let Some(d) = known.describe(id) else {
            return;
        };
        for p in d.inputs.iter().filter(|p| p.required) {
            if !st.inputs.contains_key(&p.name) {
                self.report(
                    Some(st.id.span().start),
                    format!(
                    "stage `{id}` needs input `{}` ({}); add `inputs.{} = \"<stage>.<output>\"`{}",
                    p.name,
                    troupe_schemas::schema_title(&p.schema),
                    p.name,
                    suggest_outputs(&known.described, &p.schema, id),
                ),
                );
            }
        }
    }

    /// The stage's config: its defaults, the graph's table and the overrides, merged deeply;
    /// every key, at every depth, known to the stage (reported at its own line, or as its
    /// `--set`).
    fn config(
        &mut self,
        st: &StageEntry,
        stage_index: usize,
        known: &Known,
        overrides: &[Override],
        key_offsets: &HashMap<(usize, String), usize>,
    ) -> serde_json::Value {
        let id = st.id.get_ref();
        let mut given = st
            .config
            .as_ref()
            .and_then(|c| serde_json::to_value(c.get_ref()).ok())
            .and_then(|v| v.as_object().cloned())
            .unwrap_or_default();
        let config_at = st
            .config
            .as_ref()
            .map(|c| c.span().start)
            .unwrap_or(st.id.span().start);
        let stage_overrides: Vec<&Override> = overrides.iter().filter(|o| o.stage == *id).collect();
        let mut set = serde_json::Map::new();
        for o in &stage_overrides {
            let value = serde_json::to_value(&o.value).unwrap_or(serde_json::Value::Null);
            config::set(&mut set, &o.path(), value);
        }
        // relative file paths: the graph file's against its folder, `--set` ones against the
        // current folder, the stage's defaults against the Troupe home
        let desc = known.describe(id);
        let mut defaults = desc.map(|d| d.config.clone());
        if let Some(d) = desc {
            let cwd = std::env::current_dir().unwrap_or_default();
            let graph_dir = cwd.join(self.path.parent().unwrap_or(Path::new("")));
            config::resolve_paths(&mut given, &d.paths, &graph_dir);
            config::resolve_paths(&mut set, &d.paths, &cwd);
            if let Some(serde_json::Value::Object(defaults)) = defaults.as_mut() {
                match troupe_schemas::home::home() {
                    Ok(home) => config::resolve_paths(defaults, &d.paths, home),
                    Err(e) if !d.paths.is_empty() => self.report(
                        Some(st.id.span().start),
                        format!(
                            "stage `{id}`: its default file paths have nowhere to resolve: {e}"
                        ),
                    ),
                    Err(_) => {}
                }
            }
        }
        for (key, value) in set {
            config::set(&mut given, std::slice::from_ref(&key), value);
        }
        let mut config = serde_json::Value::Object(given.clone());
        if let (Some(d), Some(defaults)) = (desc, defaults) {
            // keys are checked against the stage's own defaults (paths as it describes them)
            if let Some(known_keys) = d.config.as_object() {
                for problem in config::key_problems(&given, known_keys) {
                    let path = problem.path();
                    let from_set = stage_overrides
                        .iter()
                        .find(|o| o.path().starts_with(path) || path.starts_with(&o.path()));
                    let at = match from_set {
                        Some(_) => None,
                        None => Some(
                            key_offsets
                                .get(&(stage_index, path.join(".")))
                                .copied()
                                .unwrap_or(config_at),
                        ),
                    };
                    let prefix = from_set
                        .map(|o| format!("`--set {}.{}`: ", o.stage, o.key))
                        .unwrap_or_default();
                    self.report(at, format!("{prefix}{}", key_problem_message(id, &problem)));
                }
            }
            config = config::merged(&defaults, &config);
        }
        config
    }

    /// Cycles (on the edges that resolved): the order in which the stages flow, or, on a cycle,
    /// the order written (the cycle reported).
    fn flow_order(&mut self, raw: &GraphFile, stages: &[ResolvedStage]) -> Vec<usize> {
        match topological_order(stages) {
            Ok(order) => order,
            Err(cycle) => {
                let at = raw
                    .stage
                    .iter()
                    .find(|s| s.get_ref().id.get_ref() == &cycle[0])
                    .map(|s| s.get_ref().id.span().start);
                self.report(at, format!(
                    "the stages form a cycle: {} -> {}; a graph must flow one way: remove one of these inputs",
                    cycle.join(" -> "),
                    cycle[0]
                ));
                (0..stages.len()).collect()
            }
        }
    }

    /// All problems found, in line order, or none.
    fn finish(mut self) -> Result<(), GraphErrors> {
        if !self.errors.is_empty() {
            self.errors.sort_by_key(|e| e.line);
            return Err(GraphErrors(self.errors));
        }
        Ok(())
    }
}

/// The stages in flow order (`order`), each output with the (stage, input) pairs it feeds.
fn in_flow_order(stages: &[ResolvedStage], order: Vec<usize>) -> Vec<ResolvedStage> {
    let mut stages: Vec<ResolvedStage> = order.into_iter().map(|i| stages[i].clone()).collect();
    let edges: Vec<(String, String, String, String)> = stages
        .iter()
        .flat_map(|s| {
            s.inputs.iter().map(|i| {
                (
                    i.from_stage.clone(),
                    i.from_output.clone(),
                    s.id.clone(),
                    i.name.clone(),
                )
            })
        })
        .collect();
    for s in &mut stages {
        for p in &s.describe.outputs {
            s.consumers.insert(p.name.clone(), Vec::new());
        }
        for (fs, fo, ts, ti) in &edges {
            if *fs == s.id {
                s.consumers
                    .entry(fo.clone())
                    .or_default()
                    .push((ts.clone(), ti.clone()));
            }
        }
    }
    stages
}

/// Turns byte offsets into 1-based line numbers.
struct Lines(Vec<usize>);

impl Lines {
    fn new(text: &str) -> Self {
        Self(
            std::iter::once(0)
                .chain(text.match_indices('\n').map(|(i, _)| i + 1))
                .collect(),
        )
    }
    fn line(&self, offset: usize) -> usize {
        match self.0.binary_search(&offset) {
            Ok(i) => i + 1,
            Err(i) => i,
        }
    }
}

/// Says what is wrong with a config key and what the stage has instead.
fn key_problem_message(id: &str, problem: &KeyProblem) -> String {
    let list = |keys: &[String]| {
        if keys.is_empty() {
            "(none)".to_string()
        } else {
            keys.join(", ")
        }
    };
    match problem {
        KeyProblem::Unknown { path, known } if path.len() == 1 => format!(
            "stage `{id}` has no config key `{}`; its keys are: {}",
            path[0],
            list(known)
        ),
        KeyProblem::Unknown { path, known } => format!(
            "stage `{id}` has no config key `{}`; the keys of `{}` are: {}",
            path.join("."),
            path[..path.len() - 1].join("."),
            list(known)
        ),
        KeyProblem::NotATable { path, known } => format!(
            "stage `{id}`: config key `{}` is a table; write `{} = {{ key = value }}` with keys from: {}",
            path.join("."),
            path.last().map(String::as_str).unwrap_or_default(),
            list(known)
        ),
        KeyProblem::NotAValue { path } => format!(
            "stage `{id}`: config key `{}` is a single value, not a table; write `{} = <value>`",
            path.join("."),
            path.last().map(String::as_str).unwrap_or_default(),
        ),
    }
}

/// Where each config key is written: (index of the `[[stage]]`, dotted key path) -> byte offset of
/// the key. Read from a second, span-keeping parse of the same text.
fn config_key_offsets(text: &str) -> HashMap<(usize, String), usize> {
    use toml::de::{DeTable, DeValue};
    fn walk(
        table: &DeTable<'_>,
        stage: usize,
        prefix: &str,
        out: &mut HashMap<(usize, String), usize>,
    ) {
        for (key, value) in table {
            let path = if prefix.is_empty() {
                key.get_ref().to_string()
            } else {
                format!("{prefix}.{}", key.get_ref())
            };
            if let DeValue::Table(inner) = value.get_ref() {
                walk(inner, stage, &path, out);
            }
            out.insert((stage, path), key.span().start);
        }
    }
    let mut out = HashMap::new();
    let Ok(root) = DeTable::parse(text) else {
        return out;
    };
    let stages = root
        .get_ref()
        .iter()
        .find(|(k, _)| k.get_ref() == "stage")
        .map(|(_, v)| v.get_ref());
    if let Some(DeValue::Array(stages)) = stages {
        for (i, stage) in stages.iter().enumerate() {
            let DeValue::Table(stage) = stage.get_ref() else {
                continue;
            };
            let config = stage.iter().find(|(k, _)| k.get_ref() == "config");
            if let Some((_, config)) = config {
                if let DeValue::Table(config) = config.get_ref() {
                    walk(config, i, "", &mut out);
                }
            }
        }
    }
    out
}

fn sorted_keys(m: &HashMap<String, usize>) -> String {
    let mut k: Vec<_> = m.keys().cloned().collect();
    k.sort();
    k.join(", ")
}

fn port_list(ports: &[crate::describe::PortDescribe]) -> String {
    if ports.is_empty() {
        return "(none)".into();
    }
    ports
        .iter()
        .map(|p| format!("{} ({})", p.name, troupe_schemas::schema_title(&p.schema)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The outputs of other stages than `stage` that send `schema` (its own would make a cycle).
fn suggest_outputs(
    described: &HashMap<String, (PathBuf, Describe)>,
    schema: &str,
    stage: &str,
) -> String {
    let mut fits: Vec<String> = described
        .iter()
        .filter(|(id, _)| id.as_str() != stage)
        .flat_map(|(id, (_, d))| {
            d.outputs
                .iter()
                .filter(|o| o.schema == schema)
                .map(move |o| format!("`{id}.{}`", o.name))
        })
        .collect();
    fits.sort();
    if fits.is_empty() {
        String::new()
    } else {
        format!(" such as {}", fits.join(", "))
    }
}

/// Kahn's algorithm; on a cycle returns the stage ids along one cycle.
fn topological_order(stages: &[ResolvedStage]) -> Result<Vec<usize>, Vec<String>> {
    let index: HashMap<&str, usize> = stages
        .iter()
        .enumerate()
        .map(|(i, s)| (s.id.as_str(), i))
        .collect();
    let preds: Vec<Vec<usize>> = stages
        .iter()
        .map(|s| {
            s.inputs
                .iter()
                .filter_map(|i| index.get(i.from_stage.as_str()).copied())
                .collect()
        })
        .collect();
    let mut indegree: Vec<usize> = preds.iter().map(|p| p.len()).collect();
    let mut order = Vec::new();
    let mut ready: Vec<usize> = (0..stages.len()).filter(|&i| indegree[i] == 0).collect();
    ready.reverse();
    while let Some(i) = ready.pop() {
        order.push(i);
        for (j, p) in preds.iter().enumerate() {
            for &q in p {
                if q == i {
                    indegree[j] -= 1;
                    if indegree[j] == 0 {
                        ready.insert(0, j);
                    }
                }
            }
        }
    }
    if order.len() == stages.len() {
        return Ok(order);
    }
    // walk predecessors from a stage left over until one repeats
    let mut at = (0..stages.len()).find(|&i| indegree[i] > 0).unwrap_or(0);
    let mut seen = vec![at];
    while let Some(&p) = preds[at].iter().find(|&&p| indegree[p] > 0) {
        if let Some(pos) = seen.iter().position(|&s| s == p) {
            // seen walks against the flow; turn it round and start at the stage written first
            let mut cycle: Vec<usize> = seen[pos..].to_vec();
            cycle.reverse();
            let first = (0..cycle.len()).min_by_key(|&k| cycle[k]).unwrap_or(0);
            cycle.rotate_left(first);
            return Err(cycle.into_iter().map(|i| stages[i].id.clone()).collect());
        }
        seen.push(p);
        at = p;
    }
    Err(vec![stages[at].id.clone()])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::describe::PortDescribe;
    use serde_json::json;

    /// A stage with refine's nested config (two tables and plain values), described without running
    /// a binary.
    fn describe_nested(_exec: &str, _dir: &Path) -> Result<(PathBuf, Describe), String> {
        Ok((
            PathBuf::from("troupe-nested"),
            Describe {
                stage: "nested".into(),
                about: "test".into(),
                inputs: vec![],
                outputs: vec![PortDescribe {
                    name: "frames".into(),
                    schema: "FRAM".into(),
                    required: false,
                }],
                config: json!({
                    "joint": { "iterations": 60, "tolerance": 0.01, "max_damping": 1000.0 },
                    "weights": { "contact": 500.0, "prior": 0.001 },
                    "prior": "models/prior/pose_gmm.safetensors",
                    "paths": [],
                }),
                paths: vec!["prior".into(), "paths".into()],
            },
        ))
    }

    fn check(text: &str, sets: &[&str]) -> Result<ResolvedGraph, GraphErrors> {
        let overrides: Vec<Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
        check_graph_text(Path::new("g.toml"), text, &overrides, &mut describe_nested)
    }

    #[test]
    fn a_partial_nested_table_keeps_the_stages_other_nested_defaults() {
        let g = check(
            "[[stage]]\nid = \"r\"\nexec = \"x\"\nconfig = { joint = { iterations = 30 } }\n",
            &["r.weights.contact=800"],
        )
        .unwrap();
        let config = &g.stages[0].config;
        assert_eq!(
            config["joint"],
            json!({ "iterations": 30, "tolerance": 0.01, "max_damping": 1000.0 })
        );
        assert_eq!(config["weights"], json!({ "contact": 800, "prior": 0.001 }));
        let home = troupe_schemas::home::home().unwrap();
        let prior = home.join("models/prior/pose_gmm.safetensors");
        assert_eq!(config["prior"], json!(prior.to_str().unwrap()));
    }

    #[test]
    fn relative_paths_resolve_against_the_graph_file_the_current_folder_or_the_home() {
        let text = "[[stage]]\nid = \"r\"\nexec = \"x\"\nconfig = { paths = [\"a.png\", \"/abs/b.png\"] }\n";
        let overrides: Vec<Override> = vec!["r.prior=\"mine.safetensors\"".parse().unwrap()];
        let graphs = Path::new("/srv/graphs/g.toml");
        let g = check_graph_text(graphs, text, &overrides, &mut describe_nested).unwrap();
        let config = &g.stages[0].config;
        // written in the graph file: beside it; absolute: as it is
        assert_eq!(config["paths"], json!(["/srv/graphs/a.png", "/abs/b.png"]));
        // given with --set: in the current folder
        let cwd = std::env::current_dir().unwrap();
        let mine = cwd.join("mine.safetensors");
        assert_eq!(config["prior"], json!(mine.to_str().unwrap()));
        // a stage's default: in the home (the previous test); a value that is no path stays
        assert_eq!(config["weights"]["contact"], json!(500.0));
    }

    #[test]
    fn set_reaches_into_a_table_written_as_a_section() {
        let text = "[[stage]]\nid = \"r\"\nexec = \"x\"\n[stage.config.joint]\niterations = 30\n";
        let g = check(text, &["r.joint.tolerance=0.5"]).unwrap();
        assert_eq!(
            g.stages[0].config["joint"],
            json!({ "iterations": 30, "tolerance": 0.5, "max_damping": 1000.0 })
        );
    }

    #[test]
    fn a_misspelt_nested_key_is_refused_on_its_own_line() {
        let text = "[[stage]]\nid = \"r\"\nexec = \"x\"\n\n[stage.config]\nprior = \"p\"\n[stage.config.joint]\niterations = 30\ntolerence = 0.1\n";
        let errors = check(text, &[]).unwrap_err().0;
        assert_eq!(errors.len(), 1, "{errors:?}");
        assert_eq!(errors[0].line, Some(9));
        assert_eq!(
            errors[0].message,
            "stage `r` has no config key `joint.tolerence`; the keys of `joint` are: iterations, max_damping, tolerance"
        );

        let inline = "[[stage]]\nid = \"r\"\nexec = \"x\"\nconfig = { prior = \"p\",\n  weights = { contcat = 800 } }\n";
        let errors = check(inline, &[]).unwrap_err().0;
        assert_eq!(errors[0].line, Some(5), "{errors:?}");
        assert!(
            errors[0].message.contains("`weights.contcat`"),
            "{errors:?}"
        );
    }

    #[test]
    fn a_misspelt_nested_key_from_set_names_the_set() {
        let errors = check(
            "[[stage]]\nid = \"r\"\nexec = \"x\"\n",
            &["r.weights.contcat=800"],
        )
        .unwrap_err()
        .0;
        assert_eq!(errors[0].line, None);
        assert_eq!(
            errors[0].message,
            "`--set r.weights.contcat`: stage `r` has no config key `weights.contcat`; the keys of `weights` are: contact, prior"
        );
    }

    #[test]
    fn a_value_for_a_table_and_a_table_for_a_value_are_refused() {
        let text =
            "[[stage]]\nid = \"r\"\nexec = \"x\"\nconfig = { weights = 3, prior = { a = 1 } }\n";
        let errors = check(text, &[]).unwrap_err().0;
        let messages: Vec<&str> = errors.iter().map(|e| e.message.as_str()).collect();
        assert_eq!(
            messages,
            vec![
                "stage `r`: config key `prior` is a single value, not a table; write `prior = <value>`",
                "stage `r`: config key `weights` is a table; write `weights = { key = value }` with keys from: contact, prior",
            ]
        );
    }

    #[test]
    fn set_keys_must_name_a_stage_and_a_key() {
        for bad in ["r=3", ".a=3", "r.=3", "r.a..b=3", "r.a"] {
            assert!(bad.parse::<Override>().is_err(), "{bad}");
        }
        let o: Override = "r.weights.contact=800".parse().unwrap();
        assert_eq!(o.path(), vec!["weights", "contact"]);
        assert_eq!(o.value, toml::Value::Integer(800));
    }
}
