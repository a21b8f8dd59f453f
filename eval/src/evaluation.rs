//! Whole runs ([`evaluate`]: the graph over the data set, then the scores and their files), and
//! what the `troupe eval` and `troupe perturb` binaries share.

use std::path::{Path, PathBuf};

use troupe_body::BodyModel;

use crate::report::REPORT_FORMAT;
use crate::{
    evaluate_export, export_dir, read_export, run_graph, summarise, write_outputs, Dataset,
    EvalError, EvalOptions, ExportResults, GraphPlan, GraphResults, Report,
};

/// What [`evaluate`] runs.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The graphs, each run once over the data set and scored side by side (at least one).
    pub graphs: Vec<PathBuf>,
    pub dataset: PathBuf,
    /// Output folder: `eval.json`, `eval.csv`, the comparison picture and each graph's run
    /// ([`run_dir`]).
    pub out: PathBuf,
    pub options: EvalOptions,
    pub workers: usize,
    /// `troupe run`'s `--rerun` (`off` or `save`).
    pub rerun: String,
    /// More `--set stage.key=value` overrides of the graph.
    pub sets: Vec<String>,
    /// The 12k body model (face regions, topology check).
    pub model: PathBuf,
}

impl Evaluation {
    /// `graph` over `dataset` into `out`, with the default options: every core, no recording, the
    /// 12k body model of the Troupe home (`troupe_schemas::home`, so that it is found from any
    /// folder).
    pub fn new(graph: PathBuf, dataset: PathBuf, out: PathBuf) -> Self {
        Self {
            graphs: vec![graph],
            dataset,
            out,
            options: EvalOptions::default(),
            workers: std::thread::available_parallelism().map_or(1, |n| n.get()),
            rerun: "off".into(),
            sets: Vec::new(),
            model: troupe_schemas::home::resolve("models/body/anny_notoes.safetensors"),
        }
    }
}

/// How each graph is named in the tables and files: its file stem, `-2`, `-3`, ... added to a
/// stem met before (the same graph file twice, or two folders' `image.toml`).
pub fn graph_labels(graphs: &[PathBuf]) -> Vec<String> {
    let mut labels: Vec<String> = Vec::with_capacity(graphs.len());
    for g in graphs {
        let stem = g
            .file_stem()
            .map_or_else(|| "graph".into(), |s| s.to_string_lossy().into_owned());
        let mut label = stem.clone();
        let mut n = 1;
        while labels.contains(&label) {
            n += 1;
            label = format!("{stem}-{n}");
        }
        labels.push(label);
    }
    labels
}

/// Where the run of the graph labelled `label` keeps its files: `OUT/run` when one graph is
/// evaluated, `OUT/runs/LABEL` for each of several.
pub fn run_dir(out: &Path, label: &str, graphs: usize) -> PathBuf {
    if graphs == 1 {
        out.join("run")
    } else {
        out.join("runs").join(label)
    }
}

/// The graph runs of a data set: one over every still scene (into `run_dir`) and one per video
/// sequence, its frames in order as one stream (into `run_dir/sequences/NAME`); a data set
/// without sequences is one run, as before.
fn run_parts(dataset: &Dataset, run_dir: &Path) -> Result<Vec<(Dataset, PathBuf)>, EvalError> {
    if dataset.sequences.is_empty() {
        return Ok(vec![(dataset.clone(), run_dir.to_path_buf())]);
    }
    let seq_root = run_dir.join("sequences");
    if seq_root.exists() {
        std::fs::remove_dir_all(&seq_root).map_err(|x| EvalError::File {
            path: seq_root.clone(),
            why: format!("cannot clear the previous run's sequences: {x}"),
        })?;
    }
    let in_sequence = |i: usize| dataset.sequences.iter().any(|s| s.items.contains(&i));
    let part = |items: Vec<crate::Item>| Dataset {
        dir: dataset.dir.clone(),
        items,
        has_truth: dataset.has_truth,
        sequences: Vec::new(),
    };
    let mut parts = Vec::new();
    let still: Vec<crate::Item> = (0..dataset.items.len())
        .filter(|&i| !in_sequence(i))
        .map(|i| dataset.items[i].clone())
        .collect();
    if !still.is_empty() {
        parts.push((part(still), run_dir.to_path_buf()));
    }
    for s in &dataset.sequences {
        parts.push((
            part(dataset.items[s.items.clone()].to_vec()),
            seq_root.join(&s.name),
        ));
    }
    Ok(parts)
}

/// Runs every graph over the data set (one after the other, each checked before any runs),
/// scores every export stage and writes `eval.json`, `eval.csv` and, with ground truth, the
/// comparison picture; returns the report and the seconds spent running and scoring.
pub fn evaluate(e: &Evaluation, model: &BodyModel) -> Result<(Report, f64, f64), EvalError> {
    if e.graphs.is_empty() {
        return Err(EvalError::Usage(
            "no graph to evaluate (--graph FILE)".into(),
        ));
    }
    let dataset = Dataset::open(&e.dataset)?;
    let plans = e
        .graphs
        .iter()
        .map(|g| GraphPlan::new(g))
        .collect::<Result<Vec<_>, _>>()?;
    let labels = graph_labels(&e.graphs);
    let (mut run_s, mut score_s) = (0.0, 0.0);
    let mut graphs = Vec::with_capacity(plans.len());
    for (plan, label) in plans.iter().zip(&labels) {
        let run_dir = run_dir(&e.out, label, plans.len());
        if run_dir.join("exports").exists() {
            std::fs::remove_dir_all(run_dir.join("exports")).map_err(|x| EvalError::File {
                path: run_dir.join("exports"),
                why: format!("cannot clear the previous run's exports: {x}"),
            })?;
        }
        eprintln!(
            "troupe eval: {} {} of {} through {} (exports: {})",
            dataset.items.len(),
            if dataset.has_truth {
                "scenes"
            } else {
                "images"
            },
            e.dataset.display(),
            plan.file.display(),
            plan.exports.join(", ")
        );
        let t0 = std::time::Instant::now();
        let parts = run_parts(&dataset, &run_dir)?;
        for (part, dir) in &parts {
            run_graph(plan, part, dir, &e.model, &e.sets, &e.rerun)?;
        }
        run_s += t0.elapsed().as_secs_f64();
        let t1 = std::time::Instant::now();
        let mut exports = Vec::new();
        for id in &plan.exports {
            let mut frames = std::collections::BTreeMap::new();
            for (_, dir) in &parts {
                frames.append(&mut read_export(&export_dir(dir, id))?);
            }
            let scenes = evaluate_export(&dataset, &frames, model, &e.options, e.workers)?;
            exports.push(ExportResults {
                export: id.clone(),
                summaries: summarise(&scenes),
                sequences: crate::sequence::score_sequences(&dataset, &scenes)?,
                scenes,
            });
        }
        score_s += t1.elapsed().as_secs_f64();
        graphs.push(GraphResults {
            label: label.clone(),
            graph: plan.file.to_string_lossy().into_owned(),
            run: run_dir.to_string_lossy().into_owned(),
            exports,
        });
    }
    let report = Report {
        format: REPORT_FORMAT,
        dataset: e.dataset.to_string_lossy().into_owned(),
        samples: e.options.samples,
        truth: if e.options.clothed_truth {
            "clothed"
        } else {
            "by_kind"
        },
        has_truth: dataset.has_truth,
        graphs,
    };
    write_outputs(&e.out, &report)?;
    Ok((report, run_s, score_s))
}

/// Loads the body model named by an [`Evaluation`].
pub fn load_model(path: &Path) -> Result<BodyModel, EvalError> {
    BodyModel::load(path).map_err(|x| EvalError::File {
        path: path.to_path_buf(),
        why: format!(
            "cannot load the body model: {x} (set TROUPE_HOME to the folder holding models/, or pass --model)"
        ),
    })
}

/// The exit status of an eval command: 0 done, 2 bad command line, 130 stopped by SIGINT or
/// SIGTERM (as `troupe run`), 1 any other error (printed once, prefixed with the command's name).
pub fn exit_code(command: &str, result: Result<(), EvalError>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{command}: {e}");
            match e {
                EvalError::Usage(_) => std::process::ExitCode::from(2),
                EvalError::Stopped(_) => std::process::ExitCode::from(130),
                _ => std::process::ExitCode::FAILURE,
            }
        }
    }
}

/// Writes to standard output, ignoring a closed pipe (`troupe eval ... | head`).
pub fn say(text: &str) {
    use std::io::Write;
    let _ = std::io::stdout().write_all(text.as_bytes());
}
