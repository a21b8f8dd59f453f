//! `troupe-eval` (`troupe eval`): runs a graph over a data set and prints the paper's tables.

use std::path::PathBuf;
use std::process::ExitCode;

use troupe_eval::{evaluate, exit_code, load_model, say, tables, EvalError, Evaluation};

const USAGE: &str = "usage: troupe eval --graph FILE [--graph FILE ...] --dataset DIR [--out DIR (out/eval)] [--samples N (10000)]
       [--truth by-kind|clothed (by-kind)]
       [--seed S (0)] [--workers N (all cores)] [--rerun off|save (off)] [--set stage.key=value ...]
       [--model models/body/anny_notoes.safetensors]
Runs each graph once over every scene of DIR (`troupe synth` folders; or plain images: then only
people found and penetration are reported), scores every export stage against the ground truth and
prints one table per graph and export stage with a row per category, then, for more than one, the
main figures side by side; writes eval.json, eval.csv and (with ground truth) compare.svg and
compare.png into --out (docs/eval.md). `--set` applies to every graph. Paths are relative to the current folder; the model and the graph file's own
paths resolve as for `troupe run` (docs/architecture.md, \"Files and paths\").";

fn parse() -> Result<Option<Evaluation>, EvalError> {
    let mut it = std::env::args().skip(1);
    let (mut graphs, mut dataset) = (Vec::new(), None);
    let mut e = Evaluation::new(PathBuf::new(), PathBuf::new(), PathBuf::from("out/eval"));
    let usage = |m: String| EvalError::Usage(format!("{m}\n{USAGE}"));
    while let Some(arg) = it.next() {
        let mut value = || {
            it.next()
                .ok_or_else(|| usage(format!("{arg} needs a value")))
        };
        let number = |s: String, name: &str| -> Result<u64, EvalError> {
            s.parse()
                .map_err(|_| usage(format!("{name}: {s:?} is not a number")))
        };
        match arg.as_str() {
            "--graph" => graphs.push(PathBuf::from(value()?)),
            "--dataset" => dataset = Some(PathBuf::from(value()?)),
            "--out" => e.out = PathBuf::from(value()?),
            "--samples" => e.options.samples = number(value()?, "--samples")?.max(1) as usize,
            "--seed" => e.options.seed = number(value()?, "--seed")?,
            "--truth" => {
                e.options.clothed_truth = match value()?.as_str() {
                    "clothed" => true,
                    "by-kind" => false,
                    other => {
                        return Err(usage(format!(
                            "--truth {other:?}: give `clothed` (every export against the clothed truth) or `by-kind` (bodies against the body truth, clothed meshes against the clothed truth)"
                        )))
                    }
                }
            }
            "--workers" => e.workers = number(value()?, "--workers")?.clamp(1, 64) as usize,
            "--rerun" => e.rerun = value()?,
            "--set" => e.sets.push(value()?),
            "--model" => e.model = PathBuf::from(value()?),
            "-h" | "--help" => {
                say(&(USAGE.to_string() + "\n"));
                return Ok(None);
            }
            _ => return Err(usage(format!("unknown argument {arg:?}"))),
        }
    }
    if graphs.is_empty() {
        return Err(usage("--graph is required".into()));
    }
    e.graphs = graphs;
    e.dataset = dataset.ok_or_else(|| usage("--dataset is required".into()))?;
    Ok(Some(e))
}

fn run() -> Result<(), EvalError> {
    let Some(e) = parse()? else {
        return Ok(());
    };
    let model = load_model(&e.model)?;
    let (report, run_s, score_s) = evaluate(&e, &model)?;
    say(&tables(&report));
    let picture = if report.has_truth {
        format!(", {}", e.out.join("compare.png").display())
    } else {
        String::new()
    };
    let logs: Vec<String> = report
        .graphs
        .iter()
        .map(|g| format!("{}/run.log", g.run))
        .collect();
    say(&(format!(
        "graph run {run_s:.1} s, scoring {score_s:.1} s; wrote {}, {}{picture} (run log: {})",
        e.out.join("eval.json").display(),
        e.out.join("eval.csv").display(),
        logs.join(", ")
    ) + "\n"));
    Ok(())
}

fn main() -> ExitCode {
    // a stop request stops the graph run cleanly and ends with an error, nothing half-written
    troupe_graph::signal::catch_stop_signals();
    exit_code("troupe eval", run())
}
