//! `troupe-eval` (`troupe eval`): runs a graph over a data set and prints the paper's tables.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use troupe_body::BodyModel;
use troupe_eval::{
    evaluate_export, export_dir, read_export, run_graph, summarise, tables, write_outputs, Dataset,
    EvalError, EvalOptions, ExportResults, GraphPlan, Report,
};

const USAGE: &str = "usage: troupe eval --graph FILE --dataset DIR [--out DIR (out/eval)] [--samples N (10000)]
       [--seed S (0)] [--workers N (all cores)] [--rerun off|save (off)] [--set stage.key=value ...]
       [--model models/body/anny_notoes.safetensors]
Runs the graph once over every scene of DIR (`troupe synth` folders; or plain images: then only people
found and penetration are reported), scores every export stage against the ground truth and prints
one table per export stage with a row per category; writes eval.json and eval.csv into --out
(docs/eval.md). Run it from the repository root.";

struct Args {
    graph: PathBuf,
    dataset: PathBuf,
    out: PathBuf,
    options: EvalOptions,
    workers: usize,
    rerun: String,
    sets: Vec<String>,
    model: PathBuf,
}

fn parse() -> Result<Option<Args>, EvalError> {
    let mut it = std::env::args().skip(1);
    let (mut graph, mut dataset) = (None, None);
    let mut a = Args {
        graph: PathBuf::new(),
        dataset: PathBuf::new(),
        out: PathBuf::from("out/eval"),
        options: EvalOptions::default(),
        workers: std::thread::available_parallelism().map_or(1, |n| n.get()),
        rerun: "off".into(),
        sets: Vec::new(),
        model: PathBuf::from("models/body/anny_notoes.safetensors"),
    };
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
            "--graph" => graph = Some(PathBuf::from(value()?)),
            "--dataset" => dataset = Some(PathBuf::from(value()?)),
            "--out" => a.out = PathBuf::from(value()?),
            "--samples" => a.options.samples = number(value()?, "--samples")?.max(1) as usize,
            "--seed" => a.options.seed = number(value()?, "--seed")?,
            "--workers" => a.workers = number(value()?, "--workers")?.clamp(1, 64) as usize,
            "--rerun" => a.rerun = value()?,
            "--set" => a.sets.push(value()?),
            "--model" => a.model = PathBuf::from(value()?),
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(None);
            }
            _ => return Err(usage(format!("unknown argument {arg:?}"))),
        }
    }
    a.graph = graph.ok_or_else(|| usage("--graph is required".into()))?;
    a.dataset = dataset.ok_or_else(|| usage("--dataset is required".into()))?;
    Ok(Some(a))
}

fn run() -> Result<(), EvalError> {
    let Some(args) = parse()? else {
        return Ok(());
    };
    let dataset = Dataset::open(&args.dataset)?;
    let plan = GraphPlan::new(&args.graph)?;
    let model = BodyModel::load(&args.model).map_err(|e| EvalError::File {
        path: args.model.clone(),
        why: format!(
            "cannot load the body model: {e} (run from the repository root or pass --model)"
        ),
    })?;
    let run_dir = args.out.join("run");
    if run_dir.join("exports").exists() {
        std::fs::remove_dir_all(run_dir.join("exports")).map_err(|e| EvalError::File {
            path: run_dir.join("exports"),
            why: format!("cannot clear the previous run's exports: {e}"),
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
        args.dataset.display(),
        args.graph.display(),
        plan.exports.join(", ")
    );
    let t0 = Instant::now();
    run_graph(&plan, &dataset, &run_dir, &args.sets, &args.rerun)?;
    let run_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let mut exports = Vec::new();
    for id in &plan.exports {
        let frames = read_export(&export_dir(&run_dir, id))?;
        let scenes = evaluate_export(&dataset, &frames, &model, &args.options, args.workers)?;
        exports.push(ExportResults {
            export: id.clone(),
            summaries: summarise(&scenes),
            scenes,
        });
    }
    let eval_s = t1.elapsed().as_secs_f64();
    print!("{}", tables(&exports, dataset.has_truth));
    let report = Report {
        format: "troupe-eval/1",
        graph: args.graph.to_string_lossy().into_owned(),
        dataset: args.dataset.to_string_lossy().into_owned(),
        samples: args.options.samples,
        has_truth: dataset.has_truth,
        exports,
    };
    write_outputs(&args.out, &report)?;
    println!(
        "graph run {run_s:.1} s, scoring {eval_s:.1} s; wrote {} and {} (run log: {})",
        args.out.join("eval.json").display(),
        args.out.join("eval.csv").display(),
        run_dir.join("run.log").display()
    );
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ EvalError::Usage(_)) => {
            eprintln!("troupe eval: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("troupe eval: {e}");
            ExitCode::FAILURE
        }
    }
}
